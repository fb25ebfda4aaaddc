"""The least-squares calibrator's states beyond the twelve: the gyro-star-tracker time offset
and the FOGs' asymmetric scale factors, on synthetic data (plant.synthetic) with a known
latency, asymmetric factors and star-tracker noise growing with the rate; their switches,
the correction applied with the asymmetric term, and the records (CAL, bag, table).

No ROS; the module takes about 15 s (the consistency test over 60 seeds most of it).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.stats import chi2

from aist_selfdiag.bag.streams import read_streams
from aist_selfdiag.bag.types import msg_dir
from aist_selfdiag.onboard.calibration import LsqCalibrator
from aist_selfdiag.onboard.calibration.estimate import NOT_ESTIMATED_FRACTION, correct_rates
from aist_selfdiag.onboard.nominal import lsq_options
from aist_selfdiag.plant.fog import FogModel, datasheet_defaults, measurement_matrix
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import feed, out_and_back_plan, synthetic_run
from aist_selfdiag.report.run_report import calibration_dict, errors_against_truth, estimate_rows
from aist_selfdiag.runtime.config import load_params

DEG = math.pi / 180.0
ASYM = np.array([5e-5, -4e-5, 6e-5])  # (k+ - k-) / 2: 100, 80, 120 ppm apart
LATENCY_S = 0.043  # drawn; the on-board prior mean is the datasheet's 40 ms
DATASHEET_LATENCY_S = 0.040
RATE_SCALE = 0.5 * DEG  # star-tracker noise x sqrt(5) at 1 deg/s
FOG = dataclasses.replace(datasheet_defaults(), asymmetric_scale_factor=ASYM)
ST = StarTrackerParams(latency_s=LATENCY_S, noise_rate_scale_rad_s=RATE_SCALE)
PLAN = out_and_back_plan(angle_deg=20.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=5.0)
HOLD0_S = 20.0


def make_lsq(**kw) -> LsqCalibrator:
    """The calibrator as the flight software builds it: datasheet noise, latency and noise
    law (never the run's truth)."""
    opts = dict(time_offset_prior_s=DATASHEET_LATENCY_S, st_noise_rate_scale_rad_s=RATE_SCALE)
    opts.update(kw)
    return LsqCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                         FOG.bias_correlation_time_s, ST.sigma_cross_rad, ST.sigma_about_rad,
                         ST.boresight_body, **opts)


def normalised_errors(est, truth) -> np.ndarray:
    """(estimate - truth) / 1-sigma: time offset, a_1..3, then the twelve (16,)."""
    err = np.concatenate([
        [est.time_offset_s - truth['time_offset_s']],
        est.asymmetric_scale_factor - truth['asymmetric_scale_factor'],
        est.scale_factor_error - truth['scale_factor_error'],
        est.bias_rad_s - truth['bias_rad_s'],
        (est.misalignment_rad - truth['misalignment_rad']).ravel()])
    sig = np.concatenate([
        [est.sigma_time_offset_s], est.sigma_asymmetric_scale_factor,
        est.sigma_scale_factor_error, est.sigma_bias_rad_s, est.sigma_misalignment_rad.ravel()])
    return err / sig


def test_options_come_from_the_nominal_parameters():
    """The prior mean is the datasheet latency (never a drawn truth.* value), zero when the
    calibrator is not told it; the switches and priors as given."""
    p = load_params()
    opts = lsq_options(p)
    assert opts['time_offset_prior_s'] == p['star_tracker.latency_s'] == 0.040
    assert opts['st_noise_rate_scale_rad_s'] == pytest.approx(
        p['star_tracker.noise_rate_scale_deg_s'] * DEG)
    assert opts['prior_sigma'] == {
        'time_offset_s': p['calibrator.time_offset_prior_sigma_s'],
        'asymmetric_scale_factor': p['calibrator.asymmetric_scale_factor_prior_sigma_ppm'] * 1e-6}
    assert opts['estimate_time_offset'] and opts['estimate_asymmetric_scale_factor']
    p.update({'calibrator.time_offset_prior_from_datasheet': False,
              'calibrator.estimate_time_offset': False,
              'truth.star_tracker.latency_s': 0.033})
    opts = lsq_options(p)
    assert opts['time_offset_prior_s'] == 0.0 and not opts['estimate_time_offset']
    LsqCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                  FOG.bias_correlation_time_s, ST.sigma_cross_rad, ST.sigma_about_rad,
                  ST.boresight_body, **opts)  # accepted as they are


