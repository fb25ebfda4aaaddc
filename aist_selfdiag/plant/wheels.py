"""Reaction wheels as built: torque scale error, friction, and the reported momentum.

The command (N m, per wheel, the torque to apply TO the wheel) is applied with a scale
error and against friction that opposes the wheel's spin,
    tau_applied = (1 + s) tau_cmd - (c tanh(h / h_s) + v h),
c the Coulomb part (smoothed over h_s so that a wheel crossing zero speed does not
chatter), v the viscous part per unit wheel momentum h (N m s). The momentum the wheels
report (tachometers) carries white noise and is quantised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

COULOMB_SMOOTHING_NMS = 0.01  # N m s of wheel momentum over which the Coulomb part turns


@dataclass(frozen=True)
class WheelParams:
    """The wheels' errors (truth); zero for perfect wheels."""

    torque_scale_error: np.ndarray = field(default_factory=lambda: np.zeros(3))
    friction_coulomb_nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    friction_viscous_nm_per_nms: np.ndarray = field(default_factory=lambda: np.zeros(3))
    momentum_noise_nms: float = 0.0
    momentum_quantum_nms: float = 0.0


class WheelModel:
    """Applied torque and reported momentum of the wheels."""

    def __init__(self, params: WheelParams, rng: np.random.Generator | None = None) -> None:
        self.params = params
        self.rng = rng
        self._scale = 1.0 + np.asarray(params.torque_scale_error, dtype=float)
        self._c = np.asarray(params.friction_coulomb_nm, dtype=float)
        self._v = np.asarray(params.friction_viscous_nm_per_nms, dtype=float)
        self._friction = bool(np.any(self._c) or np.any(self._v))
        n = max(self._scale.size, self._c.size, self._v.size)
        self._scale_f, self._c_f, self._v_f = (np.broadcast_to(a, (n,)).tolist()
                                               for a in (self._scale, self._c, self._v))

    def applied_torque(self, torque_cmd: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Torque (N,) actually applied to the wheels for a command, at wheel momentum h."""
        tau = self._scale * np.asarray(torque_cmd, dtype=float)
        if self._friction:
            tau = tau - (self._c * np.tanh(h / COULOMB_SMOOTHING_NMS) + self._v * h)
        return tau

    def applied_torque_floats(self, torque_cmd: list[float], h: list[float]) -> list[float]:
        """applied_torque on plain floats (N m per wheel, h in N m s), for the per-step path."""
        if len(torque_cmd) != len(self._scale_f):  # per-wheel errors given as one value
            return self.applied_torque(np.array(torque_cmd), np.array(h)).tolist()
        tau = [s * c for s, c in zip(self._scale_f, torque_cmd)]
        if self._friction:
            return [t - (c * math.tanh(x / COULOMB_SMOOTHING_NMS) + v * x)
                    for t, c, v, x in zip(tau, self._c_f, self._v_f, h)]
        return tau

    def reported_momentum(self, h: np.ndarray) -> np.ndarray:
        """The momentum the wheels report (N,), N m s: noisy and quantised.

        Draws one normal per wheel on every call when noise is on (a fixed stream).
        """
        p = self.params
        out = np.asarray(h, dtype=float).copy()
        if p.momentum_noise_nms > 0.0 and self.rng is not None:
            out = out + p.momentum_noise_nms * self.rng.standard_normal(out.shape)
        if p.momentum_quantum_nms > 0.0:
            out = np.round(out / p.momentum_quantum_nms) * p.momentum_quantum_nms
        return out
