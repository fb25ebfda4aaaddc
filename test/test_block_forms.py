"""Block forms of the calibrator's per-sample estimators against the sample-by-sample forms.

A replay hands the calibrator the gyro samples between two star-tracker samples as one
block; each block form must give what the same calls one by one give. Estimates are
compared within 1e-9 relative: the block forms make the same floating-point operations in
the same order wherever numpy allows, so the only differences allowed are rounding in the
last bits, which stays far below 1e-9 over a run of thousands of updates (the
requirement). Decisions (faults, warnings, segment times, copies taken) must be the same
exactly. Synthetic data, no ROS; the module takes about 10 s.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from aist_selfdiag.onboard.calibration import LsqCalibrator, PaperCalibrator, SegmentDetector
from aist_selfdiag.onboard.diagnosis import ChannelMonitor
from aist_selfdiag.onboard.faults import EstimatorGuard, FaultDetector
from aist_selfdiag.onboard.noise_levels import GyroNoiseMeter
from aist_selfdiag.plant.fog import datasheet_defaults
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import out_and_back_plan, synthetic_run

REL = 1e-9
DEG = math.pi / 180.0
FOG = datasheet_defaults()
ST = StarTrackerParams()
GYRO_HZ, ST_HZ = 100.0, 2.0
ST_OFFSET_NS = 3_000_000  # star-tracker stamps between gyro stamps: they wait in the estimators
GAP_S = (50.0, 55.0)  # no star-tracker sample: blocks longer than max_span_s


def _run(fog=FOG, st=ST) -> dict:
    plan = out_and_back_plan(angle_deg=30.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=10.0,
                             axes=(np.eye(3)[0], np.eye(3)[1]))
    r = synthetic_run(11, fog, st, gyro_hz=GYRO_HZ, st_hz=ST_HZ, plan=plan, hold0_s=40.0)
    t_st = r['t_st_ns'] + ST_OFFSET_NS
    keep = ~((t_st >= GAP_S[0] * 1e9) & (t_st < GAP_S[1] * 1e9))
    r['t_st_ns'], r['q_st'] = t_st[keep], r['q_st'][keep]
    return r


@pytest.fixture(scope='module')
def run() -> dict:
    """About 170 s: a rest, 30 deg out and back about X and about Y, then a rest."""
    return _run()


@pytest.fixture(scope='module')
def run_effects() -> dict:
    """The same with a star-tracker latency of 35 ms, its noise growing with the rate and
    asymmetric scale factors, for the states beyond the twelve."""
    return _run(dataclasses.replace(FOG, asymmetric_scale_factor=np.array([5e-5, -4e-5, 6e-5])),
                dataclasses.replace(ST, latency_s=0.035, noise_rate_scale_rad_s=1.0 * DEG))


def events(run: dict, seed: int = 0) -> list[tuple]:
    """('gyros', t (N,), y (N, 3)) blocks between the star-tracker samples ('st', t, q),
    each block cut again at random rows (blocks of one row included)."""
    rng = np.random.default_rng(seed)
    tg, y, ts = run['t_gyro_ns'], run['readings'], run['t_st_ns']
    out, start = [], 0
    for t, q in zip(ts.tolist(), run['q_st']):
        end = int(np.searchsorted(tg, t, side='right'))
        cuts = sorted(set(rng.integers(start, end + 1, size=2).tolist()) | {start, end})
        out += [('gyros', tg[a:b], y[a:b]) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
        out.append(('st', t, q))
        start = end
    if start < len(tg):
        out.append(('gyros', tg[start:], y[start:]))
    return out


def rows(evs: list[tuple]) -> list[tuple]:
    """The same events with every block as its rows one by one."""
    out = []
    for ev in evs:
        if ev[0] == 'gyros':
            out += [('gyro', int(t), y) for t, y in zip(ev[1], ev[2])]
        else:
            out.append(ev)
    return out


def assert_estimates_equal(a, b) -> None:
    ea, eb = a.estimate(), b.estimate()
    assert (ea.samples, ea.intervals, ea.skipped) == (eb.samples, eb.intervals, eb.skipped)
    assert (ea.states, ea.fixed) == (eb.states, eb.fixed)
    for key in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad',
                'sigma_scale_factor_error', 'sigma_bias_rad_s', 'sigma_misalignment_rad',
                'time_offset_s', 'sigma_time_offset_s', 'asymmetric_scale_factor',
                'sigma_asymmetric_scale_factor'):
        x, y = np.asarray(getattr(ea, key)), np.asarray(getattr(eb, key))
        assert np.array_equal(np.isnan(x), np.isnan(y)), key
        ok = ~np.isnan(x)
        assert np.all(np.abs(x[ok] - y[ok]) <= REL * np.abs(x[ok])), key


def lsq(**kw) -> LsqCalibrator:
    return LsqCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                         FOG.bias_correlation_time_s, ST.sigma_cross_rad, ST.sigma_about_rad,
                         ST.boresight_body, **kw)


def paper() -> PaperCalibrator:
    return PaperCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                           ST.sigma_cross_rad, ST.sigma_about_rad, ST.boresight_body)


def feed(est, evs: list[tuple], dt: float, exclude_at_s: float | None = None) -> None:
    """Events to an estimator; channel 1 excluded before the first star-tracker sample at
    or after exclude_at_s."""
    excluded = exclude_at_s is None
    for ev in evs:
        if not excluded and ev[0] == 'st' and ev[1] >= exclude_at_s * 1e9:
            est.exclude_channel(1)
            excluded = True
        if ev[0] == 'gyros':
            est.add_gyros(ev[1], ev[2], dt)
        elif ev[0] == 'gyro':
            est.add_gyro(ev[1], ev[2], dt)
        else:
            est.add_star_tracker(ev[1], ev[2])


NEW_STATES = {'time_offset_prior_s': 0.040, 'st_noise_rate_scale_rad_s': 1.0 * DEG}


@pytest.mark.parametrize('data, exclude_at_s, options', [
    ('run', None, {}), ('run', 90.0, {}),
    ('run_effects', None, NEW_STATES), ('run_effects', 90.0, NEW_STATES),
    ('run_effects', None, dict(NEW_STATES, estimate_time_offset=False,
                               estimate_asymmetric_scale_factor=False)),
], ids=['plain', 'plain-excluded', 'effects', 'effects-excluded', 'effects-states-off'])
def test_lsq_block_form_equals_the_rows(data, exclude_at_s, options, request):
    """Updates at waiting star-tracker samples, a 5 s gap (covariance steps inside a
    block) and an excluded channel, with and without a star-tracker latency, its rate law
    and asymmetric scale factors (the time offset, the asymmetric factors and the rate
    over the lag must come out the same): the same estimate, attitude and covariance."""
    run = request.getfixturevalue(data)
    evs = events(run)
    a, b = lsq(**options), lsq(**options)
    feed(a, rows(evs), run['dt_s'], exclude_at_s)
    feed(b, evs, run['dt_s'], exclude_at_s)
    assert a.updates > 300 and a.samples == len(run['t_gyro_ns'])
    if data == 'run_effects' and options.get('estimate_time_offset', True):
        # the states are in play: the offset moved from its prior (40 ms) towards 38 ms
        # (the 35 ms latency and the stamps' ST_OFFSET_NS)
        assert abs(a.estimate().time_offset_s - a.time_offset_prior_s) > 1e-3
    assert_estimates_equal(a, b)
    assert np.all(np.abs(a.attitude - b.attitude) <= REL)
    assert np.all(np.abs(a.attitude_covariance - b.attitude_covariance)
                  <= REL * np.abs(a.attitude_covariance).max())


def feed_with_segments(est, stream: list[tuple], run: dict,
                       exclude_at_s: float | None = None) -> None:
    """Events to a paper-method estimator, each of the run's segments added once its end
    has passed; channel 1 excluded at the first star-tracker sample at or after
    exclude_at_s."""
    pending = sorted(run['segments'], key=lambda s: s[2])
    for ev in stream:
        t = int(ev[1][-1]) if ev[0] == 'gyros' else int(ev[1])
        while pending and pending[0][2] * 1e9 <= t:
            kind, t0, t1, axis = pending.pop(0)
            est.add_segment(kind, t0, t1, axis)
        if (exclude_at_s is not None and ev[0] == 'st' and t >= exclude_at_s * 1e9
                and not est.excluded):
            est.exclude_channel(1)
        feed(est, [ev], run['dt_s'], None)


@pytest.mark.parametrize('exclude_at_s', [None, 90.0])
def test_paper_block_form_equals_the_rows(run, exclude_at_s):
    """Intervals from the run's segments, a gap bridged by the gyro, an excluded channel."""
    evs = events(run, seed=1)
    a, b = paper(), paper()
    for est, stream in ((a, rows(evs)), (b, evs)):
        feed_with_segments(est, stream, run, exclude_at_s)
    assert a.estimate().intervals >= 5
    assert_estimates_equal(a, b)


