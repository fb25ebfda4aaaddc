"""Sensor-fault checks and the estimators' withdrawal of a faulty channel (synthetic data)."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest

from aist_selfdiag.common.units import DEG_H
from aist_selfdiag.onboard.calibration import LsqCalibrator, PaperCalibrator
from aist_selfdiag.onboard.faults import (
    BIAS_JUMP,
    DROPOUT,
    NOISE,
    STUCK,
    EstimatorGuard,
    FaultDetector,
    FaultThresholds,
)
from aist_selfdiag.plant.fog import datasheet_defaults
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import interleave, out_and_back_plan, synthetic_run

DEG = math.pi / 180.0
FOG = datasheet_defaults()  # uncalibrated errors: 1000-2500 ppm, 1-3 mrad, 2-4 deg/h
ST = StarTrackerParams()
SIGMA = FOG.arw_rad_rt_s * math.sqrt(FOG.rate_hz)
TH = FaultThresholds()
# 60 deg turns about X, Y, Z at 1 deg/s, 0.02 deg/s^2 (as in the quick scenario), 40 s dwells.
PLAN = out_and_back_plan(angle_deg=60.0, rate_deg_s=1.0, accel_deg_s2=0.02, dwell_s=40.0)
HOLD0_S = 100.0
# Fault times: inside a hold (the first slew starts at 100 s), during the acceleration of
# the second Y slew (550-600 s, 0.02 deg/s^2) and during its cruise (600-610 s).
T_HOLD, T_SLEW, T_CRUISE = 60.0, 580.0, 605.0


@pytest.fixture(scope='module')
def clean() -> dict:
    return synthetic_run(3, FOG, ST, plan=PLAN, hold0_s=HOLD0_S)


def with_fault(run: dict, kind: str, channel: int, t0: float, amount: float,
               t1: float = math.inf) -> dict:
    """A copy of a synthetic run with one FOG fault in its readings from t0 to t1 (s)."""
    run = dict(run, readings=run['readings'].copy())
    t = run['t_gyro_ns'] * 1e-9
    sel = (t >= t0) & (t < t1)
    r = run['readings']
    if kind == STUCK:
        r[sel, channel] = amount
    elif kind == BIAS_JUMP:
        r[sel, channel] += amount
    else:  # the white-noise part of the reading, scaled by amount
        white = r - run['omega_mean'] @ run['truth']['measurement_matrix'].T - run['bias_true']
        r[sel, channel] += (amount - 1.0) * white[sel, channel]
    return run


def detect(run: dict, thresholds: FaultThresholds = TH) -> FaultDetector:
    det = FaultDetector(FOG.nominal_axes, SIGMA, run['dt_s'], thresholds)
    for item in interleave(run):
        if item[0] == 'gyro':
            det.add_gyro(item[1], item[2])
        else:
            det.add_star_tracker(item[1], item[2])
    return det


def test_no_fault_on_healthy_uncalibrated_gyros_in_holds_and_turns(clean):
    det = detect(clean)
    assert det.faults == {} and det.dropouts == []


@pytest.mark.parametrize('t0', [T_HOLD, T_SLEW])
@pytest.mark.parametrize('value_deg_s', [0.5, 0.0])
def test_stuck_channel_found_within_stuck_s(clean, t0, value_deg_s):
    det = detect(with_fault(clean, STUCK, 1, t0, value_deg_s * DEG))
    assert list(det.faults) == [1]
    f = det.faults[1]
    assert f.kind == STUCK
    assert f.onset_ns <= round(t0 * 1e9)
    assert 0.0 <= f.detected_ns * 1e-9 - t0 <= TH.stuck_s


@pytest.mark.parametrize('t0', [T_HOLD, T_SLEW])
@pytest.mark.parametrize('factor', [5.0, 10.0])
def test_noise_increase_found_within_the_window(clean, t0, factor):
    det = detect(with_fault(clean, NOISE, 2, t0, factor))
    assert list(det.faults) == [2]
    f = det.faults[2]
    assert f.kind == NOISE and f.statistic >= TH.noise_ratio
    assert f.onset_ns <= round(t0 * 1e9)
    assert 0.0 <= f.detected_ns * 1e-9 - t0 <= TH.noise_window_s + 0.5


def test_noise_below_the_ratio_is_not_a_fault(clean):
    assert detect(with_fault(clean, NOISE, 2, T_HOLD, 2.0)).faults == {}


@pytest.mark.parametrize('t0, jump_deg_h', [(T_HOLD, 50.0), (T_HOLD, -30.0), (T_SLEW, 50.0),
                                            (T_SLEW, -50.0), (T_CRUISE, -30.0)])
def test_bias_jump_found_within_two_windows(clean, t0, jump_deg_h):
    """Above 20 deg/h in holds and cruises; during a 0.02 deg/s^2 acceleration the rate
    changes by 0.4 deg/s over two windows, which raises the threshold by 14 deg/h."""
    det = detect(with_fault(clean, BIAS_JUMP, 0, t0, jump_deg_h * DEG_H))
    assert list(det.faults) == [0]
    f = det.faults[0]
    assert f.kind == BIAS_JUMP
    assert abs(f.statistic - abs(jump_deg_h) * DEG_H) < 0.2 * abs(jump_deg_h) * DEG_H
    assert f.onset_ns <= round(t0 * 1e9)
    assert 0.0 <= f.detected_ns * 1e-9 - t0 <= 2.0 * TH.jump_window_s


def test_bias_jump_below_the_threshold_is_not_a_fault(clean):
    assert detect(with_fault(clean, BIAS_JUMP, 0, T_HOLD, 10.0 * DEG_H)).faults == {}


def test_star_tracker_dropout_found_and_ended(clean):
    run = dict(clean, q_st=clean['q_st'].copy())
    t = run['t_st_ns'] * 1e-9
    run['q_st'][(t >= 300.0) & (t < 400.0)] = 0.0   # 100 s dropout
    run['q_st'][(t >= 700.0) & (t < 703.0)] = 0.0   # 3 s: shorter than st_dropout_s
    det = detect(run)
    assert det.faults == {} and len(det.dropouts) == 1 and det.dropout is None
    d = det.dropouts[0]
    assert d.kind == DROPOUT and d.channel is None
    assert abs(d.onset_ns * 1e-9 - 299.8) < 1e-9        # the last valid attitude
    assert 0.0 <= d.detected_ns * 1e-9 - 300.0 <= TH.st_dropout_s
    assert d.end_ns * 1e-9 == pytest.approx(400.0)


def test_a_faulty_channel_is_reported_once(clean):
    run = with_fault(clean, STUCK, 1, T_HOLD, 0.5 * DEG)
    det = detect(with_fault(run, BIAS_JUMP, 1, 300.0, 50.0 * DEG_H))
    assert list(det.faults) == [1] and det.faults[1].kind == STUCK


# --- the estimators -----------------------------------------------------------------------

def estimators() -> dict:
    lsq = LsqCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                        FOG.bias_correlation_time_s, ST.sigma_cross_rad, ST.sigma_about_rad,
                        ST.boresight_body)
    paper = PaperCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                            ST.sigma_cross_rad, ST.sigma_about_rad, ST.boresight_body)
    return {'lsq': lsq, 'paper': paper}


def calls(run: dict) -> list[tuple]:
    """(t_ns, method, args) of a run in stamp order, segments from the plan."""
    out = []
    segments = sorted((round(t0 * 1e9), kind, t0, t1, axis)
                      for kind, t0, t1, axis in run['segments'])
    for item in interleave(run):
        while segments and segments[0][0] <= item[1]:
            t_ns, kind, t0, t1, axis = segments.pop(0)
            out.append((t_ns, 'add_segment', (kind, t0, t1, axis)))
        if item[0] == 'gyro':
            out.append((item[1], 'add_gyro', (item[1], item[2], item[3])))
        else:
            out.append((item[1], 'add_star_tracker', (item[1], item[2])))
    return out


def feed_plain(ests: dict, seq: list[tuple], exclude: tuple[int, int] | None = None) -> None:
    """The calls straight to the estimators; exclude = (channel, from t_ns)."""
    for t, method, args in seq:
        if exclude is not None and t >= exclude[1]:
            for e in ests.values():
                e.exclude_channel(exclude[0])
            exclude = None
        for e in ests.values():
            fn = getattr(e, method, None)
            if fn is not None:
                fn(*args)


def feed_guarded(seq: list[tuple], faulty: tuple[int, int, int] | None = None) -> EstimatorGuard:
    """Through a guard; faulty = (channel, onset t_ns, t_ns at which it is found)."""
    guard = EstimatorGuard(estimators())
    for t, method, args in seq:
        if faulty is not None and t >= faulty[2]:
            guard.exclude(faulty[0], faulty[1])
            faulty = None
        guard.call(t, method, *args)
    return guard


def as_arrays(est) -> list[np.ndarray]:
    return [est.scale_factor_error, est.bias_rad_s, est.misalignment_rad,
            est.sigma_scale_factor_error, est.sigma_bias_rad_s, est.sigma_misalignment_rad]


def same(a, b) -> bool:
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(as_arrays(a), as_arrays(b)))


def z_scores(est, truth: dict) -> np.ndarray:
    """|error| / sigma per channel: columns dk, b, alpha, beta."""
    return np.column_stack([
        np.abs(est.scale_factor_error - truth['scale_factor_error'])
        / est.sigma_scale_factor_error,
        np.abs(est.bias_rad_s - truth['bias_rad_s']) / est.sigma_bias_rad_s,
        np.abs(est.misalignment_rad - truth['misalignment_rad']) / est.sigma_misalignment_rad])


@pytest.fixture(scope='module')
def clean_calls(clean) -> list[tuple]:
    return calls(clean)


def test_guard_without_fault_changes_nothing(clean_calls):
    plain = estimators()
    feed_plain(plain, clean_calls)
    guard = feed_guarded(clean_calls)
    for name in plain:
        assert same(plain[name].estimate(), guard[name].estimate())


@pytest.mark.parametrize('name', ['lsq', 'paper'])
def test_copy_continues_like_the_original_and_leaves_it_alone(clean_calls, name):
    """The guard's copies share only what is never changed (the paper method's finished
    anchors, the attitudes behind the reference rate): a copy fed other data leaves the
    original as an independent copy (pickled and read back) finds it, and a copy fed the
    same data gives the original's estimates."""
    a = estimators()[name]
    half = len(clean_calls) // 2
    feed_plain({name: a}, clean_calls[:half])
    before = a.estimate()
    pickled = pickle.loads(pickle.dumps(a))
    other, same_data = copy.deepcopy(a), copy.deepcopy(a)
    offset = np.array([1.0, -2.0, 0.5]) * 1e-5  # rad/s on every reading
    feed_plain({name: other}, [(t, m, (args[0], args[1] + offset, *args[2:])
                                if m == 'add_gyro' else args) for t, m, args in clean_calls[half:]])
    feed_plain({name: same_data}, clean_calls[half:])
    assert same(a.estimate(), before)
    feed_plain({name: a}, clean_calls[half:])
    feed_plain({name: pickled}, clean_calls[half:])
    after = a.estimate()
    assert after.intervals > before.intervals > 0  # both halves give intervals
    assert not same(after, other.estimate())
    assert same(after, pickled.estimate()) and same(after, same_data.estimate())


