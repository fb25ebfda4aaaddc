"""What a campaign is: its definition, the swept values and the scenario or parameter variants
each run gets.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import tempfile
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

PROG = 'monte_carlo.py'
FORMAT = 'aist_selfdiag campaign'
VERSION = 1
ROOT = Path(__file__).resolve().parents[3]
RUN_ALL = ROOT / 'scripts' / 'run_all.py'
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
CANCEL_POLL_S = 2.0        # how often a running task asks whether the campaign was stopped
SCENARIO_FIELDS = ('rate_deg_s', 'turns')
ESTIMATE_KEYS = ('scale_factor_error', 'bias_rad_s', 'misalignment_rad', 'time_offset_s',
                 'asymmetric_scale_factor', 'sigma', 'not_estimated', 'fixed')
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
    from aist_selfdiag.runtime.live_run import LiveRun
    from aist_selfdiag.runtime.orchestrator import parse_args

    scn = tmp / 'scenario.yaml'
    scn.write_text(var['scenario'])
    params = None
    if var['params'] is not None:
        params = tmp / 'params.yaml'
        params.write_text(var['params'])
    argv = ['--scenario', str(scn), '--seed', str(seed), '--knowledge', knowledge,
            '--out', str(tmp / 'out'), '--single-process', '--no-progress']
    LiveRun(parse_args(argv + (['--params', str(params)] if params is not None else [])))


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
