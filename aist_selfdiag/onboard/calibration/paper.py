"""The reference paper's interval calibration, formulas (4)-(10).

Conventions: times are integer nanoseconds (t_ns) or seconds (*_s); rates rad/s; angles rad;
quaternions (x, y, z, w), body in ECI (v_eci = R(q) v_body). Gyro reading i is the mean over
its sample interval of (1 + dk_i) e_i . w + b_i(t) + noise; a star-tracker sample is
q_true (x) exp(eps), eps in the body frame; an all-zero quaternion marks an invalid sample.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.geometry import (
    mounting_matrices,
)
from aist_selfdiag.common.quaternion import check_quaternion
from aist_selfdiag.onboard.calibration.estimate import (
    DEFAULT_PRIOR_SIGMA,
    CalibrationEstimate,
    _estimate,
    _s_to_ns,
    linear_to_physical,
    star_tracker_covariance,
)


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
        self._st = (float(st_sigma_cross_rad), float(st_sigma_about_rad),
                    np.asarray(st_boresight_body, dtype=float))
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

    def set_noise(self, arw_rad_rt_s: np.ndarray | None = None,
                  st_sigma_cross_rad: float | None = None,
                  st_sigma_about_rad: float | None = None) -> None:
        """Noise levels for the intervals that close from now on (measured in flight; None
        keeps one)."""
        if arw_rad_rt_s is not None:
            self._arw2 = (np.asarray(arw_rad_rt_s, dtype=float) * np.ones(3)) ** 2
        cross, about, boresight = self._st
        cross = cross if st_sigma_cross_rad is None else float(st_sigma_cross_rad)
        about = about if st_sigma_about_rad is None else float(st_sigma_about_rad)
        self._st = (cross, about, boresight)
        self._r_st = star_tracker_covariance(cross, about, boresight)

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
