"""Rigid-body attitude dynamics of the spacecraft with reaction wheels on a circular orbit.

Conventions: q = (x, y, z, w) is the orientation of the body in ECI (v_eci = R(q) v_body);
omega is the body angular velocity in the body frame, rad/s; SI units throughout.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.nominal import default_inertia
from aist_selfdiag.common.orbit import CircularOrbit, body_from_eci, gravity_gradient_torque
from aist_selfdiag.common.quaternion import qrotate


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

    step evaluates the derivatives on plain floats (_rates); external_torque_body and
    limit_wheel_torque give the same torques with numpy, for checks and tools (step does
    not call them, so overriding them does not change the motion).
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
        # Floats for the RK4 stages (_rates): J and J^-1 row-major, the wheel axes per wheel,
        # the orbit's plane and the gravity-gradient gain 3 n^2.
        self._j = tuple(self.inertia.ravel().tolist())
        self._j_inv = tuple(self.inertia_inv.ravel().tolist())
        self._axes = [tuple(a) for a in self.wheel_axes.T.tolist()]
        self._gg = bool(params.gravity_gradient)
        self._n = self.orbit.mean_motion
        self._gg_gain = 3.0 * self._n**2
        self._arg_lat0 = self.orbit.arg_lat0
        self._plane = self.orbit.plane_axes()
        self._held_floats = self._wheel_floats = (0.0, 0.0, 0.0)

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

    def _rates(
        self, t: float, qx: float, qy: float, qz: float, qw: float, wx: float, wy: float,
        wz: float, bx: float, by: float, bz: float,
    ) -> tuple[float, ...]:
        """d/dt of (q, w) as 7 floats; (bx, by, bz) = A h (N m s) at this stage.

        Plain floats (the body's 3x3 products written out): the operations of
        0.5 Omega(w) q and J^-1 (M_ext - w x (J w + A h) - A tau_w), without the cost of
        small numpy arrays. The held torque (M_ext without the gravity gradient) and A tau_w
        are those of the current step (self._held_floats, self._wheel_floats).
        """
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self._j
        mx, my, mz = self._held_floats  # held disturbance, N m
        if self._gg:
            # Gravity gradient 3 n^2 r x J r, r = R(q)^T r_eci (scaled by 1/|q|^2, as
            # common.orbit.body_from_eci_matrix), r_eci from the orbit at t.
            u = self._arg_lat0 + self._n * t
            c, s = math.cos(u), math.sin(u)
            p0, p1, p2, o0, o1, o2 = self._plane
            ex, ey, ez = c * p0 + s * o0, c * p1 + s * o1, c * p2 + s * o2
            k = 2.0 / (qx * qx + qy * qy + qz * qz + qw * qw)
            xx, yy, zz = k * qx * qx, k * qy * qy, k * qz * qz
            xy, xz, yz = k * qx * qy, k * qx * qz, k * qy * qz
            sx, sy, sz = k * qw * qx, k * qw * qy, k * qw * qz
            rx = (1.0 - yy - zz) * ex + (xy + sz) * ey + (xz - sy) * ez
            ry = (xy - sz) * ex + (1.0 - xx - zz) * ey + (yz + sx) * ez
            rz = (xz + sy) * ex + (yz - sx) * ey + (1.0 - xx - yy) * ez
            jx = j00 * rx + j01 * ry + j02 * rz
            jy = j10 * rx + j11 * ry + j12 * rz
            jz = j20 * rx + j21 * ry + j22 * rz
            g = self._gg_gain
            mx = g * (ry * jz - rz * jy) + mx
            my = g * (rz * jx - rx * jz) + my
            mz = g * (rx * jy - ry * jx) + mz
        hx = j00 * wx + j01 * wy + j02 * wz + bx
        hy = j10 * wx + j11 * wy + j12 * wz + by
        hz = j20 * wx + j21 * wy + j22 * wz + bz
        ux, uy, uz = self._wheel_floats  # A tau_w, N m
        tx = mx - (wy * hz - wz * hy) - ux
        ty = my - (wz * hx - wx * hz) - uy
        tz = mz - (wx * hy - wy * hx) - uz
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = self._j_inv
        return (0.5 * (wz * qy - wy * qz + wx * qw),
                0.5 * (wx * qz - wz * qx + wy * qw),
                0.5 * (wy * qx - wx * qy + wz * qw),
                0.5 * (-wx * qx - wy * qy - wz * qz),
                i00 * tx + i01 * ty + i02 * tz,
                i10 * tx + i11 * ty + i12 * tz,
                i20 * tx + i21 * ty + i22 * tz)

    def _limit_floats(self, cmd: list[float], h: list[float], dt: float) -> list[float]:
        """limit_wheel_torque on floats: the same clips (np.clip(x, lo, hi) is
        min(max(x, lo), hi)), in the same order, written as comparisons."""
        p = self.params
        lim_t, lim = p.wheel_torque_limit, p.wheel_momentum_limit
        tau = [-lim_t if c < -lim_t else (lim_t if c > lim_t else c) for c in cmd]
        if self.wheels is not None:
            tau = self.wheels.applied_torque_floats(tau, h)
        out = []
        for ti, hi in zip(tau, h):
            top, bottom = (lim - hi) / dt, (-lim - hi) / dt
            top, bottom = (top if top > 0.0 else 0.0), (bottom if bottom < 0.0 else 0.0)
            out.append(bottom if ti < bottom else (top if ti > top else ti))
        return out

    def _body(self, v: list[float]) -> tuple[float, float, float]:
        """A v (3,) for wheel values v (N,): the wheel axes' columns summed, floats."""
        x = y = z = 0.0
        for (ax, ay, az), vi in zip(self._axes, v):
            x, y, z = x + ax * vi, y + ay * vi, z + az * vi
        return x, y, z

    def step(self, dt: float, wheel_torque_cmd: np.ndarray) -> np.ndarray:
        """Advance by dt (s) holding the limited wheel torque; return the mean body rate, rad/s.

        The mean rate (integral of omega dt) / dt is integrated by the same RK4 as the state:
        it is what an integrating gyro measures over the step. The RK4 stages run on plain
        floats (_rates); the state attributes stay numpy arrays.
        """
        cmd = np.asarray(wheel_torque_cmd, dtype=float).reshape(-1).tolist()
        if len(cmd) != self.n_wheels:
            if len(cmd) != 1:
                raise ValueError(f'{len(cmd)} wheel torques for {self.n_wheels} wheels')
            cmd = cmd * self.n_wheels  # one value for every wheel, as numpy broadcasts it
        h = self.h.tolist()
        tau = self._limit_floats(cmd, h, dt)
        self.applied_wheel_torque = np.array(tau)
        self._held = self._disturbance
        if self.disturbance_fn is not None:
            self._held = self._disturbance + self.disturbance_fn(self.t, self.q)
        dx, dy, dz = self._held.tolist()
        ux, uy, uz = self._body(tau)  # A tau_w
        bx, by, bz = self._body(h)  # A h
        self._held_floats, self._wheel_floats = (dx, dy, dz), (ux, uy, uz)
        rates = self._rates
        ds = dt / self.substeps
        half = 0.5 * ds
        sixth = ds / 6.0
        t = self.t
        qx, qy, qz, qw = self.q.tolist()
        wx, wy, wz = self.omega.tolist()
        gx = gy = gz = 0.0
        for _ in range(self.substeps):
            # Wheel momentum is linear in time (h' = tau constant): exact at every stage.
            mx, my, mz = bx + half * ux, by + half * uy, bz + half * uz
            ex, ey, ez = bx + ds * ux, by + ds * uy, bz + ds * uz
            a0, a1, a2, a3, a4, a5, a6 = rates(t, qx, qy, qz, qw, wx, wy, wz, bx, by, bz)
            q2 = (qx + half * a0, qy + half * a1, qz + half * a2, qw + half * a3)
            w2x, w2y, w2z = wx + half * a4, wy + half * a5, wz + half * a6
            b0, b1, b2, b3, b4, b5, b6 = rates(t + half, *q2, w2x, w2y, w2z, mx, my, mz)
            q3 = (qx + half * b0, qy + half * b1, qz + half * b2, qw + half * b3)
            w3x, w3y, w3z = wx + half * b4, wy + half * b5, wz + half * b6
            c0, c1, c2, c3, c4, c5, c6 = rates(t + half, *q3, w3x, w3y, w3z, mx, my, mz)
            q4 = (qx + ds * c0, qy + ds * c1, qz + ds * c2, qw + ds * c3)
            w4x, w4y, w4z = wx + ds * c4, wy + ds * c5, wz + ds * c6
            d0, d1, d2, d3, d4, d5, d6 = rates(t + ds, *q4, w4x, w4y, w4z, ex, ey, ez)
            gx += sixth * (wx + 2.0 * (w2x + w3x) + w4x)
            gy += sixth * (wy + 2.0 * (w2y + w3y) + w4y)
            gz += sixth * (wz + 2.0 * (w2z + w3z) + w4z)
            qx = qx + sixth * (a0 + 2.0 * (b0 + c0) + d0)
            qy = qy + sixth * (a1 + 2.0 * (b1 + c1) + d1)
            qz = qz + sixth * (a2 + 2.0 * (b2 + c2) + d2)
            qw = qw + sixth * (a3 + 2.0 * (b3 + c3) + d3)
            wx = wx + sixth * (a4 + 2.0 * (b4 + c4) + d4)
            wy = wy + sixth * (a5 + 2.0 * (b5 + c5) + d5)
            wz = wz + sixth * (a6 + 2.0 * (b6 + c6) + d6)
            n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
            t += ds
            bx, by, bz = ex, ey, ez
        self.t += dt
        self.q = np.array((qx, qy, qz, qw))
        self.omega = np.array((wx, wy, wz))
        self.h = np.array([hi + ti * dt for hi, ti in zip(h, tau)])
        return np.array((gx / dt, gy / dt, gz / dt))

    def angular_momentum_eci(self) -> np.ndarray:
        """Total angular momentum R(q) (J w + A h) in ECI, N m s."""
        h_body = self.inertia @ self.omega + self.wheel_axes @ self.h
        return qrotate(self.q, h_body)

    def kinetic_energy(self) -> float:
        """Rotational kinetic energy of the body 0.5 w^T J w, J; the wheels' own inertia is
        neglected (their momentum h enters the dynamics, not this energy)."""
        return 0.5 * float(self.omega @ self.inertia @ self.omega)
