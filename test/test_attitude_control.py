"""Slew profiles, maneuver sequencing, PID gains and closed-loop pointing."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.slew import SlewProfile, rotation_to
from aist_selfdiag.onboard.control import (
    AttitudeController,
    ControllerParams,
    ManeuverSequencer,
    controller_gains,
    wheel_torques,
)
from aist_selfdiag.plant.dynamics import SpacecraftDynamics, SpacecraftParams

DEG = math.radians(1.0)
ACC = math.radians(0.02)
Q0 = Rotation.from_rotvec([0.2, -0.1, 0.4]).as_quat()


def angle_between(qa, qb) -> float:
    return float(
        np.linalg.norm((Rotation.from_quat(qa).inv() * Rotation.from_quat(qb)).as_rotvec())
    )


def test_rotation_to_round_trip():
    qs = Rotation.random(20, random_state=3).as_quat()
    for qa, qb in zip(qs[:10], qs[10:]):
        axis, angle = rotation_to(qa, qb)
        assert 0.0 <= angle <= math.pi and np.linalg.norm(axis) == pytest.approx(1.0)
        reached = Rotation.from_quat(qa) * Rotation.from_rotvec(axis * angle)
        assert angle_between(reached.as_quat(), qb) < 1e-12
    axis, angle = rotation_to(qs[0], -qs[0])  # the same attitude, opposite sign
    assert angle == 0.0 and np.linalg.norm(axis) == 1.0


def test_trapezoidal_profile():
    p = SlewProfile(Q0, [0, 2.0, 0], math.radians(60), DEG, ACC, t_start=100.0)
    # 50 s accelerating (25 deg), 10 s cruise (10 deg), 50 s decelerating (25 deg).
    assert p.duration == pytest.approx(110.0) and p.t_end == pytest.approx(210.0)
    expected_end = Rotation.from_quat(Q0) * Rotation.from_rotvec([0, math.radians(60), 0])
    assert angle_between(p.q_end, expected_end.as_quat()) < 1e-12
    q, w, a = p.reference(50.0)
    assert angle_between(q, Q0) == 0.0 and not w.any() and not a.any()
    q, w, a = p.reference(155.0)
    np.testing.assert_allclose(w, [0, DEG, 0], rtol=1e-15)
    assert not a.any()
    assert angle_between(q, Q0) == pytest.approx(math.radians(30), rel=1e-12)
    q, w, a = p.reference(120.0)
    np.testing.assert_allclose(w, [0, 20 * ACC, 0], rtol=1e-12)
    np.testing.assert_allclose(a, [0, ACC, 0])
    q, w, a = p.reference(300.0)
    assert angle_between(q, p.q_end) == 0.0 and not w.any() and not a.any()


def test_profile_is_consistent_rate_is_derivative_of_angle():
    p = SlewProfile(Q0, [1, -1, 0.5], math.radians(-10), DEG, ACC, t_start=0.0)
    # Triangular: 10 deg < rate^2 / accel = 50 deg; t_acc = sqrt(10 / 0.02) s.
    assert p.duration == pytest.approx(2 * math.sqrt(500.0))
    axis = np.array([1, -1, 0.5]) / 1.5
    ts = np.linspace(0.0, p.duration, 2001)
    refs = [p.reference(t) for t in ts]
    w = np.array([r[1] @ axis for r in refs])
    assert w.min() == pytest.approx(-ACC * math.sqrt(500.0), rel=1e-3)  # negative: other way
    # The trapezoidal integral of the rate is the (negative) angle, to O(dt^2) ~ 1e-8 rad.
    assert np.trapezoid(w, ts) == pytest.approx(math.radians(-10), abs=1e-7)
    ends = Rotation.from_quat(Q0) * Rotation.from_rotvec(axis * math.radians(-10))
    assert angle_between(p.q_end, ends.as_quat()) < 1e-12
    for t in (3.0, 17.0, 29.0):  # numerical derivative of the rate is the acceleration
        dw = (p.reference(t + 1e-4)[1] - p.reference(t - 1e-4)[1]) / 2e-4
        np.testing.assert_allclose(dw, p.reference(t)[2], atol=1e-12)


def test_horizon_gives_mean_acceleration():
    p = SlewProfile(Q0, [0, 0, 1], math.radians(60), DEG, ACC, t_start=10.0)
    _, _, a = p.reference(9.6, horizon_s=1.0)  # 0.6 s of the 1 s period accelerating
    np.testing.assert_allclose(a, [0, 0, 0.6 * ACC], rtol=1e-12)
    _, _, a = p.reference(59.5, horizon_s=1.0)  # half accelerating, half cruising
    np.testing.assert_allclose(a, [0, 0, 0.5 * ACC], rtol=1e-9)
    _, _, a = p.reference(30.0, horizon_s=1.0)
    np.testing.assert_allclose(a, [0, 0, ACC], rtol=1e-12)


def test_gains_place_the_designed_poles():
    params = ControllerParams()
    kp, kd, ki = controller_gains(params)
    wn, zeta, big_t = 0.1, 0.9, 300.0
    roots = np.sort_complex(np.roots([1.0, kd, kp, ki]))
    pair = -zeta * wn + 1j * wn * math.sqrt(1 - zeta**2)
    expected = np.sort_complex(np.array([pair, pair.conjugate(), -1.0 / big_t]))
    np.testing.assert_allclose(roots, expected, atol=1e-12)


def test_command_feedforward_saturation_and_anti_windup():
    j = ControllerParams().inertia
    ctl = AttitudeController(ControllerParams())
    w = np.radians([0.1, 1.0, -0.2])
    h = np.array([0.5, -1.0, 2.0])
    alpha = np.array([0.0, 1e-4, 0.0])
    tau = ctl.command(0.0, Q0, w, Q0, w, alpha, h)
    # Zero error: the command is pure feedforward, body torque = J alpha + w x (J w + h).
    np.testing.assert_allclose(-tau, j @ alpha + np.cross(w, j @ w + h), rtol=1e-12)
    q_off = (Rotation.from_quat(Q0) * Rotation.from_rotvec([0.0, 0.0, 0.05 * DEG])).as_quat()
    ctl.command(1.0, q_off, np.zeros(3), Q0, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(ctl.integral, [0.0, 0.0, 0.05 * DEG], rtol=1e-9, atol=1e-15)
    # A large error saturates: direction kept, peak = limit, integral frozen.
    q_far = (Rotation.from_quat(Q0) * Rotation.from_rotvec([0.0, 0.0, 20 * DEG])).as_quat()
    before = ctl.integral.copy()
    tau = ctl.command(2.0, q_far, np.zeros(3), Q0, np.zeros(3), np.zeros(3))
    assert ctl.saturated and np.max(np.abs(tau)) == pytest.approx(0.2)
    np.testing.assert_array_equal(ctl.integral, before)
    ctl.reset_integral()
    assert not ctl.integral.any()


def test_wheel_torques_for_a_pyramid():
    beta = math.radians(54.74)
    axes = np.array(
        [
            [math.sin(beta) * math.cos(a), math.sin(beta) * math.sin(a), math.cos(beta)]
            for a in np.radians([45, 135, 225, 315])
        ]
    ).T
    tau = np.array([0.01, -0.02, 0.03])
    np.testing.assert_allclose(axes @ wheel_torques(axes, tau), tau, atol=1e-15)


def test_sequencer_segments_and_return():
    slews = [
        dict(kind="axis", axis=[1, 0, 0], angle_rad=math.radians(30), rate_rad_s=DEG, dwell_s=20),
        dict(kind="axis", axis=[0, 1, 0], angle_rad=math.radians(-20), rate_rad_s=DEG, dwell_s=5),
        dict(kind="return", axis=[0, 0, 0], angle_rad=0.0, rate_rad_s=DEG, dwell_s=10),
    ]
    seq = ManeuverSequencer(Q0, 1000.0, 50.0, slews, ACC, Q0)
    # Both turns are triangular (angle < rate^2 / accel = 50 deg): duration 2 sqrt(angle/accel).
    d1 = 2 * math.sqrt(30 / 0.02)
    d2 = 2 * math.sqrt(20 / 0.02)
    assert seq.segment(900.0)[:4] == (0, "hold", 1000.0, 1050.0)
    i, kind, t0, t1, axis, angle, rate = seq.segment(1060.0)
    assert (i, kind, t0) == (1, "slew", 1050.0) and t1 == pytest.approx(1050.0 + d1)
    np.testing.assert_array_equal(axis, [1, 0, 0])
    assert angle == pytest.approx(math.radians(30)) and rate == DEG
    assert seq.segment(1050.0 + d1 + 1)[:2] == (2, "hold")
    i, kind, t0, t1, axis, angle, _ = seq.segment(1050.0 + d1 + 21)
    assert (i, kind) == (3, "slew") and t1 == pytest.approx(t0 + d2)
    assert angle == pytest.approx(math.radians(-20))
    t_ret = 1050.0 + d1 + 20 + d2 + 5
    i, kind, t0, t1, axis, angle, _ = seq.segment(t_ret + 1)
    after_two = (
        Rotation.from_quat(Q0)
        * Rotation.from_rotvec([math.radians(30), 0, 0])
        * Rotation.from_rotvec([0, math.radians(-20), 0])
    )
    assert (i, kind) == (5, "slew") and t0 == pytest.approx(t_ret)
    assert angle == pytest.approx(angle_between(after_two.as_quat(), Q0), rel=1e-12)
    i, kind, t0, t1, *_ = seq.segment(1e9)
    assert (i, kind) == (6, "hold") and t1 == math.inf
    assert angle_between(seq.q_final, Q0) < 1e-12
    # The reference is continuous across segment boundaries.
    for t in (1050.0, 1050.0 + d1, 1070.0 + d1, t_ret - 5.0, t_ret, t0):
        qa, wa, _ = seq.reference(t - 1e-6)
        qb, wb, _ = seq.reference(t + 1e-6)
        assert angle_between(qa, qb) < 1e-8 and np.linalg.norm(wa - wb) < 1e-8
    q, w, _ = seq.reference(1050.0 + 0.5 * d1)  # peak rate of the first, triangular turn
    np.testing.assert_allclose(w, [ACC * 0.5 * d1, 0, 0], rtol=1e-12)


def closed_loop(seq, omega0, t_end):
    """Dynamics at 0.1 s (gravity gradient on), controller at 1 Hz on ideal sensors (true
    attitude, mean rate of the last step). Returns rows (t, pointing err rad, rate err rad/s,
    |tau|max) after each control period."""
    dyn = SpacecraftDynamics(SpacecraftParams(), Q0, omega0)
    ctl = AttitudeController(ControllerParams())
    w_meas = dyn.omega.copy()
    rows = []
    for _ in range(int(t_end)):
        # dyn.t accumulates 0.1 s steps, so ticks do not fall exactly on profile corners:
        # the horizon feedforward makes the loop insensitive to that.
        q_ref, w_ref, a_ref = seq.reference(dyn.t, horizon_s=ctl.period)
        tau = ctl.command(dyn.t, dyn.q, w_meas, q_ref, w_ref, a_ref, dyn.wheel_axes @ dyn.h)
        for _ in range(10):
            w_meas = dyn.step(0.1, tau)
        q_ref, w_ref, _ = seq.reference(dyn.t)
        err = angle_between(q_ref, dyn.q)
        rows.append((dyn.t, err, np.linalg.norm(dyn.omega - w_ref), np.max(np.abs(tau))))
    return np.array(rows)


def test_closed_loop_slew_tracks_and_settles():
    slew = dict(kind="axis", axis=[0, 1, 0], angle_rad=math.radians(60), rate_rad_s=DEG)
    seq = ManeuverSequencer(Q0, 0.0, 10.0, [slew | {"dwell_s": 1e9}], ACC, Q0)
    _, _, t0, t_end, *_ = seq.segment(20.0)
    rows = closed_loop(seq, np.zeros(3), t_end + 200.0)
    t, err, rate_err, torque = rows.T
    assert torque.max() <= 0.2  # J alpha = 0.164 N m plus feedback stays under the limit
    # Tracking during the slew: measured 0.017 deg, from the 0.05 s lag of the mean-rate
    # measurement while accelerating (Kd / Kp x 0.05 s x alpha); cruise bound 0.05 deg.
    cruise = (t > t0 + 50.0) & (t < t0 + 60.0)
    assert np.degrees(err[cruise]).max() < 0.05
    assert np.degrees(err[t < t_end]).max() < 0.05
    # Settled 150 s after the profile: measured 1.6e-3 deg and 7.5e-6 deg/s (the residual is
    # the gravity-gradient offset being removed by the integral, time constant T = 300 s).
    settled = t >= t_end + 150.0
    assert np.degrees(err[settled]).max() < 0.01
    assert np.degrees(rate_err[settled]).max() < 1e-4
    target = Rotation.from_quat(Q0) * Rotation.from_rotvec([0.0, math.radians(60), 0.0])
    assert angle_between(seq.q_final, target.as_quat()) < 1e-12


def test_closed_loop_acquisition_from_small_rates():
    seq = ManeuverSequencer(Q0, 0.0, 0.0, [], ACC, Q0)
    rows = closed_loop(seq, np.radians([0.05, 0.05, 0.05]), 600.0)
    t, err, rate_err, torque = rows.T
    assert torque.max() <= 0.2
    # From 300 s on: measured 1.4e-3 deg and 8.3e-6 deg/s (the slow integral pole decays
    # with T = 300 s); bounds 0.01 deg and 1e-4 deg/s as for the slew.
    after = t >= 300.0
    assert np.degrees(err[after]).max() < 0.01
    assert np.degrees(rate_err[after]).max() < 1e-4
