"""The streaming least-squares (Kalman-form) calibration of the twelve FOG parameters, the
gyro-star-tracker time offset and the FOGs' asymmetric scale factors.

Conventions: times are integer nanoseconds (t_ns) or seconds (*_s); rates rad/s; angles rad;
quaternions (x, y, z, w), body in ECI (v_eci = R(q) v_body).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from aist_selfdiag.common.copying import copy_attributes
from aist_selfdiag.common.geometry import (
    axis_partials,
    boresight_frame,
    sensitive_axes,
)
from aist_selfdiag.common.quaternion import check_quaternion, qconj, qexp, qlog, qmatrix, qmul
from aist_selfdiag.onboard.calibration import kernel
from aist_selfdiag.onboard.calibration.estimate import (
    DEFAULT_PRIOR_SIGMA,
    AttitudeRate,
    CalibrationEstimate,
    _estimate,
    inv3,
    linear_to_physical,
    star_tracker_covariance,
)
from aist_selfdiag.onboard.noise import RecursiveMoments

INNOVATION_BATCH = 50  # star-tracker innovations per block update of their moments

# qmatrix entries from the products q_a q_b (index 4 a + b, x y z w = 0 1 2 3):
# C + F (q_A + S q_B), e.g. 1 - 2 (yy + zz) and 2 (xy - zw).
_QM_A = np.array([5, 1, 2, 1, 0, 6, 2, 6, 0])
_QM_B = np.array([10, 11, 7, 11, 10, 3, 7, 3, 5])
_QM_S = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_QM_F = np.array([-2.0, 2.0, 2.0, 2.0, -2.0, 2.0, 2.0, 2.0, -2.0])
_QM_C = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])

# LSQ parameter layout (16,): s_1..3, b_1..3, m_1..3, n_1..3 with c_i = (1 + s_i, m_i, n_i):
# the coefficients of the design's linear model (to first order s = dk, m = alpha, n = beta);
# then the time offset tau (s) and the asymmetric scale factors a_1..3.
_S, _B, _M, _N = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
_TAU, _A = 12, slice(13, 16)
NX = 22  # error states: the attitude error (3), the sixteen parameters, the bias wander (3)
_XG = slice(19, 22)  # state indices of the Gauss-Markov part of the biases
_XT = 3 + _TAU  # state index of tau
_XA = slice(3 + _A.start, 3 + _A.stop)  # state indices of a_1..3
TIME_OFFSET = 'time_offset_s'
ASYMMETRIC = 'asymmetric_scale_factor'


class LsqCalibrator:
    """Streaming weighted least squares of the calibration parameters, in Kalman form.

    A multiplicative-error attitude filter with calibration states (after Pittelkau). States:
    the body-frame attitude error dtheta (true = estimate (x) exp(dtheta)), the twelve
    coefficients of the design's linear model with the asymmetric scale factors a_i,
        reading_i = (1 + s_i) e0_i.w + m_i (de_i/dalpha)_0.w + n_i (de_i/dbeta)_0.w + b_i
                    + a_i |e0_i.w|,
    (a scale factor s_i + a_i for positive rates along the axis and s_i - a_i for negative
    ones), and the time offset tau, s: a star-tracker sample stamped t shows the attitude at
    t - tau (the stamp lags the exposure's mid-time), predicted as q(t) (x) exp(-w tau) with
    w the body rate over the lag (_lag_rate), so the attitude residual's sensitivity to tau
    is -w. The rest of the model: the rows of G in each instrument frame, c_i = C_i^T (1 +
    dk_i) e_i = (1 + s_i, m_i, n_i); to first order s = dk, m = alpha, n = beta. The reading
    is exactly linear in them, so what one turn reveals before the other parameters are
    known is never linearised about a wrong value (with (dk, alpha, beta) as states, the X
    turns would fix dk_1 to (1 + dk_1) cos(alpha_1) cos(beta_1) - 1, a bias of ~2 ppm).
    estimate() maps them exactly to (dk, alpha, beta), the covariance by the Jacobian.

    Each gyro sample propagates the attitude, q <- q (x) exp(w dt), w = G^-1 (reading - b -
    a |u|) with u_i = e0_i.G^-1 (reading - b) (the rate along FOG i's nominal axis; the
    second-order error a^2 u is below 1e-8 u), and accumulates the error-state transition
    (the partials above at w, |u| those of a) and the gyro angle noise G^-1 diag(ARW^2 dt)
    G^-T. Each valid star-tracker sample updates with z = rotvec((q (x) exp(-w tau))^-1 (x)
    q_st), H = [I, ..., -w (tau), ...] and its body-frame covariance R0 (1 + (|w| / w_c)^2)
    (the star tracker's noise law, w_c its datasheet rate scale; 0: constant), then folds the
    error estimate into q and the parameters (reset). The covariance is propagated only at
    updates (and at least every max_span_s). A star-tracker sample between two gyro stamps
    waits for the next gyro sample, which is split at its time. The first valid one
    initialises q (carried forward by w tau at the first gyro sample, _first_rate).

    The bias of FOG i is b_i + g_i(t): the constant b_i (a parameter) and the datasheet's
    first-order Gauss-Markov wander g_i (three more error states, stationary 1-sigma
    sigma_bi, correlation time tau_b: over a span dt, g <- exp(-dt / tau_b) g with the noise
    sigma_bi^2 (1 - exp(-2 dt / tau_b)); it enters the reading as b_i does). The data tell
    the two apart only through the wander's statistics, so the constant's sigma includes
    what the wander leaves unknown; the reading is corrected with b + g. Priors: zero mean,
    1-sigma DEFAULT_PRIOR_SIGMA unless given (weak against the datasheet-class errors), and
    sigma_bi for g. The time
    offset's prior mean is time_offset_prior_s (the datasheet latency) and the asymmetric
    scale factors' zero; their prior sigmas are prior_sigma['time_offset_s'] and
    prior_sigma['asymmetric_scale_factor']. estimate_time_offset /
    estimate_asymmetric_scale_factor False hold that group at its prior mean with zero
    covariance: it is then part of the model but not estimated ('fixed' in the estimate).

    exclude_channel(j) (a faulty FOG) stops using channel j's readings from then on: its
    five parameters keep their last estimate and sigma (their covariance with everything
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
        time_offset_prior_s: float = 0.0,
        st_noise_rate_scale_rad_s: float = 0.0,
        estimate_time_offset: bool = True,
        estimate_asymmetric_scale_factor: bool = True,
    ) -> None:
        self.nominal_axes = np.asarray(nominal_axes, dtype=float)
        self._arw2 = (np.asarray(arw_rad_rt_s, dtype=float) * np.ones(3)) ** 2
        self._sig_bi = np.asarray(bias_instability_rad_s, dtype=float) * np.ones(3)
        tau = float(bias_correlation_time_s)
        self._tau_b = tau if tau > 0.0 else math.inf  # no wander: g stays at zero
        if not math.isfinite(self._tau_b):
            self._sig_bi = np.zeros(3)
        self._gm = np.zeros(3)  # the wander's estimate, rad/s
        self._gm_var = self._sig_bi**2  # its stationary variance, (rad/s)^2
        self._r_st = star_tracker_covariance(st_sigma_cross_rad, st_sigma_about_rad,
                                             st_boresight_body)
        unknown = set(prior_sigma or {}) - set(DEFAULT_PRIOR_SIGMA)
        if unknown:
            raise ValueError(f"unknown prior_sigma keys {sorted(unknown)}")
        prior = dict(DEFAULT_PRIOR_SIGMA, **(prior_sigma or {}))
        self.prior_sigma = prior
        self.estimates_time_offset = bool(estimate_time_offset)
        self.estimates_asymmetric = bool(estimate_asymmetric_scale_factor)
        sig = np.concatenate([
            np.full(3, prior["scale_factor_error"]), np.full(3, prior["bias_rad_s"]),
            np.full(6, prior["misalignment_rad"]),
            [prior[TIME_OFFSET] if self.estimates_time_offset else 0.0],
            np.full(3, prior[ASYMMETRIC] if self.estimates_asymmetric else 0.0),
        ])
        self._P = np.zeros((NX, NX))
        self._P[3:19, 3:19] = np.diag(sig**2)
        self._P[_XG, _XG] = np.diag(self._sig_bi**2)
        self._p = np.zeros(16)
        self._p[_TAU] = float(time_offset_prior_s)
        self.time_offset_prior_s = float(time_offset_prior_s)
        w_c = float(st_noise_rate_scale_rad_s)
        self._inv_wc2 = 1.0 / (w_c * w_c) if w_c > 0.0 else 0.0
        # The rates of the last two gyro samples (mid time ns, rate rad/s), for the body
        # rate over the star tracker's lag (see _lag_rate).
        self._wa: tuple[int | None, list[float]] = (None, [0.0, 0.0, 0.0])
        self._wb: tuple[int | None, list[float]] = (None, [0.0, 0.0, 0.0])
        self._half_dt_ns = 0
        self._fresh = False  # True from the first fix to the first gyro sample
        self._max_span = float(max_span_s)
        self._q0: list[float] | None = None  # attitude at the last covariance step (x, y, z, w)
        self._t_ns: int | None = None  # time of the state
        self._dq = [0.0, 0.0, 0.0, 1.0]  # rotation since _q0 (x, y, z, w)
        self._r_dq = qmatrix(self._dq)
        # The terms since the last covariance step of sum dt R(dq_k) [1, w_k, |u_k|]
        # (flattened R): R(dq_k) (9,) and dt [1, w_k, |u_k|] (7,) each, summed there at once.
        self._acc_r: list = []
        self._acc_w: list = []
        self._span = 0.0  # s since the last covariance step
        self._pending: deque[tuple[int, list[float]]] = deque()
        self._p_diag = self._P.reshape(-1)[::NX + 1]  # view of the diagonal of P
        self._phi = np.eye(NX)
        self._dx = np.zeros(NX)  # the update's error estimate (kernel.update writes it)
        self._noise = np.zeros((3, 3))
        # Reading partials d reading_i / d p_c = mrow[0, c] + sum_j w_j mrow[1 + j, c], column
        # c belonging to channel c mod 3 (constant: the model is linear in p).
        e0 = sensitive_axes(self.nominal_axes, np.zeros((3, 2)))
        da, db = axis_partials(self.nominal_axes, np.zeros((3, 2)))
        self._mrow = np.zeros((4, 12))
        self._mrow[0, _B] = 1.0
        self._mrow[1:, _S], self._mrow[1:, _M], self._mrow[1:, _N] = e0.T, da.T, db.T
        self._g0 = e0
        self._e0 = e0.ravel().tolist()  # unit nominal axes, rows
        self._lin = np.zeros((9, 12))  # G.ravel() = g0.ravel() + lin @ p
        for i in range(3):
            for part, rows in ((_S, e0), (_M, da), (_N, db)):
                self._lin[3 * i:3 * i + 3, part.start + i] = rows[i]
        self._col_channel = np.tile(np.arange(3), 4)
        # The transition partials of all seven accumulated terms (see _propagate), (21, 16):
        # rows 3 k + c (term k, attitude-error row c), columns the sixteen parameters.
        self._wfull = np.zeros((21, 16))
        self._w4 = self._wfull[:12, :12].reshape(4, 3, 12)  # views: rows 3 m + j
        self._w = self._wfull[:12, :12]
        self._ua_rows = [12 + 3 * i + c for i in range(3) for c in range(3)]
        self._ua_cols = [13 + i for i in range(3) for c in range(3)]
        self.samples = 0
        self.updates = 0
        self.skipped: dict[str, int] = {}
        self.excluded: tuple[int, ...] = ()  # channels whose readings are no longer used
        self._ref = AttitudeRate(self._r_st, reference_window_s)
        # Innovation statistics in the star tracker's frame (formula (11), block form): the
        # measured star-tracker noise is their variance minus the predicted attitude part.
        self._st_frame = boresight_frame(st_boresight_body)
        self._innovations: list[list[float]] = []
        self._innovation_moments = RecursiveMoments()
        self._predicted_sum = np.zeros(3)
        self._predicted_n = 0
        self._ref_reading = [0.0, 0.0, 0.0]  # e0_j . reference rate, per channel
        self._t_update: int | None = None  # time of the last star-tracker update
        self._ref_tau = 0.2  # s between the last two updates (bounded)
        self._refresh()

    # Lists whose items are never changed once added: a copy's list may share them.
    _SHARED_ITEMS = frozenset({'_innovations', '_acc_r', '_acc_w'})
    _VIEWS = frozenset({'_p_diag', '_w4', '_w'})

    def __deepcopy__(self, memo: dict) -> LsqCalibrator:
        """A copy (the fault guard's): every attribute deep-copied except the items of
        _SHARED_ITEMS; the views of P and W made again on the copy's arrays."""
        new = object.__new__(type(self))
        memo[id(self)] = new
        copy_attributes(self, new, memo, shared=self._SHARED_ITEMS, skip=self._VIEWS)
        new.__setstate__({})
        return new

    def __setstate__(self, state: dict) -> None:
        """Copies get their own views of P and W again."""
        self.__dict__.update(state)
        self._p_diag = self._P.reshape(-1)[::NX + 1]
        self._w4 = self._wfull[:12, :12].reshape(4, 3, 12)
        self._w = self._wfull[:12, :12]

    # --- parameter-dependent quantities ------------------------------------------------
    def _refresh(self) -> None:
        """G^-1, bias, asymmetric factors, transition partials W and gyro noise N for the
        current parameters."""
        p = self._p
        compiled = kernel.compiled
        if compiled is not None and not self.excluded:
            self._use_model(compiled.refresh(p, self._g0, self._lin, self._mrow, self._arw2,
                                             self._wfull, self._noise),
                            (p[_B] + self._gm).tolist())
            return
        self._refresh_numpy()

    def _use_model(self, gi: tuple, b: list) -> None:
        """G^-1 (9 floats, row-major) and the bias b + g in use (3 floats), with the
        asymmetric factors of p (the kernel's refresh, no channel excluded)."""
        self._gi = list(gi)
        self._b = list(b)
        self._a = a = self._p[_A].tolist()
        self._asym_on = any(v != 0.0 for v in a)

    def _refresh_numpy(self) -> None:
        """_refresh in numpy (any channels excluded; the kernel's reference)."""
        p = self._p
        g = self._g0 + (self._lin @ p[:12]).reshape(3, 3)
        b = (p[_B] + self._gm).tolist()
        a = p[_A].tolist()
        arw2 = self._arw2
        if self.excluded:  # see the class doc
            arw2 = arw2.copy()
            for j in self.excluded:
                g[j] = self._g0[j]
                b[j] = 0.0
                a[j] = 0.0
                arw2[j] = self._ref.variance(self._g0[j]) * self._ref_tau
            self._ref_reading = (self._g0 @ self._ref.rate).tolist()
        gi = inv3(g)
        self._gi = gi.ravel().tolist()
        self._b = b
        self._a = a
        self._asym_on = any(v != 0.0 for v in a)
        # d w / d a_i = -G^-1[:, i] |u_i| (zero for an excluded channel)
        self._neg_gi = -gi
        for j in self.excluded:
            self._neg_gi[:, j] = 0.0
        # W[3 m + j, c] = -G^-1[j, c mod 3] mrow[m, c]: the transition block -G^-1 M_m.
        np.multiply((-gi)[None, :, self._col_channel], self._mrow[:, None, :], out=self._w4)
        for j in self.excluded:
            self._w4[:, :, j::3] = 0.0
        # d w / d a_i through the |u| terms: row 12 + 3 i + c, column 13 + i (a_i)
        self._wfull[self._ua_rows, self._ua_cols] = self._neg_gi.T.ravel()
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
        idx = [3 + j, 6 + j, 9 + j, 12 + j, _XA.start + j, _XG.start + j]
        P = self._P
        block = P[np.ix_(idx, idx)].copy()
        P[idx, :] = 0.0
        P[:, idx] = 0.0
        P[np.ix_(idx, idx)] = block
        self.excluded = tuple(sorted(self.excluded + (j,)))
        self._refresh()

    def set_noise(self, arw_rad_rt_s: np.ndarray | None = None,
                  st_sigma_cross_rad: float | None = None,
                  st_sigma_about_rad: float | None = None) -> None:
        """Use these noise levels from now on (measured in flight; None keeps one)."""
        self._propagate()
        if arw_rad_rt_s is not None:
            self._arw2 = (np.asarray(arw_rad_rt_s, dtype=float) * np.ones(3)) ** 2
        if st_sigma_cross_rad is not None or st_sigma_about_rad is not None:
            cross, about = self.star_tracker_sigma
            self._r_st = star_tracker_covariance(
                cross if st_sigma_cross_rad is None else float(st_sigma_cross_rad),
                about if st_sigma_about_rad is None else float(st_sigma_about_rad),
                self._st_frame[2])
            self._ref.set_covariance(self._r_st)
        self._refresh()

    @property
    def star_tracker_sigma(self) -> tuple[float, float]:
        """The star-tracker 1-sigma (across, about the boresight) in use, rad."""
        d = np.einsum('ij,jk,ik->i', self._st_frame, self._r_st, self._st_frame)
        return math.sqrt(0.5 * (d[0] + d[1])), math.sqrt(d[2])

    @property
    def arw(self) -> np.ndarray:
        """The angle random walk (3,) in use, rad/sqrt(s)."""
        return np.sqrt(self._arw2)

    def measured_star_tracker_sigma(self, min_updates: int = 100) -> tuple[float, float] | None:
        """Star-tracker 1-sigma (across, about), rad, from formula (11) over the updates'
        innovations minus the predicted attitude variance; None before min_updates."""
        m = self._innovation_moments
        if m.n < min_updates:
            return None
        second = m.variance + m.mean**2
        predicted = self._predicted_sum / max(self._predicted_n, 1)
        var = second - predicted
        cross, about = 0.5 * (var[0] + var[1]), var[2]
        if cross <= 0.0 or about <= 0.0:
            return None
        return math.sqrt(cross), math.sqrt(about)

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
    def _step(self, y: list, span: float, mid_ns: int) -> None:
        """Propagates the attitude by span s with the reading y (of the sample centred at
        mid_ns) and accumulates the transition."""
        compiled = kernel.compiled
        a = self._a if self._asym_on else None
        if compiled is not None:
            w, self._dq, r, acc = compiled.step(self._gi, self._b, self._e0, a, y, span,
                                                self._dq)
        else:
            w, self._dq, r, acc = self._step_python(a, y, span)
        if mid_ns != self._wb[0]:
            self._wa = self._wb
        self._wb = (mid_ns, list(w))
        self._r_dq = r
        self._acc_r.append(r)  # summed at the next covariance step (_propagate)
        self._acc_w.append(acc)
        self._span += span

    def _step_python(self, a: list | None, y: list, span: float) -> tuple:
        """The arithmetic of _step (the kernel's step, its reference): the body rate, the
        running rotation dq (x) exp(w span), its matrix and the accumulated row (span,
        w span, |u| span)."""
        gi, b, e = self._gi, self._b, self._e0
        d0, d1, d2 = y[0] - b[0], y[1] - b[1], y[2] - b[2]
        w0 = gi[0] * d0 + gi[1] * d1 + gi[2] * d2
        w1 = gi[3] * d0 + gi[4] * d1 + gi[5] * d2
        w2 = gi[6] * d0 + gi[7] * d1 + gi[8] * d2
        u0 = abs(e[0] * w0 + e[1] * w1 + e[2] * w2)
        u1 = abs(e[3] * w0 + e[4] * w1 + e[5] * w2)
        u2 = abs(e[6] * w0 + e[7] * w1 + e[8] * w2)
        if a is not None:
            c0, c1, c2 = a[0] * u0, a[1] * u1, a[2] * u2
            w0 = w0 - (gi[0] * c0 + gi[1] * c1 + gi[2] * c2)
            w1 = w1 - (gi[3] * c0 + gi[4] * c1 + gi[5] * c2)
            w2 = w2 - (gi[6] * c0 + gi[7] * c1 + gi[8] * c2)
        dq = qmul(self._dq, qexp(w0 * span, w1 * span, w2 * span))
        return ((w0, w1, w2), dq, qmatrix(dq),
                (span, w0 * span, w1 * span, w2 * span, u0 * span, u1 * span, u2 * span))

    def _propagate(self) -> None:
        """Applies the accumulated transition and noise to P and folds dq into the attitude."""
        span = self._span
        if span <= 0.0:
            return
        decay = math.exp(-span / self._tau_b)
        compiled = kernel.compiled
        if compiled is not None:
            compiled.propagate(self._P, self._r_dq, self._acc_r, self._acc_w, self._wfull,
                               self._noise, self._gm, self._gm_var, decay, span)
        else:
            self._propagate_numpy(span, decay)
        self._acc_r = []
        self._acc_w = []
        self._q0 = qmul(self._q0, self._dq)
        self._dq = [0.0, 0.0, 0.0, 1.0]
        self._span = 0.0

    def _propagate_numpy(self, span: float, decay: float) -> None:
        """The covariance step of _propagate in numpy (the kernel's reference)."""
        a = np.array(self._r_dq).reshape(3, 3).T  # attitude-error transition over the span
        # acc[r, c, k] = sum dt R(dq)[r, c] [1, w, |u|][k], as columns 3 k + c
        acc = np.array(self._acc_r).T @ np.array(self._acc_w)
        y = a @ acc.reshape(3, 3, 7).transpose(0, 2, 1).reshape(3, 21)
        phi = self._phi  # [[a, b], [0, I]]; tau does not enter the propagation
        phi[:3, :3] = a
        # the twelve coefficients (terms 0-3 through W) and a_1..3 (terms 4-6 through
        # -G^-1[:, i] |u_i|) at once
        phi[:3, 3:19] = y @ self._wfull
        phi[:3, _XG] = phi[:3, 6:9]  # the wander enters as the constant bias does
        phi[19, 19] = phi[20, 20] = phi[21, 21] = decay  # the wander's block (diagonal)
        mbar = y[:, :3]  # span x the mean transition of the gyro noise
        P = self._P
        P[:] = phi @ P @ phi.T
        P[:3, :3] += mbar @ self._noise @ mbar.T / span
        self._p_diag[_XG] += self._gm_var * (1.0 - decay * decay)
        self._gm *= decay

    # --- measurement -----------------------------------------------------------------------
    def _update(self, q: list[float]) -> None:
        """Star-tracker update at the state time, then the reset of the error state."""
        self._propagate()
        tau = float(self._p[_TAU])
        w = self._lag_rate(tau)
        compiled = kernel.compiled
        fused = compiled is not None and not self.excluded
        if fused:  # all of the below but _ref in one call, with the refresh (kernel.fix)
            q0, innovation, predicted, gi, b = compiled.fix(
                self._P, self._p, self._gm, self._q0, q, w, self._inv_wc2, self._r_st,
                self._st_frame, self._dx, self._g0, self._lin, self._mrow, self._arw2,
                self._wfull, self._noise)
            self._q0 = list(q0)
            self._use_model(gi, b)
        else:
            # the attitude the sample shows, tau before the state time: q (x) exp(-w tau)
            pred_inv = qmul(qexp(w[0] * tau, w[1] * tau, w[2] * tau), qconj(self._q0))
            z = qlog(qmul(pred_inv, q))
            grow2 = 1.0 + (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * self._inv_wc2
            if compiled is not None:
                innovation, predicted = compiled.update(self._P, w, z, self._r_st, grow2,
                                                        self._st_frame, self._dx)
                dx = self._dx
            else:
                innovation, predicted, dx = self._update_numpy(w, z, grow2)
            x, y, zq, w = qmul(self._q0, qexp(*dx[:3].tolist()))
            n = 1.0 / math.sqrt(x * x + y * y + zq * zq + w * w)
            self._q0 = [x * n, y * n, zq * n, w * n]
            self._p += dx[3:19]
            self._gm += dx[_XG]
        self._statistics(innovation, predicted)
        self._ref.add(self._t_ns, q)
        if self._t_update is not None:
            self._ref_tau = min(max((self._t_ns - self._t_update) * 1e-9, 1e-3), 1.0)
        self._t_update = self._t_ns
        if not fused:
            self._refresh()  # an excluded channel's noise needs _ref (see _refresh_numpy)
        self.updates += 1

    def _statistics(self, innovation: tuple, predicted: tuple) -> None:
        """Formula (11) statistics of one update, on the noise scaled back to the rate-free
        law (R0): the innovation and diag(F HPH^T F^T)."""
        self._innovations.append(innovation)
        self._predicted_sum += predicted
        self._predicted_n += 1
        if len(self._innovations) >= INNOVATION_BATCH:
            self._innovation_moments.update_many(np.array(self._innovations))
            self._innovations = []

    def _update_numpy(self, w: list, z: list, grow2: float) -> tuple:
        """The update of P in numpy (the kernel's reference): (the innovation in the star
        tracker's frame, its predicted variance there, both scaled to R0; dx)."""
        P = self._P
        wv = np.array(w)
        zv = np.array(z)
        ph = P[:, :3] - P[:, _XT, None] * wv  # P H^T, H = [I, 0, -w (tau), 0]
        hph = ph[:3, :] - wv[:, None] * ph[_XT, :]  # H P H^T
        f = self._st_frame
        innovation = f @ zv / math.sqrt(grow2)
        predicted = ((f @ hph) * f).sum(axis=1) / grow2
        k = ph @ inv3(hph + self._r_st * grow2)  # gain (NX, 3)
        dx = k @ zv
        P -= k @ ph.T
        P[:] = 0.5 * (P + P.T)
        return innovation, predicted, dx

    def _init(self, t_ns: int, q: list[float]) -> None:
        self._q0 = list(q)
        self._t_ns = t_ns
        self._ref.add(t_ns, q)
        self._t_update = t_ns
        self._P[:3, :3] = self._r_st
        self._P[:3, 3:] = 0.0
        self._P[3:, :3] = 0.0
        self._wa = self._wb = (None, [0.0, 0.0, 0.0])
        self._fresh = True  # the first gyro sample sets the rate the first fix was seen at

    def _first_rate(self, y: list) -> None:
        """At the first gyro sample after the first fix: that fix showed the attitude tau
        before its stamp, q_st = q(t0) (x) exp(-w tau) (x) exp(n), so q(t0) = q_st (x)
        exp(w tau) with the error w dtau - n: its covariance R (1 + (|w| / w_c)^2) + w w^T
        P_tautau and its covariance with tau w P_tautau."""
        self._fresh = False
        gi, b = np.array(self._gi).reshape(3, 3), np.array(self._b)
        w = gi @ (np.array(y) - b)
        tau = float(self._p[_TAU])
        x, yq, zq, wq = qmul(self._q0, qexp(*(w * tau).tolist()))
        n = 1.0 / math.sqrt(x * x + yq * yq + zq * zq + wq * wq)
        self._q0 = [x * n, yq * n, zq * n, wq * n]
        P = self._P
        p_tt = P[_XT, _XT]
        grow2 = 1.0 + float(w @ w) * self._inv_wc2
        P[:3, :3] = self._r_st * grow2 + np.outer(w, w) * p_tt
        P[:3, _XT] = P[_XT, :3] = w * p_tt

    def _lag_rate(self, tau: float) -> list[float]:
        """The body rate (rad/s) over the star tracker's lag (t - tau, t], t the state time:
        the rate at t - tau / 2, from the last two gyro samples' mean rates, linear in time
        between their mid times (exact at a constant angular acceleration; a sample's own
        mean rate is that of its mid time, up to dt / 2 + tau / 2 away). Without a previous
        sample, or across a gap, the last sample's rate."""
        (ma, wa), (mb, wb) = self._wa, self._wb
        if ma is None or mb is None or not 0 < mb - ma <= 3 * self._half_dt_ns:
            return wb
        f = (self._t_ns - 0.5e9 * tau - mb) / (mb - ma)
        return [wb[0] + (wb[0] - wa[0]) * f, wb[1] + (wb[1] - wa[1]) * f,
                wb[2] + (wb[2] - wa[2]) * f]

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
        if self._fresh:
            self._first_rate(y)
        self._half_dt_ns = round(dt_s * 0.5e9)
        mid = t_ns - self._half_dt_ns
        if t_ns - self._t_ns > 1.5e9 * dt_s:
            self._skip("gyro_gap")
        while self._pending and self._pending[0][0] <= t_ns:
            t_st, q = self._pending.popleft()
            if t_st > self._t_ns:
                self._step(y, (t_st - self._t_ns) * 1e-9, mid)
                self._t_ns = t_st
            self._update(q)
            y = self._used(y)
        if t_ns > self._t_ns:
            self._step(y, (t_ns - self._t_ns) * 1e-9, mid)
            self._t_ns = t_ns
        self.samples += 1
        if self._span >= self._max_span:
            self._propagate()

    def add_gyros(self, t_ns: np.ndarray, readings: np.ndarray, dt_s: float) -> None:
        """N gyro samples at once, (N,) ns and (N, 3) rad/s: the same as add_gyro on each row
        in turn (to rounding), with the body rates, the small rotations and the accumulated
        transition computed for the whole block.

        Rows that meet a waiting star-tracker sample, and blocks with a non-finite or
        out-of-order row, go through add_gyro; the covariance step every max_span_s splits
        the block where add_gyro would take it.
        """
        t = np.asarray(t_ns, dtype=np.int64)
        n, i = len(t), 0
        while i < n and (self._t_ns is None or self._pending or self._fresh):
            self.add_gyro(int(t[i]), readings[i], dt_s)
            i += 1
        if i == n:
            return
        t = t[i:]
        y = np.array(readings[i:], dtype=float)
        for j in self.excluded:
            y[:, j] = self._ref_reading[j]
        steps = np.empty_like(t)
        steps[0] = int(t[0]) - self._t_ns
        np.subtract(t[1:], t[:-1], out=steps[1:])
        if steps.min() <= 0 or not np.isfinite(y).all():
            for k in range(len(t)):
                self.add_gyro(int(t[k]), readings[i + k], dt_s)
            return
        gaps = int(np.count_nonzero(steps > 1.5e9 * dt_s))
        if gaps:
            self.skipped["gyro_gap"] = self.skipped.get("gyro_gap", 0) + gaps
        span = steps * 1e-9
        gi = np.array(self._gi).reshape(3, 3)
        d = y - np.array(self._b)
        # w_j = gi[j, 0] d0 + gi[j, 1] d1 + gi[j, 2] d2 for each row, in _step's order; then
        # |u_i| = |e0_i . w| and, with asymmetric factors, w -= G^-1 (a |u|)
        rate = gi[:, 0] * d[:, 0:1] + gi[:, 1] * d[:, 1:2] + gi[:, 2] * d[:, 2:3]
        e = self._g0
        u = np.abs(e[:, 0] * rate[:, 0:1] + e[:, 1] * rate[:, 1:2] + e[:, 2] * rate[:, 2:3])
        if self._asym_on:
            c = u * np.array(self._a)
            rate = rate - (gi[:, 0] * c[:, 0:1] + gi[:, 1] * c[:, 1:2] + gi[:, 2] * c[:, 2:3])
        w = np.empty((len(t), 7))  # (span, w span, |u| span): the accumulated row of each
        w[:, 0] = span
        np.multiply(rate, span[:, None], out=w[:, 1:4])
        np.multiply(u, span[:, None], out=w[:, 4:])
        self._half_dt_ns = round(dt_s * 0.5e9)
        mids = t - self._half_dt_ns
        pos, m = 0, len(t)
        while pos < m:
            total = np.cumsum(np.concatenate(([self._span], span[pos:])))[1:]
            hit = np.flatnonzero(total >= self._max_span)
            end = pos + (int(hit[0]) + 1 if hit.size else m - pos)
            self._steps(w[pos:end], float(total[end - pos - 1]))
            if end - pos >= 2:
                self._wa = (int(mids[end - 2]), rate[end - 2].tolist())
            else:
                self._wa = self._wb
            self._wb = (int(mids[end - 1]), rate[end - 1].tolist())
            self.samples += end - pos
            self._t_ns = int(t[end - 1])
            pos = end
            if hit.size:
                self._propagate()

    def _steps(self, w: np.ndarray, span_total: float) -> None:
        """_step for each row (span, w span (3), |u| span (3)) in turn: the rotations'
        running product, then their matrices and the transition sums for the block."""
        rx, ry, rz = w[:, 1], w[:, 2], w[:, 3]
        h2 = 0.25 * (rx * rx + ry * ry + rz * rz)
        h = np.sqrt(h2)
        moved = h2 != 0.0
        s = np.divide(0.5 * np.sin(h), h, out=np.zeros_like(h), where=moved)
        m = len(w)
        e = np.empty((m, 4))  # exp(w span) of each row
        np.multiply(s, rx, out=e[:, 0])
        np.multiply(s, ry, out=e[:, 1])
        np.multiply(s, rz, out=e[:, 2])
        e[:, 3] = np.where(moved, np.cos(h), 1.0)
        ax, ay, az, aw = self._dq
        rows = []
        for bx, by, bz, bw in e.tolist():  # qmul(dq, exp(w span)) in turn
            ax, ay, az, aw = (aw * bx + ax * bw + ay * bz - az * by,
                              aw * by - ax * bz + ay * bw + az * bx,
                              aw * bz + ax * by - ay * bx + az * bw,
                              aw * bw - ax * bx - ay * by - az * bz)
            rows.append((ax, ay, az, aw))
        dq = np.array(rows)
        qq = (dq[:, :, None] * dq[:, None, :]).reshape(m, 16)  # products q_a q_b
        # qmatrix of each running product: 1 - 2 (yy + zz), 2 (xy - zw), ... (exactly)
        r = _QM_C + _QM_F * (qq[:, _QM_A] + _QM_S * qq[:, _QM_B])
        self._acc_r.extend(r.tolist())  # the terms as add_gyro takes them
        self._acc_w.extend(w.tolist())
        self._dq = [ax, ay, az, aw]
        self._r_dq = tuple(r[-1].tolist())
        self._span = span_total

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
        """Current estimate with 1-sigma; the bias is the constant part (see the class doc)."""
        p = self._p
        c = np.column_stack([1.0 + p[_S], p[_M], p[_N]])
        k, mis, jac = linear_to_physical(c)
        sk, smis = np.empty(3), np.empty((3, 2))
        for i in range(3):
            idx = [3 + i, 9 + i, 12 + i]  # state indices of s_i, m_i, n_i
            cov = jac[i] @ self._P[np.ix_(idx, idx)] @ jac[i].T
            sd = np.sqrt(np.diag(cov))
            sk[i], smis[i] = sd[0], sd[1:]
        P = self._P
        sb = np.sqrt(np.diag(P)[6:9])
        # b + g: var P_bb + P_gg + 2 P_bg per channel
        s_now = np.sqrt(np.diag(P)[6:9] + np.diag(P)[_XG] + 2.0 * np.diag(P[6:9, _XG]))
        skipped = dict(self.skipped)
        if self._pending:
            skipped["st_pending"] = len(self._pending)
        sd = np.sqrt(np.diag(self._P))
        fixed = tuple(name for name, on in ((TIME_OFFSET, self.estimates_time_offset),
                                            (ASYMMETRIC, self.estimates_asymmetric)) if not on)
        return _estimate("lsq", self.nominal_axes, k, p[_B], mis, sk, sb, smis, self.samples,
                         self.updates, skipped, self.prior_sigma,
                         time_offset_s=float(p[_TAU]), sigma_time_offset_s=float(sd[_XT]),
                         asymmetric_scale_factor=p[_A].copy(),
                         sigma_asymmetric_scale_factor=sd[_XA].copy(),
                         states=(TIME_OFFSET, ASYMMETRIC), fixed=fixed,
                         bias_now_rad_s=p[_B] + self._gm, sigma_bias_now_rad_s=s_now)

    def parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """estimate()'s scale factor errors (3,), constant biases (3,) rad/s and
        misalignments (3, 2) rad, without their sigma (for the diagnostics, cheaper)."""
        p = self._p
        k, mis, _ = linear_to_physical(np.column_stack([1.0 + p[_S], p[_M], p[_N]]))
        return k, p[_B].copy(), mis

    @property
    def time_ns(self) -> int | None:
        """Time of the state (the last sample taken), ns; None before the first fix."""
        return self._t_ns

    @property
    def attitude_covariance(self) -> np.ndarray:
        """Covariance (3, 3) of the attitude error, rad^2, body frame, as last propagated."""
        return self._P[:3, :3].copy()

    def attitude_and_covariance(self) -> tuple[list[float] | None, list[float]]:
        """(attitude, attitude_covariance flattened (9,)) as floats, for a per-sample
        output; the attitude None before the first fix."""
        cov = self._P[:3, :3].ravel().tolist()
        if self._q0 is None:
            return None, cov
        return qmul(self._q0, self._dq), cov

    @property
    def attitude(self) -> np.ndarray | None:
        """Current attitude estimate (x, y, z, w), body in ECI, or None before the first fix."""
        if self._q0 is None:
            return None
        return np.array(qmul(self._q0, self._dq))
















