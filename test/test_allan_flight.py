"""ARW and bias instability from flight data only (readings and star tracker), no truth.

Synthetic holds of 7,000 s at 10 Hz (gyro) and 5 Hz (star tracker) with the plant's FOG
and star-tracker models and a body that is not at rest: a PD-controlled attitude driven by
random torque steps at 1 Hz, rate about 2e-4 deg/s (3e-4 about Z) over ~10 s, as the
attitude controller's reaction to star-tracker noise in a hold.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.geometry import boresight_frame
from aist_selfdiag.common.units import ARCSEC, DEG_H, DEG_RT_H
from aist_selfdiag.onboard.allan import allan_summary, flight_allan
from aist_selfdiag.plant.fog import FogParams
from aist_selfdiag.plant.star_tracker import StarTrackerModel, StarTrackerParams
from aist_selfdiag.plant.synthetic import fog_readings

GYRO_HZ, ST_HZ = 10.0, 5.0
HOLD_S = 7000.0
TAU_C = 3600.0  # Gauss-Markov correlation time, s (the datasheet value, a model constant)
ARW_DS, BI_DS = 0.003, 0.02  # datasheet ARW deg/sqrt(h), bias instability deg/h
BORESIGHT = np.array([0.0, 0.0, 1.0])
CROSS, ABOUT = 5.0 * ARCSEC, 30.0 * ARCSEC  # star-tracker datasheet 1-sigma, rad
MOTION_DEG_S = np.array([2e-4, 2e-4, 3e-4])  # rms body rate in the hold


def _motion(rng: np.random.Generator, n_edges: int) -> np.ndarray:
    """Body rotation vector (n_edges, 3) rad at the gyro sample edges k / GYRO_HZ.

    A PD loop (natural frequency 0.1 rad/s, damping 0.9) on a double integrator, the
    acceleration held for 1 s and driven by white steps: the rate is piecewise linear, the
    angle piecewise quadratic, both exact at the edges.
    """
    kp, kd = 0.1 ** 2, 2 * 0.9 * 0.1
    n_s = int(math.ceil(n_edges / GYRO_HZ)) + 1
    drive = rng.standard_normal((n_s, 3))
    th, om = np.zeros(3), np.zeros(3)
    knots = np.zeros((n_s, 3, 3))  # angle, rate, acceleration at each second
    for j in range(n_s):
        u = -kp * th - kd * om + drive[j]
        knots[j] = th, om, u
        th, om = th + om + 0.5 * u, om + u
    scale = np.radians(MOTION_DEG_S) / knots[:, 1].std(axis=0)
    t = np.arange(n_edges) / GYRO_HZ
    j = np.floor(t).astype(int)
    s = (t - j)[:, None]
    th0, om0, u0 = knots[j, 0], knots[j, 1], knots[j, 2]
    return (th0 + om0 * s + 0.5 * u0 * s * s) * scale


def _st_noise_map(st: StarTrackerParams) -> np.ndarray:
    """StarTrackerModel's map from 3 standard normals to the body noise rotation vector."""
    sig = np.array([st.sigma_cross_rad, st.sigma_cross_rad, st.sigma_about_rad])
    return boresight_frame(st.boresight_body).T * sig


