"""The adaptive calibration phase's turn planner (onboard.turn_planner) on synthetic turns.

The planner predicts the calibrator's sigmas after a candidate turn by feeding a copy the
noise-free data its estimate expects; here the same turn is really flown on synthetic data
(plant.synthetic: datasheet FOG errors with asymmetric scale factors, star tracker with a
latency and its rate noise law) and fed to a copy of the same calibrator. Short turns
(30 deg, 1 deg/s, 0.5 deg/s^2, 5 s dwells) keep the module at about 10 s; no ROS.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from aist_selfdiag.common.slew import SlewProfile
from aist_selfdiag.onboard.calibration import LsqCalibrator
from aist_selfdiag.onboard.turn_planner import (
    TIE_FRACTION,
    AdaptivePhase,
    PlannerSettings,
    Thresholds,
    Turn,
    TurnPlanner,
    candidate_turns,
    largest,
    sigma_ratios,
)
from aist_selfdiag.plant.fog import datasheet_defaults
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import interleave, synthetic_run

DEG = math.pi / 180.0
ARCSEC = DEG / 3600.0
FOG = dataclasses.replace(datasheet_defaults(),
                          asymmetric_scale_factor=np.array([5e-5, -4e-5, 6e-5]))
ST = StarTrackerParams(latency_s=0.043, noise_rate_scale_rad_s=DEG)
ANGLE_DEG, RATE_DEG_S, ACCEL_DEG_S2, DWELL_S, HOLD_S = 30.0, 1.0, 0.5, 5.0, 20.0
THRESHOLDS = Thresholds(scale_factor_error=20e-6, bias_rad_s=0.05 * DEG / 3600.0,
                        misalignment_rad=5.0 * ARCSEC, time_offset_s=1e-3,
                        asymmetric_scale_factor=20e-6)
SETTINGS = PlannerSettings(accel_rad_s2=ACCEL_DEG_S2 * DEG, st_period_s=1.0 / ST.rate_hz,
                           st_max_rate_rad_s=ST.max_rate_rad_s)
TURNS = candidate_turns(ANGLE_DEG * DEG, RATE_DEG_S * DEG, DWELL_S)
X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
# The predicted sigma must be the flown one's to within this: below the planner's tie
# fraction, so that no ranking it makes can turn on the prediction's own error.
PREDICTION_REL = TIE_FRACTION


def make_lsq(**kw) -> LsqCalibrator:
    """The calibrator as the flight software builds it (datasheet values, never the truth)."""
    opts = dict(time_offset_prior_s=0.040, st_noise_rate_scale_rad_s=DEG)
    opts.update(kw)
    return LsqCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                         FOG.bias_correlation_time_s, ST.sigma_cross_rad, ST.sigma_about_rad,
                         ST.boresight_body, **opts)


def plan_of(*turns: tuple[tuple[float, float, float], float]) -> list[tuple]:
    return [(axis, sign * ANGLE_DEG, RATE_DEG_S, ACCEL_DEG_S2, DWELL_S) for axis, sign in turns]


def feed_after(cal: LsqCalibrator, run: dict, t_from_ns: int) -> int:
    """Feeds the run's samples after t_from_ns; returns the last stamp fed."""
    for ev in interleave(run):
        if ev[1] <= t_from_ns:
            continue
        if ev[0] == 'gyro':
            cal.add_gyro(ev[1], ev[2], ev[3])
        else:
            cal.add_star_tracker(ev[1], ev[2])
    return int(max(run['t_gyro_ns'][-1], run['t_st_ns'][-1]))


def flown(seed: int, plan: list[tuple], **kw) -> tuple[LsqCalibrator, int]:
    cal = make_lsq(**kw)
    end = feed_after(cal, synthetic_run(seed, FOG, ST, plan=plan, hold0_s=HOLD_S), -1)
    return cal, end


def fly_one_more(cal: LsqCalibrator, end_ns: int, seed: int, plan: list[tuple],
                 turn: Turn) -> LsqCalibrator:
    """A copy of cal after turn really flown (synthetic data: the same streams, one turn more)."""
    sign = 1.0 if max(turn.axis_body, key=abs) > 0 else -1.0
    axis = tuple(abs(c) for c in turn.axis_body)
    more = plan + [(axis, sign * ANGLE_DEG, RATE_DEG_S, ACCEL_DEG_S2, DWELL_S)]
    out = copy.deepcopy(cal)
    feed_after(out, synthetic_run(seed, FOG, ST, plan=more, hold0_s=HOLD_S), end_ns)
    return out


