"""Star tracker: body attitude with small-rotation noise, no output above a maximum rate."""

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
        if float(np.linalg.norm(omega_body)) > self.params.max_rate_rad_s:
            return None
        dq = Rotation.from_rotvec(self._noise_map @ z)
        return (Rotation.from_quat(q_true) * dq).as_quat(canonical=True)