@pytest.mark.parametrize('faults', [
    [(2, 582.5, 590.0)],             # an onset after the newest restore point
    [(0, 555.0, 590.0)],             # 35 s back: a restore point without a copy of its own
    [(1, 500.0, 590.0)],             # older than the oldest restore point: from that on
    [(0, 555.0, 590.0), (2, 605.0, 640.0)],  # a second withdrawal after the first
])
def test_copies_at_every_sixth_restore_point_give_what_a_copy_at_each_gives(clean, faults):
    """The guard copies the estimators at every sixth restore point and replays the calls
    to the others: the same estimates, and the same restore points, as with a copy at
    each (copy_every=1, the reference), for onsets that need no replay, a replay from an
    older copy, the clamp to the oldest restore point, and a second withdrawal."""
    seq = calls(clean)
    guards = []
    for copy_every in (1, 6):
        guard = EstimatorGuard(estimators(), copy_every=copy_every)
        pending = [(ch, round(t0 * 1e9), round(found * 1e9)) for ch, t0, found in faults]
        for t, method, args in seq:
            while pending and t >= pending[0][2]:
                ch, onset, _ = pending.pop(0)
                guard.exclude(ch, onset)
            guard.call(t, method, *args)
        guards.append(guard)
    ref, sparse = guards
    assert ref.rollbacks == sparse.rollbacks == len(faults)
    assert ref.excluded == sparse.excluded
    assert list(ref._snaps) == list(sparse._snaps)
    assert len(sparse._copies) < len(ref._copies)
    for name in ref.estimators:
        assert same(ref[name].estimate(), sparse[name].estimate())
    # and a withdrawal that replays changes the estimates (the comparison can fail)
    assert not same(ref['lsq'].estimate(), feed_guarded(seq)['lsq'].estimate())