def test_lsq_recovers_the_latency_and_the_asymmetric_scale_factors():
    run = synthetic_run(0, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
    cal = make_lsq()
    feed(run, cal)
    est = cal.estimate()
    z = normalised_errors(est, run['truth'])
    assert np.all(np.abs(z) <= 3.0), np.round(z, 2)
    # the data, not the prior, decided: sigmas far below the priors (20 ms, 1000 ppm)
    assert est.sigma_time_offset_s < 0.05 * cal.prior_sigma['time_offset_s']
    assert np.all(est.sigma_asymmetric_scale_factor
                  < 0.1 * cal.prior_sigma['asymmetric_scale_factor'])
    # 3 ms off the prior mean: resolved, not just left at the datasheet's value
    assert abs(est.time_offset_s - DATASHEET_LATENCY_S) > 3.0 * est.sigma_time_offset_s
    assert est.states == ('time_offset_s', 'asymmetric_scale_factor') and est.fixed == ()


def test_sigmas_of_all_sixteen_are_honest_over_seeds():
    """60 seeds: per parameter, the mean square of the normalised errors lies inside the
    two-sided 99.9 % band of chi^2_60 / 60 (about 0.52-1.66; 16 parameters, so a correct
    sigma fails somewhere with probability about 1.6 %), and at most 2 % of all errors lie
    beyond 3 sigma (0.27 % expected)."""
    n = 60
    z = []
    for seed in range(100, 100 + n):
        run = synthetic_run(seed, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
        cal = make_lsq()
        feed(run, cal)
        z.append(normalised_errors(cal.estimate(), run['truth']))
    z = np.array(z)
    ms = np.mean(z**2, axis=0)
    lo, hi = chi2.ppf(0.0005, n) / n, chi2.ppf(0.9995, n) / n
    names = ['tau', 'a1', 'a2', 'a3', 'dk1', 'dk2', 'dk3', 'b1', 'b2', 'b3',
             'al1', 'be1', 'al2', 'be2', 'al3', 'be3']
    bad = {name: round(float(v), 2) for name, v in zip(names, ms) if not lo <= v <= hi}
    assert not bad, (bad, (lo, hi))
    assert np.mean(np.abs(z) > 3.0) <= 0.02


def test_the_rate_law_weighting_matters():
    """The same data with the star tracker told its noise does not grow with the rate: the
    time offset's sigma is overconfident, its mean square error over 30 seeds above the
    chi^2_30 band's upper end, where the calibrator told the law stays inside (the
    weighting of the consistency test above is what makes it honest)."""
    n = 30
    hi = chi2.ppf(0.999, n) / n
    z_law, z_flat = [], []
    for seed in range(200, 200 + n):
        run = synthetic_run(seed, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
        for out, rate_scale in ((z_law, RATE_SCALE), (z_flat, 0.0)):
            cal = make_lsq(st_noise_rate_scale_rad_s=rate_scale)
            feed(run, cal)
            out.append(normalised_errors(cal.estimate(), run['truth'])[0])
    assert np.mean(np.square(z_law)) <= hi
    assert np.mean(np.square(z_flat)) > hi


def test_switched_off_groups_stay_at_their_prior_mean():
    """Each group off in turn: held exactly at its prior mean with zero sigma, named
    'fixed', never 'not estimated'; the group left on still moves (the off group's model
    error, 3 ms of latency, biases it: that is the comparison docs/calibration_states.md
    tabulates, not asserted here)."""
    run = synthetic_run(1, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
    for tau_on, asym_on in ((False, True), (True, False), (False, False)):
        cal = make_lsq(estimate_time_offset=tau_on, estimate_asymmetric_scale_factor=asym_on)
        feed(run, cal)
        est = cal.estimate()
        cal_dict = est.to_dict()
        if not tau_on:
            assert est.time_offset_s == DATASHEET_LATENCY_S and est.sigma_time_offset_s == 0.0
            assert cal_dict['time_offset_s'] == DATASHEET_LATENCY_S
        else:
            assert est.sigma_time_offset_s < 0.05 * cal.prior_sigma['time_offset_s']
        if not asym_on:
            assert np.all(est.asymmetric_scale_factor == 0.0)
            assert np.all(est.sigma_asymmetric_scale_factor == 0.0)
        else:
            assert np.all(est.sigma_asymmetric_scale_factor
                          < 0.1 * cal.prior_sigma['asymmetric_scale_factor'])
        fixed = [k for k, on in (('time_offset_s', tau_on),
                                 ('asymmetric_scale_factor', asym_on)) if not on]
        assert list(est.fixed) == fixed and cal_dict['fixed'] == fixed
        assert not any(name.startswith(tuple(fixed)) for name in cal_dict['not_estimated'])


def test_without_turns_the_new_states_are_not_estimated():
    """A rest alone: the time offset (sensitivity -w) and the asymmetric factors (|u|) see
    nothing; their sigma stays at the prior and the record says not estimated."""
    run = synthetic_run(2, FOG, ST, 10.0, 5.0, (), 120.0)
    cal = make_lsq()
    feed(run, cal)
    est = cal.estimate()
    for sig, prior in ((est.sigma_time_offset_s, cal.prior_sigma['time_offset_s']),
                       *((s, cal.prior_sigma['asymmetric_scale_factor'])
                         for s in est.sigma_asymmetric_scale_factor)):
        assert NOT_ESTIMATED_FRACTION * prior < sig <= prior
    d = est.to_dict()
    assert d['time_offset_s'] is None and d['asymmetric_scale_factor'] == [None] * 3
    assert {'time_offset_s', 'asymmetric_scale_factor[0]', 'asymmetric_scale_factor[1]',
            'asymmetric_scale_factor[2]'} <= set(d['not_estimated'])


@pytest.mark.parametrize('sense', [1.0, -1.0])
def test_correct_rates_removes_the_asymmetric_term(sense):
    """Noiseless readings of the plant's FOG model back to the body rate; the residual is
    the second-order term a^2 |u| (below 1e-8 of the rate) and the misalignment's effect
    on |u| (axes_body are the true axes here, so none)."""
    fog = dataclasses.replace(FOG, arw_rad_rt_s=np.zeros(3),
                              bias_instability_rad_s=np.zeros(3))
    model = FogModel(fog, np.random.default_rng(0))
    w = sense * np.array([[0.01, -0.02, 0.015], [-0.017, 0.0, 0.004], [0.0, 0.0, 0.0175]])
    y = np.array([model.sample(v, 0.1) for v in w])
    g = measurement_matrix(fog)
    e = g / (1.0 + fog.scale_factor_error)[:, None]
    got = correct_rates(np.linalg.inv(g), fog.bias_rad_s, ASYM, e, y)
    np.testing.assert_allclose(got, w, rtol=0, atol=1e-8 * 0.02)
    plain = correct_rates(np.linalg.inv(g), fog.bias_rad_s, np.zeros(3), e, y)
    assert np.abs(plain - w).max() > 100 * np.abs(got - w).max()  # the term mattered


# --- records -------------------------------------------------------------------------------
OLD_CALIBRATION_RESULT = """\
std_msgs/Header header
string method
string source
uint64 samples
uint32 intervals
float64[3] scale_factor_error
float64[3] scale_factor_k
float64[3] bias_rad_s
float64[6] misalignment_rad
float64[9] axes_body
float64[9] measurement_matrix
float64[3] sigma_scale_factor_error
float64[3] sigma_bias_rad_s
float64[6] sigma_misalignment_rad
bool applied
"""  # /calibration/result before the time offset and the asymmetric scale factors
TYPE = 'aist_selfdiag_msgs/msg/CalibrationResult'


def _write_result_bag(path: Path, msg_text: str, extra: dict) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(msg_text, TYPE))
    T = store.types
    header = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=50, nanosec=0),
                                      frame_id='fog')
    msg = T[TYPE](header=header, method='lsq', source='live', samples=100, intervals=10,
                  scale_factor_error=np.array([1e-3, 2e-3, 3e-3]),
                  scale_factor_k=1.0 / (1.0 + np.array([1e-3, 2e-3, 3e-3])),
                  bias_rad_s=np.array([1e-5, 2e-5, 3e-5]), misalignment_rad=np.full(6, 1e-3),
                  axes_body=np.eye(3).ravel(), measurement_matrix=np.eye(3).ravel(),
                  sigma_scale_factor_error=np.full(3, 1e-6), sigma_bias_rad_s=np.full(3, 1e-8),
                  sigma_misalignment_rad=np.full(6, 1e-6), applied=True, **extra)
    with Writer(path, version=9) as writer:
        conn = writer.add_connection('/calibration/result', TYPE, typestore=store)
        writer.write(conn, 50_000_000_000, bytes(store.serialize_cdr(msg, TYPE)))


def test_a_bag_with_the_old_result_definition_still_reads(tmp_path):
    """The bag's own definition decodes its messages: the old one gives the twelve alone,
    the current one (msg_defs/) the added keys too."""
    _write_result_bag(tmp_path / 'old', OLD_CALIBRATION_RESULT, {})
    new_text = (msg_dir() / 'CalibrationResult.msg').read_text()
    _write_result_bag(tmp_path / 'new', new_text, dict(
        time_offset_s=0.0331, sigma_time_offset_s=2e-4,
        asymmetric_scale_factor=ASYM, sigma_asymmetric_scale_factor=np.full(3, 5e-6)))
    old = calibration_dict(read_streams(tmp_path / 'old', {'/calibration/result': 'messages'})
                           .messages['/calibration/result'][0])
    assert 'time_offset_s' not in old and 'asymmetric_scale_factor' not in old
    assert old['scale_factor_error'] == [1e-3, 2e-3, 3e-3] and old['not_estimated'] == []
    new = calibration_dict(read_streams(tmp_path / 'new', {'/calibration/result': 'messages'})
                           .messages['/calibration/result'][0])
    assert new['time_offset_s'] == 0.0331 and new['sigma']['time_offset_s'] == 2e-4
    assert new['asymmetric_scale_factor'] == ASYM.tolist() and new['fixed'] == []
    truth = {'scale_factor_error': [1e-3] * 3, 'bias_rad_s': [1e-5] * 3,
             'misalignment_rad': [[1e-3] * 2] * 3, 'star_tracker_latency_s': 0.0330,
             'asymmetric_scale_factor': ASYM.tolist()}
    errs = errors_against_truth(new, truth)
    assert errs['time_offset_s']['error_over_sigma'] == pytest.approx(0.5)
    assert 'time_offset_s' not in errors_against_truth(old, truth)


def test_table_rows_of_the_new_states():
    cal = {'lsq': {
        'scale_factor_error': [1e-3] * 3, 'bias_rad_s': [1e-5] * 3,
        'misalignment_rad': [[1e-3, 2e-3]] * 3, 'time_offset_s': 0.0331,
        'asymmetric_scale_factor': [5e-5, None, 6e-5],
        'sigma': {'scale_factor_error': [1e-6] * 3, 'bias_rad_s': [1e-8] * 3,
                  'misalignment_rad': [[1e-6, 1e-6]] * 3, 'time_offset_s': 2e-4,
                  'asymmetric_scale_factor': [5e-6, 1e-3, 0.0]}}}
    truth = {'scale_factor_error': [1e-3] * 3, 'bias_rad_s': [1e-5] * 3,
             'misalignment_rad': [[1e-3, 2e-3]] * 3, 'star_tracker_latency_s': 0.0330,
             'asymmetric_scale_factor': [5e-5, -4e-5, 6e-5]}
    lines = {line[:32].strip(): line[32:] for line in estimate_rows(cal, ('X', 'Y', 'Z'), truth)}
    assert lines['lsq time offset (ms)'].split() == ['33.10', '±', '0.20']
    assert lines['truth time offset (ms)'].split() == ['33.00']
    assert lines['lsq asym SF (ppm)'].split() == ['50.00', '±', '5.00', 'not', 'estimated',
                                                  '60.00', 'fixed']
    assert lines['truth asym SF (ppm)'].split() == ['50.00', '-40.00', '60.00']