def sigmas(est) -> np.ndarray:
    return np.concatenate([est.sigma_scale_factor_error, est.sigma_bias_rad_s,
                           est.sigma_misalignment_rad.ravel(), [est.sigma_time_offset_s],
                           est.sigma_asymmetric_scale_factor])


@pytest.fixture(scope='module')
def after_x():
    plan = plan_of((X, 1.0), (X, -1.0))
    return (*flown(5, plan), plan)


@pytest.fixture(scope='module')
def after_xy():
    plan = plan_of((X, 1.0), (X, -1.0), (Y, 1.0), (Y, -1.0))
    return (*flown(7, plan), plan)


def test_slew_angles_follow_the_reference_profile():
    prof = SlewProfile([0.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0], -0.5, 0.02, 1e-3, 3.0)
    t = np.linspace(0.0, prof.t_end + 5.0, 301)
    want = [prof.reference(s)[0] for s in t]  # q = exp(axis angle / 2): y = sin(angle / 2)
    got = prof.angles(t)
    assert np.allclose(np.sin(got / 2.0), [q[1] for q in want], atol=1e-12)
    assert got[0] == 0.0 and got[-1] == pytest.approx(-0.5, abs=1e-15)


def test_ratios_are_sigma_over_threshold_by_name(after_xy):
    est = after_xy[0].estimate()
    r = sigma_ratios(est, THRESHOLDS)
    assert len(r) == 3 + 3 + 6 + 1 + 3
    assert r['misalignment_rad[1][0]'] == est.sigma_misalignment_rad[1, 0] / (5.0 * ARCSEC)
    assert r['scale_factor_error[2]'] == est.sigma_scale_factor_error[2] / 20e-6
    assert r['time_offset_s'] == est.sigma_time_offset_s / 1e-3
    # no goal, or the group not estimated: not a criterion
    fewer = dataclasses.replace(THRESHOLDS, asymmetric_scale_factor=None)
    assert not any(k.startswith('asym') for k in sigma_ratios(est, fewer))
    fixed = make_lsq(estimate_time_offset=False).estimate()
    assert 'time_offset_s' not in sigma_ratios(fixed, THRESHOLDS)
    name, value = largest(r)
    assert value == max(r.values()) and r[name] == value


def test_after_turns_about_x_only_the_planner_picks_y_or_z(after_x):
    cal, _, _ = after_x
    before = sigmas(cal.estimate())
    d = TurnPlanner(THRESHOLDS, SETTINGS).decide(cal, TURNS)
    assert d.reason == 'chosen' and d.turn.name in ('+Y', '-Y', '+Z', '-Z')
    assert np.array_equal(sigmas(cal.estimate()), before)  # the planner works on a copy
    # a turn about X again leaves s_2 and s_3 at their prior: no better than any other
    assert d.predicted['+X'][1] >= d.predicted[d.turn.name][1]


@pytest.mark.parametrize('name', ['+Z', '-Z'])
def test_predicted_sigmas_are_those_of_the_turn_flown(after_xy, name):
    cal, end, plan = after_xy
    turn = next(t for t in TURNS if t.name == name)
    predicted = sigmas(TurnPlanner(THRESHOLDS, SETTINGS).predict(cal, turn))
    real = sigmas(fly_one_more(cal, end, 7, plan, turn).estimate())
    before = sigmas(cal.estimate())
    assert np.all(np.abs(predicted / real - 1.0) < PREDICTION_REL)
    # the turn did teach s_3 something (not a vacuous match): from its prior (1e-2) to
    # that of the asymmetric factor it is not yet told apart from (1e-3)
    assert real[2] < 0.15 * before[2]


def test_the_chosen_turn_shrinks_the_largest_ratio_most(after_xy):
    """Criterion leximax, every candidate flown for real: the chosen one leaves a largest
    ratio no larger than any other's (up to the tie fraction the planner counts as equal)."""
    cal, end, plan = after_xy
    d = TurnPlanner(THRESHOLDS, SETTINGS, 'leximax').decide(cal, TURNS)
    real = {t.name: largest(sigma_ratios(fly_one_more(cal, end, 7, plan, t).estimate(),
                                         THRESHOLDS))[1] for t in TURNS}
    assert d.turn.name in ('+Z', '-Z')
    assert real[d.turn.name] <= min(real.values()) * (1.0 + TIE_FRACTION)
    assert real[d.turn.name] < largest(sigma_ratios(cal.estimate(), THRESHOLDS))[1]


