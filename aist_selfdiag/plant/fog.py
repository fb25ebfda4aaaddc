"""Fibre-optic gyro triad: scale-factor error, axis misalignment, bias and noise.

Reading of FOG i (rad/s, along its own sensitive axis) as the mean over the sample interval:
    y_i = (1 + k_i + a_i sign(u_i)) u_i + b_i(t) + n_i,   u_i = e_i^T w_mean,
that is a scale factor k_i + a_i for positive and k_i - a_i for negative rates (a_i the
asymmetric part, half the difference),
    e_i = C_i [cos b cos a, cos b sin a, sin b]^T  (a = alpha_i, b = beta_i, rad),
with C_i the nominal mounting (instrument x-axis -> nominal axis e0_i in the body frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.geometry import sensitive_axes
from aist_selfdiag.common.units import DEG_H, DEG_RT_H


@dataclass(frozen=True)
class FogParams:
    """FOG triad error model; angles in rad, rates in rad/s."""

    nominal_axes: np.ndarray = field(default_factory=lambda: np.eye(3))  # rows e0_i, body
    scale_factor_error: np.ndarray = field(default_factory=lambda: np.zeros(3))  # k_i
    misalignment_rad: np.ndarray = field(default_factory=lambda: np.zeros((3, 2)))  # a_i, b_i
    bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))  # constant part
    bias_instability_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))  # GM 1-sigma
    bias_correlation_time_s: float = 3600.0  # Gauss-Markov correlation time; 0 disables
    arw_rad_rt_s: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/sqrt(s)
    rate_hz: float = 10.0
    asymmetric_scale_factor: np.ndarray = field(default_factory=lambda: np.zeros(3))  # a_i










def measurement_matrix(params: FogParams) -> np.ndarray:
    """G = diag(1 + k) E, so reading = G w_body + bias + noise (dimensionless)."""
    e = sensitive_axes(params.nominal_axes, params.misalignment_rad)
    return (1.0 + np.asarray(params.scale_factor_error, dtype=float))[:, None] * e


class FogModel:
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
        # Floats for sample(): G and E row-major, the constant bias, ARW, asymmetry.
        self._matrix_f = tuple(self.matrix.ravel().tolist())
        self._axes_f = tuple(self._axes.ravel().tolist())
        self._const_f = tuple(self._bias_const.tolist())
        self._arw_f = tuple(self._arw.tolist())
        self._asym_f = tuple(self._asym.tolist())
        self._gm_f = tuple(self._bias_gm.tolist())
        self._dt = -1.0

    @property
    def bias_now(self) -> np.ndarray:
        """Current total bias b_i(t) (constant + Gauss-Markov), rad/s."""
        return self._bias_const + self._bias_gm

    def sample(self, mean_omega_body, dt: float) -> np.ndarray:
        """Readings (3,) in rad/s for the body mean rate (any 3 floats) over the last dt s.

        On plain floats (the same operations per channel as the matrix form G w + b + n).
        """
        z0, z1, z2, z3, z4, z5 = self.rng.standard_normal(6).tolist()
        wx, wy, wz = (float(c) for c in mean_omega_body)
        if dt != self._dt:
            self._set_dt(dt)
        g0, g1, g2 = self._gm_f
        if self._gm_on:
            p, (d0, d1, d2) = self._phi, self._drive
            g0, g1, g2 = p * g0 + d0 * z0, p * g1 + d1 * z1, p * g2 + d2 * z2
            self._gm_f = (g0, g1, g2)
            self._bias_gm = np.array(self._gm_f)
        s = self._sqrt_dt
        a0, a1, a2 = self._arw_f
        n0, n1, n2 = a0 * z3 / s, a1 * z4 / s, a2 * z5 / s
        self.white_noise = np.array((n0, n1, n2))
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = self._matrix_f
        c0, c1, c2 = self._const_f
        y0 = m00 * wx + m01 * wy + m02 * wz + c0 + g0 + n0
        y1 = m10 * wx + m11 * wy + m12 * wz + c1 + g1 + n1
        y2 = m20 * wx + m21 * wy + m22 * wz + c2 + g2 + n2
        if self._asym_on:
            e00, e01, e02, e10, e11, e12, e20, e21, e22 = self._axes_f
            s0, s1, s2 = self._asym_f
            y0 = y0 + s0 * abs(e00 * wx + e01 * wy + e02 * wz)
            y1 = y1 + s1 * abs(e10 * wx + e11 * wy + e12 * wz)
            y2 = y2 + s2 * abs(e20 * wx + e21 * wy + e22 * wz)
        return np.array((y0, y1, y2))

    def _set_dt(self, dt: float) -> None:
        """The AR(1) factor, its drive and sqrt(dt) for a sample interval dt (s)."""
        self._dt = dt
        self._sqrt_dt = math.sqrt(dt)
        if self._gm_on:
            phi = math.exp(-dt / self._tau)
            self._phi = phi
            self._drive = tuple((self._sigma_gm * math.sqrt(1.0 - phi * phi)).tolist())


def datasheet_defaults() -> FogParams:
    """Assumed AIST-2D-class FOG triad (no public datasheet): Z has the worst scale factor."""
    return FogParams(
        nominal_axes=np.eye(3),
        scale_factor_error=np.array([1.5e-3, -1.0e-3, 2.5e-3]),
        misalignment_rad=np.array([[1.0e-3, -1.5e-3], [2.0e-3, 1.0e-3], [-2.5e-3, 3.0e-3]]),
        bias_rad_s=np.array([2.0, -3.0, 4.0]) * DEG_H,
        bias_instability_rad_s=np.full(3, 0.02 * DEG_H),
        bias_correlation_time_s=3600.0,
        arw_rad_rt_s=np.full(3, 0.003 * DEG_RT_H),
        rate_hz=10.0,
    )
