"""Disturbance torques the on-board model lacks: residual magnetic dipole, drag, solar pressure.

Evaluated from the environment table (plant.environment) at the spacecraft's attitude:
- magnetic: tau = m x B_body, m the residual dipole (A m^2, body);
- drag: F = 1/2 rho |v| Cd A v (v the air's velocity relative to the body, so F points along
  it), tau = c x F with c the centre of pressure relative to the centre of mass (m, body);
- solar pressure: F = -P (1 + reflectivity) A s in sunlight (s the unit vector to the sun,
  P = 4.56e-6 N/m^2), tau = c x F, the same centre of pressure.
A flat projected area stands for the body in both (no attitude dependence of the area).
Quaternions (x, y, z, w), body in ECI; SI units (N m, T, m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.orbit import body_from_eci_matrix
from aist_selfdiag.plant.environment import EnvironmentTable

SOLAR_PRESSURE_N_M2 = 4.56e-6  # at 1 AU


@dataclass(frozen=True)
class DisturbanceParams:
    """The plant's disturbance properties (truth)."""

    residual_dipole_am2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cp_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    drag_area_m2: float = 2.0
    drag_coefficient: float = 2.2
    srp_area_m2: float = 3.0
    srp_reflectivity: float = 0.3


class Disturbances:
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
        self._rows_f = [tuple(r) for r in self._rows.tolist()]
        self._m_f, self._c_f = tuple(self._m.tolist()), tuple(self._c.tolist())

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
        """The total disturbance torque (3,), N m, body frame.

        On plain floats (once per dynamics step): the same interpolation, rotation and
        products as _environment_body and components, without small numpy arrays.
        """
        x = (t - self._t0) / self._step
        k = min(max(int(x), 0), self._last)
        f = x - k
        r0, r1 = self._rows_f[k], self._rows_f[k + 1]
        (b0, b1, b2, rho, v0, v1, v2, s0, s1, s2, lit) = (a + f * (b - a) for a, b in zip(r0, r1))
        qx, qy, qz, qw = q.tolist()
        g = 2.0 / (qx * qx + qy * qy + qz * qz + qw * qw)
        xx, yy, zz = g * qx * qx, g * qy * qy, g * qz * qz
        xy, xz, yz = g * qx * qy, g * qx * qz, g * qy * qz
        wx, wy, wz = g * qw * qx, g * qw * qy, g * qw * qz
        m00, m01, m02 = 1.0 - yy - zz, xy + wz, xz - wy
        m10, m11, m12 = xy - wz, 1.0 - xx - zz, yz + wx
        m20, m21, m22 = xz + wy, yz - wx, 1.0 - xx - yy
        bx, by, bz = (m00 * b0 + m01 * b1 + m02 * b2, m10 * b0 + m11 * b1 + m12 * b2,
                      m20 * b0 + m21 * b1 + m22 * b2)
        vx, vy, vz = (m00 * v0 + m01 * v1 + m02 * v2, m10 * v0 + m11 * v1 + m12 * v2,
                      m20 * v0 + m21 * v1 + m22 * v2)
        sx, sy, sz = (m00 * s0 + m01 * s1 + m02 * s2, m10 * s0 + m11 * s1 + m12 * s2,
                      m20 * s0 + m21 * s1 + m22 * s2)
        kd = self._kd * rho * math.sqrt(vx * vx + vy * vy + vz * vz)
        ks = self._ks * lit
        fx, fy, fz = kd * vx - ks * sx, kd * vy - ks * sy, kd * vz - ks * sz
        m0, m1, m2 = self._m_f
        c0, c1, c2 = self._c_f
        return np.array([m1 * bz - m2 * by + c1 * fz - c2 * fy,
                         m2 * bx - m0 * bz + c2 * fx - c0 * fz,
                         m0 * by - m1 * bx + c0 * fy - c1 * fx])
