"""Eigenaxis slew kinematics: the rotation between two attitudes and a rate- and
acceleration-limited slew profile. Shared by the on-board guidance (the maneuver
sequencer) and the synthetic test-data generator.

Quaternions are (x, y, z, w), body in ECI; rates rad/s and accelerations rad/s^2 in the
body frame.
"""

from __future__ import annotations

import math

import numpy as np

from aist_selfdiag.common.quaternion import qconj, qexp, qlog, qmul, qnormalize


def rotation_to(q_from: np.ndarray, q_to: np.ndarray) -> tuple[np.ndarray, float]:
    """Eigenaxis (unit, body frame of q_from) and angle in [0, pi] (rad) taking q_from to q_to.

    q_to = q_from (x) exp(axis angle); for a zero angle the axis is +X by convention.
    """
    rv = np.array(qlog(qmul(qconj(qnormalize(q_from)), qnormalize(q_to))))
    angle = float(np.linalg.norm(rv))
    if angle < 1e-15:
        return np.array([1.0, 0.0, 0.0]), 0.0
    return rv / angle, angle


class SlewProfile:
    """Rate- and acceleration-limited rotation about a fixed eigenaxis starting at t_start.

    Trapezoidal rate profile (accelerate, cruise at rate_rad_s, decelerate), triangular when
    the angle is too short to reach the cruise rate. A negative angle turns the other way.
    """

    def __init__(
        self,
        q_start: np.ndarray,
        axis_body: np.ndarray,
        angle_rad: float,
        rate_rad_s: float,
        accel_rad_s2: float,
        t_start: float,
    ) -> None:
        axis = np.asarray(axis_body, dtype=float)
        norm = float(np.linalg.norm(axis))
        self.axis = axis / norm if norm > 0.0 else np.array([1.0, 0.0, 0.0])
        self.angle = float(angle_rad)
        self.rate = abs(float(rate_rad_s))
        self.accel = abs(float(accel_rad_s2))
        self.t_start = float(t_start)
        self._q_start = qnormalize(q_start)  # for the per-call path (_at)
        self.q_start = np.array(self._q_start)
        self._axis = self.axis.tolist()
        self._sign = 1.0 if self.angle >= 0.0 else -1.0
        mag = abs(self.angle)
        if mag == 0.0:
            self._t_acc, self._t_cruise, self._peak = 0.0, 0.0, 0.0
        elif mag >= self.rate**2 / self.accel:
            self._t_acc = self.rate / self.accel
            self._t_cruise = (mag - self.rate * self._t_acc) / self.rate
            self._peak = self.rate
        else:
            self._t_acc = math.sqrt(mag / self.accel)
            self._t_cruise = 0.0
            self._peak = self.accel * self._t_acc
        self.duration = 2.0 * self._t_acc + self._t_cruise  # s
        self.t_end = self.t_start + self.duration
        self.q_end = np.array(qmul(self._q_start, qexp(*(self.axis * self.angle).tolist())))

    def _profile(self, tau: float) -> tuple[float, float, float]:
        """Magnitude of (angle, rate, acceleration) at tau = t - t_start in [0, duration)."""
        a, ta, tc, peak = self.accel, self._t_acc, self._t_cruise, self._peak
        if tau < ta:
            return 0.5 * a * tau * tau, a * tau, a
        theta_acc = 0.5 * peak * ta
        if tau < ta + tc:
            return theta_acc + peak * (tau - ta), peak, 0.0
        rem = self.duration - tau
        return abs(self.angle) - 0.5 * a * rem * rem, a * rem, -a

    def angles(self, t: np.ndarray) -> np.ndarray:
        """Signed angle turned (rad) at times t (s), vectorised: zero before the slew, the
        whole angle after it (the profile of reference)."""
        t = np.asarray(t, dtype=float)
        a, ta, tc, peak = self.accel, self._t_acc, self._t_cruise, self._peak
        tau = np.clip(t - self.t_start, 0.0, self.duration)
        rem = self.duration - tau
        theta = np.where(tau < ta, 0.5 * a * tau * tau,
                         np.where(tau < ta + tc, 0.5 * peak * ta + peak * (tau - ta),
                                  abs(self.angle) - 0.5 * a * rem * rem))
        return self._sign * theta

    def reference(
        self, t: float, horizon_s: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_ref (4,), omega_ref_body (3,) rad/s, alpha_ref_body (3,) rad/s^2) at time t (s).

        With horizon_s > 0, alpha_ref is the mean acceleration over [t, t + horizon_s]: the
        constant feedforward a sampled controller holding its torque for that period needs
        to meet the reference rate at the next sample, whatever the phase of its clock.
        """
        q, w, a = self._at(t)
        if horizon_s > 0.0 and t + horizon_s > self.t_start and t < self.t_end:
            a = (self._at(t + horizon_s)[1] - w) / horizon_s
        return q, w, a

    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        zero = np.zeros(3)
        if t < self.t_start:
            return self.q_start.copy(), zero, zero.copy()
        if t >= self.t_end:
            return self.q_end.copy(), zero, zero.copy()
        theta, rate, accel = self._profile(t - self.t_start)
        s = self._sign
        ax, ay, az = self._axis
        st = s * theta
        q = np.array(qmul(self._q_start, qexp(ax * st, ay * st, az * st)))
        return q, self.axis * (s * rate), self.axis * (s * accel)
