"""The interface package built from msg_defs/ and the rosbags typestore agree.

Fast (no ROS graph, no context): imports every aist_selfdiag_msgs message, registers the
same .msg texts from msg_defs/msg in rosbags' Jazzy typestore, and checks that CDR bytes
from rclpy deserialize in rosbags to the same field values and back, and that both sides
compute the same RIHS01 type hashes (what bag readers match types by).
"""

from __future__ import annotations

import array
import importlib
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
MSG_DIR = ROOT / "msg_defs" / "msg"
PKG = "aist_selfdiag_msgs"
MSG_NAMES = sorted(p.stem for p in MSG_DIR.glob("*.msg"))


def _import_msgs():
    try:
        return importlib.import_module(f"{PKG}.msg")
    except ImportError as exc:  # pragma: no cover - set-up problem, not a test failure mode
        pytest.fail(f"cannot import {PKG}.msg ({exc}); run `make venv`", pytrace=False)


@pytest.fixture(scope="module")
def msgs():
    return _import_msgs()


@pytest.fixture(scope="module")
def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in MSG_NAMES:
        text = (MSG_DIR / f"{name}.msg").read_text()
        types.update(get_types_from_msg(text, f"{PKG}/msg/{name}"))
    store.register(types)
    return store


# ---------------------------------------------------------------- sample messages


def _sample(msgs, name):
    """A message with every field set to something other than its default."""
    from geometry_msgs.msg import Vector3

    def header(m, sec=1234, nsec=500_000_000, frame="body"):
        m.header.stamp.sec = sec
        m.header.stamp.nanosec = nsec
        m.header.frame_id = frame

    m = getattr(msgs, name)()
    if name == "CalibrationResult":
        header(m)
        m.method = "lsq"
        m.source = "runs/x/bag.mcap"
        m.samples = 2**40 + 3
        m.intervals = 17
        m.scale_factor_error = [1.5e-3, -2.25e-3, 1.0e-3]
        m.scale_factor_k = [1 / (1 + v) for v in m.scale_factor_error]
        m.bias_rad_s = [1.2e-5, -9.7e-6, 1.9e-5]
        m.misalignment_rad = [1e-3, -2e-3, 3e-3, 1.5e-3, -2.5e-3, 0.5e-3]
        m.axes_body = [1.0, 0.001, -0.002, 0.0, 1.0, 0.003, -0.001, 0.0, 1.0]
        m.measurement_matrix = [0.1 * i - 0.3 for i in range(9)]
        m.sigma_scale_factor_error = [1e-6, 2e-6, 3e-6]
        m.sigma_bias_rad_s = [1e-8, 2e-8, 3e-8]
        m.sigma_misalignment_rad = [1e-7 * (i + 1) for i in range(6)]
        m.applied = True
    elif name == "ManeuverPhase":
        header(m)
        m.phase = "calibration"
        m.phase_index = 2
        m.segment = "slew"
        m.segment_index = 5
        m.t_end = 321.25
        m.axis_body = Vector3(x=0.0, y=-1.0, z=0.0)
        m.angle_rad = 1.5707963267948966
        m.rate_rad_s = 0.017453292519943295
    elif name == "ManeuverPlan":
        header(m, frame="")
        m.phase = "calibration"
        m.phase_index = 1
        m.t_start = 100.0
        m.t_end = 700.0
        m.start_delay_s = 5.0
        m.slews = [
            msgs.Slew(kind="axis", axis=Vector3(x=1.0, y=0.0, z=0.0), angle_rad=0.5,
                      rate_rad_s=0.0174, dwell_s=10.0),
            msgs.Slew(kind="axis", axis=Vector3(x=0.0, y=0.6, z=0.8), angle_rad=-0.25,
                      rate_rad_s=0.01, dwell_s=0.0),
            msgs.Slew(kind="return", rate_rad_s=0.02, dwell_s=30.0),
        ]
    elif name == "NodeReport":
        m.node = "recorder"
        m.state = "report"
        m.topics = ["/fog/imu", "/star_tracker/attitude", "/clock"]
        m.counts = [36000, 18000, 3601]
    elif name == "NoiseEstimate":
        header(m)
        m.samples = 1000
        m.mean_rad_s = [1e-6, -2e-6, 3e-6]
        m.variance_rad2_s2 = [1e-12, 2e-12, 4e-12]
        m.sigma_rad_s = [1e-6, np.sqrt(2e-12), 2e-6]
    elif name == "SimCommand":
        m.seq = 9
        m.command = "run_until"
        m.t_end = 1800.5
    elif name == "SimStatus":
        m.node = "dynamics"
        m.seq = 9
        m.sim_time = 1800.5
        m.state = "reached"
        m.steps = 3601
    elif name == "Slew":
        m.kind = "axis"
        m.axis = Vector3(x=0.0, y=0.0, z=-1.0)
        m.angle_rad = 0.75
        m.rate_rad_s = 0.0175
        m.dwell_s = 12.0
    else:  # a message added to msg_defs later: defaults only, still round-tripped
        pass
    return m


