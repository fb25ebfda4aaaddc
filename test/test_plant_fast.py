"""The plant's per-sample paths on plain floats (plant.dynamics, plant.disturbances,
plant.wheels, plant.star_tracker) against verbatim copies of the numpy/scipy code they
replaced (main at 2860211; only the class names changed, Old...), kept below as the
reference.

Floating-point argument for the tolerances: the new code performs the same arithmetic
(the same RK4 stages and substeps, the same formulas for every product) with sums
regrouped: numpy's 3x3 products (BLAS, possibly fused multiply-adds, with the zero terms of
the skew matrices) become written-out sums, scipy's Rotation products become
common.quaternion's. Each step therefore differs from the reference by a few units of
rounding (eps = 2.2e-16) relative to the state's scale, and over N steps with a motion that
does not diverge exponentially (the runs below: slews and tumbles about stable axes,
N = 2000) the difference is bounded by about N x (few eps) ~ 1e-12; it typically grows only
like sqrt(N) eps. The star tracker's differences do not accumulate (each sample is a few
products on the same random draws, drawn in the same order), so 1e-12 there is ~1e4 eps.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.geometry import boresight_frame, sensitive_axes
from aist_selfdiag.common.orbit import CircularOrbit
from aist_selfdiag.plant.disturbances import SOLAR_PRESSURE_N_M2, DisturbanceParams, Disturbances
from aist_selfdiag.plant.dynamics import DisturbanceFn, SpacecraftDynamics, SpacecraftParams
from aist_selfdiag.plant.environment import EnvironmentTable
from aist_selfdiag.plant.fog import FogModel, FogParams, datasheet_defaults, measurement_matrix
from aist_selfdiag.plant.star_tracker import (
    StarTrackerModel,
    StarTrackerParams,
    exposure_attitude,
    rate_and_exposure,
)
from aist_selfdiag.plant.wheels import COULOMB_SMOOTHING_NMS, WheelModel, WheelParams

# --- reference: verbatim copies from main at 2860211 --------------------------------------
# common/orbit.py

def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: skew(a) @ b = a x b (cheaper than np.cross for one 3-vector)."""
    x, y, z = v.tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def gravity_gradient_torque(
    inertia: np.ndarray, r_body_unit: np.ndarray, mean_motion: float
) -> np.ndarray:
    """Gravity-gradient torque 3 n^2 (r x J r), N m; r is the unit position in the body frame.

    On a circular orbit mu / r^3 = n^2, so the mean motion n (rad/s) sets the magnitude.
    """
    r = np.asarray(r_body_unit, dtype=float)
    return (3.0 * mean_motion**2) * (skew(r) @ (inertia @ r))


def body_from_eci_matrix(q: np.ndarray) -> np.ndarray:
    """R(q)^T (3, 3) for a quaternion (x, y, z, w), scaled by 1/|q|^2 so RK4 stage values
    need no normalising: the rotation-matrix formula, cheaper than a Rotation object."""
    x, y, z, w = q.tolist()
    s = 2.0 / (x * x + y * y + z * z + w * w)
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz, wx, wy, wz = s * x * y, s * x * z, s * y * z, s * w * x, s * w * y, s * w * z
    return np.array(
        [
            [1.0 - yy - zz, xy + wz, xz - wy],
            [xy - wz, 1.0 - xx - zz, yz + wx],
            [xz + wy, yz - wx, 1.0 - xx - yy],
        ]
    )