def _hold(seed: int, arw: float = ARW_DS, bi: float = BI_DS, st_scale: float = 1.0,
          moving: bool = True) -> dict:
    """Readings and star-tracker attitudes of a hold; truth ARW deg/sqrt(h), BI deg/h."""
    motion_ss, fog_ss, st_ss = np.random.SeedSequence([seed, 1]).spawn(3)
    n = int(HOLD_S * GYRO_HZ)
    dt = 1.0 / GYRO_HZ
    theta = _motion(np.random.default_rng(motion_ss), n + 1)
    if not moving:
        theta[:] = 0.0
    fog = FogParams(
        scale_factor_error=np.array([1.5e-3, -1.0e-3, 2.5e-3]),
        misalignment_rad=np.array([[1.0e-3, -1.5e-3], [2.0e-3, 1.0e-3], [-2.5e-3, 3.0e-3]]),
        bias_rad_s=np.array([2.0, -3.0, 4.0]) * DEG_H,
        bias_instability_rad_s=np.full(3, bi * DEG_H), bias_correlation_time_s=TAU_C,
        arw_rad_rt_s=np.full(3, arw * DEG_RT_H), rate_hz=GYRO_HZ,
    )
    readings, _ = fog_readings(fog, np.random.default_rng(fog_ss), np.diff(theta, axis=0) / dt,
                               dt)
    st = StarTrackerParams(boresight_body=BORESIGHT, sigma_cross_rad=CROSS * st_scale,
                           sigma_about_rad=ABOUT * st_scale)
    step = int(round(GYRO_HZ / ST_HZ))
    idx = np.arange(0, n + 1, step)
    q_true = Rotation.from_quat([0.1, -0.2, 0.3, 0.9]) * Rotation.from_rotvec(theta[idx])
    z = np.random.default_rng(st_ss).standard_normal((len(idx), 3))
    q_st = (q_true * Rotation.from_rotvec(z @ _st_noise_map(st).T)).as_quat(canonical=True)
    return {
        't_gyro_ns': np.arange(1, n + 1, dtype=np.int64) * round(1e9 * dt),
        'readings': readings,
        't_st_ns': idx.astype(np.int64) * round(1e9 * dt),
        'q_st': q_st,
        'rate_true': np.diff(theta, axis=0) / dt,
    }


def _flight(h: dict, ci: float = 0.95) -> dict:
    return flight_allan(h['t_gyro_ns'], h['readings'], h['t_st_ns'], h['q_st'], np.eye(3),
                        (0.0, HOLD_S), CROSS, ABOUT, BORESIGHT, TAU_C, ci=ci)


def test_vectorised_star_tracker_is_the_plant_model():
    st = StarTrackerParams(boresight_body=np.array([0.3, -0.2, 0.9]))
    q_true = Rotation.from_rotvec([[0.1, 0.2, -0.3], [0.0, 1.0, 0.5]])
    model = StarTrackerModel(st, np.random.default_rng(5))
    expected = np.array([model.measure(q, np.zeros(3)) for q in q_true.as_quat()])
    z = np.random.default_rng(5).standard_normal((2, 3))
    got = (q_true * Rotation.from_rotvec(z @ _st_noise_map(st).T)).as_quat(canonical=True)
    np.testing.assert_allclose(got, expected, atol=1e-12)


# Truth (ARW deg/sqrt(h), BI deg/h, star-tracker noise x datasheet): the datasheet, and
# 20 % off it both ways, so nothing the estimator reports can come from the datasheet.
CASES = [(ARW_DS, BI_DS, 1.0), (1.2 * ARW_DS, 0.8 * BI_DS, 1.2),
         (0.8 * ARW_DS, 1.2 * BI_DS, 0.8)]
SEEDS = range(100, 105)
LOW, HIGH = 0.6826894921370859, 0.95  # interval levels checked


@pytest.fixture(scope='module')
def runs() -> list[dict]:
    """flight_allan at both levels on every (case, seed) hold, with the truth."""
    out = []
    for arw, bi, st_scale in CASES:
        for seed in SEEDS:
            h = _hold(seed, arw, bi, st_scale)
            out.append({'arw': arw, 'bi': bi, 'st': st_scale * np.array([CROSS, CROSS, ABOUT]),
                        'high': _flight(h, HIGH), 'low': _flight(h, LOW)})
    return out


def _covered(runs: list[dict], level: str, key: str, truth: str) -> int:
    n = 0
    for r in runs:
        lo, hi = np.asarray(r[level][key]).T
        n += int(np.sum((lo <= r[truth]) & (r[truth] <= hi)))
    return n


def _binomial_band(n: int, p: float, k_sigma: float = 3.0) -> tuple[float, float]:
    sd = math.sqrt(n * p * (1.0 - p))
    return n * p - k_sigma * sd, n * p + k_sigma * sd


