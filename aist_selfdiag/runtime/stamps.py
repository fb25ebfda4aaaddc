"""Simulation time as integer nanoseconds, and its ROS message forms."""

from __future__ import annotations

from builtin_interfaces.msg import Time


def to_msg(t_ns: int) -> Time:
    """builtin_interfaces/Time from nanoseconds."""
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def from_msg(stamp: Time) -> int:
    """Nanoseconds from builtin_interfaces/Time."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec
