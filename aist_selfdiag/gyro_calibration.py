"""In-flight calibration of the FOG triad against the star tracker.

Two estimators of the same twelve parameters (scale-factor error dk_i, bias b_i and axis
angles alpha_i, beta_i of each FOG, see fog_model) with 1-sigma uncertainties:
- LsqCalibrator: recursive weighted least squares in Kalman form, a multiplicative-error
  attitude filter with the calibration parameters as states (every sample used);
- PaperCalibrator: the reference paper's interval method, formulas (4)-(10): mean rates over
  slew and hold intervals from two star-tracker attitudes against the integrated gyro output.
SegmentDetector finds slew and hold intervals in a recording without maneuver markers.

Conventions: times are integer nanoseconds (t_ns) or seconds (*_s); rates rad/s; angles rad;
quaternions (x, y, z, w), body in ECI (v_eci = R(q) v_body). Gyro reading i is the mean over
its sample interval of (1 + dk_i) e_i . w + b_i(t) + noise; a star-tracker sample is
q_true (x) exp(eps), eps in the body frame; an all-zero quaternion marks an invalid sample.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from aist_selfdiag.fog_model import DEG_H, axis_partials, mounting_matrices, sensitive_axes
from aist_selfdiag.quaternion import (
    check_quaternion,
    qconj,
    qexp,
    qlog,
    qmatrix,
    qmul,
)
from aist_selfdiag.star_tracker_model import boresight_frame

DEFAULT_PRIOR_SIGMA = {
    "scale_factor_error": 1e-2,  # 10,000 ppm
    "bias_rad_s": 20.0 * DEG_H,  # 20 deg/h
    "misalignment_rad": 1e-2,  # 10 mrad, about 34 arcmin
}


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

    def to_dict(self, source: str = "live") -> dict:
        """The CAL record of the design's report.json / calibration.json (NaN -> None)."""
        return {
            "method": self.method,
            "source": source,
            "samples": int(self.samples),
            "intervals": int(self.intervals),
            "scale_factor_error": _nan_to_none(self.scale_factor_error),
            "scale_factor_K": _nan_to_none(self.scale_factor_k),
            "bias_rad_s": _nan_to_none(self.bias_rad_s),
            "misalignment_rad": _nan_to_none(self.misalignment_rad),
            "axes_body": _nan_to_none(self.axes_body),
            "measurement_matrix": _nan_to_none(self.measurement_matrix),
            "sigma": {
                "scale_factor_error": _nan_to_none(self.sigma_scale_factor_error),
                "bias_rad_s": _nan_to_none(self.sigma_bias_rad_s),
                "misalignment_rad": _nan_to_none(self.sigma_misalignment_rad),
            },
            "skipped": {k: int(v) for k, v in self.skipped.items()},
        }

    def correct(self, reading: np.ndarray) -> np.ndarray:
        """Body rate G^-1 (reading - b), rad/s, for readings (3,) or (N, 3)."""
        r = np.asarray(reading, dtype=float) - self.bias_rad_s
        return np.linalg.solve(self.measurement_matrix, r.T).T


def _estimate(
    method: str, nominal_axes: np.ndarray, k: np.ndarray, b: np.ndarray, mis: np.ndarray,
    sk: np.ndarray, sb: np.ndarray, smis: np.ndarray, samples: int, intervals: int,
    skipped: dict[str, int],
) -> CalibrationEstimate:
    """CalibrationEstimate from parameters and their 1-sigma (axes from fog_model)."""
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
        self.rate = np.zeros(3)  # last rate computed (held while fewer than two samples)
        self.span_s = 0.0

    def add(self, t_ns: int, q: list[float]) -> None:
        """A valid unit attitude (x, y, z, w) at t_ns (in stamp order)."""
        self._samples.append((t_ns, q))
        while len(self._samples) > 2 and self._samples[1][0] <= t_ns - self._window_ns:
            self._samples.popleft()
        if len(self._samples) >= 2:
            (ta, qa), (tb, qb) = self._samples[0], self._samples[-1]
            self.span_s = (tb - ta) * 1e-9
            self.rate = np.array(qlog(qmul(qconj(qa), qb))) / self.span_s

    def variance(self, axis: np.ndarray) -> float:
        """Variance (rad/s)^2 of the rate along a unit body axis (large before two samples)."""
        if self.span_s <= 0.0:
            return math.radians(1.0) ** 2
        u = np.asarray(axis, dtype=float)
        return float(2.0 * u @ self._r @ u / self.span_s**2
                     + (0.5 * self._accel * self.span_s) ** 2)


# LSQ parameter layout (12,): s_1..3, b_1..3, m_1..3, n_1..3 with c_i = (1 + s_i, m_i, n_i):
# the coefficients of the design's linear model (to first order s = dk, m = alpha, n = beta).
_S, _B, _M, _N = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


