"""Scenarios: YAML files of consecutive phases, each a list of eigenaxis slews or an
adaptive calibration (turns chosen on board, onboard.turn_planner), and optionally a list
of sensor faults (see plant.faults)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from aist_selfdiag.plant.faults import FaultEvent, parse_faults
from aist_selfdiag.runtime.config import ConfigError, read_yaml
from aist_selfdiag.runtime.knowledge import PROFILES

AXES = {'X': (1.0, 0.0, 0.0), 'Y': (0.0, 1.0, 0.0), 'Z': (0.0, 0.0, 1.0)}
PHASE_KEYS = {'name', 'start_s', 'end_s', 'start_delay_s', 'slews', 'fallback_axis',
              'apply_calibration', 'adaptive'}
ADAPTIVE_KEYS = {'max_turns', 'budget_s', 'angle_deg', 'rate_deg_s', 'dwell_s', 'diagonals'}
SLEW_KEYS = {'kind', 'axis', 'angle_deg', 'rate_deg_s', 'dwell_s'}
SCENARIO_KEYS = {'name', 'description', 'duration_s', 'phases', 'faults', 'knowledge'}


@dataclass(frozen=True)
class SlewSpec:
    """One slew as written in the scenario; axis may be 'worst' until resolved."""

    kind: str                  # 'axis' or 'return'
    axis: str                  # 'X' | 'Y' | 'Z' | 'worst' ('' for return)
    angle_deg: float
    rate_deg_s: float
    dwell_s: float


@dataclass(frozen=True)
class AdaptiveSpec:
    """An adaptive calibration phase: up to max_turns turns of angle_deg (> 0) at rate_deg_s,
    each followed by dwell_s, about the body axis the on-board planner chooses (+-X, +-Y,
    +-Z; with diagonals also (+-1, +-1, +-1)), within budget_s from the phase's start delay;
    it ends early once every sigma is below its threshold. angle_deg 0 (the scenario's
    angle_deg: auto): the planner also chooses each turn's angle among
    calibration.adaptive.angles_deg."""

    max_turns: int
    budget_s: float
    angle_deg: float
    rate_deg_s: float
    dwell_s: float
    diagonals: bool = False


@dataclass(frozen=True)
class Phase:
    """A scenario phase: [start_s, end_s) of simulated time."""

    name: str
    start_s: float
    end_s: float
    start_delay_s: float = 0.0
    slews: tuple[SlewSpec, ...] = ()
    fallback_axis: str = 'Z'
    apply_calibration: bool = False
    adaptive: AdaptiveSpec | None = None

    @property
    def needs_verdict(self) -> bool:
        """True when a slew's axis is the worst channel's."""
        return any(s.axis == 'worst' for s in self.slews)


@dataclass(frozen=True)
class Scenario:
    """A named sequence of contiguous phases from t = 0."""

    name: str
    duration_s: float
    phases: tuple[Phase, ...]
    description: str = ''
    source: str = field(default='', compare=False)
    faults: tuple[FaultEvent, ...] = ()
    knowledge: str | None = None  # the knowledge profile the scenario asks for


def scenario_path(name_or_file: str) -> Path:
    """A packaged scenario by name, or a user's YAML file."""
    p = Path(name_or_file)
    if p.suffix in ('.yaml', '.yml') or p.exists():
        return p
    packaged = Path(str(resources.files('aist_selfdiag') / 'scenarios' / f'{name_or_file}.yaml'))
    if not packaged.exists():
        names = sorted(f.stem for f in packaged.parent.glob('*.yaml'))
        raise ConfigError(f'unknown scenario {name_or_file!r} (packaged: {", ".join(names)})')
    return packaged


