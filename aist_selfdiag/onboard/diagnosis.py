"""Self-diagnosis of the gyro channels against the star tracker: OK / WARN / ERROR.

For every maneuver segment (a hold or a slew) each channel's mismatch is the slope of
the angle the (corrected) gyro integrates along its nominal axis minus the angle the
star tracker saw about the same axis, fitted over every star-tracker sample of the
segment; a fit uses all samples, so star-tracker noise averages out. A channel's level
comes from its largest |mismatch| over the segments since the last reset, and from its
noise compared with the datasheet: a robust sigma (median absolute second difference of
the last noise_window samples), which slews and control-torque steps do not inflate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.quaternion import qconj, qlog, qmul

DEG = math.pi / 180.0
OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = ('OK', 'WARN', 'ERROR')


@dataclass(frozen=True)
class DiagnosisThresholds:
    """Where a channel stops being OK; rates in rad/s, noise as a ratio to the datasheet."""

    mismatch_warn_rad_s: float = 3e-4 * DEG
    mismatch_error_rad_s: float = 1.5e-3 * DEG
    noise_warn_ratio: float = 1.5
    noise_error_ratio: float = 3.0
    min_segment_s: float = 20.0
    noise_window: int = 600


@dataclass
class ChannelStatus:
    """One channel's verdict and the values behind it."""

    level: int
    mismatch_rad_s: float          # largest |segment mismatch| since reset (signed)
    last_mismatch_rad_s: float
    noise_sigma_rad_s: float
    segments: int
    message: str = ''


@dataclass
class _Segment:
    kind: str
    t0_ns: int
    q_anchor: list[float] | None = None  # inverse of the segment's first attitude
    t_anchor_ns: int = 0
    theta: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sums: list = field(default_factory=lambda: [[0.0] * 3 for _ in range(5)])  # n, t, d, tt, td


