"""The per-sample paths made cheaper (issue 14, item 2) against verbatim copies of the code
they replace.

Each rewritten function is kept here as it was (scipy Rotation in the controller and the
slew profile, numpy on 3-vectors in the calibrator node and the channel monitor, the
least-squares filter's per-step transition sums, einsum and np.outer). The new forms make
the same arithmetic in another order (scalar sums instead of a BLAS call, one product of
the stacked terms instead of a running sum), so results may differ by rounding only:
estimates within REL = 1e-9 relative, far above the 1e-16 x (a few thousand updates) the
reordering can accumulate and far below any physical effect; decisions (saturation, the
integral, fault and verdict levels, segments) must be the same exactly; the calibrated
rate's bytes must be the same exactly for the same inputs (the same packing). Synthetic
data, no ROS; about 20 s.
"""

from __future__ import annotations

import dataclasses
import math
import types

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_block_forms import (
    FOG,
    NEW_STATES,
    ST,
    _run,
    assert_estimates_equal,
    events,
    feed,
    lsq,
    rows,
)

from aist_selfdiag.common.quaternion import qconj, qexp, qlog, qmatrix, qmul
from aist_selfdiag.common.slew import SlewProfile
from aist_selfdiag.nodes.attitude_controller import AttitudeControllerNode
from aist_selfdiag.nodes.calibrator import CalibratorNode
from aist_selfdiag.onboard.calibration import LsqCalibrator
from aist_selfdiag.onboard.calibration.estimate import (
    AttitudeRate,
    correct_rates,
    inv3,
    star_tracker_covariance,
)
from aist_selfdiag.onboard.calibration.lsq import _QM_A, _QM_B, _QM_C, _QM_F, _QM_S
from aist_selfdiag.onboard.calibration.paper import _shared_covariance
from aist_selfdiag.onboard.control import AttitudeController, ControllerParams
from aist_selfdiag.onboard.diagnosis import ChannelMonitor, DiagnosisThresholds
from aist_selfdiag.onboard.faults import FaultDetector
from aist_selfdiag.onboard.rate_source import BodyRateSource
from aist_selfdiag.runtime import wire

REL = 1e-9
DEG = math.pi / 180.0
NX, _XT, _XG, _XA, _TAU = 22, 15, slice(19, 22), slice(16, 19), 12
INNOVATION_BATCH = 50


@pytest.fixture(scope='module')
def run() -> dict:
    """test_block_forms' run: a rest, 30 deg out and back about X and Y, a rest."""
    return _run()


@pytest.fixture(scope='module')
def run_effects() -> dict:
    """The same with a star-tracker latency, its rate law and asymmetric factors."""
    return _run(dataclasses.replace(FOG, asymmetric_scale_factor=np.array([5e-5, -4e-5, 6e-5])),
                dataclasses.replace(ST, latency_s=0.035, noise_rate_scale_rad_s=1.0 * DEG))


