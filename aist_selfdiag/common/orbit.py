"""Orbit geometry shared by the plant and the on-board software: a Keplerian circular
orbit, the gravity-gradient torque and the ECI-to-body rotation of a vector.

Conventions: q = (x, y, z, w) is the orientation of the body in ECI (v_eci = R(q) v_body);
SI units throughout.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone

import numpy as np

EARTH_MU = 3.986004418e14  # m^3/s^2


EARTH_RADIUS = 6378137.0  # m, WGS-84 equatorial radius


class CircularOrbit:
    """Keplerian circular orbit; the argument of latitude is arg_lat0 + n t (t in s)."""

    def __init__(
        self, altitude_m: float, inclination_rad: float, raan_rad: float, arg_lat0_rad: float
    ) -> None:
        self.radius = EARTH_RADIUS + altitude_m  # m
        self.mean_motion = math.sqrt(EARTH_MU / self.radius**3)  # rad/s
        self.arg_lat0 = arg_lat0_rad
        ci, si = math.cos(inclination_rad), math.sin(inclination_rad)
        co, so = math.cos(raan_rad), math.sin(raan_rad)
        # In-plane unit vectors: towards the ascending node, and 90 deg ahead of it.
        self._p = np.array([co, so, 0.0])
        self._q = np.array([-so * ci, co * ci, si])
        self._p_floats, self._q_floats = tuple(self._p.tolist()), tuple(self._q.tolist())

    def unit_position_eci(self, t: float) -> np.ndarray:
        """Unit vector from the Earth's centre to the spacecraft in ECI at time t (s)."""
        u = self.arg_lat0 + self.mean_motion * t
        return math.cos(u) * self._p + math.sin(u) * self._q

    def unit_position_eci_floats(self, t: float) -> tuple[float, float, float]:
        """unit_position_eci(t) as 3 floats (the same arithmetic, without numpy)."""
        u = self.arg_lat0 + self.mean_motion * t
        c, s = math.cos(u), math.sin(u)
        (p0, p1, p2), (q0, q1, q2) = self._p_floats, self._q_floats
        return c * p0 + s * q0, c * p1 + s * q1, c * p2 + s * q2

    def plane_axes(self) -> tuple[float, ...]:
        """(p_x, p_y, p_z, q_x, q_y, q_z): the in-plane unit vectors towards the ascending
        node and 90 deg ahead, so unit_position_eci(t) = cos(u) p + sin(u) q."""
        return self._p_floats + self._q_floats

    def position_eci(self, t: float) -> np.ndarray:
        """Position in ECI at time t (s), m."""
        return self.radius * self.unit_position_eci(t)

    def states_eci(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) m and velocities (N, 3) m/s in ECI at times t (N,) s."""
        u = self.arg_lat0 + self.mean_motion * np.asarray(t, dtype=float)
        c, s = np.cos(u)[:, None], np.sin(u)[:, None]
        r = self.radius * (c * self._p + s * self._q)
        v = self.radius * self.mean_motion * (c * self._q - s * self._p)
        return r, v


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


def parse_epoch(text: str) -> datetime:
    """A UTC epoch from ISO 8601 text (naive times are UTC)."""
    t = datetime.fromisoformat(str(text))
    return t.replace(tzinfo=timezone.utc) if t.tzinfo is None else t.astimezone(timezone.utc)
