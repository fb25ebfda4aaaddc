"""The report built in its own process: what it loads, what it reads, how it fails."""

from __future__ import annotations

import json
import subprocess
import sys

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
