"""One run of a campaign, on a Dask worker: run_all.py --single-process in its own run folder
(forked warm, see ``warm``), stopped with the campaign, and its record.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

from aist_selfdiag.runtime.campaign import warm
from aist_selfdiag.runtime.campaign.records import bag_digest, claim_dir
from aist_selfdiag.runtime.campaign.spec import (
    CANCEL_POLL_S,
    ESTIMATE_KEYS,
    code_revision,
    utc_now,
)
from aist_selfdiag.runtime.config import (
    read_params_file,
)


def _worker_identity() -> dict[str, Any]:
    try:
        from distributed import get_worker

        w = get_worker()
        return {'worker': w.address, 'worker_name': str(w.name)}
    except (ImportError, ValueError):
        return {'worker': 'local', 'worker_name': 'local'}


def _stop_requested(name: str | None):
    """A function telling whether the campaign's stop event is set (False when not on a
    worker or when the scheduler cannot be asked)."""
    if not name:
        return lambda: False
    try:
        from distributed import Event, get_worker

        get_worker()
        event = Event(name)
    except (ImportError, ValueError):
        return lambda: False

    def asked() -> bool:
        try:
            return bool(event.is_set())
        except Exception:  # noqa: BLE001 - a scheduler that cannot answer stops nothing
            return False
    return asked


def _last_line(path: Path) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors='replace').splitlines()
                 if ln.strip()]
    except OSError:
        return ''
    line = lines[-1] if lines else ''
    return line.removeprefix('run_all.py: ')


def _build_report(run_dir: Path) -> str:
    """The run's report.json (and report.md, and figures if asked), built in this process:
    its libraries stay loaded from one run to the next. The table goes to the run's
    stdout.txt, as run_all.py would have printed it. Returns '' or the one-line reason."""
    from aist_selfdiag.report.job import build_outputs, failure_line

    with open(run_dir / 'stdout.txt', 'a') as out, contextlib.redirect_stdout(out):
        try:
            build_outputs(run_dir, process='campaign_worker')
        except Exception as exc:  # noqa: BLE001 - the run's record says why, in one line
            return failure_line(exc)
    return ''


def execute_run(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one seed of the campaign (a Dask task; also called directly by --rerun).

    Writes the run's inputs into its own folder under spec['out_root'], starts
    run_all.py --single-process there (forked from the worker's warm process; it leases a
    free ROS domain itself) and returns
    the run's record; status 'ok', 'failed' (with the one-line reason) or 'cancelled'
    (the campaign was stopped, or the run was signalled: not a result).
    """
    ident = _worker_identity()
    started = utc_now()
    stop = _stop_requested(spec.get('stop_event'))
    if stop():  # the campaign was stopped before this task started
        return {'index': spec['index'], 'status': 'cancelled', 'reason': 'campaign stopped'}
    run_dir = claim_dir(Path(spec['out_root']), f"run{spec['index']:04d}")
    inputs = run_dir / 'inputs'
    inputs.mkdir()
    scenario = inputs / f"{spec['scenario_name']}.yaml"
    scenario.write_text(spec['scenario_text'])
    args = ['--scenario', str(scenario), '--seed', str(spec['seed']),
           '--out', str(run_dir), '--knowledge', spec['knowledge'], '--single-process',
           '--no-progress', '--no-report',  # the report is built below, in this process
           # one environment table for the campaign's runs (same orbit, epoch and duration)
           '--environment-cache', str(Path(spec['out_root']) / 'environment_cache')]
    if not spec.get('figures'):  # the campaign draws its own; --rerun K draws the run's
        args.append('--no-figures')
    if spec['params_text'] is not None:
        overlay = inputs / 'params.yaml'
        overlay.write_text(spec['params_text'])
        args += ['--params', str(overlay)]
    env = dict(os.environ)
    env.update({'OMP_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'})
    record: dict[str, Any] = {
        'index': spec['index'], 'seed': spec['seed'], 'value_index': spec['value_index'],
        'value': spec['value'], **ident, 'host': socket.gethostname(), 'pid': os.getpid(),
        'out': str(run_dir), 'started_utc': started, 'revision': code_revision(),
        'session': spec['session'],
    }
    t0 = time.monotonic()
    proc = warm.start_run(args, run_dir, run_dir / 'stdout.txt', run_dir / 'stderr.txt', env)
    asked_at = time.monotonic()
    cancelled = False
    while True:
        proc.join(timeout=0.5)
        if proc.exitcode is not None:
            code = proc.exitcode
            break
        if not cancelled and time.monotonic() - asked_at > CANCEL_POLL_S:
            asked_at = time.monotonic()
            if stop():
                cancelled = True
                proc.terminate()  # SIGTERM: run_all.py stops its nodes itself
    record['wall_s'] = time.monotonic() - t0
    record['exit_code'] = code
    if cancelled or code < 0 or code >= 128:
        record.update(status='cancelled',
                      reason='campaign stopped' if cancelled else f'run ended by signal '
                      f'({code})')
        return record
    if code != 0:
        record.update(status='failed', reason=_last_line(run_dir / 'stderr.txt')
                      or f'run_all.py exited with {code}')
        return record
    t_report = time.monotonic()
    failed = _build_report(run_dir)
    record['wall_s'] = time.monotonic() - t0  # the run and its report, as before
    record['report_s'] = time.monotonic() - t_report
    if failed:
        record.update(status='failed', reason=failed)
        return record
    report = json.loads((run_dir / 'report.json').read_text())
    record.update(status='ok', reason='', sim_s=report['sim_time_s'],
                  run_wall_s=report['wall_time_s'], rtf=report['real_time_factor'])
    record['dispersion'] = {k: v for k, v in read_params_file(run_dir / 'truth.yaml').items()
                            if k != 'truth.environment.table'}
    record['truth'] = report['truth']
    record['calibration'] = {m: {k: cal[k] for k in ESTIMATE_KEYS if k in cal}
                             for m, cal in report['calibration'].items()}
    record['bag_digest'] = bag_digest(run_dir / 'bag')
    if spec.get('no_bags'):
        shutil.rmtree(run_dir / 'bag', ignore_errors=True)
    return record
