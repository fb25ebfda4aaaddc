"""Slew and hold intervals found in the gyro stream, for recordings without maneuver
markers.

Times are integer nanoseconds (t_ns) or seconds (*_s); rates rad/s, body frame.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from aist_selfdiag.common.quaternion import check_quaternion
from aist_selfdiag.onboard.calibration.estimate import (
    _s_to_ns,
)

# --- intervals from the data ----------------------------------------------------------------
SegmentCallback = Callable[[str, float, float, np.ndarray], None]


class SegmentDetector:
    """Slew and hold intervals from the gyro stream, for recordings without maneuver markers.

    Body rate from the nominal axes: w = E0^-1 reading. A slew opens when |w| exceeds
    slew_threshold and closes when it falls below hysteresis x that; a hold opens below
    quiet_threshold and closes above quiet_threshold / hysteresis. A slew must last
    min_slew_s, a hold min_hold_s; a slew's axis is its mean rate direction (body). A gap of
    valid star-tracker samples longer than max_st_gap_s closes the segment at the last valid
    sample; nothing opens before the first valid one. on_open(kind, t0_s) is called when a
    candidate opens, on_segment(kind, t0_s, t1_s, axis) when a segment closes and is kept
    (PaperCalibrator.open_segment and add_segment fit them).
    """

    def __init__(
        self,
        nominal_axes: np.ndarray | None = None,
        slew_threshold_rad_s: float = math.radians(0.1),
        quiet_threshold_rad_s: float = math.radians(0.01),
        min_slew_s: float = 20.0,
        min_hold_s: float = 30.0,
        max_st_gap_s: float = 2.0,
        hysteresis: float = 0.5,
        on_segment: SegmentCallback | None = None,
        on_open: Callable[[str, float], None] | None = None,
    ) -> None:
        e0 = np.eye(3) if nominal_axes is None else np.asarray(nominal_axes, dtype=float)
        self._e0_inv = np.linalg.inv(e0 / np.linalg.norm(e0, axis=1, keepdims=True))
        self._m = self._e0_inv.tolist()
        self.slew_on, self.slew_off = slew_threshold_rad_s, hysteresis * slew_threshold_rad_s
        self.quiet_in, self.quiet_out = quiet_threshold_rad_s, quiet_threshold_rad_s / hysteresis
        self._min_ns = {"slew": _s_to_ns(min_slew_s), "hold": _s_to_ns(min_hold_s)}
        self._gap_ns = _s_to_ns(max_st_gap_s)
        self.on_segment, self.on_open = on_segment, on_open
        self.segments: list[tuple[str, float, float, np.ndarray]] = []
        self._kind: str | None = None  # open segment
        self._t0 = 0
        self._angle = np.zeros(3)
        self._t_st: int | None = None  # last valid star-tracker sample
        self._st_ok = False
        self._t_gyro: int | None = None

    def _open(self, kind: str, t0: int) -> None:
        self._kind, self._t0, self._angle = kind, t0, np.zeros(3)
        if self.on_open is not None:
            self.on_open(kind, t0 * 1e-9)

    def _close(self, t1: int) -> None:
        kind, self._kind = self._kind, None
        if kind is None or t1 - self._t0 < self._min_ns[kind]:
            return
        n = float(np.linalg.norm(self._angle))
        axis = self._angle / n if kind == "slew" and n > 0.0 else np.zeros(3)
        seg = (kind, self._t0 * 1e-9, t1 * 1e-9, axis)
        self.segments.append(seg)
        if self.on_segment is not None:
            self.on_segment(*seg)

    def add_gyro(self, t_ns: int, reading: np.ndarray, dt_s: float) -> None:
        """One gyro sample (3,) rad/s over (t_ns - dt_s, t_ns]."""
        t_ns = int(t_ns)
        self._t_gyro = t_ns
        if self._st_ok and t_ns - self._t_st > self._gap_ns:
            self._st_ok = False
            self._close(self._t_st)
        (a, b, c), (d, e, f), (g, h, i) = self._m
        x, y, z = (reading.tolist() if isinstance(reading, np.ndarray)
                   else [float(v) for v in reading])
        w0, w1, w2 = a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z
        mag = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        t_start = t_ns - round(dt_s * 1e9)
        if self._kind == "slew":
            if mag < self.slew_off:
                self._close(t_ns)
            else:
                self._turn(w0, w1, w2, dt_s)
        elif self._kind == "hold" and mag > self.quiet_out:
            self._close(t_start)
        if self._kind is None and self._st_ok:
            t0 = max(t_start, self._t_st)
            if mag > self.slew_on:
                self._open("slew", t0)
                self._turn(w0, w1, w2, dt_s)
            elif mag < self.quiet_in:
                self._open("hold", t0)

    def _rates(self, readings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body rates (N, 3) and their magnitudes (N,) of readings (N, 3), as add_gyro."""
        y = np.asarray(readings, dtype=float)
        (a, b, c), (d, e, f), (g, h, i) = self._m
        x, yy, z = y[:, 0], y[:, 1], y[:, 2]
        w = np.empty_like(y)
        w[:, 0] = a * x + b * yy + c * z
        w[:, 1] = d * x + e * yy + f * z
        w[:, 2] = g * x + h * yy + i * z
        w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
        return w, np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)

    def quiet_rows(self, t_ns: np.ndarray, readings: np.ndarray) -> int:
        """How many leading rows of a block would open or close nothing (the state is not
        changed)."""
        t = np.asarray(t_ns, dtype=np.int64)
        _, mag = self._rates(readings)
        if self._kind == "slew":
            event = mag < self.slew_off
        elif self._kind == "hold":
            event = mag > self.quiet_out
        elif self._st_ok:
            event = (mag > self.slew_on) | (mag < self.quiet_in)
        else:
            event = np.zeros(len(t), bool)
        if self._st_ok:
            event |= t - self._t_st > self._gap_ns
        hit = np.flatnonzero(event)
        return int(hit[0]) if hit.size else len(t)

    def add_gyros(self, t_ns: np.ndarray, readings: np.ndarray, dt_s: float) -> None:
        """Rows (N,) ns, (N, 3) rad/s of add_gyro in turn: the rows between two openings or
        closings as one block (a slew's angle by the same sums)."""
        t = np.asarray(t_ns, dtype=np.int64)
        y = np.asarray(readings, dtype=float)
        i = 0
        while i < len(t):
            k = i + self.quiet_rows(t[i:], y[i:])
            if k > i:
                self.take_quiet(t[i:k], y[i:k], dt_s)
                i = k
            if i < len(t):
                self.add_gyro(int(t[i]), y[i], dt_s)
                i += 1

    def take_quiet(self, t_ns: np.ndarray, readings: np.ndarray, dt_s: float) -> None:
        """add_gyro on rows that quiet_rows found to open or close nothing (from this
        state): only a slew's angle grows."""
        if self._kind == "slew":
            w, _ = self._rates(readings)
            terms = np.concatenate((self._angle[None, :], w * dt_s))
            self._angle[:] = np.cumsum(terms, axis=0)[-1]
        self._t_gyro = int(t_ns[-1])

    def _turn(self, w0: float, w1: float, w2: float, dt_s: float) -> None:
        a = self._angle
        a[0] += w0 * dt_s
        a[1] += w1 * dt_s
        a[2] += w2 * dt_s

    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> None:
        """One star-tracker sample; only its validity and time matter here."""
        t_ns = int(t_ns)
        if check_quaternion(q)[0] is None:
            return
        if self._st_ok and t_ns - self._t_st > self._gap_ns:
            self._close(self._t_st)
        self._t_st, self._st_ok = t_ns, True

    def finish(self) -> None:
        """Closes an open segment at the end of the data."""
        if self._kind is not None and self._t_st is not None and self._t_gyro is not None:
            self._close(min(self._t_gyro, self._t_st))
