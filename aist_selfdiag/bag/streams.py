"""Reading the streams of a recorded bag into numpy arrays (rosbags, no ROS needed)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from aist_selfdiag.bag.types import typestore
from aist_selfdiag.runtime.wire import (
    IMU_ANGULAR_VELOCITY,
    QUATERNION_STAMPED,
    VECTOR3_STAMPED,
    stamped_floats,
)

# kind -> (message type, its fields read in place from the CDR bytes)
_IN_PLACE = {'imu': ('sensor_msgs/msg/Imu', IMU_ANGULAR_VELOCITY),
             'vector3': ('geometry_msgs/msg/Vector3Stamped', VECTOR3_STAMPED),
             'quaternion': ('geometry_msgs/msg/QuaternionStamped', QUATERNION_STAMPED)}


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
    (into arrays), 'messages' (the deserialised messages, into ``messages``) or 'last'
    (only the last message of the topic, into ``messages`` as a one-element list).

    /maneuver/phase is always read into ``phases``; ``counts`` holds every topic's count.
    Arrays are sized from the bag's counts up front, so memory stays near the data's size.
    """
    out = Streams()
    with AnyReader([Path(bag)], default_typestore=typestore()) as reader:
        for c in reader.connections:
            out.counts[c.topic] = out.counts.get(c.topic, 0) + c.msgcount
        wanted = [c for c in reader.connections if c.topic in topics
                  or c.topic == '/maneuver/phase']
        arrays: dict[str, list] = {}
        for t, kind in topics.items():
            if kind not in ('messages', 'last'):
                n = out.counts.get(t, 0)
                arrays[t] = [np.zeros(n, np.int64),
                             np.zeros((n, 4 if kind == 'quaternion' else 3)), 0]
        deserialize = reader.deserialize
        # array topics of the expected type: stamp and values read from the bytes in place
        # (wire.stamped_floats), about ten times cheaper than a deserialised message
        in_place = {}
        for c in wanted:
            msgtype, field = _IN_PLACE.get(topics.get(c.topic), (None, None))
            if c.msgtype == msgtype:
                in_place[c.id] = field
        for conn, _t, raw in reader.messages(connections=wanted):
            field = in_place.get(conn.id)
            if field is not None:
                got = stamped_floats(raw, field)
                if got is not None:
                    acc = arrays[conn.topic]
                    k = acc[2]
                    acc[0][k], acc[1][k] = got
                    acc[2] = k + 1
                    continue
            msg = deserialize(raw, conn.msgtype)
            topic = conn.topic
            if topic == '/maneuver/phase':
                a = msg.axis_body
                out.phases.append({
                    'stamp': _stamp(msg.header) * 1e-9,
                    't_start': msg.t_start, 't_end': msg.t_end,
                    'phase': msg.phase, 'phase_index': msg.phase_index,
                    'segment': msg.segment, 'segment_index': msg.segment_index,
                    'axis_body': [a.x, a.y, a.z], 'angle_rad': msg.angle_rad,
                    'rate_rad_s': msg.rate_rad_s})
                continue
            kind = topics[topic]
            if kind == 'messages':
                out.messages.setdefault(topic, []).append(msg)
                continue
            if kind == 'last':
                out.messages[topic] = [msg]
                continue
            acc = arrays[topic]
            k = acc[2]
            acc[0][k] = _stamp(msg.header)
            if kind == 'imu':
                w = msg.angular_velocity
                acc[1][k] = (w.x, w.y, w.z)
            elif kind == 'vector3':
                w = msg.vector
                acc[1][k] = (w.x, w.y, w.z)
            else:
                q = msg.quaternion
                acc[1][k] = (q.x, q.y, q.z, q.w)
            acc[2] = k + 1
    for t, (ts, vs, k) in arrays.items():
        out.series[t] = (ts[:k], vs[:k])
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
