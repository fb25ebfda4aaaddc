"""--single-process: every node in one process, handing each other the graph topics
directly (in-process delivery), gives the same bag and the same results."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from conftest import ROOT, run_all
from test_determinism import assert_same_files, bag_messages
from test_reliability import assert_bag_intact, children


def test_live_run_in_one_process_gives_the_same_bag(quick_seed7, tmp_path):
    assert quick_seed7.proc.returncode == 0, quick_seed7.proc.stderr
    out = tmp_path / 'single'
    proc = run_all('--scenario', 'quick', '--seed', '7', '--out', str(out), '--single-process')
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr
    # Each topic's messages, stamps and bytes, in the order recorded.
    a, b = bag_messages(quick_seed7.bag), bag_messages(out / 'bag')
    assert set(a) == set(b)
    for topic in a:
        assert a[topic] == b[topic], topic
    # And the files themselves: the recorder writes in the canonical order (bag.writer).
    assert_same_files(quick_seed7.bag, out / 'bag')
    report = json.loads((out / 'report.json').read_text())
    assert set(report['processes']) == {'graph', 'orchestrator', 'report'}
    # Every estimate and verdict: calibration, noise, diagnostics, faults, attitude error.
    timing = {'wall_time_s', 'real_time_factor', 'processes'}
    assert set(report) == set(quick_seed7.report)
    for key in sorted(set(report) - timing):
        assert report[key] == quick_seed7.report[key], key


def test_replay_in_one_process_gives_the_live_estimates(quick_seed7, tmp_path):
    out = tmp_path / 'replay'
    proc = run_all('--replay', str(quick_seed7.bag), '--out', str(out), '--single-process')
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / 'calibration.json').read_text())
    for method in ('lsq', 'paper'):
        live, replayed = quick_seed7.report['calibration'][method], doc['calibration'][method]
        for key in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad', 'sigma'):
            assert replayed[key] == live[key], (method, key)


def test_interrupted_single_process_run_keeps_its_bag(tmp_path):
    out = tmp_path / 'interrupted'
    proc = subprocess.Popen([sys.executable, str(ROOT / 'scripts' / 'run_all.py'), '--scenario',
                             'paper', '--out', str(out), '--no-progress', '--no-figures',
                             '--single-process'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and not (out / 'bag').exists():
        time.sleep(0.2)
    time.sleep(5.0)
    # As a terminal's Ctrl-C: the orchestrator and the graph's process, while it records.
    for pid in [proc.pid] + children(proc.pid):
        os.kill(pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert assert_bag_intact(out / 'bag') > 0
    report = json.loads((out / 'report.json').read_text())
    assert report['status'] == 'interrupted'
