"""The gyros' white-noise level measured in flight, so the estimators need not trust the
datasheet.

Per channel, the second difference of consecutive readings d2_k = y_k - 2 y_(k-1) + y_(k-2)
removes the body's motion (up to its second derivative, tiny at 5-200 Hz) and the bias,
and for white noise of sigma per reading has variance 6 sigma^2. Formula (11), the paper's
recursive mean and variance (onboard.noise.RecursiveMoments), runs over d2 / sqrt(6); a
sample beyond GATE x the current estimate (a control-torque step, a slew's start) is left
out, the gate starting from a robust estimate (1.4826 x the median absolute d2 / sqrt(6))
of the first START samples. The angle random walk follows as sigma x sqrt(dt).
Readings rad/s along each FOG's axis; ARW rad/sqrt(s).
"""

from __future__ import annotations

import math

import numpy as np

from aist_selfdiag.onboard.noise import RecursiveMoments

GATE = 5.0       # samples beyond this many sigma are left out (torque steps)
START = 100      # samples for the robust starting estimate of the gate
BATCH = 256      # readings per block update (the level is read every few seconds)


class GyroNoiseMeter:
    """Streams raw readings (3,) rad/s at a fixed period dt_s; sigma and ARW per channel.

    Readings are taken in blocks of BATCH (formula (11) in its block form); a non-finite
    reading leaves out the second differences it enters.
    """

    def __init__(self, dt_s: float) -> None:
        self.dt = float(dt_s)
        self._buf = np.empty((BATCH + 2, 3))
        self._k = 0
        self._start: list[np.ndarray] = []
        self._gate: np.ndarray | None = None
        self._moments = [RecursiveMoments() for _ in range(3)]  # one per channel
        self.rejected = np.zeros(3, dtype=int)

    def add(self, reading: np.ndarray) -> None:
        """One raw reading (3,) rad/s."""
        self._buf[self._k] = reading
        self._k += 1
        # The first block as soon as START differences exist, so a level is known early.
        if self._k == len(self._buf) or (self._gate is None and self._k == START + 2):
            self._flush()

    def add_many(self, readings: np.ndarray) -> None:
        """Rows (N, 3) rad/s of add in turn (the same blocks)."""
        y = np.asarray(readings, dtype=float)
        i = 0
        while i < len(y):
            stop = START + 2 if self._gate is None and self._k < START + 2 else len(self._buf)
            take = min(len(y) - i, stop - self._k)
            self._buf[self._k:self._k + take] = y[i:i + take]
            self._k += take
            i += take
            if self._k == stop:
                self._flush()

    def _flush(self) -> None:
        y = self._buf[:self._k]
        if len(y) < 3:
            return
        d = (y[2:] - 2.0 * y[1:-1] + y[:-2]) / math.sqrt(6.0)
        d = d[np.all(np.isfinite(d), axis=1)]
        self._buf[:2] = y[-2:]
        self._k = 2
        if self._gate is None:
            self._start.append(d)
            first = np.concatenate(self._start)
            if len(first) < START:  # non-finite readings left some out
                return
            self._start = []
            self._gate = 1.4826 * np.median(np.abs(first[:START]), axis=0)
            d = first
        for i in range(3):
            keep = np.abs(d[:, i]) <= GATE * self._gate[i]
            self.rejected[i] += int(np.count_nonzero(~keep))
            col = np.zeros((int(keep.sum()), 3))
            col[:, 0] = d[keep, i]
            m = self._moments[i]
            m.update_many(col)
            if m.n >= START:
                self._gate[i] = self._second_moment(i) ** 0.5

    def _second_moment(self, i: int) -> float:
        m = self._moments[i]
        return float(m.variance[0]) + float(m.mean[0]) ** 2

    @property
    def samples(self) -> int:
        """Second differences taken (the smallest count over the channels)."""
        return min(m.n for m in self._moments)

    def sigma(self) -> np.ndarray | None:
        """White-noise 1-sigma (3,) of one reading, rad/s (None before START samples)."""
        if self.samples < START:
            return None
        return np.array([self._second_moment(i) ** 0.5 for i in range(3)])

    def arw(self) -> np.ndarray | None:
        """Angle random walk (3,), rad/sqrt(s) (None before START samples)."""
        s = self.sigma()
        return None if s is None else s * math.sqrt(self.dt)
