"""Parameter and scenario validation: unit checks, and runs refused before any node starts."""

from __future__ import annotations

import copy
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
import yaml
from conftest import run_all

from aist_selfdiag.runtime.config import ConfigError, load_params, read_params_file
from aist_selfdiag.runtime.scenario import load_scenario
from aist_selfdiag.runtime.validation import validate_params

NAN, INF = math.nan, math.inf
INERTIA = [420.0, -5.0, 3.0, -5.0, 470.0, -4.0, 3.0, -4.0, 330.0]
EYE = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


class Case(NamedTuple):
    """A bad input: parameters overlay (dict, or raw file text), the words its error names."""

    name: str
    params: dict[str, Any] | str
    words: tuple[str, ...]


PARAM_CASES = [
    # inertia
    Case('inertia_asymmetric', {'spacecraft.inertia': [420.0, -5.0, 3.0, 5.0, 470.0, -4.0,
                                                       3.0, -4.0, 330.0]},
         ('spacecraft.inertia', 'symmetric')),
    Case('inertia_negative_moment', {'spacecraft.inertia': [420.0, 0.0, 0.0, 0.0, -10.0, 0.0,
                                                            0.0, 0.0, 330.0]},
         ('spacecraft.inertia', 'positive definite')),
    Case('inertia_zero', {'spacecraft.inertia': [0.0] * 9},
         ('spacecraft.inertia', 'positive definite')),
    Case('inertia_indefinite_products', {'spacecraft.inertia': [100.0, 200.0, 0.0, 200.0, 100.0,
                                                                0.0, 0.0, 0.0, 150.0]},
         ('spacecraft.inertia', 'positive definite')),
    Case('inertia_triangle', {'spacecraft.inertia': [100.0, 0.0, 0.0, 0.0, 100.0, 0.0,
                                                     0.0, 0.0, 300.0]},
         ('spacecraft.inertia', 'triangle')),
    Case('inertia_nan', {'spacecraft.inertia': [420.0, -5.0, 3.0, -5.0, NAN, -4.0,
                                                3.0, -4.0, 330.0]},
         ('spacecraft.inertia', 'finite')),
    Case('inertia_short', {'spacecraft.inertia': INERTIA[:8]}, ('spacecraft.inertia', '9')),
    # noise
    Case('arw_negative', {'fog.arw_deg_rt_h': [0.003, -0.003, 0.003]},
         ('fog.arw_deg_rt_h', 'negative')),
    Case('arw_nan', {'fog.arw_deg_rt_h': [0.003, NAN, 0.003]}, ('fog.arw_deg_rt_h', 'finite')),
    Case('bias_instability_negative', {'fog.bias_instability_deg_h': [-0.02, 0.02, 0.02]},
         ('fog.bias_instability_deg_h', 'negative')),
    Case('bias_instability_inf', {'fog.bias_instability_deg_h': [0.02, 0.02, INF]},
         ('fog.bias_instability_deg_h', 'finite')),
    Case('sigma_cross_negative', {'star_tracker.sigma_cross_arcsec': -5.0},
         ('star_tracker.sigma_cross_arcsec', 'negative')),
    Case('sigma_about_nan', {'star_tracker.sigma_about_arcsec': NAN},
         ('star_tracker.sigma_about_arcsec', 'finite')),
    Case('sigma_about_inf', {'star_tracker.sigma_about_arcsec': INF},
         ('star_tracker.sigma_about_arcsec', 'finite')),
    Case('correlation_time_negative', {'fog.bias_correlation_time_s': -1.0},
         ('fog.bias_correlation_time_s',)),
    # any number finite
    Case('bias_inf', {'plant.fog.bias_deg_h': [2.0, -INF, 4.0]},
         ('plant.fog.bias_deg_h', 'finite')),
    Case('raan_nan', {'orbit.raan_deg': NAN}, ('orbit.raan_deg', 'finite')),
    Case('gain_inf', {'controller.natural_frequency_rad_s': INF},
         ('controller.natural_frequency_rad_s', 'finite')),
    # rates and the step
    Case('fog_rate_zero', {'fog.rate_hz': 0.0}, ('fog.rate_hz', 'positive')),
    Case('fog_rate_negative', {'fog.rate_hz': -10.0}, ('fog.rate_hz', 'positive')),
    Case('fog_rate_off_ns_grid', {'fog.rate_hz': 3.0}, ('fog.rate_hz', 'nanoseconds')),
    Case('st_rate_off_step', {'star_tracker.rate_hz': 4.0},
         ('star_tracker.rate_hz', 'FOG sample period')),
    Case('st_rate_above_fog', {'star_tracker.rate_hz': 20.0},
         ('star_tracker.rate_hz', 'FOG sample period')),
    Case('st_rate_zero', {'star_tracker.rate_hz': 0.0}, ('star_tracker.rate_hz', 'positive')),
    Case('control_rate_off_step', {'sim.control_rate_hz': 4.0},
         ('sim.control_rate_hz', 'FOG sample period')),
    Case('control_rate_negative', {'sim.control_rate_hz': -1.0},
         ('sim.control_rate_hz', 'positive')),
    Case('clock_period_off_control', {'sim.clock_period_s': 2.5},
         ('sim.clock_period_s', 'control periods')),
    Case('clock_period_zero', {'sim.clock_period_s': 0.0}, ('sim.clock_period_s', 'positive')),
    Case('estimate_period_off_step', {'noise.estimate_period_s': 0.25},
         ('noise.estimate_period_s', 'FOG sample periods')),
    Case('status_period_off_step', {'sim.follower_status_period_s': 0.05},
         ('sim.follower_status_period_s', 'FOG sample periods')),
    Case('follower_lag_below_status', {'sim.follower_max_lag_s': 2.0},
         ('sim.follower_max_lag_s', 'sim.follower_status_period_s')),
    Case('order_window_below_lag', {'recorder.order_window_s': 49.0},
         ('recorder.order_window_s', 'sim.follower_max_lag_s', '50 s')),
    Case('in_flight_above_history', {'replay.max_in_flight': 10001},
         ('replay.max_in_flight', 'at most 10000')),
    Case('in_flight_zero', {'replay.max_in_flight': 0},
         ('replay.max_in_flight', 'whole number, at least 1')),
    Case('deadline_zero', {'sim.lockstep_deadline_s': 0.0},
         ('sim.lockstep_deadline_s', 'positive')),
    Case('follower_batch_negative', {'sim.follower_batch_ms': -1.0},
         ('sim.follower_batch_ms', 'zero or more')),
    Case('follower_batch_too_long', {'sim.follower_batch_ms': 5000.0},
         ('sim.follower_batch_ms', '1000')),
    Case('follower_nice_fraction', {'sim.follower_nice': 2.5}, ('sim.follower_nice', 'whole')),
    Case('follower_nice_too_high', {'sim.follower_nice': 25}, ('sim.follower_nice', '19')),
    # wheels
    Case('torque_limit_zero', {'wheels.torque_limit_nm': 0.0},
         ('wheels.torque_limit_nm', 'wheel limit of zero')),
    Case('momentum_limit_zero', {'wheels.momentum_limit_nms': 0.0},
         ('wheels.momentum_limit_nms', 'wheel limit of zero')),
    Case('torque_limit_negative', {'wheels.torque_limit_nm': -0.2},
         ('wheels.torque_limit_nm', 'positive')),
    Case('initial_momentum_over_limit', {'plant.wheels.initial_momentum_nms': [0.0, 20.0, 0.0]},
         ('plant.wheels.initial_momentum_nms', 'wheels.momentum_limit_nms')),
    # nominal axes, attitude, boresight
    Case('nominal_axes_singular', {'fog.nominal_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                                                        1.0, 0.0, 0.0]},
         ('fog.nominal_axes', 'singular')),
    Case('nominal_axes_coplanar', {'fog.nominal_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                                                        0.6, 0.8, 0.0]},
         ('fog.nominal_axes', 'singular')),
    Case('nominal_axes_not_unit', {'fog.nominal_axes': [2.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                                                        0.0, 0.0, 1.0]},
         ('fog.nominal_axes', 'unit')),
    Case('initial_attitude_zero', {'spacecraft.initial_attitude_xyzw': [0.0, 0.0, 0.0, 0.0]},
         ('spacecraft.initial_attitude_xyzw', 'zero')),
    Case('boresight_zero', {'star_tracker.boresight_body': [0.0, 0.0, 0.0]},
         ('star_tracker.boresight_body', 'zero')),
    # other meanings
    Case('scale_factor_minus_one', {'plant.fog.scale_factor_error': [1.5e-3, -1.0, 2.5e-3]},
         ('plant.fog.scale_factor_error',)),
    Case('seed_negative', {'sim.seed': -1}, ('sim.seed',)),
    # knowledge profiles and dispersions
    Case('dispersion_negative', {'dispersion.inertia_moment_rel': -0.02},
         ('dispersion.inertia_moment_rel', 'zero or more')),
    Case('dispersion_noise_negative', {'dispersion.fog_arw_rel': -0.2},
         ('dispersion.fog_arw_rel',)),
    Case('profile_unknown', {'knowledge.profile': 'optimistic'},
         ('knowledge.profile', 'realistic', 'ideal')),
    Case('epoch_not_a_date', {'orbit.epoch_utc': 'yesterday'}, ('orbit.epoch_utc', 'ISO 8601')),
    Case('calibration_latency_below_a_period', {'controller.calibration_latency_s': 0.5},
         ('controller.calibration_latency_s', 'control period')),
    Case('time_offset_prior_zero', {'calibrator.time_offset_prior_sigma_s': 0.0},
         ('calibrator.time_offset_prior_sigma_s', 'positive')),
    Case('asymmetric_prior_negative',
         {'calibrator.asymmetric_scale_factor_prior_sigma_ppm': -100.0},
         ('calibrator.asymmetric_scale_factor_prior_sigma_ppm',)),
    Case('time_offset_switch_as_string', {'calibrator.estimate_time_offset': 'no'},
         ('calibrator.estimate_time_offset', 'true or false')),
    Case('friction_negative', {'plant.wheels.friction_coulomb_nm': -1e-4},
         ('plant.wheels.friction_coulomb_nm',)),
    Case('seed_fraction', {'sim.seed': 1.5}, ('sim.seed', 'whole')),
    Case('substeps_zero', {'sim.dynamics_substeps': 0}, ('sim.dynamics_substeps',)),
    Case('damping_zero', {'controller.damping': 0.0}, ('controller.damping', 'positive')),
    Case('warn_above_error', {'diagnosis.mismatch_error_deg_s': 1.0e-4},
         ('diagnosis.mismatch_error_deg_s', 'diagnosis.mismatch_warn_deg_s')),
    Case('noise_ratio_order', {'diagnosis.noise_error_ratio': 1.0},
         ('diagnosis.noise_error_ratio', 'diagnosis.noise_warn_ratio')),
    # kinds of value
    Case('rate_string', {'fog.rate_hz': 'ten'}, ('fog.rate_hz', 'number')),
    Case('rate_null', {'fog.rate_hz': None}, ('fog.rate_hz', 'no value')),
    Case('bool_as_string', {'plant.spacecraft.gravity_gradient': 'false'},
         ('plant.spacecraft.gravity_gradient', 'true or false')),
    Case('vector_as_number', {'plant.fog.bias_deg_h': 2.0}, ('plant.fog.bias_deg_h', 'list')),
    Case('vector_with_string', {'plant.fog.misalignment_rad': [1e-3, 'x', 0.0, 0.0, 0.0, 0.0]},
         ('plant.fog.misalignment_rad', 'one kind')),
    Case('vector_of_strings', {'plant.fog.scale_factor_error': ['a', 'b', 'c']},
         ('plant.fog.scale_factor_error', 'numbers')),
    # refused while reading the file
    Case('unknown_name', {'fog.arw_deg_h': [0.003, 0.003, 0.003]},
         ('unknown parameter', 'fog.arw_deg_h')),
    Case('adaptive_angle_zero', {'calibration.adaptive.angles_deg': [60.0, 0.0]},
         ('calibration.adaptive.angles_deg', '(0, 360]', '0')),
    Case('adaptive_angle_above_a_revolution', {'calibration.adaptive.angles_deg': [400.0]},
         ('calibration.adaptive.angles_deg', '(0, 360]', '400')),
    Case('adaptive_angle_twice', {'calibration.adaptive.angles_deg': [60.0, 120.0, 60.0]},
         ('calibration.adaptive.angles_deg', 'twice')),
    Case('adaptive_angles_empty', {'calibration.adaptive.angles_deg': []},
         ('calibration.adaptive.angles_deg', 'empty')),
    Case('adaptive_angles_words', {'calibration.adaptive.angles_deg': ['wide', 'narrow']},
         ('calibration.adaptive.angles_deg', 'numbers')),
    Case('not_yaml', '/**:\n  ros__parameters:\n    fog.rate_hz: [1\n', ('not valid YAML',)),
    Case('not_ros_shape', '/**:\n  ros__parameters: [1, 2]\n', ('ros__parameters',)),
]

BASE_SCENARIO: dict[str, Any] = {
    'name': 'small',
    'duration_s': 300.0,
    'phases': [
        {'name': 'hold', 'start_s': 0.0, 'end_s': 100.0},
        {'name': 'turns', 'start_s': 100.0, 'end_s': 300.0, 'start_delay_s': 10.0,
         'slews': [{'axis': 'X', 'angle_deg': 30.0, 'rate_deg_s': 1.0, 'dwell_s': 5.0},
                   {'kind': 'return', 'rate_deg_s': 1.0}]},
    ],
}


def _phase(doc: dict[str, Any], i: int, **changes: Any) -> dict[str, Any]:
    doc['phases'][i].update(changes)
    return doc


def _slew(doc: dict[str, Any], j: int, **changes: Any) -> dict[str, Any]:
    doc['phases'][1]['slews'][j].update(changes)
    return doc


def _adaptive(doc: dict[str, Any], block: Any) -> dict[str, Any]:
    """The turns phase as an adaptive one (no slews) with this adaptive block."""
    del doc['phases'][1]['slews']
    doc['phases'][1]['adaptive'] = block
    return doc


def _without(doc: dict[str, Any], key: str, i: int | None = None,
             j: int | None = None) -> dict[str, Any]:
    target = doc if i is None else doc['phases'][i]
    target = target if j is None else target['slews'][j]
    del target[key]
    return doc


SCENARIO_CASES = {
    'slew_axis_unknown': (lambda d: _slew(d, 0, axis='Q'), ("'turns' slew 1", 'axis', 'worst')),
    'slew_axis_missing': (lambda d: _without(d, 'axis', 1, 0), ("'turns' slew 1", 'axis')),
    'slew_axis_vector': (lambda d: _slew(d, 0, axis=[1, 0, 0]), ("'turns' slew 1", 'axis')),
    'return_with_axis': (lambda d: _slew(d, 1, axis='X'), ("'turns' slew 2", 'axis')),
    'slew_key_unknown': (lambda d: _slew(d, 0, angle=30.0), ("'turns' slew 1", "'angle'")),
    'slew_kind_unknown': (lambda d: _slew(d, 0, kind='spin'), ("'turns' slew 1", 'kind')),
    'dwell_negative': (lambda d: _slew(d, 0, dwell_s=-5.0), ("'turns' slew 1", 'dwell_s')),
    'dwell_nan': (lambda d: _slew(d, 0, dwell_s=NAN), ("'turns' slew 1", 'dwell_s')),
    'rate_zero': (lambda d: _slew(d, 0, rate_deg_s=0.0), ("'turns' slew 1", 'rate_deg_s')),
    'rate_inf': (lambda d: _slew(d, 0, rate_deg_s=INF), ("'turns' slew 1", 'rate_deg_s')),
    'angle_nan': (lambda d: _slew(d, 0, angle_deg=NAN), ("'turns' slew 1", 'angle_deg')),
    'angle_string': (lambda d: _slew(d, 0, angle_deg='thirty'), ("'turns' slew 1", 'numbers')),
    'slews_not_list': (lambda d: _phase(d, 1, slews=5), ("'turns'", 'slews')),
    'phase_key_unknown': (lambda d: _phase(d, 1, events=[]), ('phase 2', "'events'")),
    'phase_not_mapping': (lambda d: d['phases'].append('later') or d, ('phase 3', 'mapping')),
    'end_before_start': (lambda d: _phase(d, 0, end_s=-10.0), ("'hold'", 'end_s', 'start_s')),
    'end_equals_start': (lambda d: _phase(d, 0, end_s=0.0), ("'hold'", 'end_s', 'start_s')),
    'end_missing': (lambda d: _without(d, 'end_s', 0), ("'hold'", 'end_s')),
    'end_nan': (lambda d: _phase(d, 0, end_s=NAN), ("'hold'", 'end_s')),
    'gap': (lambda d: _phase(d, 1, start_s=120.0), ("'turns'", 'starts at 120', 'ends at 100')),
    'overlap': (lambda d: _phase(d, 1, start_s=50.0), ("'turns'", 'starts at 50')),
    'first_not_at_zero': (lambda d: _phase(d, 0, start_s=5.0), ("'hold'", 'starts at 5')),
    'start_nan': (lambda d: _phase(d, 0, start_s=NAN), ("'hold'", 'starts at nan')),
    'delay_negative': (lambda d: _phase(d, 1, start_delay_s=-1.0), ("'turns'", 'start_delay_s')),
    'delay_past_end': (lambda d: _phase(d, 1, start_delay_s=500.0),
                       ("'turns'", 'start_delay_s')),
    'fallback_axis_unknown': (lambda d: _phase(d, 1, fallback_axis='W'),
                              ("'turns'", 'fallback_axis')),
    'apply_not_bool': (lambda d: _phase(d, 1, apply_calibration='no'),
                       ("'turns'", 'apply_calibration')),
    'duration_mismatch': (lambda d: d.update(duration_s=400.0) or d, ('duration_s', '400')),
    'duration_string': (lambda d: d.update(duration_s='long') or d, ('duration_s', 'number')),
    'no_phases': (lambda d: d.update(phases=[]) or d, ('phases',)),
    'phases_missing': (lambda d: _without(d, 'phases'), ('phases',)),
    'adaptive_with_slews': (lambda d: _phase(d, 1, adaptive={'angle_deg': 30.0}),
                            ("'turns'", 'adaptive', 'slews')),
    'adaptive_not_mapping': (lambda d: _adaptive(d, 5), ("'turns' adaptive", 'mapping')),
    'adaptive_key_unknown': (lambda d: _adaptive(d, {'angle_deg': 30.0, 'axis': 'X'}),
                             ("'turns' adaptive", "'axis'")),
    'adaptive_angle_missing': (lambda d: _adaptive(d, {'max_turns': 3}),
                               ("'turns' adaptive", 'angle_deg')),
    'adaptive_angle_zero': (lambda d: _adaptive(d, {'angle_deg': 0.0}),
                            ("'turns' adaptive", 'angle_deg')),
    'adaptive_turns_zero': (lambda d: _adaptive(d, {'angle_deg': 30.0, 'max_turns': 0}),
                            ("'turns' adaptive", 'max_turns')),
    'adaptive_turns_fraction': (lambda d: _adaptive(d, {'angle_deg': 30.0, 'max_turns': 2.5}),
                                ("'turns' adaptive", 'max_turns')),
    'adaptive_budget_too_long': (lambda d: _adaptive(d, {'angle_deg': 30.0, 'budget_s': 195.0}),
                                 ("'turns' adaptive", 'budget_s', '190')),
    'adaptive_rate_negative': (lambda d: _adaptive(d, {'angle_deg': 30.0, 'rate_deg_s': -1.0}),
                               ("'turns' adaptive", 'rate_deg_s')),
    'adaptive_dwell_string': (lambda d: _adaptive(d, {'angle_deg': 30.0, 'dwell_s': 'long'}),
                              ("'turns' adaptive", 'numbers')),
    'adaptive_diagonals_not_bool': (lambda d: _adaptive(d, {'angle_deg': 30.0,
                                                            'diagonals': 'yes'}),
                                    ("'turns' adaptive", 'diagonals')),
    'adaptive_angle_word': (lambda d: _adaptive(d, {'angle_deg': 'often'}),
                            ("'turns' adaptive", 'angle_deg', 'auto')),
}


def write_params(tmp: Path, case: Case) -> Path:
    path = tmp / f'{case.name}.yaml'
    if isinstance(case.params, str):
        path.write_text(case.params)
    else:
        path.write_text(yaml.safe_dump({'/**': {'ros__parameters': case.params}}))
    return path


def write_scenario(tmp: Path, name: str) -> Path:
    path = tmp / f'{name}.yaml'
    edit, _ = SCENARIO_CASES[name]
    path.write_text(yaml.safe_dump(edit(copy.deepcopy(BASE_SCENARIO))))
    return path


def assert_names(message: str, words: tuple[str, ...]) -> None:
    assert '\n' not in message, message
    for word in words:
        assert word in message, (word, message)


# --- unit: validate_params --------------------------------------------------------------

def test_defaults_are_valid():
    validate_params(load_params())


@pytest.mark.parametrize('overlay', [
    {'spacecraft.inertia': [100.0, 0.0, 0.0, 0.0, 200.0, 0.0, 0.0, 0.0, 300.0]},  # flat plate
    {'spacecraft.inertia': [420.0, -5.0, 3.0, -5.0000001, 470.0, -4.0, 3.0, -4.0, 330.0]},
    {'fog.nominal_axes': [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]},  # permuted
    {'fog.nominal_axes': [0.57735, 0.57735, 0.57735, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]},
    {'fog.arw_deg_rt_h': [0.0, 0.0, 0.0], 'fog.bias_instability_deg_h': [0.0, 0.0, 0.0],
     'star_tracker.sigma_cross_arcsec': 0.0, 'star_tracker.sigma_about_arcsec': 0.0},
    {'plant.fog.bias_deg_h': [-20.0, 0.0, 20.0], 'fog.bias_correlation_time_s': 0.0},
    {'fog.rate_hz': 100.0, 'star_tracker.rate_hz': 4.0, 'sim.control_rate_hz': 2.0,
     'sim.clock_period_s': 1.5},
    {'spacecraft.initial_attitude_xyzw': [0.0, 0.0, 2.0, 0.0], 'sim.seed': 2**40},
    {'sim.seed': 3.0},
    {'fault.later_added_s': 5.0, 'fault.names': ['a', 'b'], 'fault.on': False},
    {'calibration.adaptive.angles_deg': [360.0, 45.5]},
], ids=['flat_plate', 'asymmetry_in_tolerance', 'permuted_axes', 'skewed_axes',
        'zero_noise', 'negative_bias', 'other_rates', 'unnormalised_attitude', 'float_seed',
        'new_parameters', 'turn_angles'])
def test_valid_variations_pass(overlay):
    params = load_params()
    params.update(overlay)
    validate_params(params)


@pytest.mark.parametrize('case', PARAM_CASES, ids=lambda c: c.name)
def test_invalid_parameter_is_refused(case, tmp_path):
    with pytest.raises(ConfigError) as err:
        validate_params(load_params(write_params(tmp_path, case)))
    assert_names(str(err.value), case.words)


@pytest.mark.parametrize('value, words', [
    (NAN, ('fault.threshold', 'finite')),
    ([1.0, INF], ('fault.levels', 'finite')),
    (-1.0, ('fault.noise_sigma', 'negative')),
    (0.0, ('fault.sample_hz', 'positive')),
    ([[1.0], [2.0]], ('fault.nested', 'list')),
])
def test_rules_cover_parameters_without_a_default(value, words):
    params = load_params()
    params[words[0]] = value
    with pytest.raises(ConfigError) as err:
        validate_params(params)
    assert_names(str(err.value), words)


def test_numpy_values_are_checked():
    params = load_params()
    params['spacecraft.inertia'] = np.diag([100.0, 100.0, 300.0])
    with pytest.raises(ConfigError, match='triangle'):
        validate_params(params)
    params['spacecraft.inertia'] = np.array(INERTIA)
    params['fog.rate_hz'] = np.float64('nan')
    with pytest.raises(ConfigError, match='fog.rate_hz'):
        validate_params(params)


def test_missing_parameter_is_named():
    params = load_params()
    del params['wheels.torque_limit_nm']
    with pytest.raises(ConfigError, match='missing parameter wheels.torque_limit_nm'):
        validate_params(params)


def test_params_file_errors_are_one_line(tmp_path):
    for case in (c for c in PARAM_CASES if c.name in ('not_yaml', 'not_ros_shape')):
        with pytest.raises(ConfigError) as err:
            read_params_file(write_params(tmp_path, case))
        assert_names(str(err.value), case.words)
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00\x81')
    with pytest.raises(ConfigError, match='not a text file'):
        read_params_file(binary)


# --- unit: load_scenario ----------------------------------------------------------------

def test_base_scenario_and_packaged_ones_load(tmp_path):
    path = tmp_path / 'base.yaml'
    path.write_text(yaml.safe_dump(BASE_SCENARIO))
    sc = load_scenario(str(path))
    assert [p.name for p in sc.phases] == ['hold', 'turns'] and sc.duration_s == 300.0
    for name in ('paper', 'quick'):
        load_scenario(name)
    ada = load_scenario('quick_adaptive')
    cal = next(p for p in ada.phases if p.adaptive is not None)
    quick = load_scenario('quick')
    assert ada.phases[0] == quick.phases[0] and not cal.slews
    assert cal.adaptive.budget_s <= cal.end_s - cal.start_s - cal.start_delay_s


@pytest.mark.parametrize('name', sorted(SCENARIO_CASES))
def test_invalid_scenario_is_refused(name, tmp_path):
    with pytest.raises(ConfigError) as err:
        load_scenario(str(write_scenario(tmp_path, name)))
    assert_names(str(err.value), SCENARIO_CASES[name][1])


def test_scenario_file_errors(tmp_path):
    with pytest.raises(ConfigError, match='unknown scenario'):
        load_scenario('no_such_scenario')
    with pytest.raises(ConfigError, match='cannot read scenario'):
        load_scenario(str(tmp_path / 'missing.yaml'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('phases:\n  - {name: a, end_s: [1\n')
    with pytest.raises(ConfigError) as err:
        load_scenario(str(bad))
    assert_names(str(err.value), ('not valid YAML',))


# --- end to end: run_all.py refuses before any node starts --------------------------------

class Refusal(NamedTuple):
    """One refused run: its arguments and what it left behind."""

    args: tuple[str, ...]
    out: Path
    returncode: int
    stdout: str
    stderr: str


E2E_SCENARIOS = ('slew_axis_unknown', 'end_before_start', 'gap', 'dwell_negative',
                 'phase_key_unknown')


@pytest.fixture(scope='module')
def refusals(tmp_path_factory) -> dict[str, Refusal]:
    """Every refused run, started side by side (each stops within about a second)."""
    tmp = tmp_path_factory.mktemp('refusals')
    runs: dict[str, tuple[str, ...]] = {}
    for case in PARAM_CASES:
        runs[f'params:{case.name}'] = ('--scenario', 'quick',
                                       '--params', str(write_params(tmp, case)))
    runs['params:missing_file'] = ('--scenario', 'quick', '--params', str(tmp / 'none.yaml'))
    runs['params:replay'] = ('--replay', str(tmp / 'no_bag'),
                             '--params', str(write_params(tmp, PARAM_CASES[0])))
    runs['seed:negative'] = ('--scenario', 'quick', '--seed', '-1')
    for name in E2E_SCENARIOS:
        runs[f'scenario:{name}'] = ('--scenario', str(write_scenario(tmp, name)))
    runs['scenario:missing_file'] = ('--scenario', str(tmp / 'missing.yaml'))
    runs['scenario:unknown_name'] = ('--scenario', 'no_such_scenario')

    def one(key: str) -> Refusal:
        out = tmp / 'out' / key.replace(':', '_')
        proc = run_all(*runs[key], '--out', str(out), timeout=120.0)
        return Refusal(runs[key], out, proc.returncode, proc.stdout, proc.stderr)

    with ThreadPoolExecutor(max_workers=8) as pool:
        return dict(zip(runs, pool.map(one, runs)))


def assert_refused(r: Refusal, words: tuple[str, ...]) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert 'Traceback' not in r.stderr, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and r.stderr.endswith('\n'), r.stderr
    assert lines[0].startswith('run_all.py: '), lines[0]
    assert_names(lines[0], words)
    assert r.stdout == '', r.stdout
    logs = r.out / 'logs'
    assert not logs.exists() or not any(logs.iterdir()), 'a node was started'
    assert not (r.out / 'bag').exists(), 'a bag was started'


@pytest.mark.parametrize('case', PARAM_CASES, ids=lambda c: c.name)
def test_run_refuses_invalid_parameter(case, refusals):
    assert_refused(refusals[f'params:{case.name}'], case.words)


def test_run_refuses_missing_params_file(refusals):
    assert_refused(refusals['params:missing_file'], ('none.yaml',))


def test_replay_validates_parameters_first(refusals):
    assert_refused(refusals['params:replay'], PARAM_CASES[0].words)


def test_run_refuses_negative_seed(refusals):
    assert_refused(refusals['seed:negative'], ('sim.seed',))


@pytest.mark.parametrize('name', E2E_SCENARIOS)
def test_run_refuses_invalid_scenario(name, refusals):
    assert_refused(refusals[f'scenario:{name}'], SCENARIO_CASES[name][1])


def test_run_refuses_missing_scenario_file(refusals):
    assert_refused(refusals['scenario:missing_file'], ('cannot read scenario', 'missing.yaml'))


def test_run_refuses_unknown_scenario_name(refusals):
    assert_refused(refusals['scenario:unknown_name'], ('unknown scenario', 'no_such_scenario'))
