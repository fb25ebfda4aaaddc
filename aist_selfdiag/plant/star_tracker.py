"""Star tracker: body attitude with small-rotation noise, no output above a maximum rate.

The noise grows with the body rate w: sigma(w) = sigma_0 sqrt(1 + (|w| / w_c)^2), w_c the
rate scale of the law (0: no growth). A sample stamped t shows the attitude at its
exposure's mid-time t - latency (exposure_attitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.geometry import boresight_frame
from aist_selfdiag.common.quaternion import qconj, qexp, qlog, qmul, qnormalize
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




def _canonical(q: list[float]) -> list[float]:
    """The sign of q with w >= 0 (if w = 0, the first non-zero of x, y, z positive), as
    Rotation.as_quat(canonical=True)."""
    x, y, z, w = q
    if w < 0.0 or (w == 0.0 and (x < 0.0 or (x == 0.0 and (y < 0.0 or (y == 0.0 and z < 0.0))))):
        return [-x, -y, -z, -w]
    return q


class StarTrackerModel:
    """Measured attitude q_true (x) dq, dq = exp(noise rotation vector in the body frame).

    Quaternion arithmetic on plain floats (common.quaternion), the same as scipy's
    Rotation products to rounding.
    """

    def __init__(self, params: StarTrackerParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        sig = np.array([params.sigma_cross_rad, params.sigma_cross_rad, params.sigma_about_rad])
        # Maps 3 standard normals to the body-frame noise rotation vector (rad).
        self._noise_map = boresight_frame(params.boresight_body).T * sig
        self._map = tuple(self._noise_map.ravel().tolist())

    def measure(self, q_true, omega_body) -> np.ndarray | None:
        """Measured quaternion (x, y, z, w), w >= 0; None when |omega| > max rate (rad/s).

        q_true (x, y, z, w) and omega_body (3,) are any float sequences. Three normals are
        drawn on every call, also when returning None, so the random stream does not depend
        on the motion.
        """
        z0, z1, z2 = self.rng.standard_normal(3).tolist()
        ox, oy, oz = (float(c) for c in omega_body)
        rate = math.sqrt(ox * ox + oy * oy + oz * oz)
        p = self.params
        if rate > p.max_rate_rad_s:
            return None
        w_c = p.noise_rate_scale_rad_s
        grow = math.sqrt(1.0 + (rate / w_c) ** 2) if w_c > 0.0 else 1.0
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = self._map
        dq = qexp((m00 * z0 + m01 * z1 + m02 * z2) * grow,
                  (m10 * z0 + m11 * z1 + m12 * z2) * grow,
                  (m20 * z0 + m21 * z1 + m22 * z2) * grow)
        return np.array(_canonical(qnormalize(qmul(qnormalize(q_true), dq))))


def rate_and_exposure(q_prev, q_now, period_s: float, latency_s: float
                      ) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """(body rate rad/s, exposure attitude) from the last two true attitudes (x, y, z, w).

    The rate is the rotation vector from q_prev to q_now over period_s (zero without
    q_prev); the exposure attitude is exposure_attitude's, as floats.
    """
    if q_prev is None:
        return (0.0, 0.0, 0.0), tuple(float(c) for c in q_now)
    prev = qnormalize(q_prev)
    rx, ry, rz = qlog(qnormalize(qmul(qconj(prev), qnormalize(q_now))))
    rate = (rx / period_s, ry / period_s, rz / period_s)
    if latency_s <= 0.0:
        return rate, tuple(float(c) for c in q_now)
    f = 1.0 - latency_s / period_s
    return rate, tuple(qnormalize(qmul(prev, qexp(rx * f, ry * f, rz * f))))


def exposure_attitude(q_prev: np.ndarray | None, q_now: np.ndarray, period_s: float,
                      latency_s: float) -> np.ndarray:
    """The attitude (x, y, z, w) latency_s before q_now, interpolated along the rotation from
    q_prev (period_s before q_now) to q_now; q_now itself without an earlier attitude."""
    if q_prev is None or latency_s <= 0.0:
        return np.asarray(q_now, dtype=float)
    return np.array(rate_and_exposure(q_prev, q_now, period_s, latency_s)[1])
