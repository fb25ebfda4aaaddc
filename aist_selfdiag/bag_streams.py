"""Reading the streams of a recorded bag into numpy arrays (rosbags, no ROS needed)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from aist_selfdiag.bag_types import typestore


@dataclass
class Streams:
    """Time series from a bag: stamps in ns (int64), values as float arrays."""

    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    phases: list[dict] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    messages: dict[str, list] = field(default_factory=dict)

    def get(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        return self.series.get(topic, (np.zeros(0, np.int64), np.zeros((0, 3))))


def _stamp(h) -> int:
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def read_streams(bag: Path, topics: dict[str, str]) -> Streams:
    """Read the given topics ({topic: kind}) where kind is 'imu', 'vector3', 'quaternion'
    (into arrays) or 'messages' (the deserialised messages, into ``messages``).

    /maneuver/phase is always read into ``phases``; ``counts`` holds every topic's count.
    """
    out = Streams()
    with AnyReader([Path(bag)], default_typestore=typestore()) as reader:
        for c in reader.connections:
            out.counts[c.topic] = out.counts.get(c.topic, 0) + c.msgcount
        wanted = [c for c in reader.connections if c.topic in topics
                  or c.topic == '/maneuver/phase']
        acc: dict[str, tuple[list[int], list]] = {t: ([], []) for t in topics
                                                   if topics[t] != 'messages'}
        for conn, _t, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == '/maneuver/phase':
                a = msg.axis_body
                out.phases.append({
                    'stamp': _stamp(msg.header) * 1e-9,
                    't_start': msg.t_start, 't_end': msg.t_end,
                    'phase': msg.phase, 'phase_index': msg.phase_index,
                    'segment': msg.segment, 'segment_index': msg.segment_index,
                    'axis_body': [a.x, a.y, a.z], 'angle_rad': msg.angle_rad,
                    'rate_rad_s': msg.rate_rad_s})
                continue
            kind = topics[conn.topic]
            if kind == 'messages':
                out.messages.setdefault(conn.topic, []).append(msg)
                continue
            ts, vs = acc[conn.topic]
            ts.append(_stamp(msg.header))
            if kind == 'imu':
                w = msg.angular_velocity
                vs.append((w.x, w.y, w.z))
            elif kind == 'vector3':
                w = msg.vector
                vs.append((w.x, w.y, w.z))
            else:
                q = msg.quaternion
                vs.append((q.x, q.y, q.z, q.w))
    for t, (ts, vs) in acc.items():
        if topics[t] == 'messages':
            continue
        width = 4 if topics[t] == 'quaternion' else 3
        out.series[t] = (np.asarray(ts, dtype=np.int64),
                         np.asarray(vs, dtype=float).reshape(-1, width))
    out.phases = segments_from_markers(out.phases)
    return out


def segments_from_markers(markers: list[dict]) -> list[dict]:
    """One entry per (phase, segment) from the per-control-instant /maneuver/phase stream."""
    seen: dict[tuple[int, int], dict] = {}
    for m in sorted(markers, key=lambda m: m['stamp']):
        key = (m['phase_index'], m['segment_index'])
        if key not in seen:
            seen[key] = {k: v for k, v in m.items() if k != 'stamp'}
    return sorted(seen.values(), key=lambda p: (p['t_start'], p['phase_index'],
                                                p['segment_index']))