def close(a, b, scale=None) -> bool:
    """|a - b| <= REL x scale elementwise (scale: |a|'s largest entry unless given)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    s = np.abs(a).max() if scale is None else scale
    return bool(np.all(np.abs(a - b) <= REL * s))


# --- the least-squares filter ---------------------------------------------------------------
class OldLsq(LsqCalibrator):
    """LsqCalibrator with _step, _steps, _propagate and _update as they were (the running
    sum _acc per step, einsum and np.outer); _refresh is the current numpy form, which only
    adds the block of W that the old _propagate does not read."""

    _refresh = LsqCalibrator._refresh_numpy

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self._acc = np.zeros((9, 7))

    def __deepcopy__(self, memo):  # the default copy, as before
        import copy
        new = object.__new__(type(self))
        memo[id(self)] = new
        new.__dict__.update({k: copy.deepcopy(v, memo) for k, v in self.__dict__.items()})
        new.__setstate__({})
        return new

    def _step(self, y: list, span: float, mid_ns: int) -> None:
        """Propagates the attitude by span s with the reading y (of the sample centred at
        mid_ns) and accumulates the transition."""
        gi, b, e = self._gi, self._b, self._e0
        d0, d1, d2 = y[0] - b[0], y[1] - b[1], y[2] - b[2]
        w0 = gi[0] * d0 + gi[1] * d1 + gi[2] * d2
        w1 = gi[3] * d0 + gi[4] * d1 + gi[5] * d2
        w2 = gi[6] * d0 + gi[7] * d1 + gi[8] * d2
        u0 = abs(e[0] * w0 + e[1] * w1 + e[2] * w2)
        u1 = abs(e[3] * w0 + e[4] * w1 + e[5] * w2)
        u2 = abs(e[6] * w0 + e[7] * w1 + e[8] * w2)
        if self._asym_on:
            a = self._a
            c0, c1, c2 = a[0] * u0, a[1] * u1, a[2] * u2
            w0 = w0 - (gi[0] * c0 + gi[1] * c1 + gi[2] * c2)
            w1 = w1 - (gi[3] * c0 + gi[4] * c1 + gi[5] * c2)
            w2 = w2 - (gi[6] * c0 + gi[7] * c1 + gi[8] * c2)
        if mid_ns != self._wb[0]:
            self._wa = self._wb
        self._wb = (mid_ns, [w0, w1, w2])
        self._dq = qmul(self._dq, qexp(w0 * span, w1 * span, w2 * span))
        self._r_dq = r = qmatrix(self._dq)
        self._acc += np.outer(r, (span, w0 * span, w1 * span, w2 * span,
                                  u0 * span, u1 * span, u2 * span))
        self._span += span

    def _propagate(self) -> None:
        """Applies the accumulated transition and noise to P and folds dq into the attitude."""
        span = self._span
        if span <= 0.0:
            return
        a = np.array(self._r_dq).reshape(3, 3).T  # attitude-error transition over the span
        acc = self._acc.reshape(3, 3, 7)
        phi = self._phi  # [[a, b], [0, I]]; tau does not enter the propagation
        phi[:3, :3] = a
        phi[:3, 3:15] = a @ (acc[:, :, :4].transpose(0, 2, 1).reshape(3, 12) @ self._w)
        phi[:3, _XA] = a @ np.einsum('rci,ci->ri', acc[:, :, 4:], self._neg_gi)
        phi[:3, _XG] = phi[:3, 6:9]  # the wander enters as the constant bias does
        decay = math.exp(-span / self._tau_b)
        phi[19, 19] = phi[20, 20] = phi[21, 21] = decay  # the wander's block (diagonal)
        mbar = a @ acc[:, :, 0]  # span x the mean transition of the gyro noise
        P = self._P
        P[:] = phi @ P @ phi.T
        P[:3, :3] += mbar @ self._noise @ mbar.T / span
        self._p_diag[_XG] += self._gm_var * (1.0 - decay * decay)
        self._gm *= decay
        self._q0 = qmul(self._q0, self._dq)
        self._dq = [0.0, 0.0, 0.0, 1.0]
        self._acc[:] = 0.0
        self._span = 0.0

    def _update(self, q: list[float]) -> None:
        """Star-tracker update at the state time, then the reset of the error state."""
        self._propagate()
        tau = float(self._p[_TAU])
        w = self._lag_rate(tau)
        # the attitude the sample shows, tau before the state time: q (x) exp(-w tau)
        pred_inv = qmul(qexp(w[0] * tau, w[1] * tau, w[2] * tau), qconj(self._q0))
        z = qlog(qmul(pred_inv, q))
        P = self._P
        wv = np.array(w)
        ph = P[:, :3] - np.outer(P[:, _XT], wv)  # P H^T, H = [I, 0, -w (tau), 0]
        hph = ph[:3, :] - np.outer(wv, ph[_XT, :])  # H P H^T
        grow2 = 1.0 + (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * self._inv_wc2
        f = self._st_frame
        # formula (11) statistics on the noise scaled back to the rate-free law (R0)
        self._innovations.append((f @ z / math.sqrt(grow2)).tolist())
        self._predicted_sum += np.einsum('ij,jk,ik->i', f, hph, f) / grow2
        self._predicted_n += 1
        if len(self._innovations) >= INNOVATION_BATCH:
            self._innovation_moments.update_many(np.array(self._innovations))
            self._innovations = []
        k = ph @ inv3(hph + self._r_st * grow2)  # gain (NX, 3)
        dx = k @ z
        P -= k @ ph.T
        P[:] = 0.5 * (P + P.T)
        x, y, zq, w = qmul(self._q0, qexp(*dx[:3].tolist()))
        n = 1.0 / math.sqrt(x * x + y * y + zq * zq + w * w)
        self._q0 = [x * n, y * n, zq * n, w * n]
        self._p += dx[3:19]
        self._gm += dx[_XG]
        self._ref.add(self._t_ns, q)
        if self._t_update is not None:
            self._ref_tau = min(max((self._t_ns - self._t_update) * 1e-9, 1e-3), 1.0)
        self._t_update = self._t_ns
        self._refresh()
        self.updates += 1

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
        terms = r[:, :, None] * w[:, None, :]
        terms[0] += self._acc
        self._acc[:] = np.cumsum(terms, axis=0)[-1]  # the sums in add_gyro's order
        self._dq = [ax, ay, az, aw]
        self._r_dq = tuple(r[-1].tolist())
        self._span = span_total


def old_lsq(**kw) -> OldLsq:
    return OldLsq(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                  FOG.bias_correlation_time_s, ST.sigma_cross_rad, ST.sigma_about_rad,
                  ST.boresight_body, **kw)


@pytest.mark.parametrize('data, exclude_at_s, options', [
    ('run', None, {}), ('run', 90.0, {}), ('run_effects', 90.0, NEW_STATES)],
    ids=['plain', 'plain-excluded', 'effects-excluded'])
@pytest.mark.parametrize('form', ['rows', 'blocks'])
def test_lsq_equals_the_old_per_step_sums(data, exclude_at_s, options, form, request):
    """The terms summed once per covariance step and the transition in one product give
    the old running sums' estimate, attitude, covariance and innovation statistics, one by
    one and in blocks, with an excluded channel and the states beyond the twelve."""
    run = request.getfixturevalue(data)
    evs = events(run)
    ref, new = old_lsq(**options), lsq(**options)
    feed(ref, rows(evs), run['dt_s'], exclude_at_s)
    feed(new, rows(evs) if form == 'rows' else evs, run['dt_s'], exclude_at_s)
    assert ref.updates > 300
    assert_estimates_equal(ref, new)
    assert close(ref.attitude, new.attitude, 1.0)
    assert close(ref.attitude_covariance, new.attitude_covariance)
    assert close(ref.measured_star_tracker_sigma(), new.measured_star_tracker_sigma())
    assert ref.skipped == new.skipped
    q, cov = new.attitude_and_covariance()
    assert np.array_equal(q, new.attitude)
    assert np.array_equal(cov, new.attitude_covariance.reshape(-1))


def test_lsq_copy_goes_on_as_the_original(run):
    """A copy taken midway (the fault guard's) and the original, fed the same rest, end
    with the same estimate exactly; the copy's views are its own."""
    import copy
    evs = rows(events(run))
    a = lsq()
    half = len(evs) // 2
    feed(a, evs[:half], run['dt_s'])
    b = copy.deepcopy(a)
    assert np.shares_memory(b._p_diag, b._P) and not np.shares_memory(b._P, a._P)
    assert np.shares_memory(b._w, b._wfull) and np.shares_memory(b._w4, b._wfull)
    feed(a, evs[half:], run['dt_s'])
    feed(b, evs[half:], run['dt_s'])
    ea, eb = a.estimate(), b.estimate()
    assert np.array_equal(ea.bias_rad_s, eb.bias_rad_s)
    assert np.array_equal(ea.sigma_misalignment_rad, eb.sigma_misalignment_rad)
    assert np.array_equal(a.attitude, b.attitude)


def test_reference_rate_when_asked_is_the_rate_at_each_sample(run):
    """The rate computed when asked for equals the one the old add computed at once."""
    ref = AttitudeRate(star_tracker_covariance(1e-5, 5e-5, np.array([0.0, 0.0, 1.0])), 1.0)
    samples: list = []
    for t, q in zip(run['t_st_ns'][:200].tolist(), run['q_st'][:200]):
        qn = (np.asarray(q) / np.linalg.norm(q)).tolist()
        ref.add(t, qn)
        samples.append((t, qn))  # the old window rule, verbatim
        while len(samples) > 2 and samples[1][0] <= t - 1_000_000_000:
            samples.pop(0)
        if len(samples) >= 2:
            (ta, qa), (tb, qb) = samples[0], samples[-1]
            expected = np.array(qlog(qmul(qconj(qa), qb))) / ((tb - ta) * 1e-9)
            assert np.array_equal(ref.rate, expected)


def test_shared_star_tracker_covariance_is_the_same():
    b = np.array([0.3, -0.2, 0.9])
    for c1, c2, a1, a2 in ((1e-5, 2e-5, 4e-5, 3e-5), (7e-6, 7e-6, 2e-5, 2e-5)):
        got = _shared_covariance(c1 * c2, a1 * a2, b)
        assert np.array_equal(got, star_tracker_covariance(math.sqrt(c1 * c2),
                                                           math.sqrt(a1 * a2), b))
        assert got is _shared_covariance(c1 * c2, a1 * a2, b)  # kept


# --- the attitude controller ----------------------------------------------------------------
class OldController(AttitudeController):
    def command(
        self,
        t: float,
        q_meas: np.ndarray,
        omega_meas: np.ndarray,
        q_ref: np.ndarray,
        omega_ref: np.ndarray,
        alpha_ref: np.ndarray,
        h_wheels: np.ndarray | None = None,
    ) -> np.ndarray:
        """Wheel torque command tau_w (3,), N m, held for one control period.

        dtheta = rotvec(q_ref^-1 (x) q_meas) (rad, body); the reference rate and acceleration
        are rotated into the body frame by the error rotation before use. h_wheels is the
        wheel angular momentum vector in the body frame (N m s), zero if None. t (s) is not
        used by the law itself (the integral advances by one control period per call).
        """
        d_rot = Rotation.from_quat(q_ref).inv() * Rotation.from_quat(q_meas)
        d_theta = d_rot.as_rotvec()
        w = np.asarray(omega_meas, dtype=float)
        w_ref = d_rot.inv().apply(omega_ref)
        a_ref = d_rot.inv().apply(alpha_ref)
        h = np.zeros(3) if h_wheels is None else np.asarray(h_wheels, dtype=float)
        acc = a_ref - self.kp * d_theta - self.kd * (w - w_ref) - self.ki * self.integral
        u = self.inertia @ acc + np.cross(w, self.inertia @ w + h)
        tau = -u
        peak = float(np.max(np.abs(tau)))
        limit = self.params.torque_limit
        self.saturated = peak > limit
        if self.saturated:
            tau = tau * (limit / peak)
        elif float(np.linalg.norm(d_theta)) < self.params.integral_band_rad:
            self.integral = self.integral + d_theta * self.period
        return tau


def random_quaternion(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_controller_command_equals_the_rotation_form():
    """Random attitudes near and far from the reference, rates and wheel momenta: the same
    torque (REL of its largest component), the same saturation and integral."""
    rng = np.random.default_rng(5)
    p = ControllerParams()
    old, new = OldController(p), AttitudeController(p)
    saturated = integrated = 0
    for k in range(400):
        q_ref = random_quaternion(rng)
        small = rng.normal(size=3) * (1e-4 if k % 2 == 0 else 0.5)
        q_meas = np.array(qmul(q_ref, qexp(*small.tolist())))
        if k % 3 == 0:
            q_meas = -q_meas * 1.0000001  # the other sign, not quite unit
        w = rng.normal(size=3) * 1e-2
        w_ref, a_ref = rng.normal(size=3) * 1e-2, rng.normal(size=3) * 1e-4
        h = None if k % 5 == 0 else rng.normal(size=3)
        ta = old.command(0.0, q_meas, w, q_ref, w_ref, a_ref, h)
        tb = new.command(0.0, q_meas, w, q_ref, w_ref, a_ref, h)
        assert old.saturated == new.saturated
        assert close(ta, tb)
        assert close(old.integral, new.integral, max(np.abs(old.integral).max(), 1e-30))
        saturated += old.saturated
        integrated += bool(np.any(old.integral))
    assert 0 < saturated < 400 and integrated > 0  # both branches taken


class OldSlew(SlewProfile):
    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        zero = np.zeros(3)
        if t < self.t_start:
            return self.q_start.copy(), zero, zero.copy()
        if t >= self.t_end:
            return self.q_end.copy(), zero, zero.copy()
        theta, rate, accel = self._profile(t - self.t_start)
        s = self._sign
        r = Rotation.from_quat(self.q_start) * Rotation.from_rotvec(self.axis * (s * theta))
        q = r.as_quat()
        return q, self.axis * (s * rate), self.axis * (s * accel)


def test_slew_reference_equals_the_rotation_form():
    """Through a trapezoidal and a triangular profile, before, inside and after them."""
    rng = np.random.default_rng(2)
    for angle in (60.0 * DEG, -0.5 * DEG):
        args = (random_quaternion(rng), rng.normal(size=3), angle, 1.0 * DEG, 0.02 * DEG, 10.0)
        old, new = OldSlew(*args), SlewProfile(*args)
        for t in np.linspace(0.0, new.t_end + 10.0, 300):
            (qa, wa, aa), (qb, wb, ab) = old._at(t), new._at(t)
            assert close(qa, qb, 1.0)  # unit quaternions, the same sign
            assert np.array_equal(wa, wb) and np.array_equal(aa, ab)


class OldEstimate:
    def attitude_estimate(self, t_c: int) -> np.ndarray:
        """Last valid star-tracker attitude propagated to t_c with the body rates."""
        if self.st_valid is None:
            return self.q_hold
        t_s, q = self.st_valid
        rot = Rotation.from_quat(q)
        dt = self.timing.dt
        t = t_s + self.timing.step_ns
        while t <= t_c:
            rot = rot * Rotation.from_rotvec(self.body[t] * dt)
            t += self.timing.step_ns
        return rot.as_quat()


def test_attitude_estimate_equals_the_rotation_form():
    """The last fix propagated over up to ten body-rate samples."""
    rng = np.random.default_rng(3)
    step = 100_000_000
    for n in range(11):
        q = random_quaternion(rng)
        body = {step * (k + 1): rng.normal(size=3) * 0.02 for k in range(n)}
        ns = types.SimpleNamespace(st_valid=(0, q), q_hold=q, body=body,
                                   timing=types.SimpleNamespace(dt=0.1, step_ns=step))
        a = OldEstimate.attitude_estimate(ns, step * n)
        b = AttitudeControllerNode.attitude_estimate(ns, step * n)
        assert close(a, b, 1.0)


def test_rate_source_correction_equals_correct_rates():
    """The scalar correction against the module function, with asymmetric factors."""
    rng = np.random.default_rng(4)
    e0 = FOG.nominal_axes
    det = FaultDetector(e0, np.full(3, 1e-6), 0.1)
    src = BodyRateSource(e0, det, star_tracker_covariance(1e-5, 5e-5, np.array([0, 0, 1.0])))
    for asym in (None, np.array([5e-5, np.nan, -4e-5])):
        g = e0 + rng.normal(size=(3, 3)) * 1e-3
        b = rng.normal(size=3) * 1e-6
        axes = e0 + rng.normal(size=(3, 3)) * 1e-3
        src.apply(g, b, 0, asym, axes)
        for k in range(50):
            y = rng.normal(size=3) * 0.02
            w, _ = src.add_gyro(100_000_000 * (k + 1), y)
            expected = correct_rates(np.linalg.inv(g), b, src.asym, axes, y)
            assert close(expected, w)


# --- the channel monitor ----------------------------------------------------------------------
class OldMonitor(ChannelMonitor):
    """The segment sums as a (5, 3) array, as they were."""

    def begin_segment(self, kind: str, t_ns: int) -> None:
        super().begin_segment(kind, t_ns)
        self.seg.sums = np.zeros((5, 3))

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> None:
        """One valid star-tracker attitude (x, y, z, w)."""
        s = self.seg
        if s is None:
            return
        q = [float(x) for x in q]
        if s.q_anchor is None:
            s.q_anchor, s.t_anchor_ns = qconj(q), t_ns
            return
        ref = self.e0 @ np.array(qlog(qmul(s.q_anchor, q)))
        d = s.theta - ref
        t = (t_ns - s.t_anchor_ns) * 1e-9
        s.sums += np.array([np.ones(3), np.full(3, t), d, np.full(3, t * t), t * d])
    def _close(self) -> None:
        s = self.seg
        self.seg = None
        if s is None or s.sums[0, 0] < 3:
            return
        n, st, sd, stt, std = s.sums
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


def test_channel_monitor_segment_fits_equal_the_array_form(run):
    """Segments of the synthetic run's rates and attitudes: the same slopes (REL of the
    largest) and the same verdicts."""
    th = DiagnosisThresholds(min_segment_s=5.0)
    sigma = FOG.arw_rad_rt_s / np.sqrt(run['dt_s'])
    old, new = OldMonitor(FOG.nominal_axes, sigma, th), ChannelMonitor(FOG.nominal_axes, sigma, th)
    tg, y, ts, qs = run['t_gyro_ns'], run['readings'], run['t_st_ns'], run['q_st']
    j = 0
    for k, t in enumerate(tg.tolist()):
        if k % 1000 == 0:  # 10 s segments
            for m in (old, new):
                m.begin_segment('hold', t)
        for m in (old, new):
            m.add_gyro(t, y[k], run['dt_s'])
        while j < len(ts) and ts[j] <= t:
            for m in (old, new):
                m.add_star_tracker(int(ts[j]), qs[j])
            j += 1
    for m in (old, new):
        m.finish()
    assert old.n_segments == new.n_segments > 10
    assert close(old.worst, new.worst) and close(old.last, new.last)
    assert [s.level for s in old.status()] == [s.level for s in new.status()]


# --- the calibrator node's per-sample output --------------------------------------------------
NO_ORIENTATION = np.array([-1.0] + [0.0] * 8)


class OldCalibrated:
    def _body(self, used: np.ndarray) -> np.ndarray:
        """The calibrated body rate (3,) of one used reading, rad/s."""
        w = self.g_inv @ (used - self.applied.bias_now_rad_s)
        if self.asym_on:
            w = w - self.g_inv @ (self.asym * np.abs(self.axes_applied @ w))
        return w

    def publish_calibrated_rate(self, t: int, body: np.ndarray) -> None:
        """/fog/imu_calibrated: the body rate with the estimator's attitude."""
        m = self.imu_msg
        m.header.stamp = wire.stamp(t)
        m.angular_velocity = wire.vector3(body)
        m.angular_velocity_covariance = self.out_cov
        q = self.lsq.attitude
        if q is None:
            m.orientation = wire.quaternion((0.0, 0.0, 0.0, 1.0))
            m.orientation_covariance = NO_ORIENTATION
        else:
            m.orientation = wire.quaternion(q)
            m.orientation_covariance = self.lsq.attitude_covariance.reshape(-1)
        self.pub_imu(m)


def calibrator_like(rng, asym_on: bool, lsq_state) -> types.SimpleNamespace:
    """What _body and publish_calibrated_rate read of a CalibratorNode, old and new."""
    g_inv = np.linalg.inv(FOG.nominal_axes + rng.normal(size=(3, 3)) * 1e-3)
    bias = rng.normal(size=3) * 1e-6
    asym = np.array([5e-5, 0.0, -4e-5]) if asym_on else np.zeros(3)
    axes = FOG.nominal_axes + rng.normal(size=(3, 3)) * 1e-3
    out_cov = (g_inv @ np.diag(np.full(3, 1e-10)) @ g_inv.T).reshape(-1)
    msg = wire.make('sensor_msgs/msg/Imu')
    msg.header.frame_id = 'body'
    msg.linear_acceleration_covariance[0] = -1.0
    sent: list = []
    return types.SimpleNamespace(
        g_inv=g_inv, applied=types.SimpleNamespace(bias_now_rad_s=bias), asym=asym,
        asym_on=asym_on, axes_applied=axes, out_cov=out_cov, imu_msg=msg, lsq=lsq_state,
        pub_imu=lambda m: sent.append(wire.to_bytes(m) if type(m) is not bytes else m),
        sent=sent, _gi=g_inv.ravel().tolist(), _bias=bias.tolist(), _asym=asym.tolist(),
        _axes=axes.ravel().tolist(), _out_cov=out_cov.tolist())


@pytest.mark.parametrize('asym_on', [False, True])
def test_calibrated_rate_and_its_bytes_equal_the_message_form(run, asym_on):
    """The scalar body rate within REL of the numpy one; the packed bytes the same as the
    Imu message's to_bytes for the same rate, attitude and covariances (before the first
    fix too)."""
    rng = np.random.default_rng(6)
    est = lsq()
    ns = calibrator_like(rng, asym_on, est)
    evs = rows(events(run))
    k = 0
    for ev in evs[:3000]:
        if ev[0] == 'st':
            est.add_star_tracker(ev[1], ev[2])
            continue
        est.add_gyro(ev[1], ev[2], run['dt_s'])
        a = OldCalibrated._body(ns, ev[2])
        b = CalibratorNode._body(ns, ev[2])
        assert close(a, b)
        OldCalibrated.publish_calibrated_rate(ns, int(ev[1]), np.array(b))
        CalibratorNode.publish_calibrated_rate(ns, int(ev[1]), b)
        assert ns.sent[-2] == ns.sent[-1]
        k += 1
    assert k > 1000 and est.attitude is not None
