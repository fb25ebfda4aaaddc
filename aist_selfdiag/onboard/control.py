"""Maneuver sequencing (eigenaxis slews) and a quaternion-feedback PID on the wheels.

Quaternions are (x, y, z, w), body in ECI; rates rad/s and accelerations rad/s^2 in the
body frame; torques N m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.nominal import default_inertia
from aist_selfdiag.common.quaternion import qconj, qlog, qmatrix, qmul, qnormalize
from aist_selfdiag.common.slew import SlewProfile, rotation_to


@dataclass(frozen=True)
class ControllerParams:
    """Closed-loop design values; gains follow from them (see controller_gains)."""

    natural_frequency_rad_s: float = 0.1
    damping: float = 0.9
    integral_time_s: float = 300.0  # time constant of the integral pole; <= 0 disables it
    max_accel_rad_s2: float = math.radians(0.02)  # slew acceleration limit
    control_rate_hz: float = 1.0
    torque_limit: float = 0.2  # N m, per axis
    integral_band_rad: float = math.radians(0.1)  # integrate only while |dtheta| is below
    inertia: np.ndarray = field(default_factory=default_inertia)  # kg m^2






def controller_gains(params: ControllerParams) -> tuple[float, float, float]:
    """Per-axis (Kp 1/s^2, Kd 1/s, Ki 1/s^3) for the normalised plant theta'' = u.

    The closed-loop characteristic polynomial is placed at
    (s^2 + 2 zeta wn s + wn^2)(s + 1/T): a complex pair with the requested natural frequency
    and damping and a real integral pole at -1/T, T = integral_time_s; this gives
    Kp = wn^2 + 2 zeta wn / T, Kd = 2 zeta wn + 1/T, Ki = wn^2 / T.
    """
    wn, zeta, big_t = params.natural_frequency_rad_s, params.damping, params.integral_time_s
    inv_t = 1.0 / big_t if big_t > 0.0 else 0.0
    return wn * wn + 2.0 * zeta * wn * inv_t, 2.0 * zeta * wn + inv_t, wn * wn * inv_t


class AttitudeController:
    """Quaternion-feedback PID with feedforward, run at control_rate_hz, output wheel torque.

    u = J (alpha_ref - Kp dtheta - Kd domega - Ki int dtheta) + w x (J w + h),
    tau_w = -u (torque applied to the wheels; the body feels +u), scaled down uniformly so
    that no component exceeds the torque limit (the direction of the command is kept).
    The integral is held while the command is saturated or the attitude error is outside
    integral_band_rad (conditional integration: no windup in acquisition transients, whose
    error integral would otherwise decay only with the slow integral pole -1/T).
    """

    def __init__(self, params: ControllerParams) -> None:
        self.params = params
        self.inertia = np.asarray(params.inertia, dtype=float)
        self._inertia = tuple(self.inertia.ravel().tolist())  # row-major, for command
        self.kp, self.kd, self.ki = controller_gains(params)
        self.period = 1.0 / params.control_rate_hz  # s
        self.integral = np.zeros(3)  # rad s
        self.saturated = False

    def reset_integral(self) -> None:
        """Clear the integral of the attitude error."""
        self.integral = np.zeros(3)

    def command(
        self,
        t: float,
        q_meas: np.ndarray,
        omega_meas: np.ndarray,
        q_ref: np.ndarray,
        omega_ref: np.ndarray,
        alpha_ref: np.ndarray,
        h_wheels: np.ndarray | None = None,
    ) -> np.ndarray:
        """Wheel torque command tau_w (3,), N m, held for one control period.

        dtheta = rotvec(q_ref^-1 (x) q_meas) (rad, body); the reference rate and acceleration
        are rotated into the body frame by the error rotation before use. h_wheels is the
        wheel angular momentum vector in the body frame (N m s), zero if None. t (s) is not
        used by the law itself (the integral advances by one control period per call).
        """
        # Scalar quaternion algebra (common.quaternion) on the 3-vectors: the same law as
        # scipy's Rotation gives, without its cost per operation.
        d = qmul(qconj(qnormalize(q_ref)), qnormalize(q_meas))  # q_ref^-1 (x) q_meas
        dx, dy, dz = qlog(d)
        r = qmatrix(qconj(d))  # the reference vectors into the body frame
        wr0, wr1, wr2 = _rotate(r, omega_ref)
        ar0, ar1, ar2 = _rotate(r, alpha_ref)
        w0, w1, w2 = (float(v) for v in omega_meas)
        h0, h1, h2 = (0.0, 0.0, 0.0) if h_wheels is None else (float(v) for v in h_wheels)
        kp, kd, ki = self.kp, self.kd, self.ki
        i0, i1, i2 = self.integral.tolist()
        acc = (ar0 - kp * dx - kd * (w0 - wr0) - ki * i0,
               ar1 - kp * dy - kd * (w1 - wr1) - ki * i1,
               ar2 - kp * dz - kd * (w2 - wr2) - ki * i2)
        j = self._inertia
        jw = _rotate(j, (w0, w1, w2))
        g0, g1, g2 = jw[0] + h0, jw[1] + h1, jw[2] + h2
        ja = _rotate(j, acc)
        tau = np.array([-(ja[0] + (w1 * g2 - w2 * g1)),
                        -(ja[1] + (w2 * g0 - w0 * g2)),
                        -(ja[2] + (w0 * g1 - w1 * g0))])
        peak = max(abs(tau[0]), abs(tau[1]), abs(tau[2]))
        limit = self.params.torque_limit
        self.saturated = peak > limit
        if self.saturated:
            tau = tau * (limit / peak)
        elif math.sqrt(dx * dx + dy * dy + dz * dz) < self.params.integral_band_rad:
            self.integral = self.integral + np.array((dx, dy, dz)) * self.period
        return tau


def _rotate(m: tuple[float, ...], v) -> tuple[float, float, float]:
    """The row-major 3x3 matrix m (9,) times the 3-vector v."""
    v0, v1, v2 = (float(c) for c in v)
    return (m[0] * v0 + m[1] * v1 + m[2] * v2, m[3] * v0 + m[4] * v1 + m[5] * v2,
            m[6] * v0 + m[7] * v1 + m[8] * v2)


def wheel_torques(wheel_axes: np.ndarray, torque_body: np.ndarray) -> np.ndarray:
    """Minimum-norm wheel torques (N,) producing the body-frame vector torque_body (3,), N m."""
    return np.linalg.pinv(np.asarray(wheel_axes, dtype=float)) @ torque_body


class ManeuverSequencer:
    """A plan of consecutive eigenaxis slews separated by dwells, as a reference trajectory.

    Segments: 0 is the initial hold at q_hold from t_start for start_delay_s, then slew,
    hold, slew, hold, ... (slew k, counted from 0, is segment 2k + 1). Each slew dict has
    kind 'axis' (axis body unit vector, angle_rad) or 'return' (to q_initial along the
    eigenaxis from the attitude reached so far), rate_rad_s and dwell_s. The last hold
    lasts for ever (end = +inf).
    """

    def __init__(
        self,
        q_hold: np.ndarray,
        t_start: float,
        start_delay_s: float,
        slews: list[dict],
        accel_rad_s2: float,
        q_initial: np.ndarray,
    ) -> None:
        self.t_start = float(t_start)
        q = np.array(qnormalize(q_hold))
        t = self.t_start + float(start_delay_s)
        # Each entry: (kind, t0, t1, q_hold or SlewProfile).
        self._segments: list[tuple[str, float, float, object]] = [("hold", -math.inf, t, q)]
        for s in slews:
            rate = float(s["rate_rad_s"])
            if s["kind"] == "return":
                axis, angle = rotation_to(q, q_initial)
            elif s["kind"] == "axis":
                axis, angle = np.asarray(s["axis"], dtype=float), float(s["angle_rad"])
            else:
                raise ValueError(f"unknown slew kind {s['kind']!r}")
            prof = SlewProfile(q, axis, angle, rate, accel_rad_s2, t)
            self._segments.append(("slew", t, prof.t_end, prof))
            q = prof.q_end
            t = prof.t_end
            self._segments.append(("hold", t, t + float(s.get("dwell_s", 0.0)), q))
            t = t + float(s.get("dwell_s", 0.0))
        kind, t0, _, obj = self._segments[-1]
        self._segments[-1] = (kind, t0, math.inf, obj)
        self._ends = np.array([seg[2] for seg in self._segments])
        self.q_final = q.copy()

    def _index(self, t: float) -> int:
        return min(int(np.searchsorted(self._ends, t, side="right")), len(self._ends) - 1)

    def reference(
        self, t: float, horizon_s: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_ref, omega_ref_body rad/s, alpha_ref_body rad/s^2) at time t (s).

        With horizon_s > 0, alpha_ref is the mean over [t, t + horizon_s] (see SlewProfile).
        """
        i = self._index(t)
        kind, _, _, obj = self._segments[i]
        if kind == "slew":
            q, w, a = obj.reference(t, horizon_s)
        else:
            q, w, a = obj.copy(), np.zeros(3), np.zeros(3)
        if horizon_s > 0.0 and self._index(t + horizon_s) != i:
            a = (self.reference(t + horizon_s)[1] - w) / horizon_s
        return q, w, a

    def segment(self, t: float) -> tuple[int, str, float, float, np.ndarray, float, float]:
        """(index, 'hold'|'slew', t_seg_start, t_seg_end, axis, angle rad, rate rad/s) at t.

        The initial hold's start is reported as t_start; a hold has zero axis, angle, rate.
        """
        i = self._index(t)
        kind, t0, t1, obj = self._segments[i]
        t0 = self.t_start if i == 0 else t0
        if kind == "slew":
            return i, kind, t0, t1, obj.axis.copy(), obj.angle, obj.rate
        return i, kind, t0, t1, np.zeros(3), 0.0, 0.0
