"""Allan deviation of gyro data, and the angle random walk and bias instability read from it.

Rates rad/s; ARW deg/sqrt(h); bias instability deg/h.

allan_summary reads a rate series alone. flight_allan is the flight estimate, from the raw
readings and the star tracker over a hold, with no truth:

Flight estimate. In a hold the body is not at rest: the attitude controller's reaction to
star-tracker noise moves it by ~1e-4 deg/s over 10-60 s, so the readings alone show the
motion above tau ~0.4 s, and gyro-minus-star-tracker rates show the star tracker's noise
up to thousands of seconds.
- Settling: the window starts 3 blocks after the last 10 s block whose mean reading is more
  than 6 robust sigmas (1.4826 MAD over the window's second half) off the settled level,
  so an acquisition transient is left out.
- ARW from the readings' overlapping Allan variance at tau0 and 2 tau0 (tau0 one sample):
  AVAR * tau = N^2 + c tau^3 solved by generalised least squares, the c term taking the
  motion (a rate with a derivative adds (accel^2 / 2) tau^2 to the AVAR; in the plant a few
  1e-3 of the white noise at tau0). The covariance of the AVAR values is the exact one of
  white noise (Greenhall's edf is ~17 % high at m = 1), its edf gives the chi-squared
  interval (allantools.confidence_interval).
- Phase difference per nominal axis e0_i: the gyro's integrated angle minus the star
  tracker's (the sum of the body-frame increments rotvec(q_(m-1)^-1 q_m) projected on
  e0_i) at the star-tracker stamps. The motion cancels to first order (left: the scale
  factor and misalignment times the small hold motion); the constant bias is a linear
  phase the second differences remove; what remains is the ARW (white FM), the star
  tracker's white phase noise and the Gauss-Markov bias.
- Its modified Allan variance (allantools.mdev, octaves from one star-tracker sample), with
  the expectation of each component computed exactly for this estimator from its phase
  structure function: white phase 2 s^2 (h != 0); white FM N^2 |h|; Gauss-Markov rate of
  1-sigma sigma_b and correlation time T: 2 sigma_b^2 T^2 (|h|/T - 1 + exp(-|h|/T)).
- Star-tracker noise per axis: from the MVAR at one sample, where it is ~1e4 times the rest,
  less the ARW's share: measured (the datasheet's is only reported beside it).
- Bias instability: sigma_b^2 = (MVAR(tau*) - star-tracker and ARW shares) / Gauss-Markov
  response(tau*), unbiased for sigma_b^2, the plant's bias_instability (GM 1-sigma). tau*
  is the longest octave with tau <= hold / 8 (edf >= ~5) and tau <= T / 4 (around the
  white-FM / Gauss-Markov crossover of this sensor class, where the estimate's variance is
  lowest); it depends on no noise level. A hold shorter than T / 4 gives none.
- Its interval: chi-squared on E[MVAR(tau*)] with allantools.edf_greenhall (overlapping,
  modified) for the noise type alpha = -1 - local log2 slope of the fitted MVAR model
  (linear between integer alphas), mapped through the same subtraction, clipped at 0.
The sample times are taken as equally spaced (a few missing star-tracker samples shift the
time base negligibly).
"""

from __future__ import annotations

import functools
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


# --- Flight data only: the raw readings and the star tracker ----------------------------

CONFIDENCE = 0.95          # level of the reported intervals
ARW_TAU_MAX_S = 0.2        # the ARW uses the octaves tau0 .. this
SETTLE_BLOCK_S = 10.0      # block length of the settling test
SETTLE_Z = 6.0             # a block mean this many robust sigmas off the settled level
SETTLE_MARGIN_BLOCKS = 3   # blocks skipped after the last such block
MIN_ARW_SAMPLES = 500      # fewer readings in the window: no ARW
MIN_BIAS_HOLD = 0.25       # x correlation time: a shorter hold gives no bias instability


