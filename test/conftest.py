"""Shared fixtures: real runs of the graph (separate node processes over DDS)."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import netns
import pytest

ROOT = Path(__file__).resolve().parent.parent
RUN_ALL = ROOT / 'scripts' / 'run_all.py'


def pytest_configure(config) -> None:
    config.addinivalue_line('markers', 'netns: starts hosts in network namespaces (root); '
                                       'deselect with -m "not netns"')
    config.addinivalue_line('markers', 'colcon: builds a ROS workspace with colcon')


# The modules that take longest (pytest --durations), first: `make test` runs the suite on
# two workers, a module to a worker (pytest-xdist --dist loadscope), and a long module
# started last would leave one worker alone at the end.
LONGEST_FIRST = ('test_paper_scenario', 'test_reliability', 'test_sensor_faults',
                 'test_campaign', 'test_across_hosts', 'test_determinism', 'test_validation',
                 'test_fault_replacement', 'test_diagnostics_live', 'test_single_process',
                 'test_gyro_calibration', 'test_replay', 'test_replay_noise')


def pytest_collection_modifyitems(session, config, items) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.stem, len(rank)))


def run_all(*args: str, timeout: float = 600.0,
            figures: bool = False) -> subprocess.CompletedProcess:
    """scripts/run_all.py in a subprocess with the test's Python; output captured. Without
    the figures unless asked (a few CPU seconds a run; the paper scenario's test checks
    them)."""
    more = [] if figures else ['--no-figures']
    return subprocess.run([sys.executable, str(RUN_ALL), '--no-progress', *more, *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


class RunResult:
    """A finished run: its process result, output directory and report."""

    def __init__(self, proc: subprocess.CompletedProcess, out: Path):
        self.proc = proc
        self.out = out
        self.bag = out / 'bag'
        report = out / 'report.json'
        self.report = json.loads(report.read_text()) if report.exists() else None


def _once(tmp_path_factory, name: str,
          make: Callable[[Path], tuple[subprocess.CompletedProcess, dict]]) -> RunResult:
    """A run made once for the whole session, whichever worker asks first (the others wait
    for it and read what it left: the run's folder and its process result)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get('PYTEST_XDIST_WORKER'):
        root = root.parent  # the workers' common base
    tmp = root / name
    with open(root / f'{name}.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        saved = tmp / 'process.json'
        if saved.exists():
            rec = json.loads(saved.read_text())
            proc = subprocess.CompletedProcess(rec['args'], rec['returncode'], rec['stdout'],
                                               rec['stderr'])
            extra = rec['extra']
        else:
            tmp.mkdir(parents=True, exist_ok=True)
            proc, extra = make(tmp)
            saved.write_text(json.dumps({'args': [str(a) for a in proc.args],
                                         'returncode': proc.returncode, 'stdout': proc.stdout,
                                         'stderr': proc.stderr, 'extra': extra}))
    result = RunResult(proc, tmp / 'run')
    for key, value in extra.items():
        setattr(result, key, value)
    return result


@pytest.fixture(scope='session')
def quick_seed7(tmp_path_factory) -> RunResult:
    """The quick scenario, seed 7, run once for the whole session."""
    return _once(tmp_path_factory, 'quick7', lambda tmp: (
        run_all('--scenario', 'quick', '--seed', '7', '--out', str(tmp / 'run')), {}))


@pytest.fixture(scope='session')
def quick_seed8(tmp_path_factory) -> RunResult:
    """The quick scenario, seed 8, alone, once for the session (another seed's bag)."""
    return _once(tmp_path_factory, 'quick8', lambda tmp: (
        run_all('--scenario', 'quick', '--seed', '8', '--out', str(tmp / 'run')), {}))


@pytest.fixture(scope='session')
def quick_seed7_again(tmp_path_factory) -> RunResult:
    """The quick scenario, seed 7, a second time: across two hosts (network namespaces;
    the calibrator and the noise estimator on the other host, over the peers profile)
    where this machine allows it (root), else on one host. ``split`` says which. One run
    serves the determinism test and the test across hosts: both need its bag to equal
    quick_seed7's."""
    def make(tmp: Path) -> tuple[subprocess.CompletedProcess, dict]:
        out = tmp / 'run'
        if netns.available():  # a reason why not: one host
            return run_all('--scenario', 'quick', '--seed', '7', '--out', str(out)), \
                {'split': False}
        return netns.split_quick_seed7(tmp, out), {'split': True}

    return _once(tmp_path_factory, 'quick7_again', make)