def load_scenario(name_or_file: str, default_rate_deg_s: float = 1.0) -> Scenario:
    """Read and validate a scenario; raises ConfigError naming the offending entry."""
    path = scenario_path(name_or_file)
    doc = read_yaml(path, 'scenario')
    if not isinstance(doc, dict) or not isinstance(doc.get('phases'), list) \
            or not doc['phases']:
        raise ConfigError(f'scenario {path}: needs a "phases" list of at least one phase')
    unknown = sorted(set(doc) - SCENARIO_KEYS, key=str)
    if unknown:
        raise ConfigError(f'scenario {path}: unknown key {unknown[0]!r}')
    phases = []
    t = 0.0
    for i, ph in enumerate(doc['phases']):
        phases.append(_phase(ph, i, t, default_rate_deg_s))
        t = phases[-1].end_s
    try:
        duration = float(doc.get('duration_s', t))
    except (TypeError, ValueError):
        raise ConfigError(f'scenario {path}: duration_s must be a number') from None
    if not abs(duration - t) <= 1e-9:
        raise ConfigError(f'scenario {path}: duration_s {duration:g} differs from the end '
                          f'of the last phase {t:g}')
    knowledge = doc.get('knowledge')
    if knowledge is not None and knowledge not in PROFILES:
        raise ConfigError(f'scenario {path}: knowledge must be one of {", ".join(PROFILES)}, '
                          f'not {knowledge!r}')
    return Scenario(name=str(doc.get('name', path.stem)), duration_s=duration,
                    phases=tuple(phases), description=str(doc.get('description', '')),
                    source=str(path), faults=parse_faults(doc.get('faults'), duration),
                    knowledge=knowledge)


def _phase(ph: Any, i: int, t_prev: float, default_rate: float) -> Phase:
    where = f'scenario phase {i + 1}'
    if not isinstance(ph, dict):
        raise ConfigError(f'{where}: must be a mapping')
    unknown = sorted(set(ph) - PHASE_KEYS)
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r}')
    name = str(ph.get('name', f'phase{i + 1}'))
    where = f'scenario phase {name!r}'
    try:
        start = float(ph.get('start_s', t_prev))
        end = float(ph['end_s'])
        delay = float(ph.get('start_delay_s', 0.0))
    except KeyError:
        raise ConfigError(f'{where}: needs end_s') from None
    except (TypeError, ValueError):
        raise ConfigError(f'{where}: start_s, end_s, start_delay_s must be numbers') from None
    if not abs(start - t_prev) <= 1e-9:
        raise ConfigError(f'{where}: starts at {start:g} s, '
                          + ('the first phase must start at 0 s' if i == 0 else
                             f'previous phase ends at {t_prev:g} s'))
    if not (math.isfinite(end) and end > start):
        raise ConfigError(f'{where}: end_s {end:g} must be after start_s {start:g}')
    if not 0.0 <= delay <= end - start:
        raise ConfigError(f'{where}: start_delay_s must be from 0 to the phase length')
    if not isinstance(ph.get('apply_calibration', False), bool):
        raise ConfigError(f'{where}: apply_calibration must be true or false')
    if not isinstance(ph.get('slews') or [], list):
        raise ConfigError(f'{where}: slews must be a list')
    fallback = str(ph.get('fallback_axis', 'Z')).upper()
    if fallback not in AXES:
        raise ConfigError(f'{where}: fallback_axis must be X, Y or Z')
    slews = tuple(_slew(s, f'{where} slew {j + 1}', default_rate)
                  for j, s in enumerate(ph.get('slews') or []))
    adaptive = None
    if 'adaptive' in ph:
        if slews:
            raise ConfigError(f'{where}: an adaptive phase takes no slews')
        adaptive = _adaptive(ph['adaptive'], f'{where} adaptive', end - start - delay,
                             default_rate)
    return Phase(name=name, start_s=start, end_s=end, start_delay_s=delay, slews=slews,
                 fallback_axis=fallback, apply_calibration=bool(ph.get('apply_calibration')),
                 adaptive=adaptive)