def test_late_withdrawal_equals_excluding_from_the_onset(clean):
    """Found 25 s late, the fault's data are withdrawn exactly: the same estimates as if
    the channel had been excluded at the onset."""
    onset = round(T_SLEW * 1e9)
    seq = calls(with_fault(clean, BIAS_JUMP, 0, T_SLEW, 50.0 * DEG_H))
    direct = estimators()
    feed_plain(direct, seq, exclude=(0, onset))
    guard = feed_guarded(seq, faulty=(0, onset, onset + round(25e9)))
    assert guard.rollbacks == 1
    for name in direct:
        assert same(direct[name].estimate(), guard[name].estimate())


@pytest.mark.parametrize('kind, amount', [(STUCK, 0.5 * DEG), (BIAS_JUMP, 50.0 * DEG_H),
                                          (NOISE, 10.0)])
def test_healthy_channels_calibrated_and_faulty_one_not_absorbed(clean, kind, amount):
    """Y faulty from 580 s (during the Y turns): detection, withdrawal; every LSQ estimate
    within 3 sigma of the truth, the faulty channel's from its data before the fault."""
    run = with_fault(clean, kind, 1, T_SLEW, amount)
    det = FaultDetector(FOG.nominal_axes, SIGMA, run['dt_s'])
    guard = EstimatorGuard(estimators())
    for t, method, args in calls(run):
        if method == 'add_gyro':
            found = det.add_gyro(t, args[1])
        elif method == 'add_star_tracker':
            found = det.add_star_tracker(t, args[1])
        else:
            found = []
        for f in found:
            guard.exclude(f.channel, f.onset_ns)
        guard.call(t, method, *args)
    assert list(det.faults) == [1] and list(guard.excluded) == [1]
    lsq = guard['lsq']
    assert lsq.excluded == (1,)
    assert np.all(z_scores(lsq.estimate(), run['truth']) < 3.0)
    # The paper method's healthy channels use only their own readings: the same as with
    # no fault at all.
    healthy = estimators()['paper']
    feed_plain({'paper': healthy}, calls(clean))
    a, b = guard['paper'].estimate(), healthy.estimate()
    for x, y in zip(as_arrays(a), as_arrays(b)):
        assert np.array_equal(x[[0, 2]], y[[0, 2]], equal_nan=True)


