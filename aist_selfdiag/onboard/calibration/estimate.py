"""Calibration estimates and what both calibrators share: the CAL record, the linear
(instrument-frame) and physical parameter forms, the star-tracker error covariance and the
body rate from recent star-tracker attitudes.

Conventions: times are integer nanoseconds (t_ns) or seconds (*_s); rates rad/s; angles rad;
quaternions (x, y, z, w), body in ECI (v_eci = R(q) v_body).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from aist_selfdiag.common.copying import copy_object
from aist_selfdiag.common.geometry import (
    boresight_frame,
    sensitive_axes,
)
from aist_selfdiag.common.quaternion import qconj, qlog, qmul
from aist_selfdiag.common.units import DEG_H

# A parameter whose 1-sigma is still this fraction of its prior or more was not observed.
NOT_ESTIMATED_FRACTION = 0.9

DEFAULT_PRIOR_SIGMA = {
    "scale_factor_error": 1e-2,  # 10,000 ppm
    "bias_rad_s": 20.0 * DEG_H,  # 20 deg/h
    "misalignment_rad": 1e-2,  # 10 mrad, about 34 arcmin
    "time_offset_s": 0.02,  # 20 ms around the datasheet latency
    "asymmetric_scale_factor": 1e-3,  # 1,000 ppm
}
TWELVE = ("scale_factor_error", "bias_rad_s", "misalignment_rad")
# States beyond the twelve (lsq): the gyro-star-tracker time offset, s (the star tracker's
# stamp minus the exposure's mid-time), and the asymmetric scale factor a_i of each FOG
# (reading_i gains a_i |e_i.w|: scale factor dk_i + a_i for positive rates, dk_i - a_i for
# negative ones).
NEW_STATES = ("time_offset_s", "asymmetric_scale_factor")


def _nan_to_none(x: np.ndarray) -> list | float | None:
    """Nested list with non-finite values as None (valid JSON)."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0:
        return None if not math.isfinite(float(arr)) else float(arr)
    return [_nan_to_none(v) for v in arr]