class LsqCalibrator:
    """Streaming weighted least squares of the twelve parameters, in Kalman form.

    A multiplicative-error attitude filter with calibration states (after Pittelkau). States:
    the body-frame attitude error dtheta (true = estimate (x) exp(dtheta)) and the twelve
    coefficients of the design's linear model,
        reading_i = (1 + s_i) e0_i.w + m_i (de_i/dalpha)_0.w + n_i (de_i/dbeta)_0.w + b_i,
    i.e. the rows of G in each instrument frame, c_i = C_i^T (1 + dk_i) e_i = (1 + s_i, m_i,
    n_i); to first order s = dk, m = alpha, n = beta. The reading is exactly linear in them,
    so what one turn reveals before the other parameters are known is never linearised about
    a wrong value (with (dk, alpha, beta) as states, the X turns would fix dk_1 to
    (1 + dk_1) cos(alpha_1) cos(beta_1) - 1, a bias of ~2 ppm). estimate() maps them exactly to
    (dk, alpha, beta), the covariance by the Jacobian.

    Each gyro sample propagates the attitude, q <- q (x) exp(w dt), w = G^-1 (reading - b),
    and accumulates the error-state transition (the partials above at w) and the gyro angle
    noise G^-1 diag(ARW^2 dt) G^-T. Each valid star-tracker sample updates with z =
    rotvec(q^-1 (x) q_st) and its body-frame covariance, then folds the error estimate into
    q and the parameters (reset). The covariance is propagated only at updates (and at
    least every max_span_s). A star-tracker sample between two gyro stamps waits for the
    next gyro sample, which is split at its time. The first valid one initialises q.

    The bias is a random walk with the Gauss-Markov drive 2 sigma_bi^2 / tau (rad^2/s^3), so
    the estimate tracks b(t). Priors: zero mean, 1-sigma DEFAULT_PRIOR_SIGMA unless given
    (weak against the datasheet-class errors). The reported bias sigma is
    sqrt(P_bb + sigma_bi^2): the uncertainty of the constant part of the bias, since the data
    cannot tell the Gauss-Markov wander (stationary sigma_bi) from the constant.

    exclude_channel(j) (a faulty FOG) stops using channel j's readings from then on: its
    four parameters keep their last estimate and sigma (their covariance with everything
    else is dropped, so no update moves them), and the propagation takes the body rate
    along e0_j from the star tracker instead (AttitudeRate over reference_window_s), i.e.
    row j of G becomes e0_j and reading j the reference rate along it; the gyro-noise
    entry of channel j becomes that rate's variance times the update interval, so the
    attitude about e0_j follows the star tracker and the healthy channels' parameters are
    estimated as before (their readings still need the rate about e0_j through their
    misalignment).
    """

    def __init__(
        self,
        nominal_axes: np.ndarray,
        arw_rad_rt_s: np.ndarray,
        bias_instability_rad_s: np.ndarray,
        bias_correlation_time_s: float,
        st_sigma_cross_rad: float,
        st_sigma_about_rad: float,
        st_boresight_body: np.ndarray,
        prior_sigma: dict | None = None,
        max_span_s: float = 1.0,
        reference_window_s: float = 1.0,
    ) -> None:
        self.nominal_axes = np.asarray(nominal_axes, dtype=float)
        self._arw2 = (np.asarray(arw_rad_rt_s, dtype=float) * np.ones(3)) ** 2
        self._sig_bi = np.asarray(bias_instability_rad_s, dtype=float) * np.ones(3)
        tau = float(bias_correlation_time_s)
        self._q_bias = 2.0 * self._sig_bi**2 / tau if tau > 0.0 else np.zeros(3)
        self._r_st = star_tracker_covariance(st_sigma_cross_rad, st_sigma_about_rad,
                                             st_boresight_body)
        unknown = set(prior_sigma or {}) - set(DEFAULT_PRIOR_SIGMA)
        if unknown:
            raise ValueError(f"unknown prior_sigma keys {sorted(unknown)}")
        prior = dict(DEFAULT_PRIOR_SIGMA, **(prior_sigma or {}))
        self.prior_sigma = prior
        sig = np.concatenate([
            np.full(3, prior["scale_factor_error"]), np.full(3, prior["bias_rad_s"]),
            np.full(6, prior["misalignment_rad"]),
        ])
        self._P = np.zeros((15, 15))
        self._P[3:, 3:] = np.diag(sig**2)
        self._p = np.zeros(12)
        self._max_span = float(max_span_s)
        self._q0: list[float] | None = None  # attitude at the last covariance step (x, y, z, w)
        self._t_ns: int | None = None  # time of the state
        self._dq = [0.0, 0.0, 0.0, 1.0]  # rotation since _q0 (x, y, z, w)
        self._r_dq = qmatrix(self._dq)
        self._acc = np.zeros((9, 4))  # sum dt R(dq_k) [1, w_k] (flattened R)
        self._span = 0.0  # s since the last covariance step
        self._pending: deque[tuple[int, list[float]]] = deque()
        self._p_diag = self._P.reshape(-1)[::16]  # view of the diagonal of P
        self._phi = np.eye(15)
        # Reading partials d reading_i / d p_c = mrow[0, c] + sum_j w_j mrow[1 + j, c], column
        # c belonging to channel c mod 3 (constant: the model is linear in p).
        e0 = sensitive_axes(self.nominal_axes, np.zeros((3, 2)))
        da, db = axis_partials(self.nominal_axes, np.zeros((3, 2)))
        self._mrow = np.zeros((4, 12))
        self._mrow[0, _B] = 1.0
        self._mrow[1:, _S], self._mrow[1:, _M], self._mrow[1:, _N] = e0.T, da.T, db.T
        self._g0 = e0
        self._lin = np.zeros((9, 12))  # G.ravel() = g0.ravel() + lin @ p
        for i in range(3):
            for part, rows in ((_S, e0), (_M, da), (_N, db)):
                self._lin[3 * i:3 * i + 3, part.start + i] = rows[i]
        self._col_channel = np.tile(np.arange(3), 4)
        self._w4 = np.zeros((4, 3, 12))
        self._w = self._w4.reshape(12, 12)  # view: rows 3 m + j
        self.samples = 0
        self.updates = 0
        self.skipped: dict[str, int] = {}
        self.excluded: tuple[int, ...] = ()  # channels whose readings are no longer used
        self._ref = AttitudeRate(self._r_st, reference_window_s)
        self._ref_reading = [0.0, 0.0, 0.0]  # e0_j . reference rate, per channel
        self._t_update: int | None = None  # time of the last star-tracker update
        self._ref_tau = 0.2  # s between the last two updates (bounded)
        self._refresh()

    def __setstate__(self, state: dict) -> None:
        """Copies (copy.deepcopy) get their own views of P and W again."""
        self.__dict__.update(state)
        self._p_diag = self._P.reshape(-1)[::16]
        self._w = self._w4.reshape(12, 12)

    # --- parameter-dependent quantities ------------------------------------------------
    def _refresh(self) -> None:
        """G^-1, bias, transition partials W and gyro noise N for the current parameters."""
        p = self._p
        g = self._g0 + (self._lin @ p).reshape(3, 3)
        b = p[_B].tolist()
        arw2 = self._arw2
        if self.excluded:  # see the class doc
            arw2 = arw2.copy()
            for j in self.excluded:
                g[j] = self._g0[j]
                b[j] = 0.0
                arw2[j] = self._ref.variance(self._g0[j]) * self._ref_tau
            self._ref_reading = (self._g0 @ self._ref.rate).tolist()
        gi = inv3(g)
        self._gi = gi.ravel().tolist()
        self._b = b
        # W[3 m + j, c] = -G^-1[j, c mod 3] mrow[m, c]: the transition block -G^-1 M_m.
        np.multiply((-gi)[None, :, self._col_channel], self._mrow[:, None, :], out=self._w4)
        for j in self.excluded:
            self._w4[:, :, j::3] = 0.0
        self._noise = (gi * arw2) @ gi.T  # rad^2/s per s of propagation

    def _used(self, y: list) -> list:
        """The reading with the excluded channels replaced by the reference rate."""
        if not self.excluded:
            return y
        y = list(y)
        for j in self.excluded:
            y[j] = self._ref_reading[j]
        return y

    def exclude_channel(self, channel: int) -> None:
        """From now on channel's (0-2) readings are not used and its parameters frozen."""
        j = int(channel)
        if j in self.excluded:
            return
        self._propagate()
        idx = [3 + j, 6 + j, 9 + j, 12 + j]
        P = self._P
        block = P[np.ix_(idx, idx)].copy()
        P[idx, :] = 0.0
        P[:, idx] = 0.0
        P[np.ix_(idx, idx)] = block
        self.excluded = tuple(sorted(self.excluded + (j,)))
        self._refresh()

    @property
    def reference_rate(self) -> np.ndarray:
        """Body rate from the recent star-tracker attitudes (rad/s; zeros before two)."""
        return self._ref.rate.copy()

    def reference_variance(self, axis: np.ndarray) -> float:
        """Variance of reference_rate along a unit body axis, (rad/s)^2."""
        return self._ref.variance(axis)

    def _skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    # --- propagation ---------------------------------------------------------------------
    def _step(self, y: list, span: float) -> None:
        """Propagates the attitude by span s with the reading y and accumulates the transition."""
        gi, b = self._gi, self._b
        d0, d1, d2 = y[0] - b[0], y[1] - b[1], y[2] - b[2]
        w0 = gi[0] * d0 + gi[1] * d1 + gi[2] * d2
        w1 = gi[3] * d0 + gi[4] * d1 + gi[5] * d2
        w2 = gi[6] * d0 + gi[7] * d1 + gi[8] * d2
        self._dq = qmul(self._dq, qexp(w0 * span, w1 * span, w2 * span))
        self._r_dq = r = qmatrix(self._dq)
        self._acc += np.outer(r, (span, w0 * span, w1 * span, w2 * span))
        self._span += span

    def _propagate(self) -> None:
        """Applies the accumulated transition and noise to P and folds dq into the attitude."""
        span = self._span
        if span <= 0.0:
            return
        a = np.array(self._r_dq).reshape(3, 3).T  # attitude-error transition over the span
        acc = self._acc.reshape(3, 3, 4)
        phi = self._phi  # [[a, b], [0, I]]
        phi[:3, :3] = a
        phi[:3, 3:] = a @ (acc.transpose(0, 2, 1).reshape(3, 12) @ self._w)
        mbar = a @ acc[:, :, 0]  # span x the mean transition of the gyro noise
        P = self._P
        self._p_diag[6:9] += self._q_bias * span
        P[:] = phi @ P @ phi.T
        P[:3, :3] += mbar @ self._noise @ mbar.T / span
        self._q0 = qmul(self._q0, self._dq)
        self._dq = [0.0, 0.0, 0.0, 1.0]
        self._acc[:] = 0.0
        self._span = 0.0

    # --- measurement -----------------------------------------------------------------------
    def _update(self, q: list[float]) -> None:
        """Star-tracker update at the state time, then the reset of the error state."""
        self._propagate()
        z = qlog(qmul(qconj(self._q0), q))
        P = self._P
        k = P[:, :3] @ inv3(P[:3, :3] + self._r_st)  # gain (15, 3)
        dx = k @ z
        P -= k @ P[:3, :]
        P[:] = 0.5 * (P + P.T)
        x, y, zq, w = qmul(self._q0, qexp(*dx[:3].tolist()))
        n = 1.0 / math.sqrt(x * x + y * y + zq * zq + w * w)
        self._q0 = [x * n, y * n, zq * n, w * n]
        self._p += dx[3:]
        self._ref.add(self._t_ns, q)
        if self._t_update is not None:
            self._ref_tau = min(max((self._t_ns - self._t_update) * 1e-9, 1e-3), 1.0)
        self._t_update = self._t_ns
        self._refresh()
        self.updates += 1

    def _init(self, t_ns: int, q: list[float]) -> None:
        self._q0 = list(q)
        self._t_ns = t_ns
        self._ref.add(t_ns, q)
        self._t_update = t_ns
        self._P[:3, :3] = self._r_st
        self._P[:3, 3:] = 0.0
        self._P[3:, :3] = 0.0

    # --- public interface ------------------------------------------------------------------
    def add_gyro(self, t_ns: int, reading: np.ndarray, dt_s: float) -> None:
        """One gyro sample: readings (3,) rad/s, the means over (t_ns - dt_s, t_ns].

        The attitude is propagated from the state time to t_ns with this reading (a gap
        longer than 1.5 dt_s is bridged the same way and counted as 'gyro_gap').
        """
        t_ns = int(t_ns)
        if self._t_ns is None:
            self._skip("gyro_before_init")
            return
        y = reading.tolist() if isinstance(reading, np.ndarray) else [float(v) for v in reading]
        y = self._used(y)
        if not (math.isfinite(y[0]) and math.isfinite(y[1]) and math.isfinite(y[2])):
            self._skip("gyro_bad_value")
            return
        if t_ns <= self._t_ns:
            self._skip("gyro_out_of_order")
            return
        if t_ns - self._t_ns > 1.5e9 * dt_s:
            self._skip("gyro_gap")
        while self._pending and self._pending[0][0] <= t_ns:
            t_st, q = self._pending.popleft()
            if t_st > self._t_ns:
                self._step(y, (t_st - self._t_ns) * 1e-9)
                self._t_ns = t_st
            self._update(q)
            y = self._used(y)
        if t_ns > self._t_ns:
            self._step(y, (t_ns - self._t_ns) * 1e-9)
            self._t_ns = t_ns
        self.samples += 1
        if self._span >= self._max_span:
            self._propagate()

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> None:
        """One star-tracker sample (x, y, z, w); zero or non-unit ones are skipped and counted."""
        t_ns = int(t_ns)
        qn, reason = check_quaternion(q)
        if qn is None:
            self._skip(reason)
            return
        if self._t_ns is None:
            self._init(t_ns, qn)
            return
        if t_ns < self._t_ns or (self._pending and t_ns < self._pending[-1][0]):
            self._skip("st_out_of_order")
        elif t_ns == self._t_ns:
            self._update(qn)
        else:
            self._pending.append((t_ns, qn))

    def estimate(self) -> CalibrationEstimate:
        """Current estimate with 1-sigma (bias sigma includes the instability, see class doc)."""
        p = self._p
        c = np.column_stack([1.0 + p[_S], p[_M], p[_N]])
        k, mis, jac = linear_to_physical(c)
        sk, smis = np.empty(3), np.empty((3, 2))
        for i in range(3):
            idx = [3 + i, 9 + i, 12 + i]  # state indices of s_i, m_i, n_i
            cov = jac[i] @ self._P[np.ix_(idx, idx)] @ jac[i].T
            sd = np.sqrt(np.diag(cov))
            sk[i], smis[i] = sd[0], sd[1:]
        sb = np.sqrt(np.diag(self._P)[6:9] + self._sig_bi**2)
        skipped = dict(self.skipped)
        if self._pending:
            skipped["st_pending"] = len(self._pending)
        return _estimate("lsq", self.nominal_axes, k, p[_B], mis, sk, sb, smis, self.samples,
                         self.updates, skipped)

    @property
    def attitude_covariance(self) -> np.ndarray:
        """Covariance (3, 3) of the attitude error, rad^2, body frame, as last propagated."""
        return self._P[:3, :3].copy()

    @property
    def attitude(self) -> np.ndarray | None:
        """Current attitude estimate (x, y, z, w), body in ECI, or None before the first fix."""
        if self._q0 is None:
            return None
        return np.array(qmul(self._q0, self._dq))