def test_arw_within_ten_percent_of_the_truth(runs):
    for r in runs:
        np.testing.assert_allclose(r['high']['arw_deg_rt_h'], r['arw'], rtol=0.10)
        assert r['high']['used_window_s'] == [0.0, HOLD_S]  # no transient: nothing cut


def test_bias_instability_interval_covers_the_truth_at_its_level(runs):
    n = 3 * len(runs)
    for level, p in (('high', HIGH), ('low', LOW)):
        lo, hi = _binomial_band(n, p)
        covered = _covered(runs, level, 'bias_instability_interval_deg_h', 'bi')
        assert lo <= covered <= min(hi, n), (level, covered, n)
    for r in runs:  # the 95 % interval contains the 68 % one, and the estimate
        assert r['high']['tau_bias_s'] == pytest.approx(819.2)
        i68 = np.asarray(r['low']['bias_instability_interval_deg_h'])
        i95 = np.asarray(r['high']['bias_instability_interval_deg_h'])
        est = np.asarray(r['high']['bias_instability_deg_h'])
        assert np.all(i95[:, 0] <= i68[:, 0]) and np.all(i68[:, 1] <= i95[:, 1])
        assert np.all((i68[:, 0] <= est) & (est <= i68[:, 1]))


def test_arw_interval_covers_the_truth_at_its_level(runs):
    n = 3 * len(runs)
    lo, _ = _binomial_band(n, HIGH)
    assert _covered(runs, 'high', 'arw_interval_deg_rt_h', 'arw') >= lo


def test_star_tracker_noise_is_measured_not_the_datasheet(runs):
    # 35,000 samples: the white-phase sigma to well under 2 % (1 sigma ~0.4 %)
    for r in runs:
        np.testing.assert_allclose(r['high']['st_sigma_rad'], r['st'], rtol=0.02)


def test_motion_cancels_in_the_phase_difference():
    """The same noise streams with and without the body's motion give the same estimates."""
    moving, still = _flight(_hold(7)), _flight(_hold(7, moving=False))
    for key in ('arw_deg_rt_h', 'bias_instability_deg_h', 'bias_instability_interval_deg_h'):
        np.testing.assert_allclose(moving[key], still[key], rtol=0.01, atol=1e-4, err_msg=key)


def test_reading_only_allan_deviation_is_biased_by_the_motion():
    """The old method, the readings alone, sees the body's motion; the same noise without
    the motion shows the white-noise line, so the comparison can fail."""
    moving = allan_summary(_hold(8)['readings'], GYRO_HZ)
    still = allan_summary(_hold(8, moving=False)['readings'], GYRO_HZ)
    taus = moving['taus_s']
    k6, k400 = np.argmin(np.abs(taus - 6.4)), np.argmin(np.abs(taus - 409.6))
    white = ARW_DS * DEG_RT_H / math.sqrt(taus[k6])
    # white noise alone: ADEV(6.4 s) = N / sqrt(6.4) to ~1 % (edf ~ 1e4), 5 % allowed
    np.testing.assert_allclose(still['adev'][:, k6], white, rtol=0.05)
    assert np.all(moving['adev'][:, k6] > 3.0 * white)  # ~1e-4 deg/s over ~10 s
    assert np.all(moving['adev'][:, k400] > 1.5 * still['adev'][:, k400])
    assert np.all(moving['white_tau_max_s'] < still['white_tau_max_s'])
    assert np.all(moving['bias_instability_deg_h'] > still['bias_instability_deg_h'])