def flight_allan(t_gyro_ns: np.ndarray, readings: np.ndarray, t_st_ns: np.ndarray,
                 q_st: np.ndarray, nominal_axes: np.ndarray, window_s: tuple[float, float],
                 st_sigma_cross_rad: float, st_sigma_about_rad: float,
                 st_boresight_body: np.ndarray, bias_correlation_time_s: float,
                 ci: float = CONFIDENCE, settle: bool = True) -> dict:
    """ARW and bias instability of each FOG from its readings and the star tracker only.

    Gyro stamps (N,) int ns and readings (N, 3) rad/s (mean rate of FOG i along its own axis
    over the interval ending at the stamp); star-tracker stamps (M,) int ns and attitudes
    (M, 4) x, y, z, w body in ECI (all zero: no solution); nominal axes (3, 3) rows, body;
    the hold (t0, t1) s; the star tracker's datasheet 1-sigma noise across / about its
    boresight (rad; reported beside the measured one, not used in the estimate) and the
    boresight (body); the bias's Gauss-Markov correlation time (s, datasheet, a model
    constant). ci: the level of the two-sided intervals. The method is the module's
    "Flight estimate" section.
    Returns arw_deg_rt_h (3,), arw_interval_deg_rt_h (3, 2), bias_instability_deg_h (3,)
    (the Gauss-Markov 1-sigma), bias_instability_interval_deg_h (3, 2) (nan where the hold
    is too short), ci, window_s and used_window_s (after the settling test), tau_bias_s,
    edf_bias and alpha_bias (3,), st_sigma_rad (3,) measured and st_sigma_datasheet_rad (3,)
    about each nominal axis, bias_correlation_time_s, and the curves: readings {taus_s,
    adev, adev_err} and phase {taus_s, mdev, mdev_lo, mdev_hi, model}, rad/s.
    """
    import allantools  # here: it loads scipy.stats into the process
    from scipy.spatial.transform import Rotation

    tg = np.asarray(t_gyro_ns, dtype=np.int64)
    y = np.asarray(readings, dtype=float).reshape(-1, 3)
    ts = np.asarray(t_st_ns, dtype=np.int64)
    q = np.asarray(q_st, dtype=float).reshape(-1, 4)
    axes = np.asarray(nominal_axes, dtype=float).reshape(3, 3)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    t0, t1 = float(window_s[0]), float(window_s[1])
    nan3 = np.full(3, math.nan)
    out: dict = {
        'ci': float(ci), 'window_s': [t0, t1], 'used_window_s': None,
        'arw_deg_rt_h': nan3.copy(), 'arw_interval_deg_rt_h': np.full((3, 2), math.nan),
        'bias_instability_deg_h': nan3.copy(),
        'bias_instability_interval_deg_h': np.full((3, 2), math.nan),
        'tau_bias_s': None, 'edf_bias': nan3.copy(), 'alpha_bias': nan3.copy(),
        'st_sigma_rad': nan3.copy(),
        'st_sigma_datasheet_rad': _st_sigma_axes(axes, st_boresight_body,
                                                 st_sigma_cross_rad, st_sigma_about_rad),
        'bias_correlation_time_s': float(bias_correlation_time_s),
        'readings': None, 'phase': None,
    }
    tsec = tg * 1e-9
    sel = (tsec > t0) & (tsec <= t1)
    if settle and sel.sum() > 0:
        t0 = _settled_start(tsec[sel], y[sel], t0)
        sel = (tsec > t0) & (tsec <= t1)
    if sel.sum() < MIN_ARW_SAMPLES:
        return out
    tg, y = tg[sel], y[sel]
    out['used_window_s'] = [t0, t1]
    dt = float(np.median(np.diff(tg))) * 1e-9

    # ARW from the readings at the shortest taus
    n_arw = max(1, int(math.floor(math.log2(ARW_TAU_MAX_S / dt + 1e-9))) + 1)
    m_arw = 2 ** np.arange(n_arw)
    adev_r, err_r = [], []
    for i in range(3):
        ta, ad, er, _ = allantools.oadev(y[:, i], rate=1.0 / dt, data_type='freq',
                                         taus='octave')
        taus_r = np.asarray(ta)
        adev_r.append(ad)
        err_r.append(er)
        n_arw = min(n_arw, len(ta))
        ta_a = np.asarray(ta)[:n_arw]
        v = np.asarray(ad)[:n_arw] ** 2 * ta_a
        n2, var_n2 = _white_fit(ta_a, v, _white_avar_cov(m_arw[:n_arw], len(y)))
        n_hat = math.sqrt(max(n2, 0.0))
        out['arw_deg_rt_h'][i] = n_hat * RAD_TO_DEG * 60.0
        if n2 > 0.0:
            edf_n = 2.0 * n2 ** 2 / var_n2
            lo, hi = allantools.confidence_interval(n_hat, edf_n, ci)
            out['arw_interval_deg_rt_h'][i] = np.array([lo, hi]) * RAD_TO_DEG * 60.0
    out['readings'] = {'taus_s': taus_r, 'adev': np.array(adev_r), 'adev_err': np.array(err_r)}
    n_rad = out['arw_deg_rt_h'] / (RAD_TO_DEG * 60.0)

    # phase difference: gyro angle minus star-tracker angle about each nominal axis
    ok = np.any(q != 0.0, axis=1) & (ts * 1e-9 > t0) & (ts * 1e-9 <= t1)
    ts, q = ts[ok], q[ok]
    edges = np.concatenate([[tg[0] - round(dt * 1e9)], tg]) * 1e-9
    widths = np.diff(edges)
    theta_g = np.vstack([np.zeros(3), np.cumsum(y * widths[:, None], axis=0)])
    inside = (ts * 1e-9 >= edges[0]) & (ts * 1e-9 <= edges[-1])
    ts, q = ts[inside], q[inside]
    if len(ts) < 16:
        return out
    tsec = ts * 1e-9
    rot = Rotation.from_quat(q)
    inc = (rot[:-1].inv() * rot[1:]).as_rotvec()
    theta_st = np.vstack([np.zeros(3), np.cumsum(inc, axis=0)]) @ axes.T
    phase = np.column_stack([np.interp(tsec, edges, theta_g[:, i]) for i in range(3)]) \
        - theta_st
    d_st = float(np.median(np.diff(ts))) * 1e-9  # samples taken as equally spaced
    n_ph = len(phase)
    ms = [int(m) for m in 2 ** np.arange(0, 40) if 3 * m < n_ph]
    taus = np.array(ms) * d_st
    tc = float(bias_correlation_time_s)
    resp = np.array([[_mvar_response(m, d_st, kind, tc) for m in ms]
                     for kind in ('wpm', 'wfm', 'gm')])  # (3 kinds, n_tau) per unit
    t_len = n_ph * d_st
    usable = [k for k, tau in enumerate(taus) if tau <= t_len / 8.0 and tau <= tc / 4.0]
    k_star = usable[-1] if usable and t_len >= MIN_BIAS_HOLD * tc else None
    out['tau_bias_s'] = float(taus[k_star]) if k_star is not None else None
    mdevs, los, his, models = [], [], [], []
    nan_tau = np.full(len(ms), np.nan)
    for i in range(3):
        if not math.isfinite(n_rad[i]):  # no white noise measured (a stuck channel)
            out['st_sigma_rad'][i] = math.nan
            mdevs.append(nan_tau)
            los.append(nan_tau)
            his.append(nan_tau)
            models.append(nan_tau)
            continue
        _, md, _, _ = allantools.mdev(phase[:, i], rate=1.0 / d_st, data_type='phase',
                                      taus=taus)
        md = np.asarray(md)
        mvar = md ** 2
        sx2 = max((mvar[0] - n_rad[i] ** 2 * resp[1, 0]) / resp[0, 0], 0.0)
        out['st_sigma_rad'][i] = math.sqrt(sx2)
        known = sx2 * resp[0] + n_rad[i] ** 2 * resp[1]
        sb2 = 0.0
        if k_star is not None:
            sb2 = (mvar[k_star] - known[k_star]) / resp[2, k_star]
        model = known + max(sb2, 0.0) * resp[2]
        alphas = np.array([_alpha(model, k) for k in range(len(ms))])
        edf = np.array([_edf_mvar(a, m, n_ph) for a, m in zip(alphas, ms)])
        lo_hi = np.array([allantools.confidence_interval(d, e, ci) for d, e in zip(md, edf)])
        if k_star is not None:
            e_lo, e_hi = lo_hi[k_star] ** 2
            b_lo = max(e_lo - known[k_star], 0.0) / resp[2, k_star]
            b_hi = max(e_hi - known[k_star], 0.0) / resp[2, k_star]
            k_deg = RAD_TO_DEG * 3600.0
            out['bias_instability_deg_h'][i] = math.sqrt(max(sb2, 0.0)) * k_deg
            out['bias_instability_interval_deg_h'][i] = np.sqrt([b_lo, b_hi]) * k_deg
            out['edf_bias'][i] = edf[k_star]
            out['alpha_bias'][i] = alphas[k_star]
        mdevs.append(md)
        los.append(lo_hi[:, 0])
        his.append(lo_hi[:, 1])
        models.append(np.sqrt(model))
    out['phase'] = {'taus_s': taus, 'mdev': np.array(mdevs), 'mdev_lo': np.array(los),
                    'mdev_hi': np.array(his), 'model': np.array(models)}
    return out