def test_stop_rules(after_xy):
    cal = after_xy[0]
    planner = TurnPlanner(THRESHOLDS, SETTINGS)
    duration = TURNS[0].duration_s(SETTINGS.accel_rad_s2)
    assert duration == pytest.approx(30.0 + 2.0 + DWELL_S)  # 1 deg/s over 28 deg, 2 s ramps
    loose = Thresholds(1.0, 1.0, 1.0, 1.0, 1.0)
    d = TurnPlanner(loose, SETTINGS).decide(cal, TURNS)
    assert (d.turn, d.reason) == (None, 'thresholds_met') and d.largest_now[1] < 1.0
    d = planner.decide(cal, TURNS, remaining_s=duration - 0.1)
    assert (d.turn, d.reason) == (None, 'budget')
    d = planner.decide(cal, TURNS, turns_left=0)
    assert (d.turn, d.reason) == (None, 'max_turns')
    d = planner.decide(cal, TURNS, remaining_s=duration)
    assert d.reason == 'chosen' and d.to_dict()['turn']['name'] == d.turn.name


def test_adaptive_phase_counts_its_turns_and_its_budget(after_xy):
    cal = after_xy[0]
    planner = TurnPlanner(THRESHOLDS, SETTINGS)
    duration = TURNS[0].duration_s(SETTINGS.accel_rad_s2)
    phase = AdaptivePhase(planner, TURNS, max_turns=1, budget_s=1000.0, t_start_s=100.0)
    assert phase.next(cal, 110.0).reason == 'chosen' and not phase.done
    assert phase.next(cal, 110.0 + duration).reason == 'max_turns' and phase.done
    phase = AdaptivePhase(planner, TURNS, max_turns=5, budget_s=2.0 * duration, t_start_s=0.0)
    assert phase.next(cal, duration).reason == 'chosen'
    assert phase.next(cal, duration + 0.5).reason == 'budget'


def test_the_scenario_reaches_the_calibrator_as_parameters():
    """The orchestrator's parameters for quick_adaptive's phase make the calibrator's phase
    with the same candidates, turn count and budget (the live graph's path, without ROS)."""
    from aist_selfdiag.nodes.calibrator import adaptive_phases
    from aist_selfdiag.runtime.config import load_params
    from aist_selfdiag.runtime.live_run import adaptive_params
    from aist_selfdiag.runtime.scenario import load_scenario

    sc = load_scenario('quick_adaptive')
    ph = next(p for p in sc.phases if p.adaptive is not None)
    planner = TurnPlanner(THRESHOLDS, SETTINGS)
    params = load_params(None)
    (t0, t1, name, phase), = adaptive_phases({**params, **adaptive_params(sc)}, planner)
    assert name == ph.name and phase.max_turns == ph.adaptive.max_turns
    assert t0 == round((ph.start_s + ph.start_delay_s) * 1e9)
    assert t1 - t0 == round(ph.adaptive.budget_s * 1e9)
    assert ph.adaptive.angle_deg == 0.0  # angle_deg: auto, the planner chooses the angle
    angles = [a * DEG for a in params['calibration.adaptive.angles_deg']]
    want = candidate_turns(angles, ph.adaptive.rate_deg_s * DEG, ph.adaptive.dwell_s,
                           ph.adaptive.diagonals)
    assert phase.turns == want and len(want) == 6 * len(angles) > 6
    assert {t.angle_rad for t in want} == set(angles)
    assert adaptive_params(load_scenario('quick')) == {}


# --- the angle: candidates axis x sense x angle, chosen per second of their duration -----

LONG_RATE_DEG_S, LONG_ACCEL_DEG_S2, LONG_DWELL_S = 1.0, 0.02, 15.0  # quick's turns
ANGLES_DEG = (60.0, 120.0, 180.0, 270.0, 360.0)


def trapezoid_duration_s(angle_deg: float, rate_deg_s: float, accel_deg_s2: float,
                         dwell_s: float) -> float:
    """The reference duration of a rate- and acceleration-limited slew plus its dwell, from
    the kinematics alone: a trapezoid (angle / rate + rate / accel) when the ramps' angle
    rate^2 / accel fits in the turn, a triangle (2 sqrt(angle / accel)) otherwise."""
    if angle_deg >= rate_deg_s ** 2 / accel_deg_s2:
        return angle_deg / rate_deg_s + rate_deg_s / accel_deg_s2 + dwell_s
    return 2.0 * math.sqrt(angle_deg / accel_deg_s2) + dwell_s


def test_candidates_are_axis_sense_and_angle():
    turns = candidate_turns([a * DEG for a in ANGLES_DEG], DEG, 15.0)
    assert len(turns) == 6 * len(ANGLES_DEG)
    names = {t.name for t in turns}
    assert len(names) == len(turns) and {'+X@60', '-Z@360', '+Y@120'} <= names
    t = next(t for t in turns if t.name == '-Y@270')
    assert t.axis_body == (0.0, -1.0, 0.0) and t.angle_rad == 270.0 * DEG
    assert [t.name for t in candidate_turns(60.0 * DEG, DEG, 15.0)][:2] == ['+X', '-X']
    with pytest.raises(ValueError):
        candidate_turns([60.0 * DEG, 0.0], DEG, 15.0)


@pytest.mark.parametrize('angle_deg', [10.0, 50.0, 60.0, 180.0, 360.0])
def test_turn_duration_is_the_slew_the_controller_flies(angle_deg):
    """Turn.duration_s against the kinematics (reference formula above, 50 deg of ramps at
    1 deg/s and 0.02 deg/s^2: 10 deg is a triangle), and the maneuver sequencer's slew of
    that angle ends at the same time, the whole angle turned (360 deg: back where it
    started, 180 deg away half-way)."""
    from aist_selfdiag.onboard.control import ManeuverSequencer

    rate, accel = LONG_RATE_DEG_S * DEG, LONG_ACCEL_DEG_S2 * DEG
    turn = Turn('+Z', Z, angle_deg * DEG, rate, LONG_DWELL_S)
    want = trapezoid_duration_s(angle_deg, LONG_RATE_DEG_S, LONG_ACCEL_DEG_S2, LONG_DWELL_S)
    # the formula's terms are of order 100 s: a few ulp of that
    assert turn.duration_s(accel) == pytest.approx(want, rel=1e-12)
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    seq = ManeuverSequencer(q0, 5.0, 0.0, [{'kind': 'axis', 'axis': Z,
                                            'angle_rad': turn.angle_rad, 'rate_rad_s': rate,
                                            'dwell_s': LONG_DWELL_S}], accel, q0)
    _, kind, t0, t1, axis, angle, _ = seq.segment(5.0 + 1e-6)
    assert kind == 'slew' and t1 - t0 == pytest.approx(want - LONG_DWELL_S, rel=1e-12)
    assert angle == pytest.approx(angle_deg * DEG, rel=1e-15)
    # reference attitude: rotation about z by theta has (z, w) = (sin, cos)(theta / 2)
    q_end = seq.reference(t1 + 1.0)[0]
    assert np.allclose(q_end[2:], [math.sin(angle / 2), math.cos(angle / 2)], atol=1e-12)
    q_mid = seq.reference(0.5 * (t0 + t1))[0]
    assert np.allclose(q_mid[2:], [math.sin(angle / 4), math.cos(angle / 4)], atol=1e-12)


class ModelPlanner(TurnPlanner):
    """A planner whose predictions come from a stated model instead of a calibrator: the
    ratios now are `now`, those after a turn model(turn)."""

    def __init__(self, now: dict[str, float], model, criterion: str = 'per_second') -> None:
        settings = PlannerSettings(accel_rad_s2=LONG_ACCEL_DEG_S2 * DEG, st_period_s=0.2,
                                   st_max_rate_rad_s=DEG)
        super().__init__(THRESHOLDS, settings, criterion)
        self.now, self.model = now, model

    def ratios(self, cal) -> dict[str, float]:
        return dict(self.now)

    def predicted_all(self, cal, turns: list[Turn]) -> dict[str, dict[str, float]]:
        return {t.name: self.model(t) for t in turns}


class _NoCal:
    time_ns = 0


LONG_TURNS = candidate_turns([a * DEG for a in ANGLES_DEG], LONG_RATE_DEG_S * DEG,
                             LONG_DWELL_S)


def _per_second(now: dict[str, float], after: dict[str, float], turn: Turn,
                goal: float) -> float:
    """The reference rate: the drop of sum log(max(r / goal, 1)) per second of the turn."""
    def m(r):
        return sum(math.log(max(v / goal, 1.0)) for v in r.values())
    dur = trapezoid_duration_s(math.degrees(turn.angle_rad), LONG_RATE_DEG_S,
                               LONG_ACCEL_DEG_S2, LONG_DWELL_S)
    return (m(now) - m(after)) / dur