@dataclass
class CalibrationEstimate:
    """One calibration result; reading = measurement_matrix @ w_body + bias_rad_s."""

    method: str  # 'paper' | 'lsq' | 'identity'
    samples: int  # gyro samples used
    intervals: int  # paper: intervals used; lsq: star-tracker updates used
    scale_factor_error: np.ndarray  # (3,) dk_i
    scale_factor_k: np.ndarray  # (3,) K_i = 1 / (1 + dk_i)
    bias_rad_s: np.ndarray  # (3,) rad/s
    misalignment_rad: np.ndarray  # (3, 2) alpha_i, beta_i, rad
    axes_body: np.ndarray  # (3, 3) rows e_i, body frame
    measurement_matrix: np.ndarray  # (3, 3) diag(1 + dk) E
    sigma_scale_factor_error: np.ndarray  # (3,) 1-sigma
    sigma_bias_rad_s: np.ndarray  # (3,) 1-sigma, rad/s
    sigma_misalignment_rad: np.ndarray  # (3, 2) 1-sigma, rad
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> samples/intervals
    prior_sigma: dict = field(default_factory=lambda: dict(DEFAULT_PRIOR_SIGMA))
    time_offset_s: float = math.nan  # s, the star tracker's stamp lag (lsq)
    sigma_time_offset_s: float = math.nan
    asymmetric_scale_factor: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))
    sigma_asymmetric_scale_factor: np.ndarray = field(
        default_factory=lambda: np.full(3, math.nan))
    states: tuple[str, ...] = ()  # the NEW_STATES groups this estimate's model has
    fixed: tuple[str, ...] = ()  # ... of which held at their prior mean (not estimated)
    # The bias at the estimate's time, rad/s: the constant bias_rad_s plus the estimated
    # Gauss-Markov wander (lsq), what a correction removes; None: bias_rad_s (no wander).
    bias_now_rad_s: np.ndarray | None = None
    sigma_bias_now_rad_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.bias_now_rad_s is None:
            self.bias_now_rad_s = np.asarray(self.bias_rad_s, dtype=float).copy()
        if self.sigma_bias_now_rad_s is None:
            self.sigma_bias_now_rad_s = np.asarray(self.sigma_bias_rad_s, dtype=float).copy()

    def correct_rates(self, reading: np.ndarray) -> np.ndarray:
        """Body rate (3,) or (N, 3), rad/s, from readings with the asymmetric term: see
        correct_rates (module function)."""
        return correct_rates(np.linalg.inv(self.measurement_matrix), self.bias_now_rad_s,
                             self.asymmetric_correction(), self.axes_body, reading)

    def asymmetric_correction(self) -> np.ndarray:
        """The asymmetric scale factors (3,) the correction applies (zero where unknown)."""
        a = np.asarray(self.asymmetric_scale_factor, dtype=float)
        return np.where(np.isfinite(a), a, 0.0)

    def observed(self) -> dict[str, np.ndarray]:
        """Per parameter, whether the data observed it: its 1-sigma is finite and below
        NOT_ESTIMATED_FRACTION of its prior (masks shaped like the parameters)."""
        def seen(sigma: np.ndarray, prior: float) -> np.ndarray:
            s = np.asarray(sigma, dtype=float)
            return np.isfinite(s) & (s < NOT_ESTIMATED_FRACTION * prior)

        p = self.prior_sigma
        out = {
            "scale_factor_error": seen(self.sigma_scale_factor_error, p["scale_factor_error"]),
            "bias_rad_s": seen(self.sigma_bias_rad_s, p["bias_rad_s"]),
            "misalignment_rad": seen(self.sigma_misalignment_rad, p["misalignment_rad"]),
        }
        sig = {"time_offset_s": self.sigma_time_offset_s,
               "asymmetric_scale_factor": self.sigma_asymmetric_scale_factor}
        for key in self.states:
            if key not in self.fixed:
                out[key] = seen(sig[key], p[key])
        return out

    def not_estimated(self) -> list[str]:
        """Names of the parameters the data did not observe, e.g. 'misalignment_rad[2][0]'."""
        out = []
        for key, mask in self.observed().items():
            if np.ndim(mask) == 0:  # a single value: the time offset
                if not bool(mask):
                    out.append(key)
                continue
            for idx in zip(*np.nonzero(~mask)):
                out.append(key + "".join(f"[{int(i)}]" for i in idx))
        return out

    def reported(self) -> CalibrationEstimate:
        """A copy with every parameter the data did not observe set to NaN (so it is never
        shown as a number); the measurement matrix and axes keep the full state."""
        obs = self.observed()
        k = np.where(obs["scale_factor_error"], self.scale_factor_error, np.nan)
        extra = {}
        if "time_offset_s" in obs:
            extra["time_offset_s"] = (float(self.time_offset_s) if bool(obs["time_offset_s"])
                                      else math.nan)
        if "asymmetric_scale_factor" in obs:
            extra["asymmetric_scale_factor"] = np.where(
                obs["asymmetric_scale_factor"], self.asymmetric_scale_factor, np.nan)
        return replace(
            self, scale_factor_error=k, scale_factor_k=np.where(np.isfinite(k),
                                                                self.scale_factor_k, np.nan),
            bias_rad_s=np.where(obs["bias_rad_s"], self.bias_rad_s, np.nan),
            misalignment_rad=np.where(obs["misalignment_rad"], self.misalignment_rad, np.nan),
            **extra)

    def to_dict(self, source: str = "live") -> dict:
        """The CAL record of the design's report.json / calibration.json (NaN -> None; a
        parameter the data did not observe is None and named in not_estimated)."""
        shown = self.reported()
        out = {
            "method": self.method,
            "source": source,
            "samples": int(self.samples),
            "intervals": int(self.intervals),
            "scale_factor_error": _nan_to_none(shown.scale_factor_error),
            "scale_factor_K": _nan_to_none(shown.scale_factor_k),
            "bias_rad_s": _nan_to_none(shown.bias_rad_s),
            "misalignment_rad": _nan_to_none(shown.misalignment_rad),
            "axes_body": _nan_to_none(self.axes_body),
            "measurement_matrix": _nan_to_none(self.measurement_matrix),
            "bias_now_rad_s": _nan_to_none(self.bias_now_rad_s),
            "sigma": {
                "scale_factor_error": _nan_to_none(self.sigma_scale_factor_error),
                "bias_rad_s": _nan_to_none(self.sigma_bias_rad_s),
                "misalignment_rad": _nan_to_none(self.sigma_misalignment_rad),
                "bias_now_rad_s": _nan_to_none(self.sigma_bias_now_rad_s),
            },
            "skipped": {k: int(v) for k, v in self.skipped.items()},
            "not_estimated": self.not_estimated(),
        }
        if self.states:  # added fields: readers of the twelve keep working
            out["time_offset_s"] = _nan_to_none(np.float64(shown.time_offset_s))
            out["asymmetric_scale_factor"] = _nan_to_none(shown.asymmetric_scale_factor)
            out["sigma"]["time_offset_s"] = _nan_to_none(np.float64(self.sigma_time_offset_s))
            out["sigma"]["asymmetric_scale_factor"] = _nan_to_none(
                self.sigma_asymmetric_scale_factor)
            out["fixed"] = list(self.fixed)
        return out

    def correct(self, reading: np.ndarray) -> np.ndarray:
        """Body rate G^-1 (reading - b), rad/s, b the bias now, for readings (3,) or (N, 3)
        (without the asymmetric term: correct_rates has it)."""
        r = np.asarray(reading, dtype=float) - self.bias_now_rad_s
        return np.linalg.solve(self.measurement_matrix, r.T).T


