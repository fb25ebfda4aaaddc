"""Sensor faults as scenario events: what the instruments actually do wrong, and when.

A scenario's optional top-level ``faults:`` list holds events such as
    - {kind: fog_stuck, channel: 2, start_s: 600, value_deg_s: 0.5}
    - {kind: fog_bias_jump, channel: 1, start_s: 600, jump_deg_h: 50}
    - {kind: fog_noise_increase, channel: 3, start_s: 600, factor: 10}
    - {kind: star_tracker_dropout, start_s: 600, end_s: 700}
(channel = FOG 1, 2, 3; end_s optional, the fault lasting to the end of the run without
it). A sample stamped t is affected when start_s <= t < end_s. FOG faults act on the
model's reading after it is drawn, so the random streams are the same with and without
faults: a stuck channel reads value_deg_s, a bias jump adds jump_deg_h, a noise increase
scales the channel's white noise by factor. A star-tracker dropout publishes "no
solution" (all-zero quaternion) samples.

The events reach the fog and star_tracker nodes as the string-array parameter
``truth.faults.events`` (one ``key=value ...`` string per event), in the truth file only
(the schedule is part of the truth). report.faults matches the
events with the detections the self-diagnosis published on /diagnostics.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from aist_selfdiag.runtime.config import ConfigError

DEG = math.pi / 180.0
DEG_H = DEG / 3600.0
PARAM = 'truth.faults.events'  # plant only: the fault schedule is truth

FOG_STUCK = 'fog_stuck'
FOG_BIAS_JUMP = 'fog_bias_jump'
FOG_NOISE = 'fog_noise_increase'
ST_DROPOUT = 'star_tracker_dropout'
# kind -> its amount key (None: no amount); every FOG kind also takes channel.
KINDS: dict[str, str | None] = {FOG_STUCK: 'value_deg_s', FOG_BIAS_JUMP: 'jump_deg_h',
                                FOG_NOISE: 'factor', ST_DROPOUT: None}
# What the self-diagnosis calls each kind (onboard.faults' names).
DETECTED_AS = {FOG_STUCK: 'stuck', FOG_BIAS_JUMP: 'bias_jump', FOG_NOISE: 'noise',
               ST_DROPOUT: 'dropout'}


@dataclass(frozen=True)
class FaultEvent:
    """One fault: kind, FOG channel (1-3, None for the star tracker), [start_s, end_s)."""

    kind: str
    start_s: float
    end_s: float = math.inf
    channel: int | None = None
    amount: float = 0.0  # value_deg_s, jump_deg_h or factor, by kind

    @property
    def is_fog(self) -> bool:
        return self.kind != ST_DROPOUT

    def start_ns(self) -> int:
        return int(round(self.start_s * 1e9))

    def end_ns(self) -> int | None:
        return None if math.isinf(self.end_s) else int(round(self.end_s * 1e9))

    def active(self, t_ns: int) -> bool:
        """Whether a sample stamped t_ns is affected."""
        end = self.end_ns()
        return self.start_ns() <= t_ns and (end is None or t_ns < end)

    def as_dict(self) -> dict[str, Any]:
        """The event as written in a scenario."""
        d: dict[str, Any] = {'kind': self.kind}
        if self.channel is not None:
            d['channel'] = self.channel
        d['start_s'] = self.start_s
        if not math.isinf(self.end_s):
            d['end_s'] = self.end_s
        key = KINDS[self.kind]
        if key is not None:
            d[key] = self.amount
        return d


# --- scenario entries ---------------------------------------------------------------------
def parse_faults(entries: Any, duration_s: float) -> tuple[FaultEvent, ...]:
    """Validated events from a scenario's ``faults:`` list; ConfigError names the entry."""
    if entries is None:
        return ()
    if not isinstance(entries, list):
        raise ConfigError('scenario faults: must be a list of events')
    return tuple(_fault(e, i, duration_s) for i, e in enumerate(entries))


def _number(e: dict, key: str, where: str) -> float:
    v = e[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f'{where}: {key} must be a number')
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError(f'{where}: {key} must be finite')
    return x


def _fault(e: Any, i: int, duration_s: float) -> FaultEvent:
    where = f'scenario fault {i + 1}'
    if not isinstance(e, dict):
        raise ConfigError(f'{where}: must be a mapping')
    kind = e.get('kind')
    if kind not in KINDS:
        raise ConfigError(f'{where}: kind must be one of {", ".join(KINDS)}, not {kind!r}')
    where = f'{where} ({kind})'
    amount_key = KINDS[kind]
    allowed = {'kind', 'start_s', 'end_s'} | ({amount_key} if amount_key else set())
    if kind != ST_DROPOUT:
        allowed.add('channel')
    unknown = sorted(set(e) - allowed, key=str)
    if unknown:
        raise ConfigError(f'{where}: unknown key {unknown[0]!r}')
    for key in sorted(allowed - {'end_s'}):
        if key not in e:
            raise ConfigError(f'{where}: needs {key}')
    channel = None
    if kind != ST_DROPOUT:
        c = e['channel']
        if isinstance(c, bool) or not isinstance(c, int) or c not in (1, 2, 3):
            raise ConfigError(f'{where}: channel must be 1, 2 or 3 (FOG number), not {c!r}')
        channel = c
    start = _number(e, 'start_s', where)
    if not 0.0 <= start < duration_s:
        raise ConfigError(f'{where}: start_s {start:g} must be from 0 to before the end of '
                          f'the scenario ({duration_s:g} s)')
    end = math.inf
    if 'end_s' in e:
        end = _number(e, 'end_s', where)
        if end <= start:
            raise ConfigError(f'{where}: end_s {end:g} must be after start_s {start:g}')
    amount = 0.0
    if amount_key is not None:
        amount = _number(e, amount_key, where)
        if kind == FOG_BIAS_JUMP and amount == 0.0:
            raise ConfigError(f'{where}: jump_deg_h must not be zero')
        if kind == FOG_NOISE and amount <= 1.0:
            raise ConfigError(f'{where}: factor must be above 1, has {amount:g}')
    return FaultEvent(kind=kind, start_s=start, end_s=end, channel=channel, amount=amount)


# --- the parameter the sensor nodes read --------------------------------------------------
def to_param(events: Iterable[FaultEvent]) -> list[str]:
    """``truth.faults.events``: one ``key=value`` string per event (floats exact by repr)."""
    out = []
    for ev in events:
        out.append(' '.join(f'{k}={v!r}' if isinstance(v, float) else f'{k}={v}'
                            for k, v in ev.as_dict().items()))
    return out


def from_param(value: Any) -> tuple[FaultEvent, ...]:
    """The events of a ``truth.faults.events`` parameter (absent or empty: none)."""
    if value is None or value == '' or (isinstance(value, (list, tuple)) and not value):
        return ()
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise ConfigError(f'parameter {PARAM} must be a list of strings')
    entries = []
    for i, s in enumerate(value):
        if not isinstance(s, str):
            raise ConfigError(f'parameter {PARAM}: entry {i + 1} must be a string')
        d: dict[str, Any] = {}
        for item in s.split():
            key, sep, text = item.partition('=')
            if not sep:
                raise ConfigError(f'parameter {PARAM}: entry {i + 1}: {item!r} is not key=value')
            try:
                d[key] = text if key == 'kind' else int(text) if key == 'channel' \
                    else float(text)
            except ValueError:
                raise ConfigError(f'parameter {PARAM}: entry {i + 1}: {key} must be a '
                                  f'number') from None
        entries.append(d)
    return parse_faults(entries, math.inf)


# --- injection ----------------------------------------------------------------------------
class FogFaults:
    """The FOG events applied to each reading after the model has drawn it."""

    def __init__(self, events: Iterable[FaultEvent]):
        self.events = tuple(ev for ev in events if ev.is_fog)
        self._spans = [(ev.start_ns(), ev.end_ns(), ev.channel - 1, ev.kind,
                        ev.amount * (DEG if ev.kind == FOG_STUCK else
                                     DEG_H if ev.kind == FOG_BIAS_JUMP else 1.0))
                       for ev in self.events]

    def __bool__(self) -> bool:
        return bool(self.events)

    def apply(self, t_ns: int, reading: np.ndarray, white_noise: np.ndarray) -> np.ndarray:
        """Readings (3,) rad/s of the sample stamped t_ns, white_noise its white-noise part."""
        out = None
        for start, end, ch, kind, amount in self._spans:
            if t_ns < start or (end is not None and t_ns >= end):
                continue
            if out is None:
                out = np.array(reading, dtype=float)
            if kind == FOG_STUCK:
                out[ch] = amount
            elif kind == FOG_BIAS_JUMP:
                out[ch] += amount
            else:
                out[ch] += (amount - 1.0) * white_noise[ch]
        return reading if out is None else out


class StarTrackerFaults:
    """The star-tracker dropouts."""

    def __init__(self, events: Iterable[FaultEvent]):
        self.events = tuple(ev for ev in events if ev.kind == ST_DROPOUT)

    def dropout(self, t_ns: int) -> bool:
        """True when the sample stamped t_ns has no solution because of a dropout."""
        return any(ev.active(t_ns) for ev in self.events)