def faulty_run(run: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The run's readings with FOG 1 stuck from 30 s and FOG 3 five times noisier from
    100 s, and its attitudes with a 7 s dropout (all zeros) from 120 s."""
    tg, y = run['t_gyro_ns'], run['readings'].copy()
    stuck = tg >= 30e9
    y[stuck, 0] = y[np.argmax(stuck), 0]
    sigma = FOG.arw_rad_rt_s[2] * math.sqrt(GYRO_HZ)
    noisy = tg >= 100e9
    y[noisy, 2] += np.random.default_rng(5).normal(0.0, 5.0 * sigma, noisy.sum())
    ts, q = run['t_st_ns'], run['q_st'].copy()
    q[(ts >= 120e9) & (ts < 127e9)] = 0.0
    return tg, y, ts, q


def test_fault_detector_block_form_decides_at_the_same_rows(run):
    """Stuck, noise and dropout faults and a noise warning (the datasheet sigma of FOG 2
    set too low), found at the same rows with the same onsets and statistics."""
    tg, y, ts, q = faulty_run(run)
    evs = events({'t_gyro_ns': tg, 'readings': y, 't_st_ns': ts, 'q_st': q}, seed=2)
    sigma = FOG.arw_rad_rt_s * math.sqrt(GYRO_HZ) * np.array([1.0, 0.5, 1.0])
    a = FaultDetector(FOG.nominal_axes, sigma, run['dt_s'])
    b = copy.deepcopy(a)
    found_a, found_b = [], []
    for ev in rows(evs):
        if ev[0] == 'gyro':
            found_a += [(ev[1], f) for f in a.add_gyro(ev[1], ev[2])]
        else:
            found_a += [(ev[1], f) for f in a.add_star_tracker(ev[1], ev[2])]
    for ev in evs:
        if ev[0] == 'st':
            found_b += [(ev[1], f) for f in b.add_star_tracker(ev[1], ev[2])]
            continue
        t, rest = ev[1], ev[2]
        while len(t):
            taken, found = b.add_gyros(t, rest)
            found_b += [(int(t[taken - 1]), f) for f in found]
            t, rest = t[taken:], rest[taken:]
    assert {f.kind for _, f in found_a} == {'stuck', 'noise', 'dropout'}
    assert len(a.warnings) == 1 and a.warnings[0].channel == 1
    assert found_b == found_a
    assert b.warnings == a.warnings and b.dropouts == a.dropouts
    assert b.faults == a.faults


def test_segment_detector_block_form_opens_and_closes_at_the_same_rows(run):
    """Slews and holds from the data, with a star-tracker gap that closes a segment."""
    evs = events(run, seed=3)
    calls = {'rows': [], 'blocks': []}

    def detector(name: str) -> SegmentDetector:
        return SegmentDetector(
            FOG.nominal_axes,
            on_open=lambda kind, t0: calls[name].append(('open', kind, t0)),
            on_segment=lambda kind, t0, t1, axis: calls[name].append(
                ('segment', kind, t0, t1, tuple(axis))))

    a, b = detector('rows'), detector('blocks')
    for est, stream in ((a, rows(evs)), (b, evs)):
        for ev in stream:
            if ev[0] == 'gyros':
                est.add_gyros(ev[1], ev[2], run['dt_s'])
            elif ev[0] == 'gyro':
                est.add_gyro(ev[1], ev[2], run['dt_s'])
            else:
                est.add_star_tracker(ev[1], ev[2])
        est.finish()
    kinds = [c[1] for c in calls['rows'] if c[0] == 'segment']
    # The gap cuts the first turn into two parts shorter than min_slew_s (opened, dropped).
    assert kinds.count('slew') == 3 and 'hold' in kinds
    assert sum(1 for c in calls['rows'] if c[:2] == ('open', 'slew')) == 5
    assert len(calls['blocks']) == len(calls['rows'])
    for x, y in zip(calls['rows'], calls['blocks']):
        assert x[:-1] == y[:-1]
        assert np.allclose(x[-1], y[-1], rtol=REL, atol=0.0)


def test_channel_monitor_block_form(run):
    """Segment mismatches and the noise level: the same verdicts and values."""
    evs = events(run, seed=4)
    sigma = FOG.arw_rad_rt_s * math.sqrt(GYRO_HZ)
    a, b = ChannelMonitor(FOG.nominal_axes, sigma), ChannelMonitor(FOG.nominal_axes, sigma)
    starts = [(int(s[1] * 1e9), s[0]) for s in run['segments']]
    for mon, stream in ((a, rows(evs)), (b, evs)):
        todo = list(starts)
        for ev in stream:
            t = int(ev[1][0]) if ev[0] == 'gyros' else int(ev[1])
            while todo and todo[0][0] <= t:
                mon.begin_segment(todo[0][1], todo.pop(0)[0])
            if ev[0] == 'gyros':
                mon.add_gyros(ev[1], ev[2], run['dt_s'])
            elif ev[0] == 'gyro':
                mon.add_gyro(ev[1], ev[2], run['dt_s'])
            elif np.any(ev[2]):
                mon.add_star_tracker(ev[1], ev[2])
        mon.finish()
    assert a.n_segments >= 5
    for x, y in zip(a.status(), b.status()):
        assert (x.level, x.segments, x.message) == (y.level, y.segments, y.message)
        for key in ('mismatch_rad_s', 'last_mismatch_rad_s', 'noise_sigma_rad_s'):
            assert abs(getattr(x, key) - getattr(y, key)) <= REL * abs(getattr(x, key)), key


def test_noise_meter_block_form(run):
    """Blocks of every size, with a non-finite reading, give the same levels."""
    y = run['readings'][:3000].copy()
    y[777, 1] = math.nan
    a, b = GyroNoiseMeter(run['dt_s']), GyroNoiseMeter(run['dt_s'])
    for row in y:
        a.add(row)
    rng = np.random.default_rng(6)
    i = 0
    while i < len(y):
        n = int(rng.integers(1, 400))
        b.add_many(y[i:i + n])
        i += n
    assert a.samples > 2500
    assert np.array_equal(a.sigma(), b.sigma())
    assert np.array_equal(a.rejected, b.rejected)


def test_guard_replays_block_calls_exactly(run):
    """Block calls behind the fault guard: copies at the same stamps, and a channel
    withdrawn from an onset inside a recorded block as from the same row one by one."""
    evs = events(run, seed=7)
    onset_ns = int(run['t_gyro_ns'][8123]) + 1  # between two rows, inside some block
    guards = []
    for stream in (rows(evs), evs):
        g = EstimatorGuard({'lsq': lsq(), 'paper': paper()}, history_s=60.0)
        for ev in stream:
            t = int(ev[1][0]) if ev[0] == 'gyros' else int(ev[1])
            if ev[0] == 'st':
                g.call(t, 'add_star_tracker', ev[1], ev[2])
            else:
                g.call(t, 'add_gyros' if ev[0] == 'gyros' else 'add_gyro', ev[1], ev[2],
                       run['dt_s'])
            if t >= onset_ns + 20e9 and not g.excluded:
                g.exclude(2, onset_ns)
                # The block around the onset was split there.
                at = [k for k, c in enumerate(g._calls) if c[1] == 'exclude_channel']
                assert len(at) == 1 and g._calls[at[0]][0] == onset_ns
                before, after = g._calls[at[0] - 1], g._calls[at[0] + 1]
                assert before[1] == after[1]
                assert int(np.ravel(before[2][0])[-1]) < onset_ns <= int(np.ravel(after[2][0])[0])
        guards.append(g)
    a, b = guards
    assert a.rollbacks == b.rollbacks == 1
    assert [s[0] for s in a._snaps] == [s[0] for s in b._snaps]
    blocks = [c for c in b._calls if c[1] == 'add_gyros']
    assert blocks and all(int(c[2][0][-1]) < (c[0] // 10**10 + 1) * 10**10 for c in blocks)
    for name in ('lsq', 'paper'):
        assert_estimates_equal(a[name], b[name])