def body_from_eci(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)^T v: an ECI vector in the body frame of the attitude q (x, y, z, w)."""
    return body_from_eci_matrix(q) @ v


# plant/dynamics.py

def _omega_matrix(w: np.ndarray) -> np.ndarray:
    """Omega(w) with dq/dt = 0.5 Omega(w) q = 0.5 q (x) (w, 0), q scalar-last, w in body."""
    x, y, z = w.tolist()
    return np.array([[0.0, z, -y, x], [-z, 0.0, x, y], [y, -x, 0.0, z], [-x, -y, -z, 0.0]])


class OldSpacecraftDynamics:
    """Euler's equations with wheels, quaternion kinematics, fixed-step RK4.

    Body equation: J w' = -w x (J w + A h) - A tau_w + M_ext, wheel momenta h' = tau_w
    (tau_w is the torque applied TO the wheels, so the body feels -A tau_w). M_ext is the
    gravity gradient (every RK4 stage), the constant disturbance of the params and the
    optional ``disturbance`` function (held over each step). With ``wheels``
    (plant.wheels.WheelModel) the limited command is applied with the wheels' scale error
    and friction.
    """

    def __init__(
        self,
        params: SpacecraftParams,
        q0: np.ndarray,
        omega0: np.ndarray,
        h0: np.ndarray | None = None,
        t0: float = 0.0,
        substeps: int = 1,
        wheels=None,
        disturbance: DisturbanceFn | None = None,
    ) -> None:
        self.params = params
        self.wheels = wheels
        self.disturbance_fn = disturbance
        self.inertia = np.asarray(params.inertia, dtype=float)
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.wheel_axes = np.asarray(params.wheel_axes, dtype=float).reshape(3, -1)
        self.n_wheels = self.wheel_axes.shape[1]
        self.orbit = CircularOrbit(
            params.orbit_altitude_m,
            params.orbit_inclination_rad,
            params.orbit_raan_rad,
            params.orbit_arg_lat0_rad,
        )
        self._disturbance = np.asarray(params.disturbance_torque_body, dtype=float)
        self.substeps = int(substeps)
        if self.substeps < 1:
            raise ValueError("substeps must be >= 1")
        q = np.asarray(q0, dtype=float)
        self.t = float(t0)
        self.q = q / np.linalg.norm(q)
        self.omega = np.asarray(omega0, dtype=float).copy()
        self.h = np.zeros(self.n_wheels) if h0 is None else np.asarray(h0, dtype=float).copy()
        self.applied_wheel_torque = np.zeros(self.n_wheels)
        self._held = self._disturbance  # the disturbance held over the current step

    def external_torque_body(self, t: float, q: np.ndarray) -> np.ndarray:
        """Gravity gradient plus the held disturbance torque at time t (s), body frame, N m."""
        if not self.params.gravity_gradient:
            return self._held
        r = body_from_eci(q, self.orbit.unit_position_eci(t))
        return gravity_gradient_torque(self.inertia, r, self.orbit.mean_motion) + self._held

    def limit_wheel_torque(self, wheel_torque_cmd: np.ndarray, dt: float) -> np.ndarray:
        """Clip to the torque limit, then so that no |h_i| ends the step past the momentum limit.

        h' = tau is constant over the step, so bounding tau by (+-L - h)/dt keeps |h| <= L
        exactly; a wheel already at the limit gets zero torque in the saturating direction.
        With wheels, the applied torque (scale error, friction) is bounded the same way.
        """
        p = self.params
        tau = np.clip(
            np.asarray(wheel_torque_cmd, dtype=float), -p.wheel_torque_limit, p.wheel_torque_limit
        )
        if self.wheels is not None:
            tau = self.wheels.applied_torque(tau, self.h)
        lim = p.wheel_momentum_limit
        hi = np.maximum((lim - self.h) / dt, 0.0)
        lo = np.minimum((-lim - self.h) / dt, 0.0)
        return np.clip(tau, lo, hi)

    def _deriv(
        self, t: float, x: np.ndarray, body_wheel: np.ndarray, wheel_torque_body: np.ndarray
    ) -> np.ndarray:
        """d/dt of x = (q, w); body_wheel = A h (N m s), wheel_torque_body = A tau_w (N m)."""
        q, w = x[:4], x[4:]
        h_total = self.inertia @ w + body_wheel
        torque = self.external_torque_body(t, q) - skew(w) @ h_total - wheel_torque_body
        return np.concatenate((0.5 * (_omega_matrix(w) @ q), self.inertia_inv @ torque))

    def step(self, dt: float, wheel_torque_cmd: np.ndarray) -> np.ndarray:
        """Advance by dt (s) holding the limited wheel torque; return the mean body rate, rad/s.

        The mean rate (integral of omega dt) / dt is integrated by the same RK4 as the state:
        it is what an integrating gyro measures over the step.
        """
        tau = self.limit_wheel_torque(wheel_torque_cmd, dt)
        self.applied_wheel_torque = tau
        self._held = self._disturbance
        if self.disturbance_fn is not None:
            self._held = self._disturbance + self.disturbance_fn(self.t, self.q)
        a_tau = self.wheel_axes @ tau
        a_h = self.wheel_axes @ self.h
        ds = dt / self.substeps
        half = 0.5 * ds
        t = self.t
        x = np.concatenate((self.q, self.omega))
        angle = np.zeros(3)
        for _ in range(self.substeps):
            # Wheel momentum is linear in time (h' = tau constant): exact at every stage.
            a_h_mid = a_h + half * a_tau
            a_h_end = a_h + ds * a_tau
            k1 = self._deriv(t, x, a_h, a_tau)
            x2 = x + half * k1
            k2 = self._deriv(t + half, x2, a_h_mid, a_tau)
            x3 = x + half * k2
            k3 = self._deriv(t + half, x3, a_h_mid, a_tau)
            x4 = x + ds * k3
            k4 = self._deriv(t + ds, x4, a_h_end, a_tau)
            angle += (ds / 6.0) * (x[4:] + 2.0 * (x2[4:] + x3[4:]) + x4[4:])
            x = x + (ds / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
            x[:4] /= math.sqrt(x[:4] @ x[:4])
            t += ds
            a_h = a_h_end
        self.t += dt
        self.q, self.omega = x[:4].copy(), x[4:].copy()
        self.h = self.h + tau * dt
        return angle / dt

    def angular_momentum_eci(self) -> np.ndarray:
        """Total angular momentum R(q) (J w + A h) in ECI, N m s."""
        h_body = self.inertia @ self.omega + self.wheel_axes @ self.h
        return Rotation.from_quat(self.q).apply(h_body)

    def kinetic_energy(self) -> float:
        """Rotational kinetic energy of the body 0.5 w^T J w, J; the wheels' own inertia is
        neglected (their momentum h enters the dynamics, not this energy)."""
        return 0.5 * float(self.omega @ self.inertia @ self.omega)


# plant/wheels.py

class OldWheelModel:
    """Applied torque and reported momentum of the wheels."""

    def __init__(self, params: WheelParams, rng: np.random.Generator | None = None) -> None:
        self.params = params
        self.rng = rng
        self._scale = 1.0 + np.asarray(params.torque_scale_error, dtype=float)
        self._c = np.asarray(params.friction_coulomb_nm, dtype=float)
        self._v = np.asarray(params.friction_viscous_nm_per_nms, dtype=float)
        self._friction = bool(np.any(self._c) or np.any(self._v))

    def applied_torque(self, torque_cmd: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Torque (N,) actually applied to the wheels for a command, at wheel momentum h."""
        tau = self._scale * np.asarray(torque_cmd, dtype=float)
        if self._friction:
            tau = tau - (self._c * np.tanh(h / COULOMB_SMOOTHING_NMS) + self._v * h)
        return tau