# --- the paper's interval method ----------------------------------------------------------
@dataclass
class _Anchor:
    """A valid star-tracker sample with the integrated gyro output at its time."""

    t_ns: int
    q: np.ndarray  # (4,) unit
    theta: np.ndarray  # (3,) integrated readings, rad
    n: int  # gyro samples integrated so far


@dataclass
class _Interval:
    """Accumulator of one segment: its first and last valid star-tracker anchors."""

    kind: str
    t0_ns: int
    t1_ns: int | None  # None while the segment is still open
    axis: np.ndarray
    first: _Anchor | None = None
    last: _Anchor | None = None

    def take(self, a: _Anchor) -> None:
        """Uses the anchor if it lies inside the segment."""
        if a.t_ns >= self.t0_ns and (self.t1_ns is None or a.t_ns <= self.t1_ns):
            if self.first is None:
                self.first = a
            self.last = a

    def close(self, t1_ns: int, axis: np.ndarray, recent: deque[_Anchor]) -> None:
        """Sets the end; anchors taken past it are replaced by the latest recent one inside."""
        self.t1_ns, self.axis = t1_ns, np.asarray(axis, dtype=float).copy()
        if self.last is None or self.last.t_ns <= t1_ns:
            return
        if self.first.t_ns > t1_ns:
            self.first = self.last = None
            return
        inside = [a for a in recent if self.first.t_ns <= a.t_ns <= t1_ns]
        self.last = inside[-1] if inside else self.first


@dataclass(frozen=True)
class _Record:
    """Mismatch of one finished interval (paper formulas 5-8)."""

    kind: str
    channel_axis: int  # slew about nominal axis j; -1 for a hold
    dt: float  # s
    w_ref: np.ndarray  # (3,) body, rad/s
    dw: np.ndarray  # (3,) mismatch per channel, rad/s
    var: np.ndarray  # (3,) variance of dw, (rad/s)^2
    samples: int
    valid: np.ndarray = field(default_factory=lambda: np.ones(3))  # (3,) 1.0 / 0.0 per channel


def _s_to_ns(t_s: float) -> int:
    return round(float(t_s) * 1e9)


class PaperCalibrator:
    """The reference paper's calibration from slew and hold intervals (formulas 4-10).

    Per interval, between its first and last valid star-tracker samples a, b (dt apart):
    (5) w_ref = rotvec(q_a^-1 (x) q_b) / dt (body), (6) w_ref_i = e0_i . w_ref,
    (7) w_bar_i = (Theta_i(b) - Theta_i(a)) / dt from the integrated readings Theta,
    (8) dw_i = w_bar_i - w_ref_i. Bias: b_i = dt-weighted mean of dw_i over holds. Slews
    about nominal axis j give, angle-weighted, rho_ij = sum (dw_i - b_i) dt sgn / sum |angle_j|
    = ((1 + dk_i) e_i - e0_i) . e0_j; (9)-(10) solved exactly: the rows (1 + dk_i) e_i follow
    from rho, their norms give dk_i and their directions in the instrument frame alpha_i,
    beta_i (for the identity nominal: FOG 1 alpha from Y turns, beta from Z turns, etc.);
    (4) K_i = 1 / (1 + dk_i). Without turns about an axis its ratios stay nominal (zero) and
    the parameters resting on them to first order get a NaN sigma; without holds the bias
    is zero with a NaN sigma.

    1-sigma, assumptions: interval noises are independent (shared end samples of adjacent
    intervals ignored); dw_i carries the gyro angle random walk ARW_i^2 / dt and the
    star-tracker noise of both end attitudes (body-frame covariance, mapped through
    rotvec); a slew's rate is along its nominal axis (cross-axis rates and motion during
    holds neglected, first order); the bias error (noise plus the instability sigma_bi,
    i.e. honest against the constant part) enters every slew ratio.

    Intervals come from add_segment (e.g. maneuver phases; a start up to lookback_s in the
    past is served from recent samples) or from a SegmentDetector through open_segment and
    add_segment. Memory: per-interval accumulators and records, not the samples.

    exclude_channel(j) (a faulty FOG): every interval ending after that moment no longer
    counts for channel j (its parameters rest on the earlier intervals); the others use them
    as before, and the turn-size check takes the star tracker's angle about e0_j.
    """

    def __init__(
        self,
        nominal_axes: np.ndarray,
        arw_rad_rt_s: np.ndarray,
        bias_instability_rad_s: np.ndarray,
        st_sigma_cross_rad: float,
        st_sigma_about_rad: float,
        st_boresight_body: np.ndarray,
        axis_tolerance_deg: float = 10.0,
        lookback_s: float = 10.0,
        max_turn_deg: float = 170.0,
    ) -> None:
        self.nominal_axes = np.asarray(nominal_axes, dtype=float)
        self._mount = mounting_matrices(self.nominal_axes)
        self._e0 = self._mount[:, :, 0]  # unit nominal axes, rows
        self._e0_inv = np.linalg.inv(self._e0)
        self._arw2 = (np.asarray(arw_rad_rt_s, dtype=float) * np.ones(3)) ** 2
        self._sig_bi = np.asarray(bias_instability_rad_s, dtype=float) * np.ones(3)
        self._r_st = star_tracker_covariance(st_sigma_cross_rad, st_sigma_about_rad,
                                             st_boresight_body)
        self._cos_tol = math.cos(math.radians(axis_tolerance_deg))
        self._lookback_ns = _s_to_ns(lookback_s)
        self._max_turn = math.radians(max_turn_deg)
        self._theta = [0.0, 0.0, 0.0]
        self._t_ns: int | None = None  # time of the last gyro sample
        self._n = 0
        self._pending: deque[tuple[int, np.ndarray]] = deque()
        self._recent: deque[_Anchor] = deque()
        self._open: list[_Interval] = []
        self._records: list[_Record] = []
        self._t_last_anchor: int | None = None
        self.skipped: dict[str, int] = {}
        self.excluded: dict[int, int] = {}  # channel -> last gyro time with healthy data

    def _skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    def exclude_channel(self, channel: int) -> None:
        """From now on channel's (0-2) readings are not used (see the class doc)."""
        j = int(channel)
        if j not in self.excluded:
            self.excluded[j] = -1 if self._t_ns is None else self._t_ns

    # --- intervals -------------------------------------------------------------------------
    def _new_interval(self, kind: str, t0: int, t1: int | None, axis: np.ndarray) -> _Interval:
        if kind not in ("slew", "hold"):
            raise ValueError(f"segment kind must be 'slew' or 'hold', not {kind!r}")
        iv = _Interval(kind, t0, t1, np.asarray(axis, dtype=float).copy())
        for a in self._recent:
            iv.take(a)
        return iv

    def open_segment(self, kind: str, t_start_s: float) -> None:
        """A segment started at t_start_s whose end is not known yet (see SegmentDetector)."""
        self._open = [iv for iv in self._open if not (iv.kind == kind and iv.t1_ns is None)]
        self._open.append(self._new_interval(kind, _s_to_ns(t_start_s), None, np.zeros(3)))

    def add_segment(
        self, kind: str, t_start_s: float, t_end_s: float, axis_body: np.ndarray
    ) -> None:
        """A 'slew' (about axis_body) or 'hold' segment [t_start_s, t_end_s], s.

        Matches a segment opened with open_segment at the same start; the end may lie in the
        future (the interval closes when data passes it).
        """
        t0, t1 = _s_to_ns(t_start_s), _s_to_ns(t_end_s)
        for iv in self._open:
            if iv.kind == kind and iv.t0_ns == t0 and iv.t1_ns is None:
                iv.close(t1, axis_body, self._recent)
                break
        else:
            self._open.append(self._new_interval(kind, t0, t1, axis_body))
        self._close_passed()

    def _close_passed(self) -> None:
        """Turns intervals whose end data has passed into records."""
        t = self._t_last_anchor
        if t is None:
            return
        keep = []
        for iv in self._open:
            if iv.t1_ns is not None and t > iv.t1_ns:
                rec, reason = self._record(iv)
                if rec is None:
                    self._skip(reason)
                else:
                    self._records.append(rec)
            else:
                keep.append(iv)
        self._open = keep

    def _record(self, iv: _Interval) -> tuple[_Record | None, str]:
        """Formulas (5)-(8) for one interval with the variance of the mismatch, or a reason."""
        a, b = iv.first, iv.last
        if a is None or b is None or b.t_ns <= a.t_ns:
            return None, "interval_no_fix"
        dt = (b.t_ns - a.t_ns) * 1e-9
        d_theta = b.theta - a.theta
        r = Rotation.from_quat(a.q).inv() * Rotation.from_quat(b.q)
        rv = r.as_rotvec()
        valid = np.ones(3)
        if self.excluded:
            for j, t_ok in self.excluded.items():
                if b.t_ns > t_ok:
                    valid[j] = 0.0
            d_turn = np.where(valid > 0.0, d_theta, self._e0 @ rv)
        else:
            d_turn = d_theta
        if float(np.linalg.norm(self._e0_inv @ d_turn)) > self._max_turn:
            return None, "interval_turn_too_large"
        w_ref = rv / dt  # (5)
        dw = d_theta / dt - self._e0 @ w_ref  # (6)-(8)
        cov_rv = _rotvec_noise(r, self._r_st)
        var = self._arw2 / dt + np.einsum("ij,jk,ik->i", self._e0, cov_rv, self._e0) / dt**2
        j = -1
        if iv.kind == "slew":
            axis = iv.axis if float(np.linalg.norm(iv.axis)) > 0.0 else w_ref
            axis = axis / float(np.linalg.norm(axis))
            dots = np.abs(self._e0 @ axis)
            j = int(np.argmax(dots))
            if dots[j] < self._cos_tol:
                return None, "slew_off_axis"
        return _Record(iv.kind, j, dt, w_ref, dw, var, b.n - a.n, valid), ""

    # --- samples ---------------------------------------------------------------------------
    def _anchor(self, t_ns: int, q: np.ndarray, theta: list[float]) -> None:
        a = _Anchor(t_ns, q, np.array(theta), self._n)
        self._recent.append(a)
        while self._recent and self._recent[0].t_ns < t_ns - self._lookback_ns:
            self._recent.popleft()
        for iv in self._open:
            iv.take(a)
        self._t_last_anchor = t_ns
        self._close_passed()

    def add_gyro(self, t_ns: int, reading: np.ndarray, dt_s: float) -> None:
        """One gyro sample (3,) rad/s, the mean over (t_ns - dt_s, t_ns]; integrated into Theta."""
        t_ns = int(t_ns)
        y = reading.tolist() if isinstance(reading, np.ndarray) else [float(v) for v in reading]
        if not all(math.isfinite(v) for v in y):
            self._skip("gyro_bad_value")
            return
        t_prev = t_ns - _s_to_ns(dt_s) if self._t_ns is None else self._t_ns
        if t_ns <= t_prev:
            self._skip("gyro_out_of_order")
            return
        th = self._theta
        while self._pending and self._pending[0][0] <= t_ns:
            t_st, q = self._pending.popleft()
            if t_st < t_prev:
                self._skip("st_before_gyro")
                continue
            f = (t_st - t_prev) * 1e-9
            self._anchor(t_st, q, [th[0] + y[0] * f, th[1] + y[1] * f, th[2] + y[2] * f])
        f = (t_ns - t_prev) * 1e-9
        self._theta = [th[0] + y[0] * f, th[1] + y[1] * f, th[2] + y[2] * f]
        self._t_ns = t_ns
        self._n += 1

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> None:
        """One star-tracker sample (x, y, z, w); zero or non-unit ones are skipped and counted."""
        t_ns = int(t_ns)
        qn, reason = check_quaternion(q)
        if qn is None:
            self._skip(reason)
            return
        if self._t_ns is not None and t_ns <= self._t_ns:
            if t_ns == self._t_ns:
                self._anchor(t_ns, np.array(qn), self._theta)
            else:
                self._skip("st_out_of_order")
        elif self._pending and t_ns < self._pending[-1][0]:
            self._skip("st_out_of_order")
        else:
            self._pending.append((t_ns, np.array(qn)))

    # --- estimate --------------------------------------------------------------------------
    def estimate(self) -> CalibrationEstimate:
        """Formulas (4), (9), (10) over the intervals so far, with 1-sigma.

        Segments whose end the data has not passed yet count with the samples they have.
        """
        records, skipped = list(self._records), dict(self.skipped)
        for iv in self._open:
            if iv.t1_ns is not None:
                rec, reason = self._record(iv)
                if rec is None:
                    skipped[reason] = skipped.get(reason, 0) + 1
                else:
                    records.append(rec)
        # Per channel i: only the records valid for it (all, unless a channel was excluded).
        holds = [r for r in records if r.kind == "hold"]
        t_hold = sum((r.dt * r.valid for r in holds), np.zeros(3))
        has_hold = t_hold > 0.0
        t_div = np.where(has_hold, t_hold, 1.0)
        bias = np.where(has_hold, sum((r.dw * r.dt * r.valid for r in holds), np.zeros(3))
                        / t_div, 0.0)
        var_b = np.where(has_hold, sum((r.var * r.dt**2 * r.valid for r in holds), np.zeros(3))
                         / t_div**2 + self._sig_bi**2, np.nan)
        rho = np.zeros((3, 3))  # [channel i, turn axis j]
        sgn_dt, angle, var_num = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
        for r in records:
            if r.kind != "slew":
                continue
            j = r.channel_axis
            w_j = float(self._e0[j] @ r.w_ref)
            s = 1.0 if w_j >= 0.0 else -1.0
            rho[:, j] += r.dw * r.dt * s * r.valid
            sgn_dt[:, j] += r.dt * s * r.valid
            angle[:, j] += abs(w_j) * r.dt * r.valid
            var_num[:, j] += r.var * r.dt**2 * r.valid
        present = angle > 0.0
        den = np.where(present, angle, 1.0)
        rho = np.where(present, (rho - bias[:, None] * sgn_dt) / den, 0.0)
        rows = (rho + self._e0 @ self._e0.T) @ self._e0_inv.T  # (1 + dk_i) e_i
        c = np.einsum("ibc,ib->ic", self._mount, rows)  # instrument frame
        k, mis, jac = linear_to_physical(c)
        sk, smis = np.empty(3), np.empty((3, 2))
        # An unobserved quantity (no turn about axis j, no hold for the bias) is taken as
        # nominal with the prior sigma of DEFAULT_PRIOR_SIGMA; a parameter depending on it
        # to first order (|d param / d rho| > 0.1) is reported NaN.
        vb_all = np.where(has_hold, var_b, DEFAULT_PRIOR_SIGMA["bias_rad_s"] ** 2)
        prior_rho = DEFAULT_PRIOR_SIGMA["scale_factor_error"] ** 2
        var_rho = np.where(present, var_num / den**2, prior_rho)
        g = sgn_dt / den
        for i in range(3):
            jr = jac[i] @ self._mount[i].T @ self._e0_inv  # d (dk, alpha, beta) / d rho_i
            cov = vb_all[i] * np.outer(g[i], g[i]) + np.diag(var_rho[i])
            sd = np.sqrt(np.diag(jr @ cov @ jr.T))
            sd[np.any(np.abs(jr[:, ~present[i]]) > 0.1, axis=1)] = np.nan
            sk[i], smis[i] = sd[0], sd[1:]
        return _estimate("paper", self.nominal_axes, k, bias, mis, sk, np.sqrt(var_b), smis,
                         sum(r.samples for r in records), len(records), skipped)


def _rotvec_noise(r: Rotation, cov_st: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Covariance of rotvec(exp(-e_a) r exp(e_b)) for independent e_a, e_b ~ N(0, cov_st)."""
    steps = Rotation.from_rotvec(np.vstack([h * np.eye(3), -h * np.eye(3)]))
    plus_b = (r * steps).as_rotvec()
    plus_a = (steps.inv() * r).as_rotvec()
    j_b = (plus_b[:3] - plus_b[3:]).T / (2.0 * h)
    j_a = (plus_a[:3] - plus_a[3:]).T / (2.0 * h)
    return j_a @ cov_st @ j_a.T + j_b @ cov_st @ j_b.T


# --- intervals from the data ----------------------------------------------------------------
SegmentCallback = Callable[[str, float, float, np.ndarray], None]


class SegmentDetector:
    """Slew and hold intervals from the gyro stream, for recordings without maneuver markers.

    Body rate from the nominal axes: w = E0^-1 reading. A slew opens when |w| exceeds
    slew_threshold and closes when it falls below hysteresis x that; a hold opens below
    quiet_threshold and closes above quiet_threshold / hysteresis. A slew must last
    min_slew_s, a hold min_hold_s; a slew's axis is its mean rate direction (body). A gap of
    valid star-tracker samples longer than max_st_gap_s closes the segment at the last valid
    sample; nothing opens before the first valid one. on_open(kind, t0_s) is called when a
    candidate opens, on_segment(kind, t0_s, t1_s, axis) when a segment closes and is kept
    (PaperCalibrator.open_segment and add_segment fit them).
    """

    def __init__(
        self,
        nominal_axes: np.ndarray | None = None,
        slew_threshold_rad_s: float = math.radians(0.1),
        quiet_threshold_rad_s: float = math.radians(0.01),
        min_slew_s: float = 20.0,
        min_hold_s: float = 30.0,
        max_st_gap_s: float = 2.0,
        hysteresis: float = 0.5,
        on_segment: SegmentCallback | None = None,
        on_open: Callable[[str, float], None] | None = None,
    ) -> None:
        e0 = np.eye(3) if nominal_axes is None else np.asarray(nominal_axes, dtype=float)
        self._e0_inv = np.linalg.inv(e0 / np.linalg.norm(e0, axis=1, keepdims=True))
        self.slew_on, self.slew_off = slew_threshold_rad_s, hysteresis * slew_threshold_rad_s
        self.quiet_in, self.quiet_out = quiet_threshold_rad_s, quiet_threshold_rad_s / hysteresis
        self._min_ns = {"slew": _s_to_ns(min_slew_s), "hold": _s_to_ns(min_hold_s)}
        self._gap_ns = _s_to_ns(max_st_gap_s)
        self.on_segment, self.on_open = on_segment, on_open
        self.segments: list[tuple[str, float, float, np.ndarray]] = []
        self._kind: str | None = None  # open segment
        self._t0 = 0
        self._angle = np.zeros(3)
        self._t_st: int | None = None  # last valid star-tracker sample
        self._st_ok = False
        self._t_gyro: int | None = None

    def _open(self, kind: str, t0: int) -> None:
        self._kind, self._t0, self._angle = kind, t0, np.zeros(3)
        if self.on_open is not None:
            self.on_open(kind, t0 * 1e-9)

    def _close(self, t1: int) -> None:
        kind, self._kind = self._kind, None
        if kind is None or t1 - self._t0 < self._min_ns[kind]:
            return
        n = float(np.linalg.norm(self._angle))
        axis = self._angle / n if kind == "slew" and n > 0.0 else np.zeros(3)
        seg = (kind, self._t0 * 1e-9, t1 * 1e-9, axis)
        self.segments.append(seg)
        if self.on_segment is not None:
            self.on_segment(*seg)

    def add_gyro(self, t_ns: int, reading: np.ndarray, dt_s: float) -> None:
        """One gyro sample (3,) rad/s over (t_ns - dt_s, t_ns]."""
        t_ns = int(t_ns)
        self._t_gyro = t_ns
        if self._st_ok and t_ns - self._t_st > self._gap_ns:
            self._st_ok = False
            self._close(self._t_st)
        w = self._e0_inv @ np.asarray(reading, dtype=float)
        mag = float(np.linalg.norm(w))
        t_start = t_ns - _s_to_ns(dt_s)
        if self._kind == "slew":
            if mag < self.slew_off:
                self._close(t_ns)
            else:
                self._angle += w * dt_s
        elif self._kind == "hold" and mag > self.quiet_out:
            self._close(t_start)
        if self._kind is None and self._st_ok:
            t0 = max(t_start, self._t_st)
            if mag > self.slew_on:
                self._open("slew", t0)
                self._angle += w * dt_s
            elif mag < self.quiet_in:
                self._open("hold", t0)

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> None:
        """One star-tracker sample; only its validity and time matter here."""
        t_ns = int(t_ns)
        if check_quaternion(q)[0] is None:
            return
        if self._st_ok and t_ns - self._t_st > self._gap_ns:
            self._close(self._t_st)
        self._t_st, self._st_ok = t_ns, True

    def finish(self) -> None:
        """Closes an open segment at the end of the data."""
        if self._kind is not None and self._t_st is not None and self._t_gyro is not None:
            self._close(min(self._t_gyro, self._t_st))