def _adaptive(a: Any, where: str, room_s: float, default_rate: float) -> AdaptiveSpec:
    """The adaptive block of a phase; room_s: the phase's length after its start delay."""
    if not isinstance(a, dict):
        raise ConfigError(f'{where}: must be a mapping')
    unknown = sorted(set(a) - ADAPTIVE_KEYS, key=str)
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r}')
    if 'angle_deg' not in a:
        raise ConfigError(f'{where}: needs angle_deg')
    turns = a.get('max_turns', 12)
    if isinstance(turns, bool) or not isinstance(turns, int) or turns < 1:
        raise ConfigError(f'{where}: max_turns must be a whole number of at least 1')
    if not isinstance(a.get('diagonals', False), bool):
        raise ConfigError(f'{where}: diagonals must be true or false')
    auto = isinstance(a['angle_deg'], str) and a['angle_deg'].strip().lower() == 'auto'
    try:
        budget = float(a.get('budget_s', room_s))
        angle = 0.0 if auto else float(a['angle_deg'])
        rate = float(a.get('rate_deg_s', default_rate))
        dwell = float(a.get('dwell_s', 0.0))
    except (TypeError, ValueError):
        raise ConfigError(f'{where}: budget_s, angle_deg (or auto), rate_deg_s, dwell_s must '
                          'be numbers') from None
    if not auto and not (0.0 < angle <= 180.0):
        raise ConfigError(f'{where}: angle_deg must be in (0, 180] or auto, has {angle:g}')
    if not (rate > 0 and math.isfinite(rate)):
        raise ConfigError(f'{where}: rate_deg_s must be positive and finite')
    if not (dwell >= 0 and math.isfinite(dwell)):
        raise ConfigError(f'{where}: dwell_s must be finite and not negative, has {dwell:g}')
    if not (0.0 < budget <= room_s + 1e-9):
        raise ConfigError(f'{where}: budget_s must be positive and at most the phase '
                          f'length after its start delay ({room_s:g} s), has {budget:g}')
    return AdaptiveSpec(max_turns=turns, budget_s=budget, angle_deg=angle, rate_deg_s=rate,
                        dwell_s=dwell, diagonals=bool(a.get('diagonals', False)))


def _slew(s: Any, where: str, default_rate: float) -> SlewSpec:
    if not isinstance(s, dict):
        raise ConfigError(f'{where}: must be a mapping')
    unknown = sorted(set(s) - SLEW_KEYS)
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r}')
    kind = str(s.get('kind', 'axis'))
    if kind not in ('axis', 'return'):
        raise ConfigError(f'{where}: kind must be "axis" or "return"')
    if kind == 'return' and 'axis' in s:
        raise ConfigError(f'{where}: a return slew takes no axis')
    axis = str(s.get('axis', '')).upper() if kind == 'axis' else ''
    if kind == 'axis' and axis not in ('X', 'Y', 'Z', 'WORST'):
        raise ConfigError(f'{where}: axis must be X, Y, Z or worst, not {s.get("axis")!r}')
    try:
        angle = float(s.get('angle_deg', 0.0))
        rate = float(s.get('rate_deg_s', default_rate))
        dwell = float(s.get('dwell_s', 0.0))
    except (TypeError, ValueError):
        raise ConfigError(f'{where}: angle_deg, rate_deg_s, dwell_s must be numbers') from None
    if not math.isfinite(angle):
        raise ConfigError(f'{where}: angle_deg must be finite')
    if not (rate > 0 and math.isfinite(rate)):
        raise ConfigError(f'{where}: rate_deg_s must be positive and finite')
    if not (dwell >= 0 and math.isfinite(dwell)):
        raise ConfigError(f'{where}: dwell_s must be finite and not negative, has {dwell:g}')
    return SlewSpec(kind=kind, axis='worst' if axis == 'WORST' else axis, angle_deg=angle,
                    rate_deg_s=rate, dwell_s=dwell)


def resolve_axis(spec: SlewSpec, worst_channel: int | None, fallback: str,
                 nominal_axes: Any = None) -> tuple[float, ...]:
    """Body-frame unit axis of a slew; 'worst' becomes the worst FOG's nominal axis."""
    if spec.kind == 'return':
        return (0.0, 0.0, 0.0)
    if spec.axis == 'worst':
        if worst_channel is None:
            return AXES[fallback]
        if nominal_axes is not None:
            return tuple(float(x) for x in nominal_axes[worst_channel])
        return AXES['XYZ'[worst_channel]]
    return AXES[spec.axis]
