"""wire's fixed-layout codec gives rosbags' bytes and rosbags' messages, and leaves the rest
to rosbags."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from aist_selfdiag.runtime import graph, wire

FIXED = ('geometry_msgs/msg/Vector3Stamped', 'geometry_msgs/msg/QuaternionStamped',
         'sensor_msgs/msg/Imu')
FRAME_IDS = ('', 'b', 'eci', 'body', 'fog', 'seven77', 'eight888', 'nine99999', 'кадр')


def _random(msgtype: str, frame_id: str, rng: np.random.Generator):
    msg = wire.make(msgtype)
    msg.header.stamp = wire.Time(sec=int(rng.integers(-2**31, 2**31)),
                                 nanosec=int(rng.integers(0, 10**9)))
    msg.header.frame_id = frame_id
    for name in ('vector', 'quaternion', 'orientation', 'angular_velocity',
                 'linear_acceleration'):
        if hasattr(msg, name):
            part = getattr(msg, name)
            for f in dataclasses.fields(part):
                if f.name != '__msgtype__':
                    setattr(part, f.name, float(rng.normal() * 10.0 ** rng.integers(-9, 9)))
    for name in ('orientation_covariance', 'angular_velocity_covariance',
                 'linear_acceleration_covariance'):
        if hasattr(msg, name):
            setattr(msg, name, rng.normal(size=9))
    return msg


def _same(a, b, where='msg'):
    assert type(a) is type(b), where
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), where
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f'{where}.{f.name}')
    else:
        assert a == b, where


@pytest.mark.parametrize('msgtype', FIXED)
def test_fixed_layouts_give_rosbags_bytes_and_messages(msgtype):
    rng = np.random.default_rng(20240611)
    decode = wire.decoder(msgtype)
    for frame_id in FRAME_IDS:
        for _ in range(20):
            msg = _random(msgtype, frame_id, rng)
            data = wire.to_bytes(msg)
            assert data == wire.rosbags_bytes(msg), frame_id
            assert len(data) % 4 == 0
            _same(decode(data), wire.deserialize(data, msgtype))


def test_other_bytes_and_types_go_through_rosbags():
    rng = np.random.default_rng(7)
    msg = _random('sensor_msgs/msg/Imu', 'fog', rng)
    # Big-endian CDR (another tool's) is read by rosbags.
    big = bytes(wire.STORE.serialize_cdr(msg, msg.__msgtype__, little_endian=False))
    _same(wire.decoder(msg.__msgtype__)(big), wire.deserialize(big, msg.__msgtype__))
    _same(wire.decoder(msg.__msgtype__)(big), wire.decoder(msg.__msgtype__)(wire.to_bytes(msg)))
    # A covariance that is not nine float64s is not written by the fixed layout.
    msg.angular_velocity_covariance = np.arange(9, dtype=np.float32)
    try:
        expected = wire.rosbags_bytes(msg)
    except Exception as exc:  # noqa: BLE001 - whatever rosbags says, to_bytes says too
        with pytest.raises(type(exc)):
            wire.to_bytes(msg)
    else:
        assert wire.to_bytes(msg) == expected
    # A type without a fixed layout.
    clock = wire.make('rosgraph_msgs/msg/Clock', clock=wire.stamp(12_345_000_000))
    data = wire.to_bytes(clock)
    assert data == wire.rosbags_bytes(clock)
    _same(wire.decoder('rosgraph_msgs/msg/Clock')(data),
          wire.deserialize(data, 'rosgraph_msgs/msg/Clock'))


def _shared_mutables(a, b) -> list:
    """Mutable parts (messages, lists, arrays) that a and b hold in common."""
    out = []
    if isinstance(a, (list, np.ndarray)) or dataclasses.is_dataclass(a):
        if a is b:
            out.append(a)
        if isinstance(a, list):
            for x, y in zip(a, b):
                out += _shared_mutables(x, y)
        elif dataclasses.is_dataclass(a):
            for f in dataclasses.fields(a):
                out += _shared_mutables(getattr(a, f.name), getattr(b, f.name))
    return out


def test_made_messages_are_fresh_copies_of_the_defaults():
    for msgtype in sorted({t.msgtype for t in graph.TOPICS}):
        made, default = wire.make(msgtype), wire._default(msgtype)
        _same(made, copy.deepcopy(default), msgtype)
        assert _shared_mutables(made, default) == [], msgtype
    kv = wire.make('diagnostic_msgs/msg/KeyValue', key='k', value='v')
    status = wire.make('diagnostic_msgs/msg/DiagnosticStatus', name='fog1', values=[kv])
    arr = wire.make('diagnostic_msgs/msg/DiagnosticArray', status=[status])
    fresh = wire._fresh(arr)
    _same(fresh, copy.deepcopy(arr))
    assert _shared_mutables(fresh, arr) == []