class ChannelMonitor:
    """Streams corrected body rates and star-tracker attitudes; keeps per-channel verdicts."""

    def __init__(self, nominal_axes: np.ndarray, datasheet_sigma_rad_s: np.ndarray,
                 thresholds: DiagnosisThresholds | None = None):
        self.e0 = np.asarray(nominal_axes, dtype=float)
        self._e0 = self.e0.tolist()
        self.sigma_ref = np.asarray(datasheet_sigma_rad_s, dtype=float)
        self.th = thresholds or DiagnosisThresholds()
        self.reset()

    def reset(self) -> None:
        """Forget every segment (e.g. once a calibration has been applied)."""
        self.worst = np.zeros(3)
        self.last = np.zeros(3)
        self.n_segments = 0
        self.seg: _Segment | None = None
        self._w1: np.ndarray | None = None
        self._w2: np.ndarray | None = None
        self._d2 = np.zeros((self.th.noise_window, 3))
        self._dn = 0

    def begin_segment(self, kind: str, t_ns: int) -> None:
        """Close the running segment and open a new one at t_ns."""
        self._close()
        self.seg = _Segment(kind=kind, t0_ns=t_ns)

    def add_gyro(self, t_ns: int, body_rate: np.ndarray, dt: float) -> None:
        """One corrected body-rate sample (mean rate over (t - dt, t], rad/s)."""
        (a, b, c), (d, e, f), (g, h, i) = self._e0
        x, y, z = body_rate.tolist() if isinstance(body_rate, np.ndarray) else body_rate
        w = (a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z)
        w1, w2 = self._w1, self._w2
        if w2 is not None:
            self._d2[self._dn % self.th.noise_window] = (w[0] - 2.0 * w1[0] + w2[0],
                                                         w[1] - 2.0 * w1[1] + w2[1],
                                                         w[2] - 2.0 * w1[2] + w2[2])
            self._dn += 1
        self._w2, self._w1 = w1, w
        s = self.seg
        if s is not None and s.q_anchor is not None:
            th = s.theta
            th[0] += w[0] * dt
            th[1] += w[1] * dt
            th[2] += w[2] * dt

    def add_gyros(self, t_ns: np.ndarray, body_rates: np.ndarray, dt: float) -> None:
        """Rows (N,) ns, (N, 3) rad/s of add_gyro in turn, as one block: the second
        differences and the segment's angle by the same sums."""
        b = np.asarray(body_rates, dtype=float)
        i = 0
        while i < len(b) and self._w2 is None:
            self.add_gyro(int(t_ns[i]), b[i], dt)
            i += 1
        if i == len(b):
            return
        b = b[i:]
        (a, bb, c), (d, e, f), (g, h, k) = self._e0
        x, y, z = b[:, 0], b[:, 1], b[:, 2]
        w = np.empty((len(b) + 2, 3))
        w[0], w[1] = self._w2, self._w1
        w[2:, 0] = a * x + bb * y + c * z
        w[2:, 1] = d * x + e * y + f * z
        w[2:, 2] = g * x + h * y + k * z
        d2 = w[2:] - 2.0 * w[1:-1] + w[:-2]
        n = self.th.noise_window
        at = self._dn + np.arange(len(d2))
        keep = slice(max(0, len(d2) - n), None)  # only the last window's rows survive
        self._d2[at[keep] % n] = d2[keep]
        self._dn += len(d2)
        self._w2, self._w1 = tuple(w[-2].tolist()), tuple(w[-1].tolist())
        s = self.seg
        if s is not None and s.q_anchor is not None:
            terms = np.concatenate((s.theta[None, :], w[2:] * dt))
            s.theta[:] = np.cumsum(terms, axis=0)[-1]

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> None:
        """One valid star-tracker attitude (x, y, z, w)."""
        s = self.seg
        if s is None:
            return
        q = [float(x) for x in q]
        if s.q_anchor is None:
            s.q_anchor, s.t_anchor_ns = qconj(q), t_ns
            return
        r0, r1, r2 = qlog(qmul(s.q_anchor, q))
        (a, b, c), (d, e, f), (g, h, i) = self._e0
        th0, th1, th2 = s.theta.tolist()
        d0 = th0 - (a * r0 + b * r1 + c * r2)
        d1 = th1 - (d * r0 + e * r1 + f * r2)
        d2 = th2 - (g * r0 + h * r1 + i * r2)
        t = (t_ns - s.t_anchor_ns) * 1e-9
        n, st, sd, stt, std = s.sums  # the five sums per channel, as lists (see _close)
        tt = t * t
        n[0] += 1.0
        n[1] += 1.0
        n[2] += 1.0
        st[0] += t
        st[1] += t
        st[2] += t
        sd[0] += d0
        sd[1] += d1
        sd[2] += d2
        stt[0] += tt
        stt[1] += tt
        stt[2] += tt
        std[0] += t * d0
        std[1] += t * d1
        std[2] += t * d2

    def _close(self) -> None:
        s = self.seg
        self.seg = None
        if s is None or s.sums[0][0] < 3:
            return
        n, st, sd, stt, std = np.array(s.sums)
        span = st[0] / n[0]
        if (stt[0] / n[0] - span * span) <= 0:
            return
        duration = np.sqrt(12.0 * (stt[0] / n[0] - span * span))
        if duration < self.th.min_segment_s:
            return
        slope = (std - st * sd / n) / (stt - st * st / n)
        self.last = slope
        self.worst = np.where(np.abs(slope) > np.abs(self.worst), slope, self.worst)
        self.n_segments += 1

    def finish(self) -> None:
        """Close the running segment (end of data)."""
        self._close()

    def noise_sigma(self) -> np.ndarray:
        """White-noise sigma per channel, rad/s: 1.4826 MAD of second differences / sqrt(6)."""
        n = min(self._dn, self.th.noise_window)
        if n < 30:
            return np.full(3, np.nan)
        d2 = self._d2[:n]
        return 1.4826 * np.median(np.abs(d2), axis=0) / math.sqrt(6.0)

    def status(self) -> list[ChannelStatus]:
        """Per-channel verdicts from what has been seen since the last reset."""
        sigma = self.noise_sigma()
        out = []
        for i in range(3):
            m = abs(self.worst[i])
            ratio = sigma[i] / self.sigma_ref[i] if self.sigma_ref[i] > 0 else 0.0
            level, why = OK, []
            if m >= self.th.mismatch_error_rad_s:
                level, why = ERROR, why + ['mismatch']
            elif m >= self.th.mismatch_warn_rad_s:
                level, why = WARN, why + ['mismatch']
            if np.isfinite(ratio) and ratio >= self.th.noise_error_ratio:
                level, why = ERROR, why + ['noise']
            elif np.isfinite(ratio) and ratio >= self.th.noise_warn_ratio:
                level, why = max(level, WARN), why + ['noise']
            msg = 'within limits' if level == OK else ' and '.join(why) + ' above limit'
            out.append(ChannelStatus(level=level, mismatch_rad_s=float(self.worst[i]),
                                     last_mismatch_rad_s=float(self.last[i]),
                                     noise_sigma_rad_s=float(sigma[i]),
                                     segments=self.n_segments, message=msg))
        return out

    def worst_channel(self) -> int | None:
        """The channel with the largest |mismatch|; None before any segment closed."""
        if self.n_segments == 0:
            return None
        return int(np.argmax(np.abs(self.worst)))