def test_a_larger_angle_better_per_second_is_chosen():
    """One parameter whose sigma falls as 1 / angle^2 about +Z (about any other axis not
    at all), from 200 times its threshold. Per second of the turn (65 s of ramps and dwell
    on top of 1 s per degree) the reference rates are 0.0055 (60), 0.0112 (120), 0.0118
    (180), 0.0110 (270) and 0.0101 (360) per s: 180 deg is chosen, not the shortest and
    not the longest; leximax, blind to the duration, takes 360 deg."""
    now = {'scale_factor_error[2]': 200.0}

    def model(t: Turn) -> dict[str, float]:
        if t.axis_body != Z:
            return dict(now)
        return {'scale_factor_error[2]': 100.0 * (60.0 * DEG / t.angle_rad) ** 2}

    rates = {t.name: _per_second(now, model(t), t, 1.0) for t in LONG_TURNS}
    best = max(rates, key=rates.get)
    assert best == '+Z@180'
    # not a near tie: the runner-up is more than the tie fraction behind
    assert sorted(rates.values())[-2] < rates[best] * (1.0 - TIE_FRACTION)
    d = ModelPlanner(now, model).decide(_NoCal(), LONG_TURNS)
    assert d.turn.name == best
    assert d.rate_per_s[best] == pytest.approx(rates[best], rel=1e-12)
    assert ModelPlanner(now, model, 'leximax').decide(_NoCal(), LONG_TURNS).turn.name \
        == '+Z@360'


def test_ratios_below_the_goal_count_for_nothing():
    """Two parameters, A already below the goal: a turn that shrinks A a lot and B a little
    (+X) loses against one that shrinks only B, by a little more (+Y), the shorter being
    chosen among equal drops (+Y@60 over +Y@120 with the same effect)."""
    now = {'a': 0.5, 'b': 8.0}
    effect = {(1.0, 0.0, 0.0): {'a': 0.01, 'b': 6.0}, (0.0, 1.0, 0.0): {'a': 0.5, 'b': 5.0}}

    def model(t: Turn) -> dict[str, float]:
        return dict(effect.get(t.axis_body, now))

    d = ModelPlanner(now, model).decide(_NoCal(), LONG_TURNS, goal=1.0)
    rates = {t.name: _per_second(now, model(t), t, 1.0) for t in LONG_TURNS}
    assert max(rates, key=rates.get) == '+Y@60' == d.turn.name
    # with the goal below A's ratio, A counts: +X now drops the measure most per second
    rates_low = {t.name: _per_second(now, model(t), t, 0.1) for t in LONG_TURNS}
    d_low = ModelPlanner(now, model).decide(_NoCal(), LONG_TURNS, goal=0.1)
    assert max(rates_low, key=rates_low.get) == '+X@60' == d_low.turn.name


def test_shared_predictions_are_the_single_ones(after_xy):
    """predict_all (the turns about one axis share their data up to the shorter one's
    deceleration) against predict on each turn alone: the same data in the same order, so
    the same sigmas to rounding (1e-9 relative: the block and per-sample gyro paths agree
    to rounding, a few ulp per step over some 10^4 steps)."""
    cal = after_xy[0]
    # +X and -X at four angles; 1 deg is a triangle (the ramps' 2 deg do not fit)
    turns = candidate_turns([a * DEG for a in (1.0, 30.0, 90.0, 200.0)], RATE_DEG_S * DEG,
                            DWELL_S)[:8]
    planner = TurnPlanner(THRESHOLDS, SETTINGS)
    shared = planner.predict_all(cal, turns)
    assert set(shared) == {t.name for t in turns}
    for t in turns:
        alone = sigmas(planner.predict(cal, t))
        assert np.allclose(sigmas(shared[t.name]), alone, rtol=1e-9, atol=0.0), t.name
    # the angles do differ in what they teach (not a vacuous match): s_1 falls with the
    # angle, by far more than the tolerance above
    s1 = [sigmas(shared[f'+X@{a:g}'])[0] for a in (30.0, 90.0, 200.0)]
    assert s1[0] > s1[1] * (1.0 + 1e-3) and s1[1] > s1[2] * (1.0 + 1e-3)
