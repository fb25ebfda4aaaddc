"""Star tracker: body attitude with small-rotation noise, no output above a maximum rate.

The noise grows with the body rate w: sigma(w) = sigma_0 sqrt(1 + (|w| / w_c)^2), w_c the
rate scale of the law (0: no growth). A sample stamped t shows the attitude at its
exposure's mid-time t - latency (exposure_attitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.geometry import boresight_frame
from aist_selfdiag.common.units import ARCSEC


@dataclass(frozen=True)
class StarTrackerParams:
    """Boresight (body frame, unit), 1-sigma noise across/about it (rad), rate, rate limit."""

    boresight_body: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    sigma_cross_rad: float = 5.0 * ARCSEC
    sigma_about_rad: float = 30.0 * ARCSEC
    rate_hz: float = 5.0
    max_rate_rad_s: float = math.radians(2.0)
    noise_rate_scale_rad_s: float = 0.0   # w_c of the noise law; 0: the noise does not grow
    latency_s: float = 0.0                # stamp minus exposure mid-time




class StarTrackerModel:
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


def exposure_attitude(q_prev: np.ndarray | None, q_now: np.ndarray, period_s: float,
                      latency_s: float) -> np.ndarray:
    """The attitude (x, y, z, w) latency_s before q_now, interpolated along the rotation from
    q_prev (period_s before q_now) to q_now; q_now itself without an earlier attitude."""
    if q_prev is None or latency_s <= 0.0:
        return np.asarray(q_now, dtype=float)
    r_prev = Rotation.from_quat(q_prev)
    step = (r_prev.inv() * Rotation.from_quat(q_now)).as_rotvec()
    return (r_prev * Rotation.from_rotvec(step * (1.0 - latency_s / period_s))).as_quat()
