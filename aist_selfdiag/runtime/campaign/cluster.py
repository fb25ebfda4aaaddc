"""The runs on a Dask cluster: a local one or an existing scheduler, the progress display,
Ctrl-C, and runs lost with a worker done elsewhere.
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

from aist_selfdiag.runtime.campaign.records import CampaignFolder
from aist_selfdiag.runtime.campaign.spec import PROG, utc_now
from aist_selfdiag.runtime.campaign.worker import execute_run
from aist_selfdiag.runtime.config import (
    ConfigError,
)

# --- progress ----------------------------------------------------------------------------

def format_eta(seconds: float) -> str:
    if not math.isfinite(seconds):
        return '?'
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f'{h} h {m:02d} min' if h else (f'{m} min {s:02d} s' if m else f'{s} s')


class CampaignProgress:
    """Finished, failed and running counts with an ETA: on a terminal one line redrawn,
    otherwise (a log) one plain line each time a run ends, e.g.
    'monte_carlo.py: 37/100 finished (1 failed), 2 running, ETA 8 min 20 s'."""

    def __init__(self, total: int, already: int, failed: int, enabled: bool, stream=None):
        self.total, self.already = total, already
        self.finished, self.failed, self.running = already, failed, 0
        self.stream = sys.stderr if stream is None else stream
        try:
            self.tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self.tty = False
        self.enabled = enabled
        self.t0 = time.monotonic()
        self._drawn = 0.0

    def eta_s(self) -> float:
        """Remaining runs at the pace of the runs finished in this session."""
        done_here = self.finished - self.already
        if done_here <= 0:
            return math.inf
        return (time.monotonic() - self.t0) / done_here * (self.total - self.finished)

    def line(self) -> str:
        return (f'{PROG}: {self.finished}/{self.total} finished ({self.failed} failed), '
                f'{self.running} running, ETA {format_eta(self.eta_s())}')

    def run_ended(self, failed: bool) -> None:
        self.finished += 1
        self.failed += int(failed)
        self.running = max(0, self.running - 1)
        if self.enabled and not self.tty:
            self.stream.write(self.line() + '\n')
            self.stream.flush()
        self.draw(force=True)

    def draw(self, running: int | None = None, force: bool = False) -> None:
        if running is not None:
            self.running = running
        if not (self.enabled and self.tty):
            return
        now = time.monotonic()
        if force or now - self._drawn > 0.5:
            self._drawn = now
            self.stream.write('\r' + self.line().ljust(78))
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write('\n')
            self.stream.flush()


# --- the cluster and the loop ---------------------------------------------------------------

def open_cluster(scheduler: str | None, jobs: int, timeout_s: float):
    """(client, local cluster or None, description). An unreachable scheduler, or one with
    no worker within timeout_s, is a ConfigError."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=timeout_s, set_as_default=False)
        except Exception:  # noqa: BLE001 - OSError, TimeoutError, ValueError for bad addresses
            raise ConfigError(f'cannot reach the scheduler at {scheduler} within '
                              f'{timeout_s:g} s') from None
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except Exception:  # noqa: BLE001 - TimeoutError
            client.close()
            raise ConfigError(f'the scheduler at {scheduler} has no worker after '
                              f'{timeout_s:g} s') from None
        return client, None, f'scheduler {scheduler}'
    import dask

    # One task per worker thread at a time, the rest queued at the scheduler: a run goes
    # to the next free worker, and a lost worker takes only its running run with it.
    # Workers that are not daemonic may start the runs warm, as forks (campaign.warm).
    dask.config.set({'distributed.scheduler.worker-saturation': 1.0,
                     'distributed.worker.daemon': False})
    # ':0': the scheduler's HTTP routes on a free port (8787 may be another cluster's)
    cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                           dashboard_address=':0', silence_logs=logging.ERROR)
    client = Client(cluster, set_as_default=False)
    return client, cluster, f'local cluster, {jobs} worker processes'