def correct_rates(g_inv: np.ndarray, bias_rad_s: np.ndarray, asym: np.ndarray,
                  axes_body: np.ndarray, reading: np.ndarray) -> np.ndarray:
    """Body rate w = G^-1 (y - b - a |u|), u_i = e_i . G^-1 (y - b) (the rate along FOG i's
    axis, rad/s; the second-order error a^2 u is below 1e-8 u), for readings y (3,) or (N, 3)
    rad/s; g_inv (3, 3) = G^-1, bias b (3,) rad/s, asym a (3,), axes_body (3, 3) rows e_i
    (the least-squares model takes u along the nominal axis: the two differ by the
    misalignment, ~1e-3 of a term itself ~1e-4 of the rate)."""
    d = np.asarray(reading, dtype=float) - bias_rad_s
    w = d @ np.asarray(g_inv).T
    a = np.asarray(asym, dtype=float)
    if not a.any():
        return w
    u = np.abs(w @ np.asarray(axes_body).T)
    return w - (u * a) @ np.asarray(g_inv).T


def correct_rate_floats(g: list[float], b: list[float], a: list[float] | None,
                        e: list[float], y0: float, y1: float, y2: float
                        ) -> tuple[float, float, float]:
    """correct_rates for one reading (y0, y1, y2) rad/s in scalar arithmetic, cheaper than
    numpy on a 3-vector: g = G^-1 and e = the axes as 9 floats each (row by row), b the
    bias (3,) rad/s, a the asymmetric scale factors (3,) or None when all are zero."""
    d0, d1, d2 = y0 - b[0], y1 - b[1], y2 - b[2]
    w0 = g[0] * d0 + g[1] * d1 + g[2] * d2
    w1 = g[3] * d0 + g[4] * d1 + g[5] * d2
    w2 = g[6] * d0 + g[7] * d1 + g[8] * d2
    if a is not None:
        c0 = a[0] * abs(e[0] * w0 + e[1] * w1 + e[2] * w2)
        c1 = a[1] * abs(e[3] * w0 + e[4] * w1 + e[5] * w2)
        c2 = a[2] * abs(e[6] * w0 + e[7] * w1 + e[8] * w2)
        w0 = w0 - (g[0] * c0 + g[1] * c1 + g[2] * c2)
        w1 = w1 - (g[3] * c0 + g[4] * c1 + g[5] * c2)
        w2 = w2 - (g[6] * c0 + g[7] * c1 + g[8] * c2)
    return w0, w1, w2


