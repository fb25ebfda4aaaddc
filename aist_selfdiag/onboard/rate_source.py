"""The body rate the attitude controller flies on, from the raw FOG readings.

Before a calibration is applied it is the readings through the nominal axes,
w = E0^-1 y; once one is applied, w = G^-1 (y - b - a |u|) with that calibration's
measurement matrix G, bias b and asymmetric scale factors a (u_i = e_i.G^-1 (y - b), the
rate along FOG i's axis; onboard.calibration.estimate.correct_rates) (DESIGN 5: the
calibration reaches the spacecraft). A channel that the fault checks find faulty is
replaced by what the calibration in use expects of it from the star tracker's body rate:
y_j = G_j w_st + b_j + a_j |e_j.w_st|, w_st from the recent valid attitudes
(onboard.calibration.AttitudeRate), so a stuck gyro does not remove the rate damping
about its axis.

The fault checks are onboard.faults.FaultDetector with the self-diagnosis' thresholds, fed
with the same raw samples in the same stamp order as the calibrator's, so the controller
withdraws a channel at the same sample the self-diagnosis does, without waiting for a
message. Rates rad/s (readings along each FOG's axis, body rate in the body frame);
quaternions (x, y, z, w), body in ECI; times integer ns.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from aist_selfdiag.common.quaternion import check_quaternion
from aist_selfdiag.onboard.calibration.estimate import (
    AttitudeRate,
    correct_rate_floats,
    correct_rates,
)
from aist_selfdiag.onboard.faults import Fault, FaultDetector


class BodyRateSource:
    """Stream raw samples in stamp order (gyro before star tracker at equal stamps).

    nominal_axes: (3, 3) rows e0_i, body frame. detector: the fault checks. st_cov: (3, 3)
    body-frame covariance of the star tracker's attitude error, rad^2 (its datasheet).
    window_s: span of star-tracker attitudes the replacement rate is taken over, s.
    replace_faulty: False keeps flying on a faulty channel's readings (for comparison).
    """

    def __init__(self, nominal_axes: np.ndarray, detector: FaultDetector,
                 st_cov: np.ndarray, window_s: float = 1.0, replace_faulty: bool = True) -> None:
        self.nominal_axes = np.asarray(nominal_axes, dtype=float)
        self.detector = detector
        self.reference = AttitudeRate(st_cov, window_s)
        self._window_ns = int(round(window_s * 1e9))
        self._recent: deque[tuple[int, list[float]]] = deque()  # valid fixes, last window
        self.matrix = self.nominal_axes.copy()  # G in use
        self.bias = np.zeros(3)                 # b in use, rad/s
        self.asym = np.zeros(3)                 # a in use (asymmetric scale factors)
        self.axes = self.nominal_axes.copy()    # e_i in use (rows), for |u|
        self._g_inv = np.linalg.inv(self.matrix)
        self.applied_ns: int | None = None      # stamp of the calibration in use
        self.excluded: dict[int, Fault] = {}    # channel -> the fault that withdrew it
        self.replace_faulty = bool(replace_faulty)
        self._scalars()

    def apply(self, measurement_matrix: np.ndarray, bias_rad_s: np.ndarray, t_ns: int,
              asymmetric_scale_factor: np.ndarray | None = None,
              axes_body: np.ndarray | None = None) -> None:
        """Fly on this calibration from now on (reading = G w + b + a |e.w|; a NaN or None
        asymmetric factor counts as zero, axes_body (3, 3) rows e_i default the nominal)."""
        self.matrix = np.asarray(measurement_matrix, dtype=float).reshape(3, 3)
        self.bias = np.asarray(bias_rad_s, dtype=float).reshape(3)
        a = np.zeros(3) if asymmetric_scale_factor is None else np.asarray(
            asymmetric_scale_factor, dtype=float).reshape(3)
        self.asym = np.where(np.isfinite(a), a, 0.0)
        self.axes = (self.nominal_axes.copy() if axes_body is None
                     else np.asarray(axes_body, dtype=float).reshape(3, 3))
        self._g_inv = np.linalg.inv(self.matrix)
        self.applied_ns = int(t_ns)
        self._scalars()

    def _scalars(self) -> None:
        """The calibration in use as floats, for the per-sample correction (_correct)."""
        self._gi = self._g_inv.ravel().tolist()
        self._b = self.bias.tolist()
        self._a = self.asym.tolist()
        self._e = self.axes.ravel().tolist()
        self._asym_on = bool(self.asym.any())

    def _correct(self, y) -> np.ndarray:
        """correct_rates for one reading (3,): w = G^-1 (y - b - a |u|), u = e.G^-1 (y - b)."""
        return np.array(correct_rate_floats(self._gi, self._b,
                                            self._a if self._asym_on else None, self._e,
                                            y[0], y[1], y[2]))

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> list[Fault]:
        """One star-tracker sample (all-zero: no solution); returns the faults it decided."""
        found = self.detector.add_star_tracker(t_ns, q)
        qn, _ = check_quaternion(q)
        if qn is not None:
            if self.excluded:
                self.reference.add(int(t_ns), qn)
            else:  # the reference rate is needed only once a channel is replaced
                self._recent.append((int(t_ns), qn))
                while len(self._recent) > 2 and self._recent[1][0] <= t_ns - self._window_ns:
                    self._recent.popleft()
        self._withdraw(found)
        return found

    def add_gyro(self, t_ns: int, reading: np.ndarray) -> tuple[np.ndarray, list[Fault]]:
        """One raw reading (3,) rad/s: (body rate (3,) rad/s, faults decided by it)."""
        found = self.detector.add_gyro(t_ns, reading)
        self._withdraw(found)
        if self.excluded and self.replace_faulty:
            y = np.array(reading, dtype=float)
            w_st = self.reference.rate
            for j in self.excluded:
                y[j] = self.matrix[j] @ w_st + self.bias[j] + self.asym[j] * abs(
                    self.axes[j] @ w_st)
            return correct_rates(self._g_inv, self.bias, self.asym, self.axes, y), found
        y = reading.tolist() if isinstance(reading, np.ndarray) else [float(v) for v in reading]
        return self._correct(y), found

    def _withdraw(self, faults: list[Fault]) -> None:
        for f in faults:
            if f.channel is not None and f.channel not in self.excluded:
                if not self.excluded:
                    for t, q in self._recent:
                        self.reference.add(t, q)
                    self._recent.clear()
                self.excluded[f.channel] = f
