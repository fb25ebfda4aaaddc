"""The reference paper's interval calibration, formulas (4)-(10), comparing like with like.

Conventions: times are integer nanoseconds (t_ns) or seconds (*_s); rates rad/s; angles rad;
quaternions (x, y, z, w), body in ECI (v_eci = R(q) v_body). Gyro reading i is the mean over
its sample interval of (1 + dk_i) e_i . w + b_i(t) + noise; a star-tracker sample is
q_true (x) exp(eps), eps in the body frame; an all-zero quaternion marks an invalid sample.

The reference angle (departure from formula (5) as printed). Formula (7) takes the gyro's
integrated output, the body-frame integral Phi = int w dt seen through the sensitive axes.
Formula (5) as printed takes the finite rotation rotvec(q_a^-1 q_b) of the two end
attitudes instead. The two differ when the rotation axis moves in the body frame:
rotvec = Phi + 1/2 int phi(t) x w(t) dt + ... (phi the body angle integrated since a; the
Bortz equation). In closed loop the axis of a commanded eigenaxis turn wanders (the
controller flies on the uncalibrated gyros), and over a 60 deg turn a 150 arcsec wander
gives a cross-axis difference of tens of arcsec, first order in the wander and larger than
the noise. So the reference angle here is the sum over consecutive valid star-tracker
samples k of the small rotations
    r_k = rotvec(q_k^-1 (x) q_{k+1})  [+ c_k across a gap],
and w_ref = sum_k r_k / dt: the star tracker's own estimate of the body integral, whose
noise still telescopes to about the two end attitudes (below). One step differs from the
body integral over it only by its own coning term, at most T^3 / 12 |w x w'| for a step of
T s (w' the cross-axis acceleration). A step longer than 1 s is a gap (invalid samples, a
dropout) and is bridged by the gyro:
    c_k = sum_n u_n - rotvec(prod_n exp(u_n)),  u_n = E0^-1 reading_n dt_n,
the coning over the gap as the gyro (through the nominal axes) sees it, so the gap keeps
the star tracker's end attitudes and the gyro's shape of the motion. Shorter steps use the
star tracker alone: each channel's estimate then rests on its own readings only (a faulty
channel does not leak into the others). A step over which the gyro turned more than
120 deg (a rotation vector could wrap) breaks the chain: intervals across it are skipped
('interval_st_gap').

Noise of the reference (first order in eps, exact Jacobians of each step): the sum is
sum_m M_m eps_m with M_m = J_r^-1(r_{m-1}) - J_l^-1(r_m) for the samples inside the
interval and -J_l^-1(r_a), J_r^-1(r_{b-1}) at its ends a, b. For small steps
M_m = 1/2 [r_{m-1} + r_m]x: the noise telescopes to the two end attitudes plus a random
walk of size |r_k| eps per step (about 0.3 arcsec over a 60 deg turn about the boresight,
2 arcsec across it). Its covariance sum_m M_m R M_m^T (R the star tracker's body-frame
covariance) is kept as prefix sums on the samples, so an interval costs O(1) memory.

Neglected, with bounds at the project's rates (1 deg/s, 0.02 deg/s^2, 5 Hz star tracker):
- the coning of the unbridged steps, T^3 / 12 |w x w'|: 3e-12 rad per 0.2 s step for a
  150 arcsec wander over ~50 s (w' ~ 2.5e-7 rad/s^2), 1e-9 rad over a 60 deg turn; 7e-9 rad
  per step even at the full torque-limited cross acceleration (6e-4 rad/s^2);
- across a gap, the gyro's own errors in c_k: it sees det(G) G^-T c, off by at most
  2 |G - I| |c| (1e-2 |c| for 2.5e-3 scale and 3 mrad axis errors; c is 7 arcsec for a
  30 s gap in a wandering 60 deg turn), and its noise, about |Phi_gap| ARW sqrt(T_gap) / 2
  (0.05 arcsec for a 10 s gap at 1 deg/s); through c_k the reference also shares this
  much of the gyro's noise;
- second-order star-tracker terms, |eps|^2 ~ 2e-8 rad per sample;
- the gyro output interpolated to a star-tracker time between two gyro stamps, at most
  h^2 |w'| / 8 = 4e-7 rad at an interval's ends (zero on the project's common time grid).

Solving (9)-(10) (departure from the printed formulas). The printed (9)-(10) cannot be
applied as they stand: one drift term w_ux is subtracted from every channel's mismatch, the
reference rates are indexed by component (1), (2), (3) rather than by turn, a symbol
(w_pz) appears nowhere else, the factors in the nominal angles divide by
sin(alpha^K) sin(beta^K), zero for the nominal mounting, and dk carries a constant
sin(beta^K) tan(beta^K) that does not vanish with the mismatch. What they linearise, the
mismatch as a function of dk, alpha, beta and the bias, is solved exactly instead. Per
channel i and interval, the angle mismatch (7)-(8) times dt is
    y_i = (Theta_i(b) - Theta_i(a)) - e0_i . Phi = b_i dt + g_i . Phi + noise,
    g_i = (1 + dk_i) e_i - e0_i,
exactly linear in the unknowns (b_i, g_i). The paper's data reduction is kept: the bias
from the holds, y summed over holds (T_h = sum dt, Phi_h = sum Phi); the scale factor and
axes from the turns about each nominal axis j, sign-folded and divided by the turned angle
D_j = sum |e0_j . Phi|: rho_ij = sum s y_i / D_j, s = sgn(e0_j . Phi). These four sums give
four linear equations in (b_i, g_i),
    Y_h / T_h = b_i + g_i . Phi_h / T_h,   rho_ij = b_i S_j / D_j + g_i . u_j,
with S_j = sum s dt and u_j = sum s Phi / D_j (the measured mean turn direction, e0_j . u_j
= 1), solved exactly: nothing assumes that a turn is exactly about its nominal axis or that
a hold is still. The rows (1 + dk_i) e_i = e0_i + g_i give dk_i (norm) and alpha_i, beta_i
(direction in the instrument frame, common.geometry) exactly; (4) K_i = 1 / (1 + dk_i).
With identity nominal axes: FOG 1 alpha from Y turns, beta from Z turns, etc.

1-sigma: each interval's y_i carries the angle random walk ARW_i^2 dt and the reference
noise e0_i^T Cov e0_i above; adjacent intervals (the end of one the start of the next)
share that sample's noise, and the four equations' covariance includes it; intervals
overlapping more than that are taken as independent. The bias instability sigma_bi
enters the hold equation and, as an independent offset of the bias during turns, the turn
equations (conservative: the Gauss-Markov bias is positively correlated in time), so the
bias is honest against its constant part. Without turns about an axis its equations are
replaced by the nominal g_i . e0_j = 0 with the prior sigma of DEFAULT_PRIOR_SIGMA, and the
parameters resting on them to first order get a NaN sigma; without holds the bias is zero
with a NaN sigma.
"""
from __future__ import annotations

import copy
import functools
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.copying import copy_attributes
from aist_selfdiag.common.geometry import (
    mounting_matrices,
)
from aist_selfdiag.common.quaternion import check_quaternion, qconj, qexp, qlog, qmul
from aist_selfdiag.onboard.calibration import kernel
from aist_selfdiag.onboard.calibration.estimate import (
    DEFAULT_PRIOR_SIGMA,
    CalibrationEstimate,
    _estimate,
    _s_to_ns,
    linear_to_physical,
    star_tracker_covariance,
)

MAX_STEP_RAD = 2.0 * math.pi / 3.0  # a longer gyro turn between two samples breaks the chain
BRIDGE_NS = 1_000_000_000  # a longer step between two valid samples is a gap: bridged
_I3 = np.eye(3)


def rotvec_jacobians(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J_r^-1, J_l^-1) of the rotation vector phi (rad): rotvec(exp(phi) exp(e)) =
    phi + J_r^-1 e and rotvec(exp(e) exp(phi)) = phi + J_l^-1 e to first order in e."""
    x, y, z = (float(v) for v in phi)
    th2 = x * x + y * y + z * z
    th = math.sqrt(th2)
    if th < 1e-4:
        c = 1.0 / 12.0 + th2 / 720.0
    else:
        c = 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    half_k = np.array([[0.0, -0.5 * z, 0.5 * y], [0.5 * z, 0.0, -0.5 * x],
                       [-0.5 * y, 0.5 * x, 0.0]])
    k2 = np.array([[x * x - th2, x * y, x * z], [x * y, y * y - th2, y * z],
                   [x * z, y * z, z * z - th2]]) * c  # c [phi]x^2
    return _I3 + half_k + k2, _I3 - half_k + k2


@functools.lru_cache(maxsize=1024)
def _shared_covariance_of(c2: float, a2: float, boresight: tuple[float, ...]) -> np.ndarray:
    m = star_tracker_covariance(math.sqrt(c2), math.sqrt(a2), np.array(boresight))
    m.flags.writeable = False  # shared by every caller
    return m


def _shared_covariance(c2: float, a2: float, boresight: np.ndarray) -> np.ndarray:
    """star_tracker_covariance(sqrt(c2), sqrt(a2), boresight), kept for the pairs of
    sigmas met again (every estimate() takes every pair of adjacent intervals)."""
    return _shared_covariance_of(c2, a2, tuple(boresight.tolist()))


# --- the paper's interval method ----------------------------------------------------------
@dataclass
class _Anchor:
    """A valid star-tracker sample, the integrated gyro output at its time and the prefix
    sums of the reference chain up to it."""

    t_ns: int
    q: list[float]  # (4,) unit
    theta: np.ndarray  # (3,) integrated readings, rad
    n: int  # gyro samples integrated so far
    phi: np.ndarray  # (3,) summed reference angle since the first sample, body, rad
    j_in: np.ndarray  # (3, 3) d(step into this sample)/d eps (J_r^-1), zero for the first
    p_prev: np.ndarray  # (3, 3) sum of interior noise terms of the samples before, rad^2
    breaks: int  # broken steps up to this sample
    j_out: np.ndarray | None = None  # (3, 3) d(step out of it)/d eps (-J_l^-1), once known
    p: np.ndarray | None = None  # (3, 3) p_prev + this sample's interior term, once known

    def __deepcopy__(self, memo: dict) -> _Anchor:
        """A copy of the fields: the arrays are never changed in place, only replaced."""
        new = copy.copy(self)
        memo[id(self)] = new
        return new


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
    """One finished interval (formulas 5-8 as angles: rate x dt)."""

    kind: str
    channel_axis: int  # slew about nominal axis j; -1 for a hold
    dt: float  # s
    phi: np.ndarray  # (3,) reference angle, body, rad (w_ref dt)
    y: np.ndarray  # (3,) angle mismatch per channel, rad (dw dt)
    var: np.ndarray  # (3,) variance of y, rad^2
    samples: int
    t_first: int  # star-tracker samples at the ends, ns
    t_last: int
    d_first: np.ndarray  # (3, 3) row i: d y_i / d eps of the first sample, rad/rad
    d_last: np.ndarray  # (3, 3) the same for the last sample
    valid: np.ndarray = field(default_factory=lambda: np.ones(3))  # (3,) 1.0 / 0.0 per channel
    st_sigma: tuple[float, float] = (0.0, 0.0)  # star-tracker 1-sigma (across, about) in var


class PaperCalibrator:
    """The reference paper's calibration from slew and hold intervals (formulas 4-10).

    Per interval, between its first and last valid star-tracker samples a, b (dt apart):
    (5) w_ref = (sum of the star tracker's small rotations from a to b, gaps bridged by the
    gyro) / dt, body frame; (6) w_ref_i = e0_i . w_ref; (7) w_bar_i = (Theta_i(b) -
    Theta_i(a)) / dt from the integrated readings Theta; (8) dw_i = w_bar_i - w_ref_i.
    (9)-(10): bias from the holds, the rows (1 + dk_i) e_i from the turns about each
    nominal axis, solved exactly per channel (module doc); (4) K_i = 1 / (1 + dk_i).

    nominal_axes (3, 3) rows e0_i, body; arw_rad_rt_s (3,) rad/sqrt(s);
    bias_instability_rad_s (3,) rad/s; st_sigma_cross_rad, st_sigma_about_rad: the star
    tracker's 1-sigma across and about st_boresight_body (3,). axis_tolerance_deg: a slew
    more than this off every nominal axis is not used; max_turn_deg: nor a longer one.
    reference: 'summed' (the module doc) or 'finite', formula (5) as printed,
    rotvec(q_a^-1 (x) q_b) with the noise of the two end attitudes: biased when the turn
    axis wanders in the body frame, kept to show that.

    Intervals come from add_segment (e.g. maneuver phases; a start up to lookback_s in the
    past is served from recent samples) or from a SegmentDetector through open_segment and
    add_segment. Memory: per-interval accumulators and records, not the samples.

    exclude_channel(j) (a faulty FOG): every interval ending after that moment no longer
    counts for channel j (its parameters rest on the earlier intervals); the others use them
    as before, the turn-size check takes the star tracker's angle about e0_j, and a gap's
    coning from the gyro takes channel j's increments as zero.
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
        reference: str = "summed",
    ) -> None:
        if reference not in ("summed", "finite"):
            raise ValueError(f"reference must be 'summed' or 'finite', not {reference!r}")
        self.reference = reference
        self.nominal_axes = np.asarray(nominal_axes, dtype=float)
        self._mount = mounting_matrices(self.nominal_axes)
        self._e0 = self._mount[:, :, 0]  # unit nominal axes, rows
        self._e0_inv = np.linalg.inv(self._e0)
        self._map = [list(map(float, row)) for row in self._e0_inv]  # reading -> body rate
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
        self._u: list[tuple[float, float, float]] = []  # gyro increments since the anchor
        self._prev: _Anchor | None = None
        self._pending: deque[tuple[int, list[float]]] = deque()
        self._recent: deque[_Anchor] = deque()
        self._open: list[_Interval] = []
        self._records: list[_Record] = []
        self._t_last_anchor: int | None = None
        self.skipped: dict[str, int] = {}
        self.excluded: dict[int, int] = {}  # channel -> last gyro time with healthy data

    def __deepcopy__(self, memo: dict) -> PaperCalibrator:
        """A copy (the fault guard's); the gyro steps (tuples), the finished records and the
        anchors before the newest are never changed once made, so the copy shares them."""
        new = object.__new__(type(self))
        memo[id(self)] = new
        for a in self._recent:
            if a is not self._prev:
                memo[id(a)] = a
        copy_attributes(self, new, memo, shared=("_u", "_records"))
        return new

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
            self._map = [[0.0 if c == j else v for c, v in enumerate(row)] for row in self._map]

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
        """Formulas (5)-(8) for one interval, as angles with their variance, or a reason."""
        a, b = iv.first, iv.last
        if a is None or b is None or b.t_ns <= a.t_ns:
            return None, "interval_no_fix"
        if b.breaks != a.breaks:
            return None, "interval_st_gap"
        dt = (b.t_ns - a.t_ns) * 1e-9
        d_theta = b.theta - a.theta
        phi = b.phi - a.phi  # (5) times dt: the summed reference angle
        valid = np.ones(3)
        if self.excluded:
            for j, t_ok in self.excluded.items():
                if b.t_ns > t_ok:
                    valid[j] = 0.0
            d_turn = np.where(valid > 0.0, d_theta, self._e0 @ phi)
        else:
            d_turn = d_theta
        if float(np.linalg.norm(self._e0_inv @ d_turn)) > self._max_turn:
            return None, "interval_turn_too_large"
        if self.reference == "finite":
            phi = np.array(qlog(qmul(qconj(a.q), b.q)))
            jr_inv, jl_inv = rotvec_jacobians(phi)
            j_first, j_last, interior = -jl_inv, jr_inv, np.zeros((3, 3))
        else:
            j_first, j_last, interior = a.j_out, b.j_in, b.p_prev - a.p
        r_st = self._r_st
        cov = j_first @ r_st @ j_first.T + j_last @ r_st @ j_last.T + interior
        y = d_theta - self._e0 @ phi  # (6)-(8) times dt
        var = self._arw2 * dt + np.einsum("ij,jk,ik->i", self._e0, cov, self._e0)
        j = -1
        if iv.kind == "slew":
            axis = iv.axis if float(np.linalg.norm(iv.axis)) > 0.0 else phi
            axis = axis / float(np.linalg.norm(axis))
            dots = np.abs(self._e0 @ axis)
            j = int(np.argmax(dots))
            if dots[j] < self._cos_tol:
                return None, "slew_off_axis"
        return _Record(iv.kind, j, dt, phi, y, var, b.n - a.n, a.t_ns, b.t_ns,
                       -self._e0 @ j_first, -self._e0 @ j_last, valid,
                       (self._st[0], self._st[1])), ""

    # --- samples ---------------------------------------------------------------------------
    def _anchor(self, t_ns: int, q: list[float]) -> None:
        """A valid star-tracker sample: closes the step from the previous one."""
        prev = self._prev
        theta = np.array(self._theta)
        if prev is None:
            a = _Anchor(t_ns, q, theta, self._n, np.zeros(3), np.zeros((3, 3)),
                        np.zeros((3, 3)), 0)
        else:
            r = np.array(qlog(qmul(qconj(prev.q), q)))
            # Each component summed in turn from 0, as sum(d[i] for d in u) would.
            ux, uy, uz = map(sum, zip(*self._u)) if self._u else (0, 0, 0)
            broken = math.sqrt(ux * ux + uy * uy + uz * uz) > MAX_STEP_RAD
            if t_ns - prev.t_ns > BRIDGE_NS:  # a gap: the gyro's coning over it
                qg = [0.0, 0.0, 0.0, 1.0]
                for d in self._u:
                    qg = qmul(qg, qexp(*d))
                r = r + (np.array([ux, uy, uz]) - np.array(qlog(qg)))
            compiled = kernel.compiled
            if compiled is not None:
                jr_inv, prev.j_out, prev.p = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
                compiled.anchor(r, prev.j_in, prev.p_prev, self._r_st, jr_inv, prev.j_out,
                                prev.p)
            else:
                jr_inv = self._anchor_numpy(prev, r)
            a = _Anchor(t_ns, q, theta, self._n, prev.phi + r, jr_inv, prev.p,
                        prev.breaks + int(broken))
        self._u, self._prev = [], a
        self._recent.append(a)
        while self._recent and self._recent[0].t_ns < t_ns - self._lookback_ns:
            self._recent.popleft()
        for iv in self._open:
            iv.take(a)
        self._t_last_anchor = t_ns
        self._close_passed()

    def _anchor_numpy(self, prev: _Anchor, r: np.ndarray) -> np.ndarray:
        """The previous anchor's j_out and p for the step r (rad) to this one, in numpy (the
        kernel's reference); returns this anchor's j_in."""
        jr_inv, jl_inv = rotvec_jacobians(r)
        prev.j_out = -jl_inv
        m = prev.j_out + prev.j_in
        prev.p = prev.p_prev + m @ self._r_st @ m.T
        return jr_inv

    def _integrate(self, y: list[float], f: float) -> None:
        """Adds f seconds of the reading y to Theta and to the gyro step since the anchor."""
        if f <= 0.0:
            return
        th, m = self._theta, self._map
        th[0] += y[0] * f
        th[1] += y[1] * f
        th[2] += y[2] * f
        self._u.append(((m[0][0] * y[0] + m[0][1] * y[1] + m[0][2] * y[2]) * f,
                        (m[1][0] * y[0] + m[1][1] * y[1] + m[1][2] * y[2]) * f,
                        (m[2][0] * y[0] + m[2][1] * y[1] + m[2][2] * y[2]) * f))

    def add_gyro(self, t_ns: int, reading: np.ndarray, dt_s: float) -> None:
        """One gyro sample (3,) rad/s, the mean over (t_ns - dt_s, t_ns]; integrated into Theta."""
        t_ns = int(t_ns)
        y = reading.tolist() if isinstance(reading, np.ndarray) else [float(v) for v in reading]
        if not (math.isfinite(y[0]) and math.isfinite(y[1]) and math.isfinite(y[2])):
            self._skip("gyro_bad_value")
            return
        t_prev = t_ns - _s_to_ns(dt_s) if self._t_ns is None else self._t_ns
        if t_ns <= t_prev:
            self._skip("gyro_out_of_order")
            return
        t_mark = t_prev
        while self._pending and self._pending[0][0] <= t_ns:
            t_st, q = self._pending.popleft()
            if t_st < t_prev:
                self._skip("st_before_gyro")
                continue
            self._integrate(y, (t_st - t_mark) * 1e-9)
            t_mark = t_st
            self._anchor(t_st, q)
        self._integrate(y, (t_ns - t_mark) * 1e-9)
        self._t_ns = t_ns
        self._n += 1

    def add_gyros(self, t_ns: np.ndarray, readings: np.ndarray, dt_s: float) -> None:
        """N gyro samples at once, (N,) ns and (N, 3) rad/s: the same as add_gyro on each row
        in turn, with Theta and the gyro steps as cumulative sums over the block.

        Rows that meet a waiting star-tracker sample, and blocks with a non-finite or
        out-of-order row, go through add_gyro.
        """
        t = np.asarray(t_ns, dtype=np.int64)
        n, i = len(t), 0
        while i < n and (self._t_ns is None or self._pending):
            self.add_gyro(int(t[i]), readings[i], dt_s)
            i += 1
        if i == n:
            return
        t = t[i:]
        y = np.asarray(readings[i:], dtype=float)
        steps = np.empty_like(t)
        steps[0] = int(t[0]) - self._t_ns
        np.subtract(t[1:], t[:-1], out=steps[1:])
        if steps.min() <= 0 or not np.isfinite(y).all():
            for k in range(len(t)):
                self.add_gyro(int(t[k]), readings[i + k], dt_s)
            return
        f = steps * 1e-9
        yf = y * f[:, None]
        terms = np.concatenate((np.array([self._theta]), yf))
        self._theta = np.cumsum(terms, axis=0)[-1].tolist()  # add_gyro's order of sums
        m = self._map
        y0, y1, y2 = y[:, 0], y[:, 1], y[:, 2]
        self._u.extend(zip(((m[0][0] * y0 + m[0][1] * y1 + m[0][2] * y2) * f).tolist(),
                           ((m[1][0] * y0 + m[1][1] * y1 + m[1][2] * y2) * f).tolist(),
                           ((m[2][0] * y0 + m[2][1] * y1 + m[2][2] * y2) * f).tolist()))
        self._t_ns = int(t[-1])
        self._n += len(t)

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> None:
        """One star-tracker sample (x, y, z, w); zero or non-unit ones are skipped and counted."""
        t_ns = int(t_ns)
        qn, reason = check_quaternion(q)
        if qn is None:
            self._skip(reason)
            return
        if self._t_ns is not None and t_ns <= self._t_ns:
            if t_ns == self._t_ns:
                self._anchor(t_ns, qn)
            else:
                self._skip("st_out_of_order")
        elif self._pending and t_ns < self._pending[-1][0]:
            self._skip("st_out_of_order")
        else:
            self._pending.append((t_ns, qn))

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
        prior_b2 = DEFAULT_PRIOR_SIGMA["bias_rad_s"] ** 2
        prior_rho2 = DEFAULT_PRIOR_SIGMA["scale_factor_error"] ** 2
        solved = []
        for i in range(3):
            m, z, cov_z, present, has_hold = self._equations(records, i, prior_b2, prior_rho2)
            m_inv = np.linalg.inv(m)
            x = m_inv @ z  # (b_i, g_i)
            solved.append((x, m_inv @ cov_z @ m_inv.T, m_inv, present, has_hold))
        rows = np.array([self._e0[i] + solved[i][0][1:] for i in range(3)])  # (1 + dk_i) e_i
        c = np.einsum("ibc,ib->ic", self._mount, rows)  # instrument frame
        k, mis, jac = linear_to_physical(c)
        bias = np.array([s[0][0] for s in solved])
        sk, sb, smis = np.empty(3), np.empty(3), np.empty((3, 2))
        for i, (_, cov_x, m_inv, present, has_hold) in enumerate(solved):
            jp = np.zeros((3, 4))
            jp[:, 1:] = jac[i] @ self._mount[i].T  # d (dk, alpha, beta) / d (b_i, g_i)
            sd = np.sqrt(np.diag(jp @ cov_x @ jp.T))
            # A parameter resting to first order on an unobserved turn axis: NaN.
            sens = (jp @ m_inv)[:, 1:]
            sd[np.any(np.abs(sens[:, ~present]) > 0.1, axis=1)] = np.nan
            sk[i], smis[i] = sd[0], sd[1:]
            sb[i] = math.sqrt(cov_x[0, 0]) if has_hold else math.nan
        return _estimate("paper", self.nominal_axes, k, bias, mis, sk, sb, smis,
                         sum(r.samples for r in records), len(records), skipped)

    def _equations(
        self, records: list[_Record], i: int, prior_b2: float, prior_rho2: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        """Channel i's four equations M (b_i, g_i) = z with Cov(z), which turn axes are
        observed (3,) and whether a hold is (see the module doc)."""
        t_h, y_h, phi_h, v_h = 0.0, 0.0, np.zeros(3), 0.0
        s_dt, ang, d_y, v_s = np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros(3)
        den = np.zeros(3)
        for r in records:
            w = float(r.valid[i])
            if w == 0.0:
                continue
            if r.kind == "hold":
                t_h += r.dt
                y_h += float(r.y[i])
                phi_h += r.phi
                v_h += float(r.var[i])
            else:
                j = r.channel_axis
                p_j = float(self._e0[j] @ r.phi)
                s = 1.0 if p_j >= 0.0 else -1.0
                s_dt[j] += s * r.dt
                ang[j] += s * r.phi
                d_y[j] += s * float(r.y[i])
                den[j] += abs(p_j)
                v_s[j] += float(r.var[i])
        m, z, cov_z = np.zeros((4, 4)), np.zeros(4), np.zeros((4, 4))
        has_hold = t_h > 0.0
        present = den > 0.0
        # Adjacent intervals share a star-tracker sample (the end of one, the start of the
        # next): the covariance of their y through it, in the rows they enter. Each y's
        # variance took the star-tracker noise in use when its interval closed; the shared
        # term takes the geometric mean of the two intervals' sigmas, R_c = R_1^1/2 R_2^1/2
        # (one boresight frame), so that |cov| <= sqrt(var_1 var_2) however the measured
        # noise moved in between (the noise now in use could exceed both and make Cov(z)
        # indefinite).
        starts: dict[int, list[tuple[int, float, _Record]]] = {}
        ends: list[tuple[int, float, _Record]] = []
        for r in records:
            if r.valid[i] == 0.0:
                continue
            if r.kind == "hold":
                row, wt = 0, 1.0 / t_h
            else:
                j = r.channel_axis
                row = 1 + j
                wt = (1.0 if float(self._e0[j] @ r.phi) >= 0.0 else -1.0) / den[j]
            starts.setdefault(r.t_first, []).append((row, wt, r))
            ends.append((row, wt, r))
        boresight = self._st[2]
        for row, wt, r in ends:
            for row2, wt2, r2 in starts.get(r.t_last, ()):
                (c1, a1), (c2, a2) = r.st_sigma, r2.st_sigma
                r_c = _shared_covariance(c1 * c2, a1 * a2, boresight)
                c = wt * wt2 * float(r.d_last[i] @ r_c @ r2.d_first[i])
                cov_z[row, row2] += c
                cov_z[row2, row] += c
        if has_hold:
            m[0, 0], m[0, 1:] = 1.0, phi_h / t_h
            z[0] = y_h / t_h
            cov_z[0, 0] += v_h / t_h**2 + self._sig_bi[i] ** 2
        else:
            m[0, 0], cov_z[0, 0] = 1.0, prior_b2
        gm = np.zeros(4)  # the bias offset during turns enters each turn equation
        for j in range(3):
            if present[j]:
                m[1 + j, 0] = gm[1 + j] = s_dt[j] / den[j]
                m[1 + j, 1:] = ang[j] / den[j]
                z[1 + j] = d_y[j] / den[j]
                cov_z[1 + j, 1 + j] += v_s[j] / den[j] ** 2
            else:
                m[1 + j, 1:] = self._e0[j]
                cov_z[1 + j, 1 + j] = prior_rho2
        cov_z += self._sig_bi[i] ** 2 * np.outer(gm, gm)
        return m, z, cov_z, present, has_hold

