"""The report built in its own process: what it loads, what it reads, how it fails."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from bag_factory import IMU, QUATERNION, VECTOR3, Stream, write_streams
from rosbags.highlevel import AnyReader

from aist_selfdiag.bag.streams import read_streams
from aist_selfdiag.bag.types import typestore
from aist_selfdiag.report.job import CONTEXT


def test_report_process_loads_neither_ros_nor_the_models():
    code = ('import sys\n'
            'import aist_selfdiag.report.job, aist_selfdiag.report.run_report\n'
            'import aist_selfdiag.report.figures\n'
            'import aist_selfdiag.runtime.scenario\n'
            'bad = [m for m in ("rclpy", "scipy.spatial", "allantools") if m in sys.modules]\n'
            'print(",".join(bad))\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.strip() == ''


def test_live_run_reports_the_report_process(quick_seed7):
    procs = quick_seed7.report['processes']
    assert procs['report']['max_rss_mb'] > 0 and procs['report']['cpu_s'] > 0
    assert procs['orchestrator']['max_rss_mb'] > 0
    for name in ('dynamics', 'fog', 'recorder', 'calibrator'):
        assert 0 < procs[name]['start_cpu_s'] < procs[name]['cpu_s'], (name, procs[name])
        assert procs[name]['wakeups'] > 0
    ctx = json.loads((quick_seed7.out / CONTEXT).read_text())
    assert ctx['counts']['recorded'] == quick_seed7.report['messages']
    assert int(ctx['params']['sim.seed']) == 7


def test_last_kind_keeps_only_the_final_message(quick_seed7):
    s = read_streams(quick_seed7.bag, {'/diagnostics': 'last', '/noise/estimate': 'messages'})
    with AnyReader([quick_seed7.bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == '/diagnostics']
        stamps = [reader.deserialize(raw, c.msgtype).header.stamp
                  for c, _t, raw in reader.messages(connections=conns)]
    assert len(stamps) > 10
    (last,) = s.messages['/diagnostics']
    assert (last.header.stamp.sec, last.header.stamp.nanosec) == \
        (stamps[-1].sec, stamps[-1].nanosec)
    assert len(s.messages['/noise/estimate']) == s.counts['/noise/estimate'] > 10


def test_failure_is_one_line_and_exit_1(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'aist_selfdiag.report.job', str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('report: '), proc.stderr
    assert 'run_context.json' in lines[0]
    assert not (tmp_path / 'report.json').exists()


def test_usage_error_is_exit_2():
    proc = subprocess.run([sys.executable, '-m', 'aist_selfdiag.report.job'],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and 'usage' in proc.stderr


def _deserialised(bag, topic: str, kind: str):
    """(stamps, values) of a topic through rosbags' own deserialisation."""
    stamps, values = [], []
    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for c, _t, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, c.msgtype)
            stamps.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
            v = {'imu': lambda: m.angular_velocity, 'vector3': lambda: m.vector,
                 'quaternion': lambda: m.quaternion}[kind]()
            values.append([v.x, v.y, v.z] + ([v.w] if kind == 'quaternion' else []))
    return np.array(stamps, dtype=np.int64), np.array(values)


def test_arrays_read_in_place_equal_deserialised_messages(quick_seed7, tmp_path):
    """The stamps and values read from the CDR bytes in place, against rosbags'
    deserialisation: the run's own bag, and one with frame ids of every padding."""
    topics = {'/fog/imu': 'imu', '/truth/angular_velocity': 'vector3',
              '/star_tracker/attitude': 'quaternion'}
    s = read_streams(quick_seed7.bag, topics)
    for topic, kind in topics.items():
        ts, vs = _deserialised(quick_seed7.bag, topic, kind)
        assert len(ts) > 1000
        assert np.array_equal(s.get(topic)[0], ts) and np.array_equal(s.get(topic)[1], vs)
    rng = np.random.default_rng(5)
    n = 40
    t = np.arange(1, n + 1, dtype=np.int64) * 100_000_000 + 7
    frames = ['x' * (k % 11) for k in range(n)]  # the header's padding of every length
    streams = [Stream('/g', IMU, 'f', t.copy(), rng.normal(size=(n, 3)), t.copy(), frames),
               Stream('/v', VECTOR3, 'f', t.copy(), rng.normal(size=(n, 3)), t + 1, frames),
               Stream('/q', QUATERNION, 'f', t.copy(), rng.normal(size=(n, 4)), t + 2, frames)]
    bag = write_streams(tmp_path / 'odd', streams)
    kinds = {'/g': 'imu', '/v': 'vector3', '/q': 'quaternion'}
    s = read_streams(bag, kinds)
    for topic, kind in kinds.items():
        ts, vs = _deserialised(bag, topic, kind)
        assert len(ts) == n
        assert np.array_equal(s.get(topic)[0], ts) and np.array_equal(s.get(topic)[1], vs)
