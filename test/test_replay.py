"""Replay: recorded bags through the player and the calibrator alone (real processes)."""

from __future__ import annotations

import json
import math

import bag_factory
import numpy as np
import pytest
from conftest import run_all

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