def _st_sigma_axes(axes: np.ndarray, boresight: np.ndarray, cross: float,
                   about: float) -> np.ndarray:
    """Datasheet star-tracker 1-sigma angle noise about each nominal axis (rad)."""
    b = np.asarray(boresight, dtype=float)
    b = b / np.linalg.norm(b)
    cov = cross ** 2 * (np.eye(3) - np.outer(b, b)) + about ** 2 * np.outer(b, b)
    return np.sqrt(np.einsum('ij,jk,ik->i', axes, cov, axes))


def _settled_start(t: np.ndarray, y: np.ndarray, t0: float) -> float:
    """Start of the settled part of a hold (s): after the last block far off the settled level.

    Block means of SETTLE_BLOCK_S; the settled level and its robust sigma (1.4826 MAD) per
    axis from the blocks of the second half; the start is SETTLE_MARGIN_BLOCKS blocks after
    the last block more than SETTLE_Z sigmas off on any axis (t0 when there is none).
    """
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    n = int(round(SETTLE_BLOCK_S / dt)) if dt > 0 else 0
    nb = len(t) // n if n else 0
    if nb < 8:
        return t0
    means = y[:nb * n].reshape(nb, n, 3).mean(axis=1)
    half = means[nb // 2:]
    level = np.median(half, axis=0)
    sigma = 1.4826 * np.median(np.abs(half - level), axis=0)
    far = np.nonzero(np.any(np.abs(means - level) > SETTLE_Z * np.maximum(sigma, 1e-300),
                            axis=1))[0]
    far = far[far < nb // 2]
    if far.size == 0:
        return t0
    last = int(far[-1]) + 1 + SETTLE_MARGIN_BLOCKS
    return round(float(t[min(last * n, len(t) - 1)] - dt), 6)


def _white_fit(taus: np.ndarray, v: np.ndarray, cov_unit: np.ndarray) -> tuple[float, float]:
    """N^2 and its variance from AVAR * tau = N^2 + c tau^3 by generalised least squares.

    cov_unit: covariance of the AVAR * tau values for white noise of unit N^2; scaled by the
    estimate (one refinement), so the variance is that of white noise at the fitted level.
    """
    if not np.all(np.isfinite(v)) or v[0] <= 0.0:  # a constant channel (a stuck gyro)
        return math.nan, math.nan
    a = np.column_stack([np.ones_like(taus), taus ** 3])[:, :min(2, len(taus))]
    if len(taus) == 1:
        return float(v[0]), float(cov_unit[0, 0] * v[0] ** 2)
    n2 = float(v[0])
    for _ in range(2):
        ci = np.linalg.inv(cov_unit * n2 ** 2)
        cov = np.linalg.inv(a.T @ ci @ a)
        coef = cov @ (a.T @ ci @ v)
        n2 = float(coef[0]) if coef[0] > 0.0 else float(v[0])
    return float(coef[0]), float(cov[0, 0])


def _white_avar_cov(ms: np.ndarray, n: int) -> np.ndarray:
    """Covariance of AVAR(m tau0) * m tau0 / (unit N^2) over the octaves ms, white FM, n samples.

    Overlapping AVAR_m = sum_k d_k^2 / (2 M_m), d_k the difference of the means of two
    adjacent runs of m samples (M_m = n - 2 m + 1); for Gaussian white samples of variance
    1 / tau0, cov(AVAR_m, AVAR_m') = sum_h c(h)^2 min(M_m, M_m') / (2 M_m M_m'), c the
    cross-covariance of the two difference filters.
    """
    filt = [np.concatenate([-np.ones(m), np.ones(m)]) / m for m in ms]
    k = len(ms)
    out = np.empty((k, k))
    for i in range(k):
        for j in range(k):
            c = np.correlate(filt[i], filt[j], mode='full')
            mi, mj = n - 2 * ms[i] + 1, n - 2 * ms[j] + 1
            out[i, j] = np.sum(c * c) * min(mi, mj) / (2.0 * mi * mj) * ms[i] * ms[j]
    return out


def _structure(kind: str, lag: np.ndarray, d: float, tc: float) -> np.ndarray:
    """Phase structure function E[(x(t + lag d) - x(t))^2] per unit level (rad^2).

    wpm: white phase of unit variance; wfm: white FM (ARW) of unit N^2 (rad^2/s);
    gm: integrated first-order Gauss-Markov rate of unit variance (rad^2/s^2), time tc.
    """
    h = np.abs(lag) * d
    if kind == 'wpm':
        return np.where(lag == 0, 0.0, 2.0)
    if kind == 'wfm':
        return h
    x = h / tc
    return 2.0 * tc * tc * (x + np.expm1(-x))


def _mvar_response(m: int, d: float, kind: str, tc: float) -> float:
    """Expected modified Allan variance at tau = m d of one unit phase component (rad^2/s^2).

    MVAR = E[(X2 - 2 X1 + X0)^2] / (2 tau^2), X_k the mean of m phase samples starting at
    k m; for a process with stationary increments this is (4 D_B(1) - D_B(2)) / (2 tau^2),
    D_B(k) = sum_r (m - |r|) / m^2 (D((k m + r) d) - D(r d)).
    """
    r = np.arange(-(m - 1), m)
    w = (m - np.abs(r)) / (m * m)
    base = _structure(kind, r, d, tc)

    def d_b(k: int) -> float:
        return float(np.sum(w * (_structure(kind, k * m + r, d, tc) - base)))

    tau = m * d
    return (4.0 * d_b(1) - d_b(2)) / (2.0 * tau * tau)


def _alpha(model: np.ndarray, k: int) -> float:
    """Power-law noise type at octave k of an MVAR curve: alpha = -1 - local log2 slope."""
    lo, hi = max(k - 1, 0), min(k + 1, len(model) - 1)
    if hi == lo or model[lo] <= 0.0 or model[hi] <= 0.0:
        return 0.0
    slope = math.log2(model[hi] / model[lo]) / (hi - lo)
    return float(np.clip(-1.0 - slope, -2.0, 2.0))


def _edf_mvar(alpha: float, m: int, n: int) -> float:
    """Greenhall's edf of the overlapping MVAR, linear between the integer alphas around."""
    a0 = math.floor(alpha)
    a1 = min(a0 + 1, 2)
    e0 = _greenhall_mvar(a0, m, n)
    return e0 if a1 == a0 else e0 + (alpha - a0) * (_greenhall_mvar(a1, m, n) - e0)


@functools.lru_cache(maxsize=512)
def _greenhall_mvar(alpha: int, m: int, n: int) -> float:
    import allantools

    return float(allantools.edf_greenhall(alpha=alpha, d=2, m=m, N=n, overlapping=True,
                                          modified=True))
