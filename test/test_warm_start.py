"""The warm start of campaign runs (runtime.campaign.warm) and the forked graph
(processes.ForkedGraph), on what ends before any ROS node starts: run_all.py's exit code and
its one-line messages, through the forkserver and cold from a daemonic process. That a
warm campaign run gives the bag and estimates of run_all.py alone is test_campaign.py's.
"""

from __future__ import annotations

import multiprocessing
import os
from pathlib import Path

from aist_selfdiag.runtime import processes
from aist_selfdiag.runtime.campaign import warm


def start(tmp_path: Path, *args: str):
    out, err = tmp_path / 'stdout.txt', tmp_path / 'stderr.txt'
    proc = warm.start_run(list(args), tmp_path, out, err, dict(os.environ))
    proc.join(timeout=120)
    return proc, out, err


def test_a_warm_run_is_a_fork_with_run_alls_exit_code_and_output(tmp_path):
    proc, out, err = start(tmp_path, '--help')
    assert isinstance(proc, multiprocessing.process.BaseProcess)  # not ColdRun
    assert proc.exitcode == 0
    assert out.read_text().startswith('usage: ')
    proc, out, err = start(tmp_path, '--knowledge', 'exact')
    assert proc.exitcode == 2
    lines = err.read_text().splitlines()
    assert lines[-1].startswith('run_all.py: argument --knowledge: invalid choice')


def _daemonic_start(tmp: str, queue) -> None:
    proc, _, _ = start(Path(tmp), '--knowledge', 'exact')
    queue.put((type(proc).__name__, proc.exitcode))


def test_a_daemonic_process_starts_the_run_cold_with_the_same_result(tmp_path):
    ctx = multiprocessing.get_context('spawn')
    queue = ctx.Queue()
    p = ctx.Process(target=_daemonic_start, args=(str(tmp_path), queue), daemon=True)
    p.start()
    kind, code = queue.get(timeout=120)
    p.join(30)
    assert (kind, code) == ('ColdRun', 2)
    assert (tmp_path / 'stderr.txt').read_text().splitlines()[-1].startswith(
        'run_all.py: argument --knowledge: invalid choice')


def test_forked_graph_reports_its_exit_code_and_log(tmp_path, monkeypatch):
    monkeypatch.setattr(processes, 'FORK_COMPOSED', True)
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters: {}\n')
    p = processes.NodeProcess('graph', params, tmp_path, dict(os.environ),
                              composed=('dynamics', 'no_such_node'))
    assert isinstance(p.proc, processes.ForkedGraph)
    assert p.wait(60) == 2
    assert "unknown node 'no_such_node'" in p.last_error()
    assert p.usage is not None and p.usage['cpu_s'] >= 0.0