# plant/disturbances.py

class OldDisturbances:
    """torque_body(t, q): the sum of the three torques (3,), N m, body frame."""

    def __init__(self, params: DisturbanceParams, table: EnvironmentTable) -> None:
        self.params = params
        self.table = table
        self._m = np.asarray(params.residual_dipole_am2, dtype=float)
        self._c = np.asarray(params.cp_offset_m, dtype=float)
        self._kd = 0.5 * params.drag_coefficient * params.drag_area_m2
        self._ks = SOLAR_PRESSURE_N_M2 * (1.0 + params.srp_reflectivity) * params.srp_area_m2
        # One row per tabulated time: B (3), rho, v_air (3), sun (3), lit; interpolated at once.
        self._rows = np.column_stack([table.b_eci_t, table.density_kg_m3, table.v_air_eci_m_s,
                                      table.sun_eci, table.lit])
        self._t0 = float(table.t_s[0])
        self._step = float(table.t_s[1] - table.t_s[0])
        self._last = len(table.t_s) - 2

    def _environment_body(self, t: float, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """(B, v_air, sun) in the body frame and (rho, lit) at t, q."""
        x = (t - self._t0) / self._step
        k = min(max(int(x), 0), self._last)
        f = x - k
        row = self._rows[k] + f * (self._rows[k + 1] - self._rows[k])
        rt = body_from_eci_matrix(q)
        vecs = rt @ row[[0, 1, 2, 4, 5, 6, 7, 8, 9]].reshape(3, 3).T
        return vecs[:, 0], vecs[:, 1], vecs[:, 2], float(row[3]), float(row[10])

    def components(self, t: float, q: np.ndarray) -> dict[str, np.ndarray]:
        """Each torque (3,), N m, body frame, at time t (s) and attitude q."""
        b_body, v_body, s_body, rho, lit = self._environment_body(t, q)
        f_drag = (self._kd * rho * float(np.linalg.norm(v_body))) * v_body
        f_srp = (-self._ks * lit) * s_body
        return {'magnetic': np.cross(self._m, b_body), 'drag': np.cross(self._c, f_drag),
                'solar_pressure': np.cross(self._c, f_srp)}

    def torque_body(self, t: float, q: np.ndarray) -> np.ndarray:
        """The total disturbance torque (3,), N m, body frame."""
        b, v, s, rho, lit = self._environment_body(t, q)
        f = (self._kd * rho * math.sqrt(float(v @ v))) * v - (self._ks * lit) * s
        m, c = self._m, self._c
        return np.array([m[1] * b[2] - m[2] * b[1] + c[1] * f[2] - c[2] * f[1],
                         m[2] * b[0] - m[0] * b[2] + c[2] * f[0] - c[0] * f[2],
                         m[0] * b[1] - m[1] * b[0] + c[0] * f[1] - c[1] * f[0]])


# plant/star_tracker.py

class OldStarTrackerModel:
    """Measured attitude q_true (x) dq, dq = exp(noise rotation vector in the body frame)."""

    def __init__(self, params: StarTrackerParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        sig = np.array([params.sigma_cross_rad, params.sigma_cross_rad, params.sigma_about_rad])
        # Maps 3 standard normals to the body-frame noise rotation vector (rad).
        self._noise_map = boresight_frame(params.boresight_body).T * sig

    def measure(self, q_true: np.ndarray, omega_body: np.ndarray) -> np.ndarray | None:
        """Measured quaternion (x, y, z, w), w >= 0; None when |omega| > max rate (rad/s).

        Three normals are drawn on every call, also when returning None, so the random
        stream does not depend on the motion.
        """
        z = self.rng.standard_normal(3)
        rate = float(np.linalg.norm(omega_body))
        if rate > self.params.max_rate_rad_s:
            return None
        w_c = self.params.noise_rate_scale_rad_s
        grow = math.sqrt(1.0 + (rate / w_c) ** 2) if w_c > 0.0 else 1.0
        dq = Rotation.from_rotvec(self._noise_map @ z * grow)
        return (Rotation.from_quat(q_true) * dq).as_quat(canonical=True)


def old_exposure_attitude(q_prev: np.ndarray | None, q_now: np.ndarray, period_s: float,
                      latency_s: float) -> np.ndarray:
    """The attitude (x, y, z, w) latency_s before q_now, interpolated along the rotation from
    q_prev (period_s before q_now) to q_now; q_now itself without an earlier attitude."""
    if q_prev is None or latency_s <= 0.0:
        return np.asarray(q_now, dtype=float)
    r_prev = Rotation.from_quat(q_prev)
    step = (r_prev.inv() * Rotation.from_quat(q_now)).as_rotvec()
    return (r_prev * Rotation.from_rotvec(step * (1.0 - latency_s / period_s))).as_quat()


# plant/fog.py

class OldFogModel:
    """Sampled FOG triad; each call draws 6 normals (3 bias drive, 3 white noise) in order.

    The Gauss-Markov bias starts from its stationary distribution (3 normals drawn at
    construction) and is propagated exactly as an AR(1) process per sample. white_noise
    holds the last sample's white-noise part (rad/s), which a noise-increase fault scales.
    """

    def __init__(self, params: FogParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self.matrix = measurement_matrix(params)
        self._axes = sensitive_axes(params.nominal_axes, params.misalignment_rad)
        self._asym = np.asarray(params.asymmetric_scale_factor, dtype=float) * np.ones(3)
        self._asym_on = bool(np.any(self._asym))
        self._bias_const = np.asarray(params.bias_rad_s, dtype=float).copy()
        self._sigma_gm = np.asarray(params.bias_instability_rad_s, dtype=float) * np.ones(3)
        self._tau = float(params.bias_correlation_time_s)
        self._arw = np.asarray(params.arw_rad_rt_s, dtype=float) * np.ones(3)
        z0 = rng.standard_normal(3)
        self._gm_on = self._tau > 0.0 and bool(np.any(self._sigma_gm > 0.0))
        self._bias_gm = self._sigma_gm * z0 if self._gm_on else np.zeros(3)
        self.white_noise = np.zeros(3)

    @property
    def bias_now(self) -> np.ndarray:
        """Current total bias b_i(t) (constant + Gauss-Markov), rad/s."""
        return self._bias_const + self._bias_gm

    def sample(self, mean_omega_body: np.ndarray, dt: float) -> np.ndarray:
        """Readings (3,) in rad/s for the body mean rate over the last dt seconds."""
        z = self.rng.standard_normal(6)
        if self._gm_on:
            phi = math.exp(-dt / self._tau)
            drive = self._sigma_gm * math.sqrt(1.0 - phi * phi)
            self._bias_gm = phi * self._bias_gm + drive * z[:3]
        noise = self._arw * z[3:] / math.sqrt(dt)
        self.white_noise = noise
        y = self.matrix @ mean_omega_body + self._bias_const + self._bias_gm + noise
        if self._asym_on:
            y = y + self._asym * np.abs(self._axes @ mean_omega_body)
        return y


# nodes/star_tracker.py, StarTrackerNode.on_attitude: the rate from the last two attitudes
def old_node_rate(prev: np.ndarray | None, q_true: np.ndarray, period_s: float) -> np.ndarray:
    if prev is None:
        omega = np.zeros(3)
    else:
        omega = (Rotation.from_quat(prev).inv() * Rotation.from_quat(q_true)).as_rotvec()
        omega /= period_s
    return omega


# --- the checks ---------------------------------------------------------------------------
FULL_J = np.array([[420.0, -5.0, 3.0], [-5.0, 470.0, -4.0], [3.0, -4.0, 330.0]])
SKEWED_AXES = np.array([[1.0, 0.0, 0.0, 0.57735], [0.0, 1.0, 0.0, 0.57735],
                        [0.0, 0.0, 1.0, 0.57735]])  # 3 x 4: a fourth wheel on the diagonal
TOL = 1e-12  # relative; see the module doc


def environment_table(seed: int, n: int = 40, step_s: float = 10.0) -> EnvironmentTable:
    """A synthetic environment table of orbit-like magnitudes (B ~ 3e-5 T, rho ~ 1e-12
    kg/m^3, |v_air| ~ 7.6 km/s, a unit sun vector, lit switching between 0 and 1)."""
    rng = np.random.default_rng(seed)
    sun = rng.standard_normal((n, 3))
    return EnvironmentTable(
        t_s=np.arange(n) * step_s, b_eci_t=3e-5 * rng.standard_normal((n, 3)),
        density_kg_m3=1e-12 * rng.uniform(0.5, 2.0, n),
        v_air_eci_m_s=7.6e3 * rng.standard_normal((n, 3)) / math.sqrt(3.0),
        sun_eci=sun / np.linalg.norm(sun, axis=1, keepdims=True),
        lit=(np.arange(n) % 7 < 4).astype(float))


DIST = DisturbanceParams(residual_dipole_am2=np.array([0.3, -0.2, 0.5]),
                         cp_offset_m=np.array([0.05, -0.1, 0.08]))
WHEELS = WheelParams(torque_scale_error=np.array([0.01, -0.02, 0.015]),
                     friction_coulomb_nm=np.array([2e-3, 1e-3, 3e-3]),
                     friction_viscous_nm_per_nms=np.array([1e-4, 2e-4, 5e-5]))


def command(t: float, n: int) -> np.ndarray:
    """Wheel torque commands (n,), N m: slow sinusoids plus pulses beyond the 0.2 N m
    limit, so the torque limit clips and the wheels run into their momentum limit."""
    k = np.arange(n)
    base = 0.12 * np.sin(2.0 * math.pi * t / (40.0 + 7.0 * k) + k)
    pulse = 0.35 * np.sign(math.sin(2.0 * math.pi * t / 90.0)) * (k % 2 * 2 - 1)
    return base + (pulse if (t % 90.0) < 20.0 else 0.0)


CASES = {
    # gravity gradient, an attitude-dependent disturbance, wheels with scale error and
    # friction, 3 substeps, a momentum limit hit within seconds
    'gravity_disturbance_wheels_substeps': dict(
        params=SpacecraftParams(inertia=FULL_J, wheel_momentum_limit=1.5,
                                orbit_raan_rad=0.4, orbit_arg_lat0_rad=1.1,
                                disturbance_torque_body=np.array([1e-5, -2e-5, 3e-5])),
        omega0=np.radians([0.5, -0.3, 0.8]), h0=[1.0, -1.2, 0.4], substeps=3,
        wheels=WHEELS, disturbance=True),
    # a fast tumble about the major axis, no gravity gradient, four skewed wheels
    'tumble_four_wheels': dict(
        params=SpacecraftParams(inertia=FULL_J, wheel_axes=SKEWED_AXES, gravity_gradient=False,
                                wheel_momentum_limit=2.0),
        omega0=np.radians([0.2, 0.1, 4.0]), h0=[0.0, 0.5, -0.5, 1.0], substeps=1,
        wheels=None, disturbance=False),
    # the default spacecraft with gravity gradient only, 2 substeps
    'default_gravity': dict(
        params=SpacecraftParams(), omega0=np.radians([0.05, -0.04, 0.03]), h0=None,
        substeps=2, wheels=None, disturbance=False),
}


def make_pair(case: dict) -> tuple[OldSpacecraftDynamics, SpacecraftDynamics]:
    q0 = Rotation.from_rotvec([0.3, -0.7, 1.2]).as_quat()
    table = environment_table(3)
    out = []
    for dyn_cls, wheel_cls, dist_cls in ((OldSpacecraftDynamics, OldWheelModel, OldDisturbances),
                                         (SpacecraftDynamics, WheelModel, Disturbances)):
        wheels = None if case['wheels'] is None else wheel_cls(case['wheels'])
        dist: DisturbanceFn | None = (dist_cls(DIST, table).torque_body
                                      if case['disturbance'] else None)
        out.append(dyn_cls(case['params'], q0, case['omega0'], h0=case['h0'],
                           substeps=case['substeps'], wheels=wheels, disturbance=dist))
    return out[0], out[1]


@pytest.mark.parametrize('name', sorted(CASES))
def test_dynamics_step_matches_the_reference(name):
    case = CASES[name]
    old, new = make_pair(case)
    n_w = old.n_wheels
    dt, steps = 0.1, 2000
    omega_scale = h_scale = 0.0
    worst = dict(q=0.0, omega=0.0, h=0.0, rate=0.0, tau=0.0)
    saturated = clipped = 0
    for k in range(steps):
        cmd = command(k * dt, n_w)
        r_old, r_new = old.step(dt, cmd), new.step(dt, cmd)
        omega_scale = max(omega_scale, float(np.abs(old.omega).max()))
        h_scale = max(h_scale, float(np.abs(old.h).max()))
        worst['q'] = max(worst['q'], float(np.abs(new.q - old.q).max()))
        worst['omega'] = max(worst['omega'], float(np.abs(new.omega - old.omega).max()))
        worst['rate'] = max(worst['rate'], float(np.abs(r_new - r_old).max()))
        worst['h'] = max(worst['h'], float(np.abs(new.h - old.h).max()))
        worst['tau'] = max(worst['tau'], float(np.abs(new.applied_wheel_torque
                                                      - old.applied_wheel_torque).max()))
        saturated += int(np.any(np.abs(old.h) >= case['params'].wheel_momentum_limit - 1e-9))
        clipped += int(np.any(np.abs(cmd) > case['params'].wheel_torque_limit))
        assert isinstance(new.q, np.ndarray) and new.q.shape == (4,)
        assert r_new.shape == (3,) and new.h.shape == (n_w,)
    # The run exercised what it is meant to: slews against the torque limit and wheels
    # at their momentum limit.
    assert clipped > 100 and saturated > 10
    assert new.t == old.t
    # q is unit: an absolute difference is relative; omega, rate and h relative to their
    # largest magnitude over the run.
    assert worst['q'] < TOL
    assert worst['omega'] < TOL * omega_scale
    assert worst['rate'] < TOL * omega_scale
    assert worst['h'] < TOL * h_scale
    assert worst['tau'] < TOL * case['params'].wheel_torque_limit


def test_disturbance_torque_matches_the_reference():
    table = environment_table(8)
    old, new = OldDisturbances(DIST, table), Disturbances(DIST, table)
    rng = np.random.default_rng(9)
    for t in np.concatenate([rng.uniform(-20.0, 420.0, 500), [0.0, 10.0, 390.0]]):
        q = Rotation.random(random_state=rng).as_quat() * rng.uniform(0.99, 1.01)
        want = old.torque_body(float(t), q)
        # the scale of the sum's terms (the result may cancel below it)
        scale = sum(float(np.linalg.norm(v)) for v in old.components(float(t), q).values())
        got = new.torque_body(float(t), q)
        assert isinstance(got, np.ndarray) and got.shape == (3,)
        assert np.abs(got - want).max() < TOL * scale


def test_wheel_torque_floats_match_the_reference():
    old, new = OldWheelModel(WHEELS), WheelModel(WHEELS)
    rng = np.random.default_rng(2)
    for _ in range(500):
        cmd = rng.uniform(-0.3, 0.3, 3)
        h = rng.uniform(-0.05, 0.05, 3) * rng.choice([1e-2, 1.0, 100.0])
        want = old.applied_torque(cmd, h)
        assert np.abs(np.array(new.applied_torque_floats(cmd.tolist(), h.tolist()))
                      - want).max() < TOL * 0.3
        assert np.array_equal(new.applied_torque(cmd, h), want)  # the numpy path unchanged
    assert COULOMB_SMOOTHING_NMS > 0.0


def attitudes(n: int, period_s: float) -> np.ndarray:
    """True attitudes (n, 4) at the tracker's rate over a slew whose rate ramps from 0 to
    3 deg/s (above the 2 deg/s limit) and back, about a drifting axis."""
    t = np.arange(n) * period_s
    rate = np.radians(3.0) * np.sin(math.pi * t / t[-1]) ** 2
    axis = np.column_stack([np.cos(0.01 * t), np.sin(0.01 * t), 0.5 + 0.0 * t])
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    out = [Rotation.from_rotvec([0.4, -1.1, 2.5])]
    for k in range(1, n):
        out.append(out[-1] * Rotation.from_rotvec(axis[k] * rate[k] * period_s))
    q = Rotation.concatenate(out).as_quat()
    return q * np.where(np.arange(n) % 3 == 0, -1.0, 1.0)[:, None]  # both signs occur


@pytest.mark.parametrize('latency_s', [0.0, 0.04])
def test_star_tracker_samples_match_the_reference(latency_s):
    params = StarTrackerParams(boresight_body=np.array([0.3, -0.4, 0.8]),
                               noise_rate_scale_rad_s=math.radians(1.0), latency_s=latency_s)
    period = 1.0 / params.rate_hz
    old = OldStarTrackerModel(params, np.random.default_rng(31))
    new = StarTrackerModel(params, np.random.default_rng(31))
    q_true = attitudes(3000, period)
    prev = None
    missing = 0
    for q in q_true:
        # the old node: numpy attitudes; the new node: float tuples from the message
        omega_old = old_node_rate(prev, q, period)
        q_exp_old = old_exposure_attitude(prev, q, period, latency_s)
        want = old.measure(q_exp_old, omega_old)
        omega_new, q_exp_new = rate_and_exposure(None if prev is None else tuple(prev),
                                                 tuple(q), period, latency_s)
        got = new.measure(q_exp_new, omega_new)
        assert np.abs(np.array(omega_new) - omega_old).max() < TOL * params.max_rate_rad_s
        if want is None:
            assert got is None
            missing += 1
        else:
            assert got is not None and got[3] >= 0.0
            assert np.abs(got - want).max() < TOL
        prev = q
    assert 100 < missing < len(q_true) - 100  # both sides of the rate limit were visited


def test_exposure_attitude_matches_the_reference():
    rng = np.random.default_rng(12)
    for _ in range(300):
        q_prev = Rotation.random(random_state=rng).as_quat() * rng.choice([-1.0, 1.0])
        q_now = (Rotation.from_quat(q_prev) * Rotation.from_rotvec(
            rng.normal(0.0, 0.01, 3))).as_quat() * rng.choice([-1.0, 1.0])
        want = old_exposure_attitude(q_prev, q_now, 0.2, 0.04)
        got = exposure_attitude(q_prev, q_now, 0.2, 0.04)
        # the same rotation; the sign of a quaternion is free
        assert min(np.abs(got - want).max(), np.abs(got + want).max()) < TOL
    np.testing.assert_array_equal(exposure_attitude(None, q_now, 0.2, 0.04), q_now)
    np.testing.assert_array_equal(exposure_attitude(q_prev, q_now, 0.2, 0.0), q_now)


@pytest.mark.parametrize('gauss_markov', [True, False])
def test_fog_samples_match_the_reference(gauss_markov):
    p = dataclasses.replace(datasheet_defaults(),
                            asymmetric_scale_factor=np.array([5e-5, -4e-5, 6e-5]),
                            bias_correlation_time_s=3600.0 if gauss_markov else 0.0)
    old, new = OldFogModel(p, np.random.default_rng(17)), FogModel(p, np.random.default_rng(17))
    rng = np.random.default_rng(18)
    for k in range(3000):
        w = rng.normal(0.0, 0.02, 3)  # rad/s, both senses on every axis
        dt = 0.1 if k < 2000 else 0.05  # the interval may change
        want = old.sample(w, dt)
        got = new.sample(tuple(w.tolist()), dt)
        scale = float(np.abs(w).max()) + float(np.abs(old.bias_now).max())
        assert np.abs(got - want).max() < TOL * scale
        assert np.abs(new.bias_now - old.bias_now).max() < TOL * scale
        assert np.abs(new.white_noise - old.white_noise).max() < TOL * scale


def test_dynamics_step_takes_one_torque_per_wheel_or_one_for_all():
    old, new = make_pair(CASES['tumble_four_wheels'])
    want = old.step(0.1, 0.05)  # numpy broadcasts one torque to every wheel
    assert np.abs(new.step(0.1, 0.05) - want).max() < TOL * np.abs(want).max()
    np.testing.assert_array_equal(new.h, old.h)
    with pytest.raises(ValueError):
        new.step(0.1, np.zeros(3))  # four wheels


def test_environment_table_key_names_every_input():
    """Runs share a cached environment table only when everything it is built from is the
    same: each input, and the duration, changes the key; other parameters do not."""
    from aist_selfdiag.plant.dispersions import draw_truth
    from aist_selfdiag.plant.environment import table_key
    from aist_selfdiag.runtime.config import load_params

    p = load_params(None)
    every = {**p, **draw_truth(p, 'realistic')}
    key = table_key(every, 1560.0)
    assert key == table_key(dict(every), 1560.0)
    assert table_key(every, 1560.1) != key
    # what environment.main passes to tabulate: the orbit, the epoch, the step, the indices
    for name in ('orbit.altitude_m', 'orbit.inclination_deg', 'orbit.raan_deg',
                 'orbit.arg_latitude0_deg', 'orbit.epoch_utc', 'truth.environment.table_step_s',
                 'truth.environment.f107_sfu', 'truth.environment.ap'):
        other = dict(every)
        other[name] = f"{other[name]}0" if isinstance(other[name], str) else other[name] + 1
        assert table_key(other, 1560.0) != key, name
    assert table_key({**every, 'sim.seed': 99, 'truth.fog.bias_rad_s': [0, 0, 0]},
                     1560.0) == key
