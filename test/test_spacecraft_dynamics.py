"""Rigid-body dynamics: conservation laws, mean-rate output, gravity gradient, wheel limits."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.orbit import (
    EARTH_MU,
    EARTH_RADIUS,
    CircularOrbit,
    body_from_eci,
    gravity_gradient_torque,
)
from aist_selfdiag.plant.dynamics import SpacecraftDynamics, SpacecraftParams, _omega_matrix

FULL_J = np.array([[420.0, -5.0, 3.0], [-5.0, 470.0, -4.0], [3.0, -4.0, 330.0]])
DIAG_J = np.diag([420.0, 470.0, 330.0])


def free_params(inertia=FULL_J, **kw) -> SpacecraftParams:
    return SpacecraftParams(inertia=inertia, gravity_gradient=False, **kw)


def test_torque_free_tumble_conserves_momentum_energy_and_norm():
    q0 = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_quat()
    dyn = SpacecraftDynamics(free_params(), q0, np.radians([2.0, -3.0, 1.5]))
    h0, e0 = dyn.angular_momentum_eci(), dyn.kinetic_energy()
    worst_norm = 0.0
    for _ in range(10_000):  # 1000 s at dt = 0.1 s
        dyn.step(0.1, np.zeros(3))
        worst_norm = max(worst_norm, abs(np.linalg.norm(dyn.q) - 1.0))
    # RK4 global error is O(dt^4) with |w| dt = 6.8e-3 rad: the momentum drift measured
    # 1.4e-12 here (and 16x larger per doubling of dt, as O(dt^4) says); the energy 7e-15.
    # 1e-10 leaves margin for platform rounding while catching any first-order error.
    assert np.linalg.norm(dyn.angular_momentum_eci() - h0) / np.linalg.norm(h0) < 1e-10
    assert abs(dyn.kinetic_energy() - e0) / e0 < 1e-10
    assert worst_norm < 1e-12  # q is normalised after every substep
    assert dyn.t == pytest.approx(1000.0, abs=1e-9)


def test_kinematics_matrix_matches_quaternion_product():
    """0.5 Omega(w) q is d/dt of q (x) exp(w t / 2) at t = 0 (body rates, scalar-last)."""
    q = Rotation.from_rotvec([0.4, 1.1, -0.7]).as_quat()
    w = np.array([0.02, -0.05, 0.03])
    eps = 1e-6
    qp = (Rotation.from_quat(q) * Rotation.from_rotvec(w * eps)).as_quat()
    qm = (Rotation.from_quat(q) * Rotation.from_rotvec(-w * eps)).as_quat()
    qp, qm = qp * np.sign(qp @ q), qm * np.sign(qm @ q)
    np.testing.assert_allclose(0.5 * _omega_matrix(w) @ q, (qp - qm) / (2 * eps), atol=1e-10)


def test_body_from_eci_matches_rotation_also_unnormalised():
    q = Rotation.from_rotvec([-0.9, 0.3, 2.0]).as_quat()
    v = np.array([0.2, -0.7, 0.4])
    expected = Rotation.from_quat(q).inv().apply(v)
    np.testing.assert_allclose(body_from_eci(q, v), expected, atol=1e-15)
    np.testing.assert_allclose(body_from_eci(1.01 * q, v), expected, atol=1e-15)


def test_mean_rate_equals_constant_rate():
    w0 = np.array([0.0, math.radians(1.0), 0.0])  # spin about a principal axis: w stays
    dyn = SpacecraftDynamics(free_params(DIAG_J), [0, 0, 0, 1], w0)
    for _ in range(5):
        np.testing.assert_allclose(dyn.step(0.1, np.zeros(3)), w0, rtol=0, atol=1e-17)


def test_mean_rate_under_constant_acceleration_is_exact():
    """Wheel torque -0.1 N m on Y gives the body +0.1 N m: w_y(t) = w0 + a t, a = 0.1 / Jyy."""
    w0 = math.radians(0.5)
    dyn = SpacecraftDynamics(free_params(DIAG_J), [0, 0, 0, 1], [0.0, w0, 0.0])
    a = 0.1 / 470.0
    dt = 0.5
    mean = dyn.step(dt, np.array([0.0, -0.1, 0.0]))
    # The integral of a linear rate is quadratic: RK4 integrates it exactly (to rounding).
    assert mean[1] == pytest.approx(w0 + 0.5 * a * dt, rel=1e-14)
    assert abs(mean[0]) < 1e-18 and abs(mean[2]) < 1e-18
    assert dyn.omega[1] == pytest.approx(w0 + a * dt, rel=1e-14)
    np.testing.assert_allclose(dyn.h, [0.0, -0.1 * dt, 0.0], atol=1e-16)
    # Attitude: rotation about Y by w0 dt + a dt^2 / 2; RK4 truncation of the quaternion
    # kinematics is O((w dt)^5) ~ 1e-14 here.
    angle = Rotation.from_quat(dyn.q).as_rotvec()
    np.testing.assert_allclose(angle, [0.0, w0 * dt + 0.5 * a * dt * dt, 0.0], atol=1e-13)


def test_substeps_match_finer_steps():
    """One step of 1 s with 10 substeps is the same scheme as ten 0.1 s steps."""
    q0 = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_quat()
    w0 = np.radians([1.0, -2.0, 0.5])
    tau = np.array([0.01, -0.02, 0.015])
    coarse = SpacecraftDynamics(SpacecraftParams(inertia=FULL_J), q0, w0, substeps=10)
    fine = SpacecraftDynamics(SpacecraftParams(inertia=FULL_J), q0, w0)
    mean_coarse = coarse.step(1.0, tau)
    mean_fine = np.mean([fine.step(0.1, tau) for _ in range(10)], axis=0)
    # Identical arithmetic up to rounding of the accumulated stage times and momenta.
    np.testing.assert_allclose(mean_coarse, mean_fine, rtol=0, atol=1e-15)
    np.testing.assert_allclose(coarse.q, fine.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(coarse.omega, fine.omega, rtol=0, atol=1e-15)
    np.testing.assert_allclose(coarse.h, fine.h, rtol=0, atol=1e-15)


def test_circular_orbit():
    orbit = CircularOrbit(490e3, math.radians(97.3), 0.0, 0.0)
    r = EARTH_RADIUS + 490e3
    assert orbit.mean_motion == pytest.approx(math.sqrt(EARTH_MU / r**3), rel=1e-15)
    assert 2 * math.pi / orbit.mean_motion == pytest.approx(5666.0, abs=5.0)  # ~94.4 min
    np.testing.assert_allclose(orbit.position_eci(0.0), [r, 0.0, 0.0], atol=1e-6)
    quarter = 0.5 * math.pi / orbit.mean_motion  # 90 deg past the ascending node
    i = math.radians(97.3)
    np.testing.assert_allclose(
        orbit.position_eci(quarter), [0.0, r * math.cos(i), r * math.sin(i)], atol=1e-6
    )


@pytest.mark.parametrize("theta", [0.1, 0.7, -1.2, 2.5])
def test_gravity_gradient_matches_analytic_pitch_torque(theta):
    """r = x-axis rotated by theta about +y = (cos t, 0, -sin t). With J = diag(Jx, Jy, Jz),
    r x J r = (0, r_z Jx r_x - r_x Jz r_z, 0) = (0, (Jz - Jx) sin t cos t, 0), so the torque
    about y is 3 n^2 (Jzz - Jxx) sin t cos t; it turns the minimum-inertia axis (z here)
    toward the local vertical, the known stable gravity-gradient equilibrium."""
    n = 1.1e-3
    r = np.array([math.cos(theta), 0.0, -math.sin(theta)])
    expected = 3 * n**2 * (330.0 - 420.0) * math.sin(theta) * math.cos(theta)
    torque = gravity_gradient_torque(DIAG_J, r, n)
    np.testing.assert_allclose(torque, [0.0, expected, 0.0], rtol=1e-13, atol=1e-20)


def test_gravity_gradient_zero_along_principal_axes():
    j = FULL_J
    _, vecs = np.linalg.eigh(j)
    for k in range(3):
        assert np.linalg.norm(gravity_gradient_torque(j, vecs[:, k], 1.1e-3)) < 1e-18


def test_external_torque_uses_orbit_position_in_body_frame():
    d = np.array([1e-5, -2e-5, 3e-5])
    params = SpacecraftParams(inertia=FULL_J, disturbance_torque_body=d, orbit_raan_rad=0.4)
    dyn = SpacecraftDynamics(params, [0, 0, 0, 1], np.zeros(3))
    q = Rotation.from_rotvec([0.5, -1.0, 0.2]).as_quat()
    t = 1234.5
    r_body = Rotation.from_quat(q).inv().apply(dyn.orbit.unit_position_eci(t))
    expected = gravity_gradient_torque(FULL_J, r_body, dyn.orbit.mean_motion) + d
    np.testing.assert_allclose(dyn.external_torque_body(t, q), expected, rtol=1e-12)


def test_wheel_torque_is_clipped_to_the_limit():
    dyn = SpacecraftDynamics(free_params(wheel_torque_limit=0.2), [0, 0, 0, 1], np.zeros(3))
    dyn.step(0.1, np.array([1.0, -0.5, 0.05]))
    np.testing.assert_allclose(dyn.applied_wheel_torque, [0.2, -0.2, 0.05])
    np.testing.assert_allclose(dyn.h, [0.02, -0.02, 0.005], atol=1e-16)


def test_wheel_at_momentum_limit_gets_no_torque_in_saturating_direction():
    params = free_params(wheel_momentum_limit=12.0)
    dyn = SpacecraftDynamics(params, [0, 0, 0, 1], np.zeros(3), h0=[12.0, -12.0, 11.99])
    dyn.step(0.1, np.array([0.1, -0.1, 0.2]))
    # X and Y are at the limit: no torque further; Z may only reach the limit exactly.
    np.testing.assert_allclose(dyn.applied_wheel_torque, [0.0, 0.0, 0.1], atol=1e-12)
    np.testing.assert_allclose(dyn.h, [12.0, -12.0, 12.0], atol=1e-12)
    dyn.step(0.1, np.array([-0.1, 0.1, -0.1]))  # unloading is always allowed
    np.testing.assert_allclose(dyn.applied_wheel_torque, [-0.1, 0.1, -0.1])


def test_wheel_torque_acts_on_body_with_opposite_sign():
    dyn = SpacecraftDynamics(free_params(DIAG_J), [0, 0, 0, 1], np.zeros(3))
    dyn.step(1.0, np.array([0.0, 0.0, 0.1]))
    assert dyn.omega[2] == pytest.approx(-0.1 / 330.0, rel=1e-12)
    # Total angular momentum (body + wheels) is unchanged by internal torques.
    np.testing.assert_allclose(dyn.angular_momentum_eci(), np.zeros(3), atol=1e-15)
