"""Rigid-body attitude dynamics of the spacecraft with reaction wheels on a circular orbit.

Conventions: q = (x, y, z, w) is the orientation of the body in ECI (v_eci = R(q) v_body);
omega is the body angular velocity in the body frame, rad/s; SI units throughout.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.nominal import default_inertia
from aist_selfdiag.common.orbit import CircularOrbit, body_from_eci, gravity_gradient_torque, skew


@dataclass(frozen=True)
class SpacecraftParams:
    """Mass properties, wheels, orbit and disturbances (SI units, angles in rad)."""

    inertia: np.ndarray = field(default_factory=default_inertia)  # kg m^2, body frame
    wheel_axes: np.ndarray = field(default_factory=lambda: np.eye(3))  # 3xN, body columns
    wheel_torque_limit: float = 0.2  # N m, per wheel (J_yy x 0.02 deg/s^2 = 0.164 N m)
    wheel_momentum_limit: float = 12.0  # N m s, per wheel
    orbit_altitude_m: float = 490e3
    orbit_inclination_rad: float = math.radians(97.3)
    orbit_raan_rad: float = 0.0
    orbit_arg_lat0_rad: float = 0.0  # argument of latitude at t = 0
    gravity_gradient: bool = True
    disturbance_torque_body: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N m


# A torque that varies on the orbit's time scale, evaluated once per step at its start:
# disturbance(t s, q (x, y, z, w)) -> (3,) N m, body frame.
DisturbanceFn = Callable[[float, np.ndarray], np.ndarray]


def _omega_matrix(w: np.ndarray) -> np.ndarray:
    """Omega(w) with dq/dt = 0.5 Omega(w) q = 0.5 q (x) (w, 0), q scalar-last, w in body."""
    x, y, z = w.tolist()
    return np.array([[0.0, z, -y, x], [-z, 0.0, x, y], [y, -x, 0.0, z], [-x, -y, -z, 0.0]])


class SpacecraftDynamics:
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
