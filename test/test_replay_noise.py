"""Replay of bags whose gyros are not the datasheet's, and of bags that observe little.

Bags from another generator (bag_factory, other topic names and rates) with a gyro noisier
than the configured datasheet (fog.arw_deg_rt_h 0.003 deg/sqrt(h) by default): the
calibration must come out honest, a channel noisier than configured from its first window
is a configuration warning (not a fault), and a replay that cannot estimate a parameter
says so instead of printing a number.
"""

from __future__ import annotations

import json
from dataclasses import replace

import bag_factory
import numpy as np
import pytest
from conftest import run_all

from aist_selfdiag.plant.synthetic import out_and_back_plan

TOPICS = ('--imu-topic', bag_factory.IMU_TOPIC, '--attitude-topic', bag_factory.ATTITUDE_TOPIC)
KEYS = ('scale_factor_error', 'bias_rad_s', 'misalignment_rad')


def replay(bag, out, *extra):
    proc = run_all('--replay', str(bag), '--out', str(out), *TOPICS, *extra, timeout=600)
    path = out / 'calibration.json'
    return proc, (json.loads(path.read_text()) if path.exists() else None)


def _flat(x):
    return np.asarray([np.nan if v is None else v for v in np.asarray(x, dtype=object)
                       .reshape(-1)], dtype=float)


@pytest.mark.parametrize('factor,gyro_hz', [(5.0, 10.0), (10.0, 10.0), (1.3, 50.0)],
                         ids=['x5_10Hz', 'x10_10Hz', 'x1.3_50Hz'])
def test_noisier_gyro_calibrates_within_three_sigma(factor, gyro_hz, tmp_path):
    fog = bag_factory.foreign_fog(gyro_hz)
    fog = replace(fog, arw_rad_rt_s=fog.arw_rad_rt_s * factor)
    bag = tmp_path / 'bag'
    truth = bag_factory.write_foreign_bag(bag, seed=21, fog=fog, gyro_hz=gyro_hz, st_hz=5.0)
    proc, doc = replay(bag, tmp_path / 'out')
    assert proc.returncode == 0, proc.stderr
    lsq = doc['calibration']['lsq']
    assert lsq['not_estimated'] == []
    for key in KEYS:
        err = _flat(lsq[key]) - _flat(truth[key])
        sig = _flat(lsq['sigma'][key])
        assert np.all(np.abs(err) <= 3.0 * sig), (key, err / sig)
    # No channel is a fault: the noise is the gyro's own from the start.
    assert doc['faults'] == []
    warned = [w['channel'] for w in doc['warnings']]
    lines = [ln for ln in proc.stderr.splitlines() if 'warning' in ln]
    if factor >= 1.5:  # diagnosis.noise_warn_ratio
        assert warned == [1, 2, 3]
        assert len(lines) == 3 and all('fog.arw_deg_rt_h' in ln for ln in lines), proc.stderr
        for w in doc['warnings']:
            # The first window's robust sigma (MAD of >= 100 second differences): about
            # 16 % relative 1-sigma, so within 3 sigma of the generator's ratio.
            assert abs(w['ratio'] / factor - 1.0) < 0.48, (w['ratio'], factor)
            assert w['configured_arw_deg_rt_h'] == pytest.approx(0.003)
    else:
        assert warned == [] and lines == [], proc.stderr
    # The level the estimators used, measured over the whole bag (thousands of samples,
    # about 2 % relative 1-sigma): within 10 % of the generator's.
    in_use = np.asarray(doc['noise_levels']['arw_in_use_deg_rt_h'])
    assert np.all(np.abs(in_use / (0.003 * factor) - 1.0) < 0.10), in_use


def test_hold_only_bag_marks_what_it_cannot_estimate(tmp_path):
    # Rest only: the bias is observed, the scale factors and axes are not.
    bag = tmp_path / 'bag'
    bag_factory.write_foreign_bag(bag, seed=5, fog=bag_factory.foreign_fog(10.0), gyro_hz=10.0,
                                  st_hz=5.0, plan=[], hold0_s=600.0)
    proc, doc = replay(bag, tmp_path / 'out')
    assert proc.returncode == 0, proc.stderr
    for method in ('lsq', 'paper'):
        cal = doc['calibration'][method]
        names = set(cal['not_estimated'])
        assert {f'scale_factor_error[{i}]' for i in range(3)} <= names, (method, names)
        assert not any(n.startswith('bias_rad_s') for n in names), (method, names)
        assert all(v is None for v in cal['scale_factor_error']), method
        assert all(v is not None for v in cal['bias_rad_s']), method
    table = proc.stdout
    assert 'not estimated' in table
    assert table.count('not estimated') >= 2 * 3  # scale factors of both methods at least


def test_replay_with_every_channel_withdrawn_exits_1_and_says_why(tmp_path):
    # Every gyro stuck from the start: each channel is withdrawn, nothing can be estimated.
    run = bag_factory.make_run(7, bag_factory.foreign_fog(10.0), 10.0, 5.0,
                               out_and_back_plan(angle_deg=30.0, rate_deg_s=1.0,
                                                 accel_deg_s2=0.5, dwell_s=20.0), 60.0)
    run['readings'][:] = np.array([1e-3, -2e-3, 3e-3])
    bag = tmp_path / 'bag'
    bag_factory.write_streams(bag, bag_factory.run_streams(run, 7))
    proc, doc = replay(bag, tmp_path / 'out')
    assert proc.returncode == 1, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'nothing could be estimated' in lines[0], proc.stderr
    assert 'every FOG channel was withdrawn' in lines[0]
    assert doc['status'] == 'failed'
    assert sorted(f['channel'] for f in doc['faults']) == [1, 2, 3]
    for f in doc['faults']:
        assert f['kind'] == 'stuck' and f['detected_s'] is not None
        assert f['onset_s'] >= run['t_gyro_ns'][0] * 1e-9 - 1e-9  # never before the data
        assert f['statistic'] is not None
    twelve = ('scale_factor_error[', 'bias_rad_s[', 'misalignment_rad[')
    for cal in doc['calibration'].values():
        assert sum(n.startswith(twelve) for n in cal['not_estimated']) == 12
