"""Parameters: one ROS params file of defaults, overlays, and typed views for the models.

The file has the ROS 2 params-file shape (``/**: ros__parameters:``) with flat dotted names,
so the same file is handed to every node with ``--params-file`` and read here without ROS.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from aist_selfdiag.plant.fog import FogParams

if TYPE_CHECKING:  # the model modules load scipy's Rotation; the report needs none of them
    from aist_selfdiag.onboard.control import ControllerParams
    from aist_selfdiag.plant.dynamics import SpacecraftParams
    from aist_selfdiag.plant.star_tracker import StarTrackerParams

DEG = math.pi / 180.0
ARCSEC = DEG / 3600.0
DEG_H = DEG / 3600.0            # deg/h -> rad/s
DEG_RT_H = DEG / 60.0           # deg/sqrt(h) -> rad/sqrt(s)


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


def write_params_file(params: dict[str, Any], path: str | Path) -> None:
    """Write a flat dict as a ROS params file every node can load."""
    clean = {k: _plain(v) for k, v in sorted(params.items())}
    Path(path).write_text(yaml.safe_dump({'/**': {'ros__parameters': clean}},
                                         default_flow_style=None, sort_keys=False))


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


def spacecraft_params(p: dict[str, Any]) -> SpacecraftParams:
    """Rigid body, orbit and wheels."""
    from aist_selfdiag.plant.dynamics import SpacecraftParams

    return SpacecraftParams(
        inertia=vec(p, 'spacecraft.inertia', 9).reshape(3, 3),
        wheel_axes=np.eye(3),
        wheel_torque_limit=num(p, 'wheels.torque_limit_nm'),
        wheel_momentum_limit=num(p, 'wheels.momentum_limit_nms'),
        orbit_altitude_m=num(p, 'orbit.altitude_m'),
        orbit_inclination_rad=num(p, 'orbit.inclination_deg') * DEG,
        orbit_raan_rad=num(p, 'orbit.raan_deg') * DEG,
        orbit_arg_lat0_rad=num(p, 'orbit.arg_latitude0_deg') * DEG,
        gravity_gradient=bool(p['spacecraft.gravity_gradient']),
        disturbance_torque_body=vec(p, 'spacecraft.disturbance_torque_nm', 3),
    )


def fog_params(p: dict[str, Any]) -> FogParams:
    """The three FOGs, with the errors actually simulated."""
    return FogParams(
        nominal_axes=vec(p, 'fog.nominal_axes', 9).reshape(3, 3),
        scale_factor_error=vec(p, 'fog.scale_factor_error', 3),
        misalignment_rad=vec(p, 'fog.misalignment_rad', 6).reshape(3, 2),
        bias_rad_s=vec(p, 'fog.bias_deg_h', 3) * DEG_H,
        bias_instability_rad_s=vec(p, 'fog.bias_instability_deg_h', 3) * DEG_H,
        bias_correlation_time_s=num(p, 'fog.bias_correlation_time_s'),
        arw_rad_rt_s=vec(p, 'fog.arw_deg_rt_h', 3) * DEG_RT_H,
        rate_hz=num(p, 'fog.rate_hz'),
    )


def star_tracker_params(p: dict[str, Any]) -> StarTrackerParams:
    """Star tracker noise, rate and rate limit."""
    from aist_selfdiag.plant.star_tracker import StarTrackerParams

    b = vec(p, 'star_tracker.boresight_body', 3)
    return StarTrackerParams(
        boresight_body=b / np.linalg.norm(b),
        sigma_cross_rad=num(p, 'star_tracker.sigma_cross_arcsec') * ARCSEC,
        sigma_about_rad=num(p, 'star_tracker.sigma_about_arcsec') * ARCSEC,
        rate_hz=num(p, 'star_tracker.rate_hz'),
        max_rate_rad_s=num(p, 'star_tracker.max_rate_deg_s') * DEG,
    )


def controller_params(p: dict[str, Any]) -> ControllerParams:
    """Attitude controller gains and limits."""
    from aist_selfdiag.onboard.control import ControllerParams

    return ControllerParams(
        natural_frequency_rad_s=num(p, 'controller.natural_frequency_rad_s'),
        damping=num(p, 'controller.damping'),
        integral_time_s=num(p, 'controller.integral_time_s'),
        max_accel_rad_s2=num(p, 'controller.max_accel_deg_s2') * DEG,
        control_rate_hz=num(p, 'sim.control_rate_hz'),
        torque_limit=num(p, 'wheels.torque_limit_nm'),
        inertia=vec(p, 'spacecraft.inertia', 9).reshape(3, 3),
    )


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


def truth_summary(p: dict[str, Any]) -> dict[str, Any]:
    """The sensor errors actually simulated, in the report's shape."""
    from aist_selfdiag.common.geometry import sensitive_axes

    f = fog_params(p)
    return {
        'scale_factor_error': f.scale_factor_error.tolist(),
        'bias_rad_s': f.bias_rad_s.tolist(),
        'axes_body': sensitive_axes(f.nominal_axes, f.misalignment_rad).tolist(),
        'misalignment_rad': f.misalignment_rad.tolist(),
        'bias_instability_rad_s': f.bias_instability_rad_s.tolist(),
        'arw_rad_rt_s': f.arw_rad_rt_s.tolist(),
        'noise_sigma_rad_s': (f.arw_rad_rt_s * math.sqrt(f.rate_hz)).tolist(),
    }


def seed_sequence(p: dict[str, Any], stream: int) -> np.random.SeedSequence:
    """The random stream of one component: (master seed, stream id)."""
    return np.random.SeedSequence([int(p.get('sim.seed', 1)), stream])
