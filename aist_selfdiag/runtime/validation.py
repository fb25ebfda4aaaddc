"""Parameter checks run before any node starts: each failure is one line naming the parameter.

Two passes. The generic one covers every parameter, also ones added later: the same kind of
value as the default (number, list, true/false, string), every number finite, and rules by
name (``*_hz``, ``*_period_s``, ``*_deadline_s`` and wheel limits positive; sigma, ARW,
noise and bias-instability values not negative). The specific one checks what only a
parameter's meaning tells: the inertia tensor, the FOG mounting, the time grid and the
consistency of pairs of thresholds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from aist_selfdiag.common.orbit import parse_epoch
from aist_selfdiag.runtime.config import (
    ConfigError,
    Timing,
    default_params_path,
    read_params_file,
)
from aist_selfdiag.runtime.graph import DATA_DEPTH
from aist_selfdiag.runtime.knowledge import PROFILES

INT64 = 2**63
SYMMETRY_TOL = 1e-6      # |J - J^T| relative to the largest |J| entry
AXIS_NORM_TOL = 1e-3     # | |e0_i| - 1 | for the nominal FOG axes
SINGULAR_DET = 1e-6      # |det| of the nominal axes (unit rows) below this is singular
POSITIVE_SUFFIXES = ('_hz', '_period_s', '_deadline_s', 'limit_nm', 'limit_nms')
NON_NEGATIVE_WORDS = ('sigma', 'arw', 'noise', 'bias_instability')
PLURAL = {'a number': 'numbers', 'a string': 'strings', 'true or false': 'true/false values'}

VECTORS = {
    'spacecraft.inertia': 9,
    'spacecraft.initial_attitude_xyzw': 4,
    'plant.spacecraft.initial_rate_deg_s': 3,
    'plant.wheels.initial_momentum_nms': 3,
    'fog.nominal_axes': 9,
    'plant.fog.scale_factor_error': 3,
    'plant.fog.misalignment_rad': 6,
    'plant.fog.bias_deg_h': 3,
    'plant.fog.asymmetric_scale_factor': 3,
    'fog.bias_instability_deg_h': 3,
    'fog.arw_deg_rt_h': 3,
    'star_tracker.boresight_body': 3,
}
POSITIVE = (
    'wheels.torque_limit_nm', 'wheels.momentum_limit_nms', 'spacecraft.mass_kg',
    'orbit.altitude_m', 'star_tracker.max_rate_deg_s',
    'controller.natural_frequency_rad_s', 'controller.damping',
    'controller.max_accel_deg_s2', 'controller.default_rate_deg_s',
    'calibrator.segment_history_s', 'sim.follower_max_lag_s', 'sim.status_period_s',
    'recorder.order_window_s',
    'diagnosis.mismatch_warn_deg_s', 'diagnosis.noise_warn_ratio', 'replay.window_s',
    'diagnosis.fault_stuck_s', 'diagnosis.fault_noise_window_s', 'diagnosis.fault_noise_ratio',
    'diagnosis.fault_jump_window_s', 'diagnosis.fault_jump_deg_h', 'diagnosis.st_dropout_s',
    'calibrator.fault_history_s', 'controller.calibration_latency_s',
    'plant.environment.table_step_s', 'plant.environment.f107_sfu',
    'plant.disturbances.drag_area_m2', 'plant.disturbances.drag_coefficient',
    'plant.disturbances.srp_area_m2', 'noise.disturbance_time_s', 'noise.disturbance_angle_rad',
    'noise.wheel_friction_band_nms', 'noise.momentum_sigma_nms',
    'calibrator.time_offset_prior_sigma_s', 'calibrator.asymmetric_scale_factor_prior_sigma_ppm',
    'calibration.adaptive.threshold_scale_factor_ppm', 'calibration.adaptive.threshold_bias_deg_h',
    'calibration.adaptive.threshold_misalignment_arcsec',
)
NON_NEGATIVE = ('fog.bias_correlation_time_s', 'diagnosis.min_segment_s',
                'star_tracker.latency_s', 'star_tracker.noise_rate_scale_deg_s',
                'plant.wheels.friction_coulomb_nm', 'plant.wheels.friction_viscous_nm_per_nms',
                'plant.wheels.momentum_quantum_nms', 'plant.environment.ap',
                'plant.disturbances.srp_reflectivity',
                'sim.follower_batch_ms',
                'diagnosis.fault_stuck_tolerance', 'diagnosis.fault_jump_rate_allowance',
                'calibration.adaptive.threshold_time_offset_ms',
                'calibration.adaptive.threshold_asymmetric_ppm')
ON_FOG_GRID = ('sim.follower_status_period_s', 'noise.estimate_period_s',
               'calibrator.result_period_s', 'calibrator.diagnostics_period_s')
AT_LEAST = (('diagnosis.mismatch_error_deg_s', 'diagnosis.mismatch_warn_deg_s'),
            ('diagnosis.noise_error_ratio', 'diagnosis.noise_warn_ratio'),
            ('sim.follower_max_lag_s', 'sim.follower_status_period_s'))


def validate_params(params: dict[str, Any]) -> None:
    """Raise ConfigError (one line, naming the parameter) unless every parameter is usable."""
    defaults = read_params_file(default_params_path())
    for key in sorted(params):
        _check_value(key, params[key], defaults.get(key))
    for key, n in VECTORS.items():
        _vector(params, key, n)
    for key in POSITIVE:
        _at_least(params, key, 0.0, strict=True)
    for key in NON_NEGATIVE:
        _at_least(params, key, 0.0, strict=False)
    for key, other in AT_LEAST:
        if _number(params, key) < _number(params, other):
            raise ConfigError(f'parameter {key} must be at least {other} '
                              f'({_number(params, key):g} < {_number(params, other):g})')
    lag = 2.0 * (_number(params, 'sim.follower_max_lag_s')
                 + _number(params, 'sim.follower_status_period_s'))
    if _number(params, 'recorder.order_window_s') < lag:
        raise ConfigError(f'parameter recorder.order_window_s must be at least twice '
                          f'sim.follower_max_lag_s + sim.follower_status_period_s ({lag:g} s): '
                          'a follower\'s messages reach the recorder up to about that far behind')
    _integer(params, 'sim.seed', 0)
    _integer(params, 'sim.dynamics_substeps', 1)
    _integer(params, 'sim.follower_nice', 0)
    _integer(params, 'noise.variance_min_samples', 2)
    _integer(params, 'noise.variance_every', 1)
    _integer(params, 'replay.max_in_flight', 1)
    in_flight = _number(params, 'replay.max_in_flight')
    if in_flight > DATA_DEPTH:
        raise ConfigError(f'parameter replay.max_in_flight must be at most {DATA_DEPTH} (the '
                          f"data topics' history), has {in_flight:g}")
    _turn_angles(params, 'calibration.adaptive.angles_deg')
    if _number(params, 'sim.follower_nice') > 19:
        raise ConfigError('parameter sim.follower_nice must be at most 19 (a nice value)')
    if _number(params, 'sim.follower_batch_ms') > 1000.0:
        raise ConfigError('parameter sim.follower_batch_ms must be at most 1000 (wall ms)')
    _check_timing(params)
    _check_inertia(_vector(params, 'spacecraft.inertia', 9).reshape(3, 3))
    _check_nominal_axes(_vector(params, 'fog.nominal_axes', 9).reshape(3, 3))
    for key in ('spacecraft.initial_attitude_xyzw', 'star_tracker.boresight_body'):
        if np.linalg.norm(_vector(params, key, VECTORS[key])) < 1e-9:
            raise ConfigError(f'parameter {key} must not be zero')
    k = _vector(params, 'plant.fog.scale_factor_error', 3)
    if np.any(k <= -1.0):
        raise ConfigError('parameter plant.fog.scale_factor_error: every value must be above -1 '
                          '(the scale factor 1 + k must be positive)')
    h0 = _vector(params, 'plant.wheels.initial_momentum_nms', 3)
    limit = _number(params, 'wheels.momentum_limit_nms')
    if np.any(np.abs(h0) > limit):
        raise ConfigError(f'parameter plant.wheels.initial_momentum_nms: |h| above '
                          f'wheels.momentum_limit_nms ({limit:g} N m s)')
    _check_knowledge(params)


def _check_knowledge(params: dict[str, Any]) -> None:
    """The profile's name, every dispersion zero or more, the epoch, the latency."""
    profile = params.get('knowledge.profile')
    if profile not in PROFILES:
        raise ConfigError(f'parameter knowledge.profile must be one of {", ".join(PROFILES)}, '
                          f'not {profile!r}')
    for key in sorted(k for k in params if k.startswith('dispersion.')):
        _at_least(params, key, 0.0, strict=False)
    try:
        parse_epoch(params['orbit.epoch_utc'])
    except (KeyError, TypeError, ValueError):
        raise ConfigError('parameter orbit.epoch_utc must be an ISO 8601 date and time, e.g. '
                          "'2024-06-21T10:30:00'") from None
    st_period = 1.0 / _number(params, 'star_tracker.rate_hz')
    if _number(params, 'star_tracker.latency_s') >= st_period:
        raise ConfigError(f'parameter star_tracker.latency_s must be below the star-tracker '
                          f'period ({st_period:g} s)')
    latency = _number(params, 'controller.calibration_latency_s')
    period = 1.0 / _number(params, 'sim.control_rate_hz')
    if latency < period:
        raise ConfigError(f'parameter controller.calibration_latency_s must be at least one '
                          f'control period ({period:g} s), has {latency:g}')


