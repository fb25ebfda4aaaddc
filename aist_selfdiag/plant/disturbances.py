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
