"""Allan deviation of gyro data, and the angle random walk and bias instability read from it.

Rates rad/s; ARW deg/sqrt(h); bias instability deg/h.
"""

from __future__ import annotations

import math

import numpy as np

from aist_selfdiag.common.units import RAD2DEG as RAD_TO_DEG

ADEV_TO_BIAS_INSTABILITY = 0.664  # min ADEV / 0.664 for flicker (bias-instability) noise


def allan_summary(rate_samples: np.ndarray, rate_hz: float) -> dict:
    """Overlapping Allan deviation per axis and the ARW and bias instability read from it.

    rate_samples (N, 3) rad/s at rate_hz (Hz). ARW: the white-noise (-1/2 slope) line
    sigma(tau) = N / sqrt(tau) fitted (in log, weighted by the ADEV's own error bars) over
    the leading octaves whose local slope is within 0.25 of -1/2, read at tau = 1 s.
    Bias instability: min ADEV / 0.664 (an upper bound if the flicker floor is not reached).
    Returns taus_s (M,), adev and adev_err (3, M) rad/s, arw_deg_rt_h (3,),
    bias_instability_deg_h (3,), white_slope (3,) (free log-log slope fitted over the
    white-noise octaves) and white_tau_max_s (3,) (the longest tau used for the ARW fit).
    """
    import allantools  # here, not at the top: it loads scipy.stats (~35 MB) into every node

    data = np.asarray(rate_samples, dtype=float).reshape(-1, 3)
    taus_out = None
    adevs, errs, arw, bi, slopes, tau_max = [], [], [], [], [], []
    for axis in range(3):
        taus, adev, err, _ = allantools.oadev(
            data[:, axis], rate=float(rate_hz), data_type="freq", taus="octave"
        )
        taus, adev, err = np.asarray(taus), np.asarray(adev), np.asarray(err)
        if taus_out is None:
            taus_out = taus
        lt, la = np.log(taus), np.log(adev)
        local = np.diff(la) / np.diff(lt)
        bad = np.nonzero(np.abs(local + 0.5) > 0.25)[0]
        last = int(bad[0]) if bad.size else len(taus) - 1  # last point of the leading run
        last = max(last, 1)
        sel = slice(0, last + 1)
        w = (adev[sel] / np.maximum(err[sel], 1e-300)) ** 2
        log_n = np.sum(w * (la[sel] + 0.5 * lt[sel])) / np.sum(w)
        arw.append(math.exp(log_n) * RAD_TO_DEG * 60.0)
        slopes.append(float(np.polyfit(lt[sel], la[sel], 1, w=np.sqrt(w))[0]))
        tau_max.append(float(taus[last]))
        bi.append(float(adev.min()) / ADEV_TO_BIAS_INSTABILITY * RAD_TO_DEG * 3600.0)
        adevs.append(adev)
        errs.append(err)
    return {
        "taus_s": taus_out,
        "adev": np.array(adevs),
        "adev_err": np.array(errs),
        "arw_deg_rt_h": np.array(arw),
        "bias_instability_deg_h": np.array(bi),
        "white_slope": np.array(slopes),
        "white_tau_max_s": np.array(tau_max),
    }
