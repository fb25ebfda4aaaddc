"""Messages on the wire: rosbags dataclasses serialised to CDR with zeroed padding.

rclpy's serialiser leaves stale bytes in the alignment padding after strings, so the same
message can give different bytes from run to run. Every node therefore publishes bytes
made here, which are canonical: the same message always gives the same payload.

The three types of the per-sample topics (Vector3Stamped, QuaternionStamped, Imu: a
std_msgs/Header, then float64s only) are written and read here with one struct per frame
id instead of rosbags' generic code, several times faster; the bytes and the messages are
the same as rosbags' (test/test_wire.py), and any other type, or bytes not laid out as
expected, go through rosbags.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np

from aist_selfdiag.bag.types import typestore

STORE = typestore()
TYPES = STORE.types
Time = TYPES['builtin_interfaces/msg/Time']
Header = TYPES['std_msgs/msg/Header']
Vector3 = TYPES['geometry_msgs/msg/Vector3']
Quaternion = TYPES['geometry_msgs/msg/Quaternion']
serialize = STORE.serialize_cdr
deserialize = STORE.deserialize_cdr


def stamp(t_ns: int) -> Any:
    """builtin_interfaces/Time from integer nanoseconds."""
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def stamp_ns(header: Any) -> int:
    """Integer nanoseconds of a (rosbags or rclpy) header's stamp."""
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def vector3(v) -> Any:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def quaternion(q) -> Any:
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


@lru_cache(maxsize=None)
def _default(msgtype: str) -> Any:
    from rclpy.serialization import serialize_message

    pkg, _, name = msgtype.split('/')
    cls = getattr(__import__(f'{pkg}.msg', fromlist=[name]), name)
    return deserialize(serialize_message(cls()), msgtype)


@lru_cache(maxsize=None)
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls) if f.name != '__msgtype__')


def _fresh(value: Any) -> Any:
    """A copy of a rosbags message that shares nothing mutable with it (as copy.deepcopy,
    about four times cheaper): nested messages, lists and arrays are copied."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, list):
        return [_fresh(v) for v in value]
    if hasattr(value, '__msgtype__'):
        return type(value)(*[_fresh(getattr(value, f)) for f in _field_names(type(value))])
    return value  # numbers, strings, bytes: immutable


def make(msgtype: str, **fields: Any) -> Any:
    """A message of the given type with every field defaulted, then the given ones set."""
    msg = _fresh(_default(msgtype))
    for k, v in fields.items():
        if not hasattr(msg, k):
            raise AttributeError(f'{msgtype} has no field {k}')
        setattr(msg, k, np.asarray(v, dtype=float) if isinstance(v, (list, tuple))
                and v and isinstance(v[0], float) else v)
    return msg


def to_bytes(msg: Any) -> bytes:
    """Canonical CDR bytes of a rosbags message, zero-padded to a multiple of 4 bytes.

    Fast DDS pads a payload sent to another process that way but delivers one inside the
    process as it is; padding here makes the bytes the same either way (a separate or a
    single-process run records the same bag).
    """
    fast = _ENCODERS.get(msg.__msgtype__)
    if fast is not None:
        data = fast(msg)
        if data is not None:
            return data
    return rosbags_bytes(msg)


def rosbags_bytes(msg: Any) -> bytes:
    """``to_bytes`` by rosbags' serialiser, for every type."""
    data = bytes(serialize(msg, msg.__msgtype__))
    pad = -len(data) % 4
    return data + b'\0' * pad if pad else data


def decoder(msgtype: str) -> Callable[[bytes], Any]:
    """A function that decodes CDR bytes of msgtype into a rosbags message (as
    ``deserialize``)."""
    fast = _DECODERS.get(msgtype)
    if fast is None:
        return lambda data: deserialize(data, msgtype)

    def decode(data: bytes) -> Any:
        msg = fast(data)
        return deserialize(data, msgtype) if msg is None else msg

    return decode


# --- fixed layouts: a Header, then float64s (little-endian CDR) ---------------------------
_ENCAP = b'\0\1\0\0'
_F64 = np.dtype(np.float64)
_HEAD = struct.Struct('<iII')  # stamp sec, nanosec, frame_id length with its NUL
_D3 = struct.Struct('<3d')
_D4 = struct.Struct('<4d')


@lru_cache(maxsize=256)
def _head(frame_id: str, doubles: int) -> tuple[struct.Struct, bytes, int]:
    """(the struct of the encapsulation, header, zero padding to 8 and ``doubles`` float64s;
    the frame id's bytes; their length with the NUL)."""
    fid = frame_id.encode()
    n = len(fid) + 1
    return struct.Struct(f'<4siII{n}s{-(12 + n) % 8}x{doubles}d'), fid, n


def _floats_at(data: bytes, size: int) -> int | None:
    """Offset of the first float64 after the header of little-endian CDR bytes that hold
    exactly ``size`` bytes of them (None: not so; then rosbags decodes or rejects them)."""
    if len(data) < 20 or data[0] != 0 or data[1] != 1:
        return None
    n = int.from_bytes(data[12:16], 'little')
    at = 4 + ((12 + n + 7) & ~7)
    if n < 1 or at + size != len(data) or data[15 + n] != 0:
        return None
    return at


def _header(data: bytes) -> Any:
    sec, nsec, n = _HEAD.unpack_from(data, 4)
    return Header(Time(sec, nsec), data[16:15 + n].decode())


def _enc_vector3_stamped(msg: Any) -> bytes:
    h, v = msg.header, msg.vector
    st, fid, n = _head(h.frame_id, 3)
    return st.pack(_ENCAP, h.stamp.sec, h.stamp.nanosec, n, fid, v.x, v.y, v.z)


def _dec_vector3_stamped(data: bytes) -> Any:
    at = _floats_at(data, 24)
    if at is None:
        return None
    return _Vector3Stamped(_header(data), Vector3(*_D3.unpack_from(data, at)))


def _enc_quaternion_stamped(msg: Any) -> bytes:
    h, q = msg.header, msg.quaternion
    st, fid, n = _head(h.frame_id, 4)
    return st.pack(_ENCAP, h.stamp.sec, h.stamp.nanosec, n, fid, q.x, q.y, q.z, q.w)


def _dec_quaternion_stamped(data: bytes) -> Any:
    at = _floats_at(data, 32)
    if at is None:
        return None
    return _QuaternionStamped(_header(data), Quaternion(*_D4.unpack_from(data, at)))


def _enc_imu(msg: Any) -> bytes | None:
    covs = (msg.orientation_covariance, msg.angular_velocity_covariance,
            msg.linear_acceleration_covariance)
    for c in covs:
        if not isinstance(c, np.ndarray) or c.dtype != _F64 or c.shape != (9,):
            return None
    h, o, w, a = msg.header, msg.orientation, msg.angular_velocity, msg.linear_acceleration
    st, fid, n = _head(h.frame_id, 0)
    return b''.join((st.pack(_ENCAP, h.stamp.sec, h.stamp.nanosec, n, fid),
                     _D4.pack(o.x, o.y, o.z, o.w), covs[0].tobytes(),
                     _D3.pack(w.x, w.y, w.z), covs[1].tobytes(),
                     _D3.pack(a.x, a.y, a.z), covs[2].tobytes()))


def _dec_imu(data: bytes) -> Any:
    at = _floats_at(data, 296)
    if at is None:
        return None
    cov = np.frombuffer
    return _Imu(_header(data), Quaternion(*_D4.unpack_from(data, at)),
                cov(data, _F64, 9, at + 32), Vector3(*_D3.unpack_from(data, at + 104)),
                cov(data, _F64, 9, at + 128), Vector3(*_D3.unpack_from(data, at + 200)),
                cov(data, _F64, 9, at + 224))


_Vector3Stamped = TYPES['geometry_msgs/msg/Vector3Stamped']
_QuaternionStamped = TYPES['geometry_msgs/msg/QuaternionStamped']
_Imu = TYPES['sensor_msgs/msg/Imu']
_ENCODERS: dict[str, Callable[[Any], bytes | None]] = {
    'geometry_msgs/msg/Vector3Stamped': _enc_vector3_stamped,
    'geometry_msgs/msg/QuaternionStamped': _enc_quaternion_stamped,
    'sensor_msgs/msg/Imu': _enc_imu,
}
_DECODERS: dict[str, Callable[[bytes], Any]] = {
    'geometry_msgs/msg/Vector3Stamped': _dec_vector3_stamped,
    'geometry_msgs/msg/QuaternionStamped': _dec_quaternion_stamped,
    'sensor_msgs/msg/Imu': _dec_imu,
}


# Fixed places of the float64 fields a node reads fast, counted in bytes from the 8-aligned
# end of the header's frame_id (little-endian CDR): (first byte, how many).
IMU_ANGULAR_VELOCITY = (104, 3)   # sensor_msgs/msg/Imu angular_velocity x, y, z
IMU_TO_ANGULAR_VELOCITY = (0, 16)  # Imu orientation x, y, z, w, its covariance (9), then
#                                    angular_velocity x, y, z
QUATERNION_STAMPED = (0, 4)       # geometry_msgs/msg/QuaternionStamped quaternion x, y, z, w
VECTOR3_STAMPED = (0, 3)          # geometry_msgs/msg/Vector3Stamped vector x, y, z
_STAMP = struct.Struct('<iI')
_FLOATS = {n: struct.Struct(f'<{n}d') for n in (3, 4, 16)}


def stamped_floats(data: bytes, field: tuple[int, int]) -> tuple[int, tuple[float, ...]] | None:
    """(header stamp ns, the field's float64 values) of a CDR message that starts with a
    std_msgs/Header, read in place; None when it is not little-endian CDR (then decode it)."""
    if len(data) < 16 or data[1] != 1 or data[0] != 0:
        return None
    sec, nsec = _STAMP.unpack_from(data, 4)
    n = int.from_bytes(data[12:16], 'little')
    first, count = field
    at = 4 + ((12 + n + 7) & ~7) + first
    if at + 8 * count > len(data):
        return None
    return sec * 1_000_000_000 + nsec, _FLOATS[count].unpack_from(data, at)
