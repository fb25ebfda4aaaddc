"""Replay: recorded bags through the player and the calibrator alone (real processes)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import bag_factory
import numpy as np
import pytest
from conftest import ROOT, RUN_ALL, run_all

from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import out_and_back_plan
from aist_selfdiag.runtime.config import load_params
from aist_selfdiag.runtime.processes import DomainLease

TOPICS = ('--imu-topic', bag_factory.IMU_TOPIC, '--attitude-topic', bag_factory.ATTITUDE_TOPIC)
NUMERIC = ('scale_factor_error', 'scale_factor_K', 'bias_rad_s', 'misalignment_rad',
           'axes_body', 'measurement_matrix')


def replay(bag, out, *extra):
    proc = run_all('--replay', str(bag), '--out', str(out), *extra, timeout=600)
    doc = None
    if (out / 'calibration.json').exists():
        doc = json.loads((out / 'calibration.json').read_text())
    return proc, doc


def _flat(x):
    return np.asarray(x, dtype=float).reshape(-1)


def test_replay_of_a_live_bag_gives_the_live_estimates(quick_seed7, tmp_path):
    assert quick_seed7.proc.returncode == 0, quick_seed7.proc.stderr
    proc, doc = replay(quick_seed7.bag, tmp_path / 'replay')
    assert proc.returncode == 0, proc.stderr
    live = quick_seed7.report['calibration']
    assert doc['segments_from'] == 'maneuver_phase'
    for method in ('lsq', 'paper'):
        a, b = live[method], doc['calibration'][method]
        assert a['samples'] == b['samples'] and a['intervals'] == b['intervals']
        for key in NUMERIC:
            x, y = _flat(a[key]), _flat(b[key])
            assert np.all(np.abs(x - y) <= 1e-9 * np.maximum(np.abs(x), 1e-300)), key
        for key in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad'):
            x, y = _flat(a['sigma'][key]), _flat(b['sigma'][key])
            assert np.all(np.abs(x - y) <= 1e-9 * np.abs(x)), key
    a, b = live['lsq'], doc['calibration']['lsq']  # the states beyond the twelve too
    for key in ('time_offset_s', 'asymmetric_scale_factor'):
        for x, y in ((_flat(a[key]), _flat(b[key])),
                     (_flat(a['sigma'][key]), _flat(b['sigma'][key]))):
            assert np.all(np.abs(x - y) <= 1e-9 * np.abs(x)), key


def test_foreign_bag_every_estimate_within_three_sigma(tmp_path):
    fog = bag_factory.foreign_fog(50.0)
    bag = tmp_path / 'bench_bag'
    truth = bag_factory.write_foreign_bag(bag, seed=11, fog=fog, gyro_hz=50.0, st_hz=8.0,
                                          imu_topic='/imu/data', attitude_topic='/st/attitude')
    proc, doc = replay(bag, tmp_path / 'out', '--imu-topic', '/imu/data',
                       '--attitude-topic', '/st/attitude')
    assert proc.returncode == 0, proc.stderr
    assert doc['segments_from'] == 'data'
    assert abs(doc['gyro_hz'] - 50.0) < 0.5 and abs(doc['attitude_hz'] - 8.0) < 0.1
    lsq = doc['calibration']['lsq']
    for key in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad'):
        err = _flat(lsq[key]) - _flat(truth[key])
        sig = _flat(lsq['sigma'][key])
        assert np.all(np.isfinite(sig)) and np.all(sig > 0), key
        assert np.all(np.abs(err) <= 3 * sig), (key, err / sig)
    # the defaults differ from this bag's errors: a default-biased result would fail above
    assert not np.allclose(_flat(truth['scale_factor_error']), [1.5e-3, -1.0e-3, 2.5e-3])


def test_the_count_in_flight_bounds_the_player_and_changes_no_estimate(tmp_path):
    """A 200 Hz gyro (the fastest accepted) with the player allowed only 300 messages the
    calibrator has not yet acknowledged: every message arrives, and both methods give
    what the default flow control gives. The count is what keeps a fast bag's messages
    within the data topics' history over DDS."""
    bag = tmp_path / 'fast_bag'
    bag_factory.write_foreign_bag(bag, seed=5, fog=bag_factory.foreign_fog(200.0),
                                  gyro_hz=200.0, st_hz=4.0, imu_topic='/imu/data',
                                  attitude_topic='/st/attitude', hold0_s=40.0,
                                  plan=out_and_back_plan(angle_deg=30.0, dwell_s=20.0))
    topics = ('--imu-topic', '/imu/data', '--attitude-topic', '/st/attitude')
    overlay = tmp_path / 'in_flight.yaml'
    overlay.write_text('/**:\n  ros__parameters:\n    replay.max_in_flight: 300\n')
    runs = [replay(bag, tmp_path / name, *topics, *extra)
            for name, extra in (('default', ()), ('bounded', ('--params', str(overlay))))]
    for proc, _ in runs:
        assert proc.returncode == 0, proc.stderr
    (_, a), (_, b) = runs
    samples = a['bag']['samples']
    assert a['messages_sent'] == b['messages_sent'] == samples['gyro'] + samples['attitude']
    assert samples["gyro"] > 50 * 300  # many times the count allowed in flight
    for method in ('lsq', 'paper'):
        x, y = a['calibration'][method], b['calibration'][method]
        assert x['samples'] == y['samples'] and x['intervals'] == y['intervals']
        for key in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad'):
            u, v = _flat(x[key]), _flat(y[key])
            if method == 'lsq':
                assert np.all(np.isfinite(u)), key
            np.testing.assert_allclose(v, u, rtol=1e-9, atol=0.0, equal_nan=True, err_msg=key)