def _estimate(
    method: str, nominal_axes: np.ndarray, k: np.ndarray, b: np.ndarray, mis: np.ndarray,
    sk: np.ndarray, sb: np.ndarray, smis: np.ndarray, samples: int, intervals: int,
    skipped: dict[str, int], prior_sigma: dict | None = None, **extra,
) -> CalibrationEstimate:
    """CalibrationEstimate from parameters and their 1-sigma (axes from common.geometry);
    extra: the fields of the states beyond the twelve."""
    k = np.asarray(k, dtype=float)
    mis = np.asarray(mis, dtype=float).reshape(3, 2)
    axes = sensitive_axes(nominal_axes, mis)
    return CalibrationEstimate(
        method=method, samples=int(samples), intervals=int(intervals),
        scale_factor_error=k.copy(), scale_factor_k=1.0 / (1.0 + k),
        bias_rad_s=np.asarray(b, dtype=float).copy(), misalignment_rad=mis.copy(),
        axes_body=axes, measurement_matrix=(1.0 + k)[:, None] * axes,
        sigma_scale_factor_error=np.asarray(sk, dtype=float).copy(),
        sigma_bias_rad_s=np.asarray(sb, dtype=float).copy(),
        sigma_misalignment_rad=np.asarray(smis, dtype=float).reshape(3, 2).copy(),
        skipped=dict(skipped),
        prior_sigma=dict(prior_sigma or DEFAULT_PRIOR_SIGMA),
        **extra,
    )


def identity_estimate(nominal_axes: np.ndarray) -> CalibrationEstimate:
    """The nominal triad (no errors, unknown sigma = NaN): the calibration before any is applied."""
    e0 = np.asarray(nominal_axes, dtype=float)
    nan3 = np.full(3, np.nan)
    return _estimate("identity", e0, np.zeros(3), np.zeros(3), np.zeros((3, 2)), nan3, nan3,
                     np.full((3, 2), np.nan), 0, 0, {})


def star_tracker_covariance(
    sigma_cross_rad: float, sigma_about_rad: float, boresight_body: np.ndarray
) -> np.ndarray:
    """Body-frame covariance (3, 3) of the star-tracker error rotation vector, rad^2."""
    f = boresight_frame(boresight_body)
    return f.T @ np.diag([sigma_cross_rad**2, sigma_cross_rad**2, sigma_about_rad**2]) @ f


