"""Interruptions, crashed nodes and concurrent runs: clean stops, readable bags, no orphans."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, RUN_ALL
from rosbags.highlevel import AnyReader
from test_determinism import bag_messages

from aist_selfdiag.bag.index_check import check_bag
from aist_selfdiag.bag.types import typestore


def children(pid: int) -> list[int]:
    """PIDs whose parent is pid (from /proc)."""
    out = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                stat = (d / 'stat').read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(')', 1)[1].split()[1])
            if ppid == pid:
                out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] != 'Z'


# The runs these tests stop on the way are the paper scenario (12,000 simulated s): long
# enough that none ends, on however fast a machine, before the dynamics is well under way.
LONG = ('--scenario', 'paper', '--seed', '5')
LONG_S = 12000.0


def start_long(out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(RUN_ALL), '--no-progress', '--no-figures',
                             *LONG, '--out', str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def cmdline(pid: int) -> str:
    return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()


def wait_running(proc: subprocess.Popen, timeout: float = 90.0) -> list[int]:
    """Wait until the simulation is well under way (the dynamics has worked for a few CPU
    seconds beyond its start-up); the node PIDs."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        kids = children(proc.pid)
        dyn = [k for k in kids if 'aist_selfdiag.nodes.dynamics' in cmdline(k)]
        if len(kids) >= 7 and dyn and cpu_s(dyn[0]) > 3.0:
            return kids
        if proc.poll() is not None:
            raise AssertionError(f'the run ended early ({proc.returncode}): '
                                 f'{proc.stderr.read().strip()}')
        time.sleep(0.2)
    proc.kill()
    raise AssertionError('the run did not start')


def bag_end_s(bag: Path) -> tuple[int, float]:
    with AnyReader([bag], default_typestore=typestore()) as reader:
        n = sum(c.msgcount for c in reader.connections)
        return n, reader.end_time * 1e-9


def assert_bag_intact(bag: Path) -> int:
    """Every MCAP file of the bag passes the indexed reading (each chunk's message index
    against the chunk, the counts against the statistics) and rosbags reads every message
    its summary counts; returns that count."""
    for report in check_bag(bag):
        assert report.ok, report.line()
    with AnyReader([bag], default_typestore=typestore()) as reader:
        counted = sum(c.msgcount for c in reader.connections)
        assert sum(1 for _ in reader.messages()) == counted
    return counted


# SIGINT as a terminal's Ctrl-C sends it, to every process of the run (the recorder gets it
# while it writes); SIGTERM as `kill` sends it, to the orchestrator alone.
@pytest.mark.parametrize('sig,code,to_all', [(signal.SIGINT, 130, True),
                                             (signal.SIGTERM, 143, False)])