def test_excluded_channel_keeps_its_estimate(clean_calls):
    lsq = estimators()['lsq']
    half = len(clean_calls) // 2
    feed_plain({'lsq': lsq}, clean_calls[:half])
    before = lsq.estimate()
    lsq.exclude_channel(2)
    feed_plain({'lsq': lsq}, clean_calls[half:])
    after = lsq.estimate()
    assert after.scale_factor_error[2] == before.scale_factor_error[2]
    assert np.array_equal(after.misalignment_rad[2], before.misalignment_rad[2])
    assert after.bias_rad_s[2] == before.bias_rad_s[2]
    assert after.sigma_scale_factor_error[2] == before.sigma_scale_factor_error[2]
    assert not np.array_equal(after.scale_factor_error[:2], before.scale_factor_error[:2])


def test_detector_respects_its_thresholds(clean):
    loose = dataclasses.replace(TH, jump_rad_s=60.0 * DEG_H)
    assert detect(with_fault(clean, BIAS_JUMP, 0, T_HOLD, 50.0 * DEG_H), loose).faults == {}
    slow = dataclasses.replace(TH, stuck_s=3.0)
    f = detect(with_fault(clean, STUCK, 0, T_HOLD, 0.0), slow).faults[0]
    assert 2.0 < f.detected_ns * 1e-9 - T_HOLD <= 3.0