def _kind(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return 'true or false'
    if isinstance(v, (int, float, np.integer, np.floating)):
        return 'a number'
    if isinstance(v, str):
        return 'a string'
    if isinstance(v, (list, tuple, np.ndarray)):
        return 'a list'
    return 'a value of another type'


def _check_value(key: str, value: Any, default: Any) -> None:
    """Kind as the default's, finite numbers, and the rules by name."""
    if value is None:
        raise ConfigError(f'parameter {key} has no value')
    kind = _kind(value)
    if default is not None and kind != _kind(default):
        raise ConfigError(f'parameter {key} must be {_kind(default)}, not {kind}')
    if kind == 'a list':
        items = value.reshape(-1).tolist() if isinstance(value, np.ndarray) else list(value)
        _check_list(key, items, list(default) if _kind(default) == 'a list' else [])
        numbers = [x for x in items if _kind(x) == 'a number']
    elif kind == 'a number':
        numbers = [value]
    else:
        return
    for i, x in enumerate(numbers):
        if isinstance(x, (int, np.integer)) and not -INT64 <= int(x) < INT64:
            raise ConfigError(f'parameter {key}: {x} is out of the 64-bit integer range')
        if not math.isfinite(float(x)):
            raise ConfigError(f'parameter {key} must be finite, has {_shown(x, i, kind)}')
    last = key.rsplit('.', 1)[-1]
    if last.endswith(POSITIVE_SUFFIXES):
        for i, x in enumerate(numbers):
            if float(x) <= 0.0:
                zero = ' (a wheel limit of zero)' if 'limit' in last and x == 0 else ''
                raise ConfigError(f'parameter {key} must be positive, has '
                                  f'{_shown(x, i, kind)}{zero}')
    if any(w in last for w in NON_NEGATIVE_WORDS):
        for i, x in enumerate(numbers):
            if float(x) < 0.0:
                raise ConfigError(f'parameter {key} must not be negative, has '
                                  f'{_shown(x, i, kind)}')


def _shown(x: Any, i: int, kind: str) -> str:
    return f'{float(x):g}' + (f' (value {i + 1})' if kind == 'a list' else '')


def _check_list(key: str, items: list[Any], default: list[Any]) -> None:
    """One kind of scalar per list (ROS parameter arrays), the default's kind if it has one."""
    kinds = {_kind(x) for x in items}
    if kinds - {'a number', 'a string', 'true or false'}:
        raise ConfigError(f'parameter {key}: a list may hold only numbers, strings or '
                          f'true/false values')
    if len(kinds) > 1:
        raise ConfigError(f'parameter {key}: a list must hold values of one kind')
    if default and not items:
        raise ConfigError(f'parameter {key} must not be an empty list')
    if default and kinds != {_kind(default[0])}:
        raise ConfigError(f'parameter {key} must be a list of {PLURAL[_kind(default[0])]}')


def _number(params: dict[str, Any], key: str) -> float:
    if key not in params:
        raise ConfigError(f'missing parameter {key}')
    value = params[key]
    if _kind(value) != 'a number':
        raise ConfigError(f'parameter {key} must be a number')
    return float(value)


def _floats(params: dict[str, Any], key: str, what: str) -> np.ndarray:
    """The parameter as a flat array of floats; ConfigError 'must be WHAT' otherwise."""
    if key not in params:
        raise ConfigError(f'missing parameter {key}')
    try:
        return np.asarray(params[key], dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f'parameter {key} must be {what}') from None


def _vector(params: dict[str, Any], key: str, n: int) -> np.ndarray:
    arr = _floats(params, key, f'a list of {n} numbers')
    if arr.size != n:
        raise ConfigError(f'parameter {key} must have {n} values, has {arr.size}')
    return arr


def _at_least(params: dict[str, Any], key: str, bound: float, strict: bool) -> None:
    x = _number(params, key)
    if (x <= bound) if strict else (x < bound):
        raise ConfigError(f'parameter {key} must be '
                          f'{"positive" if strict else "zero or more"}, has {x:g}')


def _integer(params: dict[str, Any], key: str, low: int) -> None:
    x = _number(params, key)
    if x != int(x) or x < low:
        raise ConfigError(f'parameter {key} must be a whole number, at least {low}, has {x:g}')


def _turn_angles(params: dict[str, Any], key: str) -> None:
    """A list of turn angles, each in (0, 360] deg, none twice."""
    arr = _floats(params, key, 'a list of numbers')
    if arr.size == 0:
        raise ConfigError(f'parameter {key} must not be an empty list')
    bad = [float(x) for x in arr if not (0.0 < x <= 360.0)]
    if bad:
        raise ConfigError(f'parameter {key}: every angle must be in (0, 360] deg, has '
                          f'{bad[0]:g}')
    if len(set(arr.tolist())) < arr.size:
        raise ConfigError(f'parameter {key}: an angle is listed twice')


def _check_timing(params: dict[str, Any]) -> None:
    """FOG, star tracker and control rates on one nanosecond grid; periods on that grid."""
    timing = Timing(params)
    for key in ON_FOG_GRID:
        if round(_number(params, key) * 1e9) % timing.step_ns:
            raise ConfigError(f'parameter {key} must be a whole number of FOG sample periods '
                              f'({timing.dt:g} s)')
    if round(_number(params, 'sim.clock_period_s') * 1e9) % timing.control_ns:
        raise ConfigError(f'parameter sim.clock_period_s must be a whole number of control '
                          f'periods ({timing.control_ns / 1e9:g} s, sim.control_rate_hz)')


def _check_inertia(j: np.ndarray) -> None:
    """Symmetric, positive definite, principal moments obeying the triangle inequality."""
    key = 'spacecraft.inertia'
    scale = float(np.max(np.abs(j)))
    asym = np.abs(j - j.T)
    if asym.max() > SYMMETRY_TOL * scale:
        r, c = np.unravel_index(int(np.argmax(asym)), asym.shape)
        raise ConfigError(f'parameter {key} is not symmetric: row {r + 1} column {c + 1} is '
                          f'{j[r, c]:g}, row {c + 1} column {r + 1} is {j[c, r]:g}')
    moments = np.linalg.eigvalsh(0.5 * (j + j.T))
    shown = ', '.join(f'{m:g}' for m in moments)
    if moments[0] <= 1e-12 * scale:
        raise ConfigError(f'parameter {key} is not positive definite '
                          f'(principal moments {shown} kg m^2)')
    if moments[2] > (moments[0] + moments[1]) * (1.0 + 1e-9):
        raise ConfigError(f'parameter {key}: principal moments {shown} kg m^2 violate the '
                          f'triangle inequality ({moments[2]:g} > '
                          f'{moments[0]:g} + {moments[1]:g})')


def _check_nominal_axes(e0: np.ndarray) -> None:
    """Rows of unit length and linearly independent."""
    key = 'fog.nominal_axes'
    for i, n in enumerate(np.linalg.norm(e0, axis=1)):
        if abs(n - 1.0) > AXIS_NORM_TOL:
            raise ConfigError(f'parameter {key}: axis {i + 1} has length {n:g}, must be a '
                              f'unit vector (within {AXIS_NORM_TOL:g})')
    det = float(np.linalg.det(e0))
    if abs(det) < SINGULAR_DET:
        raise ConfigError(f'parameter {key} is singular: the three axes are (nearly) '
                          f'coplanar (determinant {det:.3g})')
