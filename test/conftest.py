"""Shared fixtures: real runs of the graph (separate node processes over DDS)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import netns
import pytest

ROOT = Path(__file__).resolve().parent.parent
RUN_ALL = ROOT / 'scripts' / 'run_all.py'


def pytest_configure(config) -> None:
    config.addinivalue_line('markers', 'netns: starts hosts in network namespaces (root); '
                                       'deselect with -m "not netns"')
    config.addinivalue_line('markers', 'colcon: builds a ROS workspace with colcon')


def run_all(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
    """scripts/run_all.py in a subprocess with the test's Python; output captured."""
    return subprocess.run([sys.executable, str(RUN_ALL), '--no-progress', *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


class RunResult:
    """A finished run: its process result, output directory and report."""

    def __init__(self, proc: subprocess.CompletedProcess, out: Path):
        self.proc = proc
        self.out = out
        self.bag = out / 'bag'
        report = out / 'report.json'
        self.report = json.loads(report.read_text()) if report.exists() else None


@pytest.fixture(scope='session')
def quick_seed7(tmp_path_factory) -> RunResult:
    """The quick scenario, seed 7, run once for the whole session."""
    out = tmp_path_factory.mktemp('quick7') / 'run'
    proc = run_all('--scenario', 'quick', '--seed', '7', '--out', str(out))
    return RunResult(proc, out)


@pytest.fixture(scope='session')
def quick_seed7_again(tmp_path_factory) -> RunResult:
    """The quick scenario, seed 7, a second time: across two hosts (network namespaces;
    the calibrator and the noise estimator on the other host, over the peers profile)
    where this machine allows it (root), else on one host. ``split`` says which. One run
    serves the determinism test and the test across hosts: both need its bag to equal
    quick_seed7's."""
    tmp = tmp_path_factory.mktemp('quick7_again')
    out = tmp / 'run'
    if netns.available():
        result = RunResult(run_all('--scenario', 'quick', '--seed', '7', '--out', str(out)),
                           out)
        result.split = False
    else:
        result = RunResult(netns.split_quick_seed7(tmp, out), out)
        result.split = True
    return result
