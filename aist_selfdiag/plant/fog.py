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
