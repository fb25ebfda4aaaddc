"""The calibrator's inputs in stamp order: gyro samples, maneuver segments and star-tracker
attitudes, each let through only once every earlier sample of every stream is known to
have arrived (gyro, then segment start, then star tracker at equal stamps), so that what
the estimators see never depends on the order in which the topics arrive.

Live, the sample grid (runtime.config.Timing: FOG and star-tracker periods) and the
per-control-instant /maneuver/phase markers say what has arrived. In replay (any rates)
a sample waits for a later sample of the other stream, and drain_to (the player's
'done', the orchestrator's 'finish') lets the last ones through. Plain Python: no ROS.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from aist_selfdiag.runtime.config import Timing

GYRO, SEGMENT, STAR = 0, 1, 2


class StampOrderedInputs:
    """Three queues (gyro, segments, star tracker), stamps in integer ns, taken in stamp
    order by the calibrator node: next_ready() says which head may go, ready_gyro_run() how
    many gyro samples may go together (replay blocks)."""

    def __init__(self, timing: Timing, replay: bool, use_markers: bool = True) -> None:
        self.timing = timing
        self.replay = bool(replay)
        self.use_markers = bool(use_markers)
        self.gyro: deque[tuple[int, Any]] = deque()  # (t, reading (3,) rad/s)
        self.star: deque[tuple[int, np.ndarray]] = deque()  # (t, q (x, y, z, w))
        # (t0, kind, axis (3,), t_end s)
        self.segments: deque[tuple[int, str, np.ndarray, float]] = deque()
        self.gyro_latest = -1
        self.star_latest = -1
        self.marker_ns = -1  # stamp of the last /maneuver/phase marker
        self.marker_end_ns = -1  # the end of its segment (at least its stamp)
        self.segment_key: tuple[int, int] | None = None
        self.drain_ns: int | None = None  # everything up to here goes without waiting

    # --- arrivals ---------------------------------------------------------------------
    def add_gyro(self, t: int, reading: Any) -> None:
        self.gyro_latest = t
        self.gyro.append((t, reading))

    def add_star(self, t: int, q: np.ndarray) -> None:
        self.star.append((t, q))
        self.star_latest = t

    def add_marker(self, stamp_ns: int, key: tuple[int, int], t_start_ns: int, kind: str,
                   axis: np.ndarray, t_end_s: float) -> None:
        """A /maneuver/phase marker: a new (phase, segment) key opens a segment at
        t_start_ns; every marker says how far the phase schedule has gone."""
        if key != self.segment_key:
            self.segment_key = key
            self.segments.append((t_start_ns, kind, axis, t_end_s))
        self.marker_ns = stamp_ns
        self.marker_end_ns = max(stamp_ns, int(round(t_end_s * 1e9)))

    def drain_to(self, t: int) -> None:
        """From now on every sample up to t, or up to the latest received, may go."""
        self.drain_ns = max(t, self.gyro_latest, self.star_latest)

    def pending(self) -> bool:
        return bool(self.gyro or self.star or self.segments)

    def arrived_to(self, t: int) -> bool:
        """Live: every gyro and star-tracker sample of the grid up to t has arrived."""
        return (self.gyro_latest >= t - t % self.timing.step_ns
                and self.star_latest >= self.timing.last_st_stamp(t))

    # --- order ------------------------------------------------------------------------
    def ready(self, t: int, kind: int) -> bool:
        """Whether every earlier sample of every stream has arrived (see the module doc)."""
        if self.drain_ns is not None and t <= self.drain_ns:
            return True
        marked = not self.use_markers or (
            t <= self.marker_end_ns if kind == GYRO
            else t < self.marker_end_ns or self.marker_ns >= t)
        if kind == GYRO:
            if self.replay:  # any rate: wait for a later attitude sample
                return self.star_latest >= t and marked
            return self.star_latest >= self.timing.last_st_stamp(t - 1) and marked
        if kind == SEGMENT:  # after the gyro samples up to t, before the attitudes at t
            if self.replay:
                return self.gyro_latest >= t and self.star_latest >= t
            return (self.gyro_latest >= t - t % self.timing.step_ns
                    and self.star_latest >= self.timing.last_st_stamp(t - 1))
        return self.gyro_latest >= t and marked

    def next_ready(self) -> tuple[int, int] | None:
        """(stamp, kind) of the earliest queued sample if it may go now, else None."""
        heads = []
        if self.gyro:
            heads.append((self.gyro[0][0], GYRO))
        if self.segments:
            heads.append((self.segments[0][0], SEGMENT))
        if self.star:
            heads.append((self.star[0][0], STAR))
        if not heads:
            return None
        head = min(heads)
        return head if self.ready(*head) else None

    def ready_gyro_run(self) -> int:
        """Replay: how many queued gyro samples may go now, before the next segment or
        star-tracker sample (a gyro sample goes first at equal stamps)."""
        limit = min(self.star_latest, self.marker_end_ns) if self.use_markers \
            else self.star_latest
        if self.drain_ns is not None:
            limit = max(limit, self.drain_ns)
        if self.segments:
            limit = min(limit, self.segments[0][0])
        if self.star:
            limit = min(limit, self.star[0][0])
        n = 0
        for t, _ in self.gyro:
            if t > limit:
                break
            n += 1
        return n
