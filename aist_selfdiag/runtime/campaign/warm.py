"""Warm start of a campaign's runs: each run forked from a process that has the run's modules
loaded, instead of two new interpreters that import them again.

A campaign run is ``run_all.py --single-process``: an orchestrator process and the composed
graph. Started cold, each imports rclpy, numpy, scipy and the project's modules, about a
second of CPU a run. Here a worker keeps a ``multiprocessing`` forkserver whose process has
imported them (``preload``) without starting rclpy. Each run is a fork of
it that runs the orchestrator's ``main`` with run_all.py's arguments, and the orchestrator
starts its graph as a fork of itself (``processes.FORK_COMPOSED``). A run is still a
process tree of its own, so a run that fails or hangs cannot take its worker with it; its
files, its bag and its estimates are those of run_all.py with the same arguments.

The run's process shows run_all.py's command line (setproctitle), and it ends with SIGTERM
when the forkserver does, which it does when its worker dies, however the worker is killed.

A daemonic process may not start multiprocessing children: a Dask worker under a nanny is
one unless ``distributed.worker.daemon`` is false (the campaign's local cluster sets it;
``DASK_DISTRIBUTED__WORKER__DAEMON=False`` for ``dask worker``). There the run is started
cold, as a new interpreter (``ColdRun``), with the same results.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import subprocess
import sys
from pathlib import Path

from aist_selfdiag.runtime.campaign.spec import RUN_ALL

PRELOAD = 'aist_selfdiag.runtime.campaign.preload'
PR_SET_PDEATHSIG = 1
# A cold run receives SIGTERM when the thread that started it (the Dask worker's) dies,
# whatever kills it: the run then stops its nodes itself (run_all.py handles SIGTERM).
LAUNCHER = ('import ctypes, os, signal, sys\n'
            'ctypes.CDLL(None).prctl(1, int(signal.SIGTERM))\n'   # PR_SET_PDEATHSIG
            'if os.getppid() != int(sys.argv[1]):\n'
            '    sys.exit(143)\n'
            'os.execv(sys.executable, [sys.executable] + sys.argv[2:])\n')
_context: multiprocessing.context.BaseContext | None = None


def context() -> multiprocessing.context.BaseContext:
    """The worker's forkserver context, with the run's modules (``preload``) loaded in the
    server (it starts at the first run). '__main__' is multiprocessing's own default: the
    server imports the main module once, so that no run imports it again."""
    global _context
    if _context is None:
        _context = multiprocessing.get_context('forkserver')
        _context.set_forkserver_preload(['__main__', PRELOAD, __name__])
    return _context


def start_run(args: list[str], run_dir: Path, stdout: Path, stderr: Path,
              env: dict[str, str]):
    """Start ``run_all.py ARGS`` as a fork of the warm process (cold in a daemonic process):
    in run_dir, in a session of its own, with env as its environment and its output in the
    two files. The returned process has join(timeout), terminate() and exitcode, run_all.py's
    exit code (negative when a signal ended it)."""
    if multiprocessing.current_process().daemon:
        return ColdRun(args, run_dir, stdout, stderr, env)
    proc = context().Process(target=_run, args=(list(args), str(run_dir), str(stdout),
                                                str(stderr), dict(env)),
                             name=f'run_all {run_dir.name}')
    proc.start()
    return proc


def _run(args: list[str], run_dir: str, stdout: str, stderr: str,
         env: dict[str, str]) -> None:
    """The run, in the forked child (see start_run)."""
    server = os.getppid()
    ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
    if os.getppid() != server:  # the forkserver (and so the worker) is already gone
        os._exit(128 + signal.SIGTERM)
    from setproctitle import setproctitle

    # before the environment changes: the title takes the memory of argv and environ
    setproctitle(' '.join([sys.executable, str(RUN_ALL), *args]))
    os.setsid()
    os.chdir(run_dir)
    os.environ.clear()
    os.environ.update(env)
    for fd, path in ((1, stdout), (2, stderr)):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(f, fd)
        os.close(f)
    sys.stdout = open(1, 'w', buffering=1, closefd=False)  # noqa: SIM115
    sys.stderr = open(2, 'w', buffering=1, closefd=False)  # noqa: SIM115
    from aist_selfdiag.runtime import orchestrator, processes

    processes.FORK_COMPOSED = True
    code = orchestrator.main(args)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)


class ColdRun:
    """``run_all.py ARGS`` as a new interpreter, with the part of a Process's interface that
    start_run's callers use."""

    def __init__(self, args: list[str], run_dir: Path, stdout: Path, stderr: Path,
                 env: dict[str, str]):
        with open(stdout, 'a') as out, open(stderr, 'a') as err:
            self._proc = subprocess.Popen(
                [sys.executable, '-c', LAUNCHER, str(os.getpid()), str(RUN_ALL), *args],
                stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env,
                start_new_session=True, cwd=str(run_dir))
        self.pid = self._proc.pid

    @property
    def exitcode(self) -> int | None:
        return self._proc.poll()

    def join(self, timeout: float | None = None) -> None:
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass

    def terminate(self) -> None:
        self._proc.send_signal(signal.SIGTERM)