def inv3(m: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 matrix by its adjugate (no pivoting: for well-conditioned m)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    c0, c1, c2 = e * i - f * h, f * g - d * i, d * h - e * g
    r = 1.0 / (a * c0 + b * c1 + c * c2)
    return np.array([[c0 * r, (c * h - b * i) * r, (b * f - c * e) * r],
                     [c1 * r, (a * i - c * g) * r, (c * d - a * f) * r],
                     [c2 * r, (b * g - a * h) * r, (a * e - b * d) * r]])


def linear_to_physical(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dk (3,), misalignment (3, 2) rad, Jacobian (3, 3, 3)) from instrument-frame rows c.

    c_i (row i of c) = C_i^T (1 + dk_i) e_i = (1 + dk_i)(cos b cos a, cos b sin a, sin b);
    the Jacobian [channel, (dk, alpha, beta), c component] is that of this exact inverse.
    """
    c = np.asarray(c, dtype=float).reshape(3, 3)
    r = np.linalg.norm(c, axis=1)
    cx, cy, cz = c[:, 0], c[:, 1], c[:, 2]
    beta = np.arcsin(cz / r)
    alpha = np.arctan2(cy, cx)
    jac = np.zeros((3, 3, 3))
    jac[:, 0, :] = c / r[:, None]
    rho2 = cx * cx + cy * cy
    jac[:, 1, 0], jac[:, 1, 1] = -cy / rho2, cx / rho2
    jac[:, 2, :] = -(cz / r**3)[:, None] * c / np.cos(beta)[:, None]
    jac[:, 2, 2] += 1.0 / (r * np.cos(beta))
    return r - 1.0, np.column_stack([alpha, beta]), jac


def physical_to_linear(scale_factor_error: np.ndarray, misalignment_rad: np.ndarray) -> np.ndarray:
    """Instrument-frame rows c (3, 3) of (1 + dk_i) e_i; see linear_to_physical."""
    k = np.asarray(scale_factor_error, dtype=float)
    m = np.asarray(misalignment_rad, dtype=float).reshape(3, 2)
    ca, sa, cb, sb = np.cos(m[:, 0]), np.sin(m[:, 0]), np.cos(m[:, 1]), np.sin(m[:, 1])
    return (1.0 + k)[:, None] * np.column_stack([cb * ca, cb * sa, sb])


class AttitudeRate:
    """Body rate from recent star-tracker attitudes: rotvec(q_a^-1 (x) q_b) / (t_b - t_a),
    b the newest sample and a the latest one at least window_s before it (or the oldest
    kept), rad/s in the body frame.

    Its variance per axis u (unit, body) is 2 u^T R u / T^2 from the two end attitudes (R
    their error covariance, T = t_b - t_a) plus (accel T / 2)^2 for the lag of the
    window's centre behind its end at an angular acceleration accel_rad_s2.
    """

    def __init__(self, cov_st: np.ndarray, window_s: float = 1.0,
                 accel_rad_s2: float = math.radians(0.1)) -> None:
        self._r = np.asarray(cov_st, dtype=float)
        self._window_ns = _s_to_ns(window_s)
        self._accel = float(accel_rad_s2)
        self._samples: deque[tuple[int, list[float]]] = deque()
        self._rate = np.zeros(3)  # last rate computed (held while fewer than two samples)
        self._stale = False  # samples added since: the rate is computed when asked for
        self.span_s = 0.0

    def __deepcopy__(self, memo: dict) -> AttitudeRate:
        """A copy (the fault guard's); the samples are never changed once added, so the
        copy's deque holds the same ones."""
        return copy_object(self, memo, shared=('_samples',))

    @property
    def rate(self) -> np.ndarray:
        """The body rate (3,), rad/s (zeros before two samples)."""
        if self._stale:
            qa, qb = self._samples[0][1], self._samples[-1][1]
            self._rate = np.array(qlog(qmul(qconj(qa), qb))) / self.span_s
            self._stale = False
        return self._rate

    def add(self, t_ns: int, q: list[float]) -> None:
        """A valid unit attitude (x, y, z, w) at t_ns (in stamp order)."""
        self._samples.append((t_ns, q))
        while len(self._samples) > 2 and self._samples[1][0] <= t_ns - self._window_ns:
            self._samples.popleft()
        if len(self._samples) >= 2:
            self.span_s = (self._samples[-1][0] - self._samples[0][0]) * 1e-9
            self._stale = True

    def set_covariance(self, cov_st: np.ndarray) -> None:
        """The attitude error covariance (3, 3), rad^2, from now on."""
        self._r = np.asarray(cov_st, dtype=float)

    def variance(self, axis: np.ndarray) -> float:
        """Variance (rad/s)^2 of the rate along a unit body axis (large before two samples)."""
        if self.span_s <= 0.0:
            return math.radians(1.0) ** 2
        u = np.asarray(axis, dtype=float)
        return float(2.0 * u @ self._r @ u / self.span_s**2
                     + (0.5 * self._accel * self.span_s) ** 2)


def _s_to_ns(t_s: float) -> int:
    return round(float(t_s) * 1e9)
