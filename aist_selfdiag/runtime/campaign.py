"""Campaigns: Monte Carlo runs and parameter sweeps on Dask distributed (DESIGN 9).

A campaign is N seeds of a scenario (for each value of an optional swept parameter), each
run a whole single-process graph (run_all.py --single-process) on its own ROS domain and
run folder, executed by a Dask worker: an embedded LocalCluster (one worker process per
core) by default, or an existing cluster given by its scheduler address. The campaign
folder holds campaign.json: the definition (scenario and parameter texts, seeds, sweep),
and one record per finished run (seed, drawn dispersion, worker and host, wall time, exit
code, estimates with their sigma, bag digest, code revision), written as each run
finishes. A run lost with its worker is run again elsewhere by Dask; an interrupted
campaign is completed by --resume; --rerun K repeats run K and compares.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from aist_selfdiag.runtime.config import (
    ConfigError,
    load_params,
    read_params_file,
    write_params_file,
)
from aist_selfdiag.runtime.orchestrator import OneLineParser

PROG = 'monte_carlo.py'
FORMAT = 'aist_selfdiag campaign'
VERSION = 1
ROOT = Path(__file__).resolve().parents[2]
RUN_ALL = ROOT / 'scripts' / 'run_all.py'
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
CANCEL_POLL_S = 2.0        # how often a running task asks whether the campaign was stopped
SCENARIO_FIELDS = ('rate_deg_s', 'turns')
ESTIMATE_KEYS = ('scale_factor_error', 'bias_rad_s', 'misalignment_rad', 'sigma',
                 'not_estimated')
# Starts a run so that it receives SIGTERM when the task's thread (the Dask worker) dies,
# whatever kills it: the run then stops its nodes itself (run_all.py handles SIGTERM).
LAUNCHER = ('import ctypes, os, signal, sys\n'
            'ctypes.CDLL(None).prctl(1, int(signal.SIGTERM))\n'   # PR_SET_PDEATHSIG
            'if os.getppid() != int(sys.argv[1]):\n'
            '    sys.exit(143)\n'
            'os.execv(sys.executable, [sys.executable] + sys.argv[2:])\n')
_REVISION: str | None = None


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')


def code_revision() -> str:
    """The git commit of the code that runs (with '+dirty' for uncommitted changes)."""
    global _REVISION
    if _REVISION is None:
        try:
            rev = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', 'HEAD'],
                                 capture_output=True, text=True, timeout=10).stdout.strip()
            dirty = subprocess.run(['git', '-C', str(ROOT), 'status', '--porcelain',
                                    '--untracked-files=no'], capture_output=True, text=True,
                                   timeout=10).stdout.strip()
            _REVISION = (rev or 'unknown') + ('+dirty' if rev and dirty else '')
        except (OSError, subprocess.SubprocessError):
            _REVISION = 'unknown'
    return _REVISION


# --- the definition: scenario, parameters, sweep -------------------------------------

def split_values(text: str) -> list[str]:
    """'1,2.5,[1, 2]' -> ['1', '2.5', '[1, 2]']: commas inside brackets belong to a list."""
    out, depth, cur = [], 0, ''
    for ch in text:
        if ch == ',' and depth == 0:
            out.append(cur.strip())
            cur = ''
            continue
        depth += {'[': 1, ']': -1}.get(ch, 0)
        cur += ch
    out.append(cur.strip())
    return out


def parse_sweep(text: str, defaults: dict[str, Any]) -> dict[str, Any]:
    """NAME=v1,v2,... -> {name, kind ('parameter' or 'scenario'), values}.

    NAME is a parameter of params.yaml, or scenario.PHASE.rate_deg_s (every slew of that
    phase at this rate) or scenario.PHASE.turns (that many turns like the phase's first,
    alternating in direction). Raises ConfigError for an unknown name or a bad value.
    """
    name, sep, rest = text.partition('=')
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise ConfigError(f'--sweep needs NAME=v1,v2,..., not {text!r}')
    raw = split_values(rest)
    if any(not v for v in raw):
        raise ConfigError(f'--sweep {name}: empty value in {rest!r}')
    try:
        values = [yaml.safe_load(v) for v in raw]
    except yaml.YAMLError:
        raise ConfigError(f'--sweep {name}: cannot read the values {rest!r}') from None
    if name.startswith('scenario.'):
        parts = name.split('.')
        if len(parts) != 3 or parts[2] not in SCENARIO_FIELDS:
            raise ConfigError(f'unknown parameter {name} in --sweep (scenario sweeps: '
                              'scenario.PHASE.rate_deg_s, scenario.PHASE.turns)')
        for v in values:
            ok = (isinstance(v, int) and v >= 1) if parts[2] == 'turns' else \
                (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0)
            if not ok or isinstance(v, bool):
                what = 'a whole number of at least 1' if parts[2] == 'turns' else \
                    'a positive number'
                raise ConfigError(f'--sweep {name}: {v!r} is not {what}')
        return {'name': name, 'kind': 'scenario', 'values': _distinct(name, values)}
    if name not in defaults:
        raise ConfigError(f'unknown parameter {name} in --sweep')
    default = defaults[name]
    if isinstance(default, float):  # a ROS double stays a double (2 -> 2.0)
        values = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                  for v in values]
    return {'name': name, 'kind': 'parameter', 'values': _distinct(name, values)}


def _distinct(name: str, values: list[Any]) -> list[Any]:
    if len({json.dumps(v) for v in values}) != len(values):
        raise ConfigError(f'--sweep {name}: a value is given twice')
    return values


def sweep_scenario(text: str, name: str, value: Any, accel_deg_s2: float) -> str:
    """The scenario text with a scenario.PHASE.FIELD value applied; its slews must fit."""
    doc = yaml.safe_load(text)
    _, phase_name, field = name.split('.')
    phases = [p for p in doc.get('phases', []) if isinstance(p, dict)
              and str(p.get('name')) == phase_name]
    if not phases:
        names = ', '.join(str(p.get('name')) for p in doc.get('phases', [])
                          if isinstance(p, dict))
        raise ConfigError(f'unknown parameter {name} in --sweep: the scenario has no phase '
                          f'{phase_name!r} (phases: {names})')
    ph = phases[0]
    slews = [dict(s) for s in ph.get('slews') or []]
    turns = [s for s in slews if s.get('kind', 'axis') == 'axis']
    if not turns:
        raise ConfigError(f'--sweep {name}: phase {phase_name!r} has no turns')
    if field == 'rate_deg_s':
        for s in slews:
            s['rate_deg_s'] = float(value)
    else:
        first = turns[0]
        slews = [{**first, 'angle_deg': float(first.get('angle_deg', 0.0)) * (-1) ** k}
                 for k in range(int(value))]
    ph['slews'] = slews
    need = _slews_time(ph, accel_deg_s2)
    length = float(ph['end_s']) - float(ph.get('start_s', 0.0))
    if need > length:
        raise ConfigError(f'--sweep {name}={value}: the turns of phase {phase_name!r} need '
                          f'{need:.0f} s, the phase lasts {length:.0f} s')
    return yaml.safe_dump(doc, sort_keys=False)


def _slews_time(ph: dict[str, Any], accel_deg_s2: float) -> float:
    """Start delay, turns (rate and acceleration limited) and dwells of a phase, s."""
    from aist_selfdiag.common.slew import SlewProfile

    t = float(ph.get('start_delay_s', 0.0))
    for s in ph.get('slews') or []:
        if s.get('kind', 'axis') == 'axis':
            prof = SlewProfile(np.array([0.0, 0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]),
                               math.radians(float(s.get('angle_deg', 0.0))),
                               math.radians(float(s.get('rate_deg_s', 1.0))),
                               math.radians(accel_deg_s2), 0.0)
            t += prof.duration
        t += float(s.get('dwell_s', 0.0))
    return t


def variants(scenario_text: str, params_text: str | None, sweep: dict[str, Any] | None,
             tmp: Path) -> list[dict[str, Any]]:
    """Per swept value (one when there is no sweep): the scenario and parameter texts."""
    base: dict[str, Any] = {}
    if params_text is not None:
        (tmp / 'base_params.yaml').write_text(params_text)
        base = read_params_file(tmp / 'base_params.yaml')
    if sweep is None:
        return [{'value': None, 'scenario': scenario_text, 'params': params_text}]
    out = []
    params = load_params(tmp / 'base_params.yaml' if params_text is not None else None)
    for v in sweep['values']:
        if sweep['kind'] == 'scenario':
            out.append({'value': v, 'params': params_text,
                        'scenario': sweep_scenario(scenario_text, sweep['name'], v,
                                                   float(params['controller.max_accel_deg_s2'])
                                                   )})
        else:
            path = tmp / 'value.yaml'
            write_params_file({**base, sweep['name']: v}, path)
            out.append({'value': v, 'scenario': scenario_text, 'params': path.read_text()})
    return out


def validate_variant(var: dict[str, Any], seed: int, knowledge: str, tmp: Path) -> None:
    """Everything run_all.py checks before a node starts (ConfigError, one line)."""
    from aist_selfdiag.runtime.orchestrator import LiveRun

    scn = tmp / 'scenario.yaml'
    scn.write_text(var['scenario'])
    params = None
    if var['params'] is not None:
        params = tmp / 'params.yaml'
        params.write_text(var['params'])
    LiveRun(argparse.Namespace(scenario=str(scn), seed=seed, params=params,
                               knowledge=knowledge, out=tmp / 'out', single_process=True,
                               no_progress=True))


def define(args: argparse.Namespace, argv: list[str]) -> dict[str, Any]:
    """A new campaign's document from the command line, every variant validated."""
    from aist_selfdiag.runtime.scenario import load_scenario, scenario_path

    if args.seeds < 1:
        raise ConfigError('--seeds must be at least 1')
    path = scenario_path(args.scenario)
    try:
        scenario_text = path.read_text()
    except OSError as exc:
        raise ConfigError(f'cannot read scenario {path}: {exc.strerror}') from None
    params_text = None
    if args.params is not None:
        try:
            params_text = Path(args.params).read_text()
        except OSError as exc:
            raise ConfigError(f'cannot read parameters file {args.params}: '
                              f'{exc.strerror}') from None
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    with tempfile.TemporaryDirectory(prefix='aist_campaign_') as tmp:
        tmp = Path(tmp)
        if params_text is not None:
            (tmp / 'base.yaml').write_text(params_text)
            load_params(tmp / 'base.yaml')  # unknown names in --params, before the sweep
        sweep = parse_sweep(args.sweep, load_params()) if args.sweep else None
        var = variants(scenario_text, params_text, sweep, tmp)
        for v in var:
            validate_variant(v, seeds[0], args.knowledge, tmp)
        name = load_scenario(str(path)).name
    plan = [{'index': i * len(seeds) + j, 'seed': s, 'value_index': i, 'value': v['value']}
            for i, v in enumerate(var) for j, s in enumerate(seeds)]
    return {
        'format': FORMAT, 'version': VERSION, 'id': uuid.uuid4().hex[:12],
        'created_utc': utc_now(), 'command': ['python', 'scripts/monte_carlo.py', *argv],
        'revision': code_revision(),
        'scenario': {'spec': args.scenario, 'name': name, 'text': scenario_text},
        'params': params_text, 'knowledge': args.knowledge, 'seeds': seeds,
        'n_seeds': len(seeds), 'sweep': sweep, 'variants': var, 'plan': plan,
        'sessions': [], 'runs': [],
    }


