"""Fibre-optic gyro triad: scale-factor error, axis misalignment, bias and noise.

Reading of FOG i (rad/s, along its own sensitive axis) as the mean over the sample interval:
    y_i = (1 + k_i) e_i^T w_mean + b_i(t) + n_i,
    e_i = C_i [cos b cos a, cos b sin a, sin b]^T  (a = alpha_i, b = beta_i, rad),
with C_i the nominal mounting (instrument x-axis -> nominal axis e0_i in the body frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

DEG_H = math.pi / 180.0 / 3600.0  # rad/s per deg/h
DEG_RT_H = math.pi / 180.0 / 60.0  # rad/sqrt(s) per deg/sqrt(h)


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


def mounting_matrices(nominal_axes: np.ndarray) -> np.ndarray:
    """Nominal mountings C_i (3, 3, 3): columns = instrument x, y, z axes in the body frame.

    Rule: x = e0_i; y = e0_{i+1 mod 3} with its x-component removed, normalised (if that is
    degenerate, e0_{i+2}, then the body axis least aligned with x); z = x cross y. For the
    identity nominal this is the cyclic choice FOG1 (X, Y, Z), FOG2 (Y, Z, X), FOG3 (Z, X, Y).
    """
    e0 = np.asarray(nominal_axes, dtype=float)
    out = np.empty((3, 3, 3))
    for i in range(3):
        x = e0[i] / np.linalg.norm(e0[i])
        candidates = [e0[(i + 1) % 3], e0[(i + 2) % 3], np.eye(3)[np.argmin(np.abs(x))]]
        for c in candidates:
            y = c - (c @ x) * x
            ny = np.linalg.norm(y)
            if ny > 1e-6 * np.linalg.norm(c):
                break
        y = y / ny
        out[i] = np.column_stack([x, y, np.cross(x, y)])
    return out


def _instrument_axes(misalignment_rad: np.ndarray) -> tuple[np.ndarray, ...]:
    """Unit axis and its alpha/beta derivatives in each instrument frame, rows per channel."""
    m = np.asarray(misalignment_rad, dtype=float).reshape(3, 2)
    ca, sa = np.cos(m[:, 0]), np.sin(m[:, 0])
    cb, sb = np.cos(m[:, 1]), np.sin(m[:, 1])
    zero = np.zeros(3)
    u = np.column_stack([cb * ca, cb * sa, sb])
    du_da = np.column_stack([-cb * sa, cb * ca, zero])
    du_db = np.column_stack([-sb * ca, -sb * sa, cb])
    return u, du_da, du_db


def sensitive_axes(nominal_axes: np.ndarray, misalignment_rad: np.ndarray) -> np.ndarray:
    """Actual sensitive axes e_i (rows, body frame, unit) for misalignments (3x2, rad)."""
    c = mounting_matrices(nominal_axes)
    u, _, _ = _instrument_axes(misalignment_rad)
    return np.einsum("ijk,ik->ij", c, u)


def axis_partials(
    nominal_axes: np.ndarray, misalignment_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic derivatives (de/dalpha, de/dbeta), each (3, 3) with rows per channel, 1/rad."""
    c = mounting_matrices(nominal_axes)
    _, du_da, du_db = _instrument_axes(misalignment_rad)
    return np.einsum("ijk,ik->ij", c, du_da), np.einsum("ijk,ik->ij", c, du_db)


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
        return self.matrix @ mean_omega_body + self._bias_const + self._bias_gm + noise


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