def test_foreign_bag_replays_to_its_injected_latency(tmp_path):
    """Another tool's bag (its own topic names, a 40 Hz gyro, a 6 Hz star tracker whose
    stamps lag the exposures by 25 ms, its noise growing with the rate by the datasheet
    law, asymmetric scale factors): the replay's time offset lies within 3 sigma of 25 ms,
    from a prior of the datasheet's 40 ms +- 20 ms (so the data decided: sigma far below
    the prior), and every asymmetric factor within 3 sigma. About 340 s of data."""
    fog = replace(bag_factory.foreign_fog(40.0), asymmetric_scale_factor=np.array(
        [-6e-5, 4e-5, 5e-5]))
    st = StarTrackerParams(latency_s=0.025, noise_rate_scale_rad_s=math.radians(1.0))
    plan = out_and_back_plan(angle_deg=30.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=20.0)
    bag = tmp_path / 'latency_bag'
    truth = bag_factory.write_foreign_bag(bag, seed=5, fog=fog, gyro_hz=40.0, st_hz=6.0,
                                          imu_topic='/gnc/gyro', attitude_topic='/gnc/st_q',
                                          plan=plan, hold0_s=40.0, st=st)
    assert truth['time_offset_s'] == 0.025
    proc, doc = replay(bag, tmp_path / 'out', '--imu-topic', '/gnc/gyro',
                       '--attitude-topic', '/gnc/st_q')
    assert proc.returncode == 0, proc.stderr
    assert abs(doc['gyro_hz'] - 40.0) < 0.5 and abs(doc['attitude_hz'] - 6.0) < 0.1
    lsq = doc['calibration']['lsq']
    tau, s_tau = lsq['time_offset_s'], lsq['sigma']['time_offset_s']
    assert s_tau < 0.1 * 0.02, s_tau
    assert abs(tau - 0.025) <= 3 * s_tau, (tau, s_tau)
    a, s_a = _flat(lsq['asymmetric_scale_factor']), _flat(lsq['sigma']['asymmetric_scale_factor'])
    assert np.all(np.abs(a - truth['asymmetric_scale_factor']) <= 3 * s_a), (a, s_a)
    assert lsq['fixed'] == []


ERROR_CASES = [name for name in bag_factory.CASES
               if name not in ('good', 'truncated', 'cut_recording', 'bare_mcap', 'nonfinite',
                               'bad_quaternions', 'backwards', 'duplicates', 'st_gap')]
SKIP_CASES = ['nonfinite', 'bad_quaternions', 'backwards', 'duplicates', 'st_gap', 'truncated',
              'cut_recording', 'bare_mcap']


@pytest.mark.parametrize('name', ERROR_CASES)
def test_bad_bag_one_line_exit_2(name, tmp_path):
    case = bag_factory.write_case(name, tmp_path)
    proc, doc = replay(case.path, tmp_path / 'out', *TOPICS)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr
    for word in case.error:
        assert word in lines[0], (word, lines[0])
    assert doc is None