# --- the campaign folder -----------------------------------------------------------------

class CampaignFolder:
    """DIR/campaign.json, rewritten (atomically) whenever a run's record is added."""

    def __init__(self, path: Path, doc: dict[str, Any]):
        self.path = Path(path)
        self.file = self.path / 'campaign.json'
        self.doc = doc

    @classmethod
    def create(cls, path: Path, doc: dict[str, Any]) -> CampaignFolder:
        if (Path(path) / 'campaign.json').exists():
            raise ConfigError(f'{path} holds a campaign already; continue it with '
                              f'--resume {path}')
        Path(path).mkdir(parents=True, exist_ok=True)
        folder = cls(path, doc)
        folder.save()
        return folder

    @classmethod
    def open(cls, path: Path) -> CampaignFolder:
        file = Path(path) / 'campaign.json'
        if not file.is_file():
            raise ConfigError(f'{path} is no campaign (no campaign.json)')
        try:
            doc = json.loads(file.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            raise ConfigError(f'{file} is not a campaign file (not JSON)') from None
        if not isinstance(doc, dict) or doc.get('format') != FORMAT \
                or not isinstance(doc.get('plan'), list) \
                or not isinstance(doc.get('runs'), list):
            raise ConfigError(f'{file} is not a campaign file')
        if doc.get('version') != VERSION:
            raise ConfigError(f'{file}: campaign format version {doc.get("version")}, '
                              f'this code reads {VERSION}')
        return cls(path, doc)

    def save(self) -> None:
        tmp = self.file.with_name(f'.campaign.json.{os.getpid()}.tmp')
        tmp.write_text(json.dumps(self.doc, indent=1))
        os.replace(tmp, self.file)

    def recorded(self) -> set[int]:
        return {r['index'] for r in self.doc['runs']}

    def missing(self) -> list[dict[str, Any]]:
        done = self.recorded()
        return [p for p in self.doc['plan'] if p['index'] not in done]

    def add(self, record: dict[str, Any]) -> bool:
        """Keep a run's record; False (and nothing kept) if that run has one already."""
        if record['index'] in self.recorded():
            return False
        self.doc['runs'].append(record)
        self.doc['runs'].sort(key=lambda r: r['index'])
        self.save()
        return True

    def spec(self, index: int, out_root: Path, session: int, no_bags: bool = False
             ) -> dict[str, Any]:
        """What a worker needs to do run ``index``: texts, seed, folder (no local paths)."""
        plan = self.doc['plan'][index]
        var = self.doc['variants'][plan['value_index']]
        return {'campaign': self.doc['id'], 'session': session, 'index': index,
                'seed': plan['seed'], 'value_index': plan['value_index'],
                'value': plan['value'], 'scenario_name': self.doc['scenario']['name'],
                'scenario_text': var['scenario'], 'params_text': var['params'],
                'knowledge': self.doc['knowledge'], 'out_root': str(out_root),
                'no_bags': no_bags,
                'stop_event': f"aist-campaign-{self.doc['id']}-s{session}-stop"}


# --- one run, on a worker ----------------------------------------------------------------

def claim_dir(root: Path, name: str) -> Path:
    """A new folder root/name, or name.2, name.3, ... if an earlier attempt left one."""
    root.mkdir(parents=True, exist_ok=True)
    for n in range(1, 10000):
        d = root / (name if n == 1 else f'{name}.{n}')
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise RuntimeError(f'no free folder for {name} in {root}')


def bag_digest(bag: Path) -> dict[str, str]:
    """Per topic: sha256 over (log time, length, payload) of each message in recorded order.

    Equal digests mean the same messages with the same stamps, byte for byte per topic
    (what test_determinism compares); the MCAP file itself also holds recording metadata.
    """
    from mcap.reader import make_reader

    digests: dict[str, Any] = {}
    for f in sorted(Path(bag).glob('*.mcap')):
        with open(f, 'rb') as fh:
            for _schema, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
                d = digests.get(channel.topic)
                if d is None:
                    d = digests[channel.topic] = hashlib.sha256()
                d.update(msg.log_time.to_bytes(8, 'little'))
                d.update(len(msg.data).to_bytes(8, 'little'))
                d.update(msg.data)
    return {t: d.hexdigest() for t, d in sorted(digests.items())}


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


def execute_run(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one seed of the campaign (a Dask task; also called directly by --rerun).

    Writes the run's inputs into its own folder under spec['out_root'], starts
    run_all.py --single-process there (it leases a free ROS domain itself) and returns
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
    cmd = [str(RUN_ALL), '--scenario', str(scenario), '--seed', str(spec['seed']),
           '--out', str(run_dir), '--knowledge', spec['knowledge'], '--single-process',
           '--no-progress']
    if spec['params_text'] is not None:
        overlay = inputs / 'params.yaml'
        overlay.write_text(spec['params_text'])
        cmd += ['--params', str(overlay)]
    env = dict(os.environ)
    env.update({'OMP_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'})
    record: dict[str, Any] = {
        'index': spec['index'], 'seed': spec['seed'], 'value_index': spec['value_index'],
        'value': spec['value'], **ident, 'host': socket.gethostname(), 'pid': os.getpid(),
        'out': str(run_dir), 'started_utc': started, 'revision': code_revision(),
        'session': spec['session'],
    }
    t0 = time.monotonic()
    with open(run_dir / 'stdout.txt', 'w') as out, open(run_dir / 'stderr.txt', 'w') as err:
        proc = subprocess.Popen([sys.executable, '-c', LAUNCHER, str(os.getpid()), *cmd],
                                stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env,
                                start_new_session=True, cwd=str(run_dir))
        asked_at = time.monotonic()
        cancelled = False
        while True:
            try:
                code = proc.wait(timeout=0.5)
                break
            except subprocess.TimeoutExpired:
                pass
            if not cancelled and time.monotonic() - asked_at > CANCEL_POLL_S:
                asked_at = time.monotonic()
                if stop():
                    cancelled = True
                    proc.send_signal(signal.SIGTERM)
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
    dask.config.set({'distributed.scheduler.worker-saturation': 1.0})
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


# --- products ------------------------------------------------------------------------------

def write_products(folder: CampaignFolder, figures: Path | None = None) -> str:
    """campaign.md, figures and the summary in campaign.json; the text tables."""
    from aist_selfdiag.report.campaign import METHODS, format_table, write_products

    summary = write_products(folder.doc, folder.path, figures)
    folder.doc['summary'] = summary
    folder.save()
    overall = summary['overall']
    text = [format_table(overall[m]['rows'], m, overall['runs'], overall[m]['nees'])
            for m in METHODS if m in overall]
    return '\n\n'.join(text)


# --- --rerun ---------------------------------------------------------------------------

def compare(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What differs between two records of one run (empty when identical)."""
    out = []
    if a.get('status') != b.get('status') or a.get('exit_code') != b.get('exit_code'):
        out.append(f"status {a.get('status')} (exit {a.get('exit_code')}) against "
                   f"{b.get('status')} (exit {b.get('exit_code')})")
        return out
    for key in ('dispersion', 'calibration', 'bag_digest'):
        if a.get(key) != b.get(key):
            if key == 'bag_digest' and isinstance(a.get(key), dict):
                topics = sorted(t for t in set(a[key]) | set(b.get(key) or {})
                                if a[key].get(t) != (b.get(key) or {}).get(t))
                out.append('bag differs on ' + ', '.join(topics))
            else:
                out.append(f'{key} differs')
    return out


def rerun(folder: CampaignFolder, index: int) -> int:
    """Repeat run ``index`` here, from its record, into DIR/reruns/; 0 when the drawn
    truth, the estimates and the bag are identical to the record's."""
    runs = {r['index']: r for r in folder.doc['runs']}
    if not 0 <= index < len(folder.doc['plan']):
        raise ConfigError(f'--rerun {index}: the campaign has runs 0 to '
                          f'{len(folder.doc["plan"]) - 1}')
    if index not in runs:
        raise ConfigError(f'--rerun {index}: run {index} has no record yet (--resume first)')
    old = runs[index]
    spec = folder.spec(index, folder.path / 'reruns', 0)
    spec['stop_event'] = None
    new = execute_run(spec)
    rev = code_revision()
    print(f"run {index}, seed {old['seed']}: rerun in {new['out']} ({new['wall_s']:.1f} s)")
    if old.get('revision') != rev:
        print(f"{PROG}: note: run {index} was made by revision {old.get('revision')}, "
              f'this is {rev}', file=sys.stderr)
    diffs = compare(old, new)
    if diffs:
        print(f'{PROG}: rerun of run {index} differs: ' + '; '.join(diffs), file=sys.stderr)
        return EXIT_FAILED
    if new['status'] == 'ok':
        n = sum(len(np.asarray(np.array(c[k], dtype=object)).reshape(-1))
                for c in new['calibration'].values() for k in ESTIMATE_KEYS[:3])
        print(f"identical: the drawn truth ({len(new['dispersion'])} values), the "
              f"estimates ({n} values of {len(new['calibration'])} methods, with their σ) "
              f"and the bag ({len(new['bag_digest'])} topics)")
    else:
        print(f"identical: failed again with exit {new['exit_code']}: {new['reason']}")
    return EXIT_OK


# --- the command -------------------------------------------------------------------------

DEFINITION = ('scenario', 'seeds', 'first_seed', 'params', 'knowledge', 'sweep')


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = OneLineParser(prog=PROG, description=__doc__.split('\n\n')[0])
    ap.add_argument('--scenario', default=None, help='packaged scenario or YAML file '
                    '(default quick)')
    ap.add_argument('--seeds', type=int, default=None,
                    help='seeds per swept value (default 10)')
    ap.add_argument('--first-seed', type=int, default=None, help='default 1')
    ap.add_argument('--params', default=None, help='parameters overlaid on the defaults')
    ap.add_argument('--knowledge', choices=('realistic', 'ideal'), default=None,
                    help='knowledge profile of every run (default realistic)')
    ap.add_argument('--sweep', default=None, metavar='NAME=V1,V2,...',
                    help='a parameter (or scenario.PHASE.rate_deg_s / .turns) and its values')
    ap.add_argument('--out', type=Path, default=None,
                    help='campaign folder (default runs/campaign-<UTC time>); with '
                         '--rerun, the campaign whose run is repeated')
    ap.add_argument('--resume', type=Path, default=None, metavar='DIR',
                    help='do the runs of the campaign in DIR that have no record')
    ap.add_argument('--rerun', type=int, default=None, metavar='K',
                    help='repeat run K of the campaign --out DIR and compare')
    ap.add_argument('--scheduler', default=None, metavar='tcp://HOST:PORT',
                    help='an existing Dask cluster (default: a local cluster)')
    ap.add_argument('--jobs', type=int, default=None,
                    help='local cluster: worker processes (default: one per core)')
    ap.add_argument('--connect-timeout', type=float, default=10.0,
                    help='seconds to reach the scheduler and find a worker (default 10)')
    ap.add_argument('--worker-out', default=None, metavar='DIR',
                    help='where workers write run folders (default DIR/runs; the same path '
                         'on every worker: a shared file system, or a local folder each)')
    ap.add_argument('--no-bags', action='store_true',
                    help="delete each run's bag once its digest is recorded")
    ap.add_argument('--figures', type=Path, default=None,
                    help='write the figures here (default DIR/figures)')
    ap.add_argument('--no-progress', action='store_true', help='no progress display')
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    logging.getLogger('distributed').setLevel(logging.ERROR)
    try:
        if args.rerun is not None:
            if args.out is None:
                raise ConfigError('--rerun K needs --out DIR, the campaign folder')
            return rerun(CampaignFolder.open(args.out), args.rerun)
        if args.resume is not None:
            given = [f'--{k.replace("_", "-")}' for k in DEFINITION
                     if getattr(args, k) is not None]
            if given or args.out is not None:
                raise ConfigError(f'--resume continues the campaign as it was defined; drop '
                                  f'{(given or ["--out"])[0]}')
            folder = CampaignFolder.open(args.resume)
        else:
            for k, v in (('scenario', 'quick'), ('seeds', 10), ('first_seed', 1),
                         ('knowledge', 'realistic')):
                if getattr(args, k) is None:
                    setattr(args, k, v)
            out = args.out or Path('runs') / ('campaign-' + datetime.now(timezone.utc)
                                              .strftime('%Y%m%dT%H%M%SZ'))
            if (out / 'campaign.json').exists():
                raise ConfigError(f'{out} holds a campaign already; continue it with '
                                  f'--resume {out}')
            doc = define(args, argv)
            folder = None
        jobs = args.jobs or len(os.sched_getaffinity(0))
        if jobs < 1:
            raise ConfigError('--jobs must be at least 1')
        todo = folder.missing() if folder is not None else doc['plan']
        client = cluster = None
        if todo:
            client, cluster, description = open_cluster(args.scheduler, jobs,
                                                        args.connect_timeout)
        if folder is None:
            folder = CampaignFolder.create(out, doc)
    except ConfigError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return EXIT_USAGE
    code = EXIT_OK
    if todo:
        out_root = Path(args.worker_out) if args.worker_out else \
            (folder.path / 'runs').resolve()
        failed_before = sum(r['status'] != 'ok' for r in folder.doc['runs'])
        progress = CampaignProgress(len(folder.doc['plan']), len(folder.doc['runs']),
                                    failed_before, not args.no_progress)
        print(f'{PROG}: {len(todo)} runs of {len(folder.doc["plan"])} on the '
              f'{description}; results in {folder.file}', file=sys.stderr)
        with StopFlag() as stop:
            try:
                info = run_missing(folder, client, description, out_root, progress, stop,
                                   args.no_bags)
            finally:
                progress.close()
                try:
                    client.close()
                    if cluster is not None:
                        cluster.close()
                except Exception:  # noqa: BLE001 - closing what may be gone
                    pass
        if info['interrupted']:
            code = 128 + (stop.signum or signal.SIGINT)
    text = write_products(folder, args.figures)
    if text:
        print(text + '\n')
    runs = folder.doc['runs']
    failed = [r for r in runs if r['status'] != 'ok']
    missing = len(folder.doc['plan']) - len(runs)
    print(f"{len(runs)} of {len(folder.doc['plan'])} runs recorded ({len(failed)} failed)"
          f"; written: {folder.file}, {folder.path / 'campaign.md'}")
    if code != EXIT_OK:
        print(f'{PROG}: interrupted with {missing} runs to do; finish with --resume '
              f'{folder.path}', file=sys.stderr)
        return code
    if failed:
        for r in failed[:5]:
            print(f"{PROG}: run {r['index']} (seed {r['seed']}) failed: {r['reason']}",
                  file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK
