"""Parameters: one ROS params file of defaults, overlays, and typed views for the models.

The file has the ROS 2 params-file shape (``/**: ros__parameters:``) with flat dotted names,
so the same file is handed to every node with ``--params-file`` and read here without ROS.
"""

from __future__ import annotations

import math
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from aist_selfdiag.common.orbit import CircularOrbit
from aist_selfdiag.common.units import ARCSEC, DEG, DEG_H, DEG_RT_H  # noqa: F401 (re-exported)


class ConfigError(ValueError):
    """A parameter or scenario that cannot be used; the message names it."""


def default_params_path() -> Path:
    """The packaged defaults file."""
    return Path(str(resources.files('aist_selfdiag') / 'config' / 'params.yaml'))


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (YAML errors span several)."""
    return ' '.join(str(exc).split())


def read_yaml(path: Path, what: str) -> Any:
    """A YAML file's content; ConfigError naming ``what`` (e.g. 'scenario') and the path."""
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f'cannot read {what} {path}: {exc.strerror}') from None
    except UnicodeDecodeError:
        raise ConfigError(f'{what} {path} is not a text file') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{what} {path} is not valid YAML: {one_line(exc)}') from None


def read_params_file(path: str | Path) -> dict[str, Any]:
    """Flat parameter dict from a ROS params file (``/**`` or any node section)."""
    path = Path(path)
    doc = read_yaml(path, 'parameters file')
    if not isinstance(doc, dict):
        raise ConfigError(f'parameters file {path}: expected "/**: ros__parameters:"')
    flat: dict[str, Any] = {}
    for section in doc.values():
        if not isinstance(section, dict) or 'ros__parameters' not in section \
                or not isinstance(section['ros__parameters'] or {}, dict):
            raise ConfigError(f'parameters file {path}: expected "/**: ros__parameters:"')
        flat.update(_flatten(section['ros__parameters'] or {}))
    return flat


def _flatten(d: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flatten(v, key + '.'))
        else:
            out[key] = v
    return out


def load_params(overlay: str | Path | None = None, **overrides: Any) -> dict[str, Any]:
    """Defaults, then an optional overlay file, then keyword overrides (dots as ``__``)."""
    params = read_params_file(default_params_path())
    if overlay is not None:
        extra = read_params_file(overlay)
        unknown = sorted(set(extra) - set(params))
        if unknown:
            raise ConfigError(f'unknown parameter {unknown[0]} in {overlay}')
        params.update(extra)
    for k, v in overrides.items():
        params[k.replace('__', '.')] = v
    return params


def write_params_file(params: dict[str, Any], path: str | Path,
                      sections: tuple[str, ...] = ('/**',)) -> None:
    """Write a flat dict as a ROS params file: the same values in each node section
    (``/**``: every node; ``/dynamics``: that node only)."""
    clean = {k: _plain(v) for k, v in sorted(params.items())}
    doc = {s: {'ros__parameters': clean} for s in sections}
    Path(path).write_text(yaml.dump(doc, Dumper=_NoAliases, default_flow_style=None,
                                    sort_keys=False))


class _NoAliases(yaml.SafeDumper):
    """Repeated values written out in full: rcl's params parser takes no YAML aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        # ROS parameter arrays must be homogeneous: numbers in a list are all doubles.
        return [float(x) if isinstance(x, (int, float)) and not isinstance(x, bool)
                else _plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def vec(params: dict[str, Any], key: str, n: int) -> np.ndarray:
    """A float vector parameter of length n."""
    try:
        arr = np.asarray(params[key], dtype=float).reshape(-1)
    except KeyError:
        raise ConfigError(f'missing parameter {key}') from None
    except (TypeError, ValueError):
        raise ConfigError(f'parameter {key} must be a list of {n} numbers') from None
    if arr.size != n:
        raise ConfigError(f'parameter {key} must have {n} values, has {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f'parameter {key} must be finite')
    return arr


def num(params: dict[str, Any], key: str) -> float:
    """A finite float parameter."""
    try:
        x = float(params[key])
    except KeyError:
        raise ConfigError(f'missing parameter {key}') from None
    except (TypeError, ValueError):
        raise ConfigError(f'parameter {key} must be a number') from None
    if not math.isfinite(x):
        raise ConfigError(f'parameter {key} must be finite')
    return x


def orbit_params(p: dict[str, Any]) -> CircularOrbit:
    """The run's circular orbit (nominal: the orbit is known on board as well)."""
    return CircularOrbit(num(p, 'orbit.altitude_m'), num(p, 'orbit.inclination_deg') * DEG,
                         num(p, 'orbit.raan_deg') * DEG, num(p, 'orbit.arg_latitude0_deg') * DEG)


class Timing:
    """The integer-nanosecond time grid shared by every node.

    The base step is the FOG sample period; the star tracker and the controller run on
    whole multiples of it, so every stamp is an exact integer count of nanoseconds.
    """

    def __init__(self, p: dict[str, Any]):
        self.step_ns = _period_ns(p, 'fog.rate_hz')
        self.st_ns = _period_ns(p, 'star_tracker.rate_hz')
        self.control_ns = _period_ns(p, 'sim.control_rate_hz')
        for key, period in (('star_tracker.rate_hz', self.st_ns),
                            ('sim.control_rate_hz', self.control_ns)):
            if period % self.step_ns:
                raise ConfigError(
                    f'parameter {key}: its period must be a whole multiple of the '
                    f'FOG sample period ({self.step_ns / 1e9:g} s)')
        self.steps_per_control = self.control_ns // self.step_ns
        self.steps_per_st = self.st_ns // self.step_ns
        self.dt = self.step_ns / 1e9  # the double nearest the period, as (t1 - t0) / 1e9

    def last_st_stamp(self, t_ns: int) -> int:
        """The latest star-tracker sample time at or before t_ns."""
        return (t_ns // self.st_ns) * self.st_ns


def _period_ns(p: dict[str, Any], key: str) -> int:
    rate = num(p, key)
    if rate <= 0:
        raise ConfigError(f'parameter {key} must be positive')
    period = 1e9 / rate
    if abs(period - round(period)) > 1e-6:
        raise ConfigError(f'parameter {key}: period must be a whole number of nanoseconds')
    return int(round(period))


class RandomStream(IntEnum):
    """The random streams of a run, each seeded from (master seed, its number)."""

    FOG = 1              # FOG noise and bias wander (plant.fog)
    STAR_TRACKER = 2     # star-tracker noise (plant.star_tracker)
    DISPERSION = 3       # the drawn truth of the realistic profile (plant.dispersions)
    WHEEL_SENSOR = 4     # noise on the reported wheel momentum (plant.wheels)


def seed_sequence(p: dict[str, Any], stream: int) -> np.random.SeedSequence:
    """The random stream of one component: (master seed, stream id)."""
    return np.random.SeedSequence([int(p.get('sim.seed', 1)), int(stream)])