def test_signal_stops_cleanly_and_keeps_the_bag(sig, code, to_all, tmp_path):
    out = tmp_path / 'run'
    proc = start_long(out)
    kids = wait_running(proc)
    for pid in [proc.pid] + (kids if to_all else []):
        os.kill(pid, sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert 'Traceback' not in stderr
    assert len([ln for ln in stderr.splitlines() if ln.strip()]) == 1
    n, end = bag_end_s(out / 'bag')
    assert n > 0 and 0 < end < LONG_S          # messages up to the signal, not the whole run
    assert assert_bag_intact(out / 'bag') == n
    report = json.loads((out / 'report.json').read_text())
    assert report['status'] == 'interrupted' and report['exit_code'] == code
    assert sum(report['messages'].values()) == n
    time.sleep(0.5)
    assert not [k for k in kids if alive(k)], 'node processes survived'


def test_killed_node_is_named_and_the_run_stops(tmp_path):
    out = tmp_path / 'run'
    proc = start_long(out)
    kids = wait_running(proc)
    fog = [k for k in kids if 'aist_selfdiag.nodes.fog ' in cmdline(k)]
    assert len(fog) == 1
    t0 = time.monotonic()
    os.kill(fog[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'fog' in lines[0] and 'Traceback' not in stderr
    assert time.monotonic() - t0 < 5.0  # noticed, the others stopped, exit 1: within 5 s
    n, _ = bag_end_s(out / 'bag')
    assert n > 0 and assert_bag_intact(out / 'bag') == n
    time.sleep(0.5)
    assert not [k for k in kids if alive(k)], 'node processes survived'


def test_stalled_node_fails_the_run_at_the_lockstep_deadline(tmp_path):
    deadline_s = 10.0  # short, yet long enough that a loaded machine does not trip it
    params = tmp_path / 'deadline.yaml'
    params.write_text(f'/**:\n  ros__parameters:\n    sim.lockstep_deadline_s: {deadline_s}\n')
    out = tmp_path / 'run'
    proc = subprocess.Popen([sys.executable, str(RUN_ALL), '--no-progress', '--no-figures',
                             *LONG, '--params', str(params),
                             '--out', str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    kids = wait_running(proc)
    fog = [k for k in kids if 'aist_selfdiag.nodes.fog ' in cmdline(k)]
    assert len(fog) == 1
    t0 = time.monotonic()
    os.kill(fog[0], signal.SIGSTOP)  # alive but silent: only the deadline can end the run
    _, stderr = proc.communicate(timeout=120)
    waited = time.monotonic() - t0
    assert proc.returncode == 1, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f'no progress for {deadline_s:g} s' in lines[0], stderr
    assert 'Traceback' not in stderr
    assert deadline_s < waited < deadline_s + 15.0, waited
    report = json.loads((out / 'report.json').read_text())
    assert report['status'] == 'failed' and report['exit_code'] == 1
    n, end_s = bag_end_s(out / 'bag')
    assert n > 0 and end_s < LONG_S and assert_bag_intact(out / 'bag') == n
    time.sleep(0.5)
    assert not [k for k in kids if alive(k)], 'node processes survived'


# An acquisition and one turn there and back: every node at work, in a few seconds a run.
SHORT = """\
name: short
description: An acquisition and one turn there and back.
duration_s: 300.0
phases:
  - {name: acquire, start_s: 0.0, end_s: 100.0}
  - name: turns
    start_s: 100.0
    end_s: 300.0
    start_delay_s: 10.0
    slews:
      - {axis: X, angle_deg: 30.0, rate_deg_s: 1.0, dwell_s: 10.0}
      - {axis: X, angle_deg: -30.0, rate_deg_s: 1.0, dwell_s: 10.0}
"""


def test_two_runs_at_once_do_not_hear_each_other(tmp_path):
    """Two seeds' runs at once, each on its own domain, record the bags each records alone."""
    scenario = tmp_path / 'short.yaml'
    scenario.write_text(SHORT)

    def start(seed: str, name: str) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, str(RUN_ALL), '--no-progress', '--no-figures',
                                 '--scenario', str(scenario), '--seed', seed, '--out',
                                 str(tmp_path / name)], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    def finish(p: subprocess.Popen) -> None:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err

    for seed in ('7', '8'):  # alone, one after the other
        finish(start(seed, f'alone{seed}'))
    for p in [start(seed, f'both{seed}') for seed in ('7', '8')]:
        finish(p)
    for seed in ('7', '8'):
        alone = bag_messages(tmp_path / f'alone{seed}' / 'bag')
        assert alone and bag_messages(tmp_path / f'both{seed}' / 'bag') == alone
    assert bag_messages(tmp_path / 'both7' / 'bag') != bag_messages(tmp_path / 'both8' / 'bag')


def test_signal_during_start_up_is_an_interruption(tmp_path):
    """SIGTERM to the orchestrator while it starts the graph (its node processes just
    spawned, its own ROS node being made): exit 143 and an 'interrupted' report, not a
    failure, and no node process left. (With rclpy's own signal handlers the context was
    shut down at once, and a signal that landed inside the node's creation made it exit 1;
    that window is a few ms, so this test does not reach it every time. A signal while a
    node process was being started could leave that process running on a released
    domain, where it served the next run.)"""
    out = tmp_path / 'run'
    proc = start_long(out)
    deadline = time.monotonic() + 90.0
    kids: list[int] = []
    while time.monotonic() < deadline and not kids and proc.poll() is None:
        kids = [k for k in children(proc.pid)
                if 'aist_selfdiag.nodes.' in _cmdline_or_empty(k)]  # a child may be gone
        time.sleep(0.005)
    assert kids, 'no node process was started'
    os.kill(proc.pid, signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'interrupted by SIGTERM' in lines[0], stderr
    report = json.loads((out / 'report.json').read_text())
    assert report['status'] == 'interrupted' and report['exit_code'] == 143
    time.sleep(0.5)
    # every process of the run, wherever it was in its start-up: they name OUT in their
    # arguments (the params file)
    left = [int(d.name) for d in Path('/proc').iterdir() if d.name.isdigit()
            and int(d.name) != os.getpid() and str(out) in _cmdline_or_empty(int(d.name))
            and alive(int(d.name))]
    assert not left, f'processes of the run survived: {[cmdline(k) for k in left]}'


def _cmdline_or_empty(pid: int) -> str:
    try:
        return cmdline(pid)
    except OSError:
        return ''