def test_acquisition_transient_is_left_out():
    """A decaying initial rate (0.05 deg/s, 15 s time constant): the window starts after it."""
    h = _hold(9)
    t = h['t_gyro_ns'] * 1e-9
    tr = math.radians(0.05) * np.exp(-t / 15.0)  # rate, rad/s; its angle in the attitude
    h['readings'] = h['readings'] + tr[:, None] * np.array([1.0, -0.8, 0.6])
    ang = math.radians(0.05) * 15.0 * (1.0 - np.exp(-h['t_st_ns'] * 1e-9 / 15.0))
    q_extra = Rotation.from_rotvec(ang[:, None] * np.array([1.0, -0.8, 0.6]))
    h['q_st'] = (Rotation.from_quat(h['q_st']) * q_extra).as_quat(canonical=True)
    out = _flight(h)
    start = out['used_window_s'][0]
    # the transient is below the hold's motion (2e-4 deg/s) after 15 ln(250) = 83 s; the
    # 6-sigma test of 10 s means and a 30 s margin put the start after that, well before 300 s
    assert 80.0 <= start <= 300.0
    np.testing.assert_allclose(out['arw_deg_rt_h'], ARW_DS, rtol=0.10)
    lo, hi = out['bias_instability_interval_deg_h'].T
    assert np.all(lo <= hi)


def test_short_hold_gives_arw_and_no_bias_instability():
    h = _hold(10)
    keep_g, keep_s = h['t_gyro_ns'] <= 200e9, h['t_st_ns'] <= 200e9
    out = flight_allan(h['t_gyro_ns'][keep_g], h['readings'][keep_g], h['t_st_ns'][keep_s],
                       h['q_st'][keep_s], np.eye(3), (0.0, 200.0), CROSS, ABOUT, BORESIGHT,
                       TAU_C)
    np.testing.assert_allclose(out['arw_deg_rt_h'], ARW_DS, rtol=0.10)  # 2,000 samples: ~2 %
    assert out['tau_bias_s'] is None
    assert np.all(np.isnan(out['bias_instability_deg_h']))


def test_report_noise_summary_reads_flight_data_only():
    """The report's noise section: the same numbers with the truth topic absent or garbage."""
    from aist_selfdiag.bag.streams import Streams
    from aist_selfdiag.report.run_report import noise_summary, noise_truth_check

    h = _hold(11)
    params = {'fog.nominal_axes': np.eye(3).ravel().tolist(), 'fog.rate_hz': GYRO_HZ,
              'fog.bias_correlation_time_s': TAU_C, 'star_tracker.sigma_cross_arcsec': 5.0,
              'star_tracker.sigma_about_arcsec': 30.0,
              'star_tracker.boresight_body': BORESIGHT.tolist()}
    segments = [{'segment': 'hold', 't_start': 0.0, 't_end': HOLD_S},
                {'segment': 'slew', 't_start': HOLD_S, 't_end': HOLD_S + 100.0}]
    flight = {'/fog/imu': (h['t_gyro_ns'], h['readings']),
              '/star_tracker/attitude': (h['t_st_ns'], h['q_st'])}
    garbage = {'/truth/angular_velocity': (h['t_gyro_ns'], np.full((len(h['t_gyro_ns']), 3),
                                                                   1.0))}
    window = (0.0, HOLD_S + 100.0)
    a = noise_summary(Streams(series=flight, phases=segments), [], params, window)
    b = noise_summary(Streams(series={**flight, **garbage}, phases=segments), [], params,
                      window)
    direct = _flight(h)
    for key in ('arw_deg_rt_h', 'arw_interval_deg_rt_h', 'bias_instability_deg_h',
                'bias_instability_interval_deg_h'):
        assert a[key] == b[key]
        np.testing.assert_allclose(np.asarray(a[key], dtype=float), direct[key], rtol=1e-12)
    assert a['allan_window_s'] == [0.0, HOLD_S] and a['interval_level'] == 0.95
    truth = {'arw_rad_rt_s': [ARW_DS * DEG_RT_H] * 3, 'bias_instability_rad_s': [0.0] * 3}
    check = noise_truth_check(a, truth)
    np.testing.assert_allclose(check['arw_deg_rt_h']['truth'], ARW_DS)
    iv = np.asarray(a['arw_interval_deg_rt_h'])
    assert check['arw_deg_rt_h']['truth_in_interval'] == \
        [bool(lo <= ARW_DS <= hi) for lo, hi in iv]
    iv = np.asarray(a['bias_instability_interval_deg_h'])
    assert check['bias_instability_deg_h']['truth_in_interval'] == [bool(lo == 0.0)
                                                                    for lo, _ in iv]