@pytest.mark.parametrize('name', SKIP_CASES)
def test_bag_defects_are_skipped_and_counted(name, tmp_path):
    case = bag_factory.write_case(name, tmp_path)
    proc, doc = replay(case.path, tmp_path / 'out', *TOPICS)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr
    bag = doc['bag']
    for reason, n in case.skipped.items():
        assert bag['skipped'][reason] == n, reason
    for reason, n in case.flagged.items():
        assert bag['flagged'][reason] == n, reason
    # The small bag turns about X only: dk_1 is estimated, dk_2 and dk_3 are not observed
    # and must say so rather than show a number.
    lsq = doc['calibration']['lsq']
    assert lsq['scale_factor_error'][0] is not None
    assert math.isfinite(lsq['scale_factor_error'][0])
    assert {'scale_factor_error[1]', 'scale_factor_error[2]'} <= set(lsq['not_estimated'])
    assert lsq['scale_factor_error'][1] is None and lsq['scale_factor_error'][2] is None


def _listen(domain_env: dict, out: Path) -> subprocess.Popen:
    """test/status_listener.py on the run's domain, once it has subscribed."""
    proc = subprocess.Popen([sys.executable, str(ROOT / 'test' / 'status_listener.py'),
                             str(out)], env=domain_env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == 'listening'
    return proc


def test_high_rate_bag_with_long_gaps_replays_without_a_stall(tmp_path):
    """A 100 Hz gyro, a 2 Hz star tracker, 70 s star-tracker gaps (longer than
    replay.window_s, and holding 7,000 gyro messages, more than replay.max_in_flight) and
    NaN samples, through the progress display in a log."""
    gaps = ((200.0, 270.0), (400.0, 470.0))
    case = bag_factory.write_high_rate_bag(tmp_path / 'high_rate', duration_s=600.0,
                                           gaps_s=gaps)
    window_s = load_params(None)['replay.window_s']
    assert gaps[0][1] - gaps[0][0] > window_s
    # The run gets the listener's domain: leased here, handed over just before the start.
    lease = DomainLease()
    statuses = tmp_path / 'status.txt'
    listener = _listen(lease.env(), statuses)
    try:
        lease.release()
        proc = subprocess.run([sys.executable, str(RUN_ALL), '--no-figures', '--replay',
                               str(case.path), '--out', str(tmp_path / 'out'), '--domain-id',
                               str(lease.domain_id), *TOPICS], capture_output=True, text=True,
                              timeout=600, cwd=ROOT)
    finally:
        listener.terminate()
        listener.wait(timeout=10)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / 'out' / 'calibration.json').read_text())
    bag = doc['bag']
    # Every sample accounted for: kept, or skipped as NaN; both gaps flagged.
    assert bag['samples']['gyro'] == case.gyro_samples
    assert bag['samples']['attitude'] == case.attitude_samples
    assert bag['skipped']['gyro_nonfinite'] == case.nan_gyro
    assert bag['skipped']['attitude_nonfinite'] == case.nan_attitude
    assert bag['flagged']['attitude_gaps'] == len(gaps)
    assert abs(doc['gyro_hz'] - 100.0) < 0.5 and abs(doc['attitude_hz'] - 2.0) < 0.05
    # The calibrator's progress does not stand still while the rest of a gap arrives
    # message by message: at any one progress it reports again only when the player has
    # sent more, and the player sends a whole window per report. A 40 s gap with a 30 s
    # window takes at most ceil(gap / window) such reports, plus the one that brought the
    # progress there and one fallback report.
    rows = [ln.split() for ln in statuses.read_text().splitlines()]
    cal = [(r[1], float(r[2]), int(r[3])) for r in rows if r[0] == 'calibrator']
    at_same = max(sum(1 for _, t, _ in cal if t == t0) for t0 in {t for _, t, _ in cal})
    assert at_same <= math.ceil((gaps[0][1] - gaps[0][0]) / window_s) + 2, at_same
    assert cal[-1][0] == 'finished'
    assert cal[-1][1] == pytest.approx(case.run['duration_s'], abs=0.01)
    assert doc['messages_sent'] == case.sent
    # The estimates come out, every one within 3 sigma of the truth.
    lsq = doc['calibration']['lsq']
    for key in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad'):
        err = _flat(lsq[key]) - _flat(case.run['truth'][key])
        sig = _flat(lsq['sigma'][key])
        assert np.all(sig > 0) and np.all(np.abs(err) <= 3 * sig), (key, err / sig)
    # Progress in a log (stderr is a pipe): plain lines, one per tenth reached, no frames.
    assert '\r' not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert 1 <= len(lines) <= 10 and lines[-1].startswith('run_all.py: 100% ')
    assert all('phase replay, RTF ' in ln for ln in lines), lines