def _assert_same(ros, bag, path):
    """Compare an rclpy message with a rosbags dataclass, field by field."""
    if hasattr(ros, "get_fields_and_field_types"):
        ros_fields = list(ros.get_fields_and_field_types())
        bag_fields = [f for f in type(bag).__dataclass_fields__ if f != "__msgtype__"]
        assert ros_fields == bag_fields, f"{path}: fields differ"
        for f in ros_fields:
            _assert_same(getattr(ros, f), getattr(bag, f), f"{path}.{f}")
    elif isinstance(ros, (np.ndarray, array.array)):
        np.testing.assert_array_equal(np.asarray(ros), np.asarray(bag), err_msg=path)
    elif isinstance(ros, list):
        assert len(ros) == len(bag), f"{path}: lengths differ"
        for i, (a, b) in enumerate(zip(ros, bag, strict=True)):
            _assert_same(a, b, f"{path}[{i}]")
    else:
        assert ros == bag, f"{path}: {ros!r} != {bag!r}"


# ---------------------------------------------------------------- tests


def test_message_set_is_complete():
    assert {"CalibrationResult", "ManeuverPlan", "Slew"} <= set(MSG_NAMES)


@pytest.mark.parametrize("name", MSG_NAMES)
def test_import_and_c_roundtrip(msgs, name):
    from rclpy.serialization import deserialize_message, serialize_message

    cls = getattr(msgs, name)
    mod = importlib.import_module(cls.__module__)
    assert Path(mod.__file__).is_file()
    m = _sample(msgs, name)
    assert deserialize_message(serialize_message(m), cls) == m


@pytest.mark.parametrize("name", MSG_NAMES)
def test_rclpy_cdr_reads_in_rosbags(msgs, typestore, name):
    from rclpy.serialization import deserialize_message, serialize_message

    typename = f"{PKG}/msg/{name}"
    m = _sample(msgs, name)
    raw = serialize_message(m)
    bag = typestore.deserialize_cdr(raw, typename)
    _assert_same(m, bag, name)
    # and back: what rosbags writes (bag tooling, replay) rclpy reads identically
    again = typestore.serialize_cdr(bag, typename)
    assert deserialize_message(bytes(again), getattr(msgs, name)) == m


@pytest.mark.parametrize("name", MSG_NAMES)
def test_type_hashes_agree(typestore, name):
    """rosbags' RIHS01 hash equals the one rosidl computed for the built package."""
    from ament_index_python.packages import get_package_share_directory

    try:
        share = Path(get_package_share_directory(PKG))
    except (OSError, LookupError, ValueError):  # AMENT_PREFIX_PATH unset: the venv prefix
        import sys

        share = Path(sys.prefix) / "share" / PKG
    desc = json.loads((share / "msg" / f"{name}.json").read_text())
    expected = {h["type_name"]: h["hash_string"] for h in desc["type_hashes"]}
    typename = f"{PKG}/msg/{name}"
    assert typestore.hash_rihs01(typename) == expected[typename]
