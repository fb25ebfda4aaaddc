"""Messages on the wire: rosbags dataclasses serialised to CDR with zeroed padding.

rclpy's serialiser leaves stale bytes in the alignment padding after strings, so the same
message can give different bytes from run to run. Every node therefore publishes bytes
made here, which are canonical: the same message always gives the same payload.
"""

from __future__ import annotations

import copy
import struct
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


def make(msgtype: str, **fields: Any) -> Any:
    """A message of the given type with every field defaulted, then the given ones set."""
    msg = copy.deepcopy(_default(msgtype))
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
    data = bytes(serialize(msg, msg.__msgtype__))
    pad = -len(data) % 4
    return data + b'\0' * pad if pad else data


# Fixed places of the float64 fields a node reads fast, counted in bytes from the 8-aligned
# end of the header's frame_id (little-endian CDR): (first byte, how many).
IMU_ANGULAR_VELOCITY = (104, 3)   # sensor_msgs/msg/Imu angular_velocity x, y, z
QUATERNION_STAMPED = (0, 4)       # geometry_msgs/msg/QuaternionStamped quaternion x, y, z, w
_STAMP = struct.Struct('<iI')
_FLOATS = {n: struct.Struct(f'<{n}d') for n in (3, 4)}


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