class StopFlag:
    """SIGINT/SIGTERM only set this flag; the campaign loop stops at its next turn."""

    def __init__(self):
        self.signum: int | None = None
        self.count = 0
        self._old = {}

    def __enter__(self) -> StopFlag:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._on)
        return self

    def _on(self, signum, _frame) -> None:
        self.signum = signum
        self.count += 1

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def run_missing(folder: CampaignFolder, client, description: str, out_root: Path,
                progress: CampaignProgress, stop: StopFlag, no_bags: bool) -> dict[str, Any]:
    """Submit every run without a record, keep each record as it arrives; a session entry.

    On SIGINT/SIGTERM the tasks are told to stop: runs in progress get SIGTERM and end
    cleanly (not kept), runs that finish meanwhile are kept, the rest is cancelled.
    """
    session = len(folder.doc['sessions']) + 1
    todo = folder.missing()
    info: dict[str, Any] = {'session': session, 'started_utc': utc_now(),
                            'cluster': description, 'submitted': len(todo), 'finished': 0,
                            'duplicates_discarded': 0, 'interrupted': False}
    folder.doc['sessions'].append(info)
    folder.save()
    pending = {}
    for p in todo:
        spec = folder.spec(p['index'], out_root, session, no_bags)
        f = client.submit(execute_run, spec, key=f"campaign-{folder.doc['id']}-s{session}-"
                          f"run{p['index']:04d}", pure=False, priority=-p['index'])
        pending[f] = p['index']
    keys = {f.key for f in pending}
    workers_seen: set[str] = set()

    def harvest() -> None:
        for f in [f for f in pending if f.done()]:
            index = pending.pop(f)
            try:
                rec = f.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker and the like: recorded
                if f.cancelled():
                    continue
                p = folder.doc['plan'][index]
                rec = {'index': index, 'seed': p['seed'], 'value_index': p['value_index'],
                       'value': p['value'], 'status': 'failed', 'exit_code': None,
                       'reason': f'{type(exc).__name__}: {" ".join(str(exc).split())}',
                       'worker': None, 'worker_name': None, 'host': None, 'wall_s': None,
                       'session': session}
            f.release()
            if rec['status'] == 'cancelled':
                continue
            if folder.add(rec):
                info['finished'] += 1
                progress.run_ended(rec['status'] != 'ok')
            else:
                info['duplicates_discarded'] += 1

    asked = 0.0
    while pending and stop.signum is None:
        harvest()
        now = time.monotonic()
        if now - asked > 1.0:
            asked = now
            try:  # a worker may hold one task queued beyond its threads: not running
                proc, threads = client.processing(), client.nthreads()
                workers_seen |= set(proc)
                progress.draw(sum(min(threads.get(w, 1), sum(k in keys for k in ks))
                                  for w, ks in proc.items()))
            except Exception:  # noqa: BLE001 - a display only
                pass
        time.sleep(0.2)
    if pending:
        info['interrupted'] = True
        stop_runs(client, folder.spec(0, out_root, session)['stop_event'], pending, stop)
        harvest()
    info['workers'] = sorted(workers_seen)
    info['finished_utc'] = utc_now()
    folder.save()
    return info


def stop_runs(client, event_name: str, pending: dict, stop: StopFlag,
              timeout_s: float = 30.0) -> None:
    """Tell the tasks to stop (their runs get SIGTERM and end cleanly; tasks not started
    return at once), wait up to timeout_s for them or a further signal, then cancel the
    ones still pending."""
    from distributed import Event

    first = stop.count
    try:
        Event(event_name, client=client).set()
    except Exception:  # noqa: BLE001 - the cluster may be gone already
        return
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and stop.count == first \
            and not all(f.done() for f in pending):
        time.sleep(0.2)
    try:
        client.cancel([f for f in pending if not f.done()])
    except Exception:  # noqa: BLE001
        pass
