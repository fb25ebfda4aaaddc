"""Self-diagnosis channel monitor on synthetic data (no ROS)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from aist_selfdiag.onboard.diagnosis import ERROR, OK, ChannelMonitor
from aist_selfdiag.plant.fog import datasheet_defaults, measurement_matrix
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import interleave, out_and_back_plan, synthetic_run

DEG = math.pi / 180.0


def run_monitor(fog, correct, seed=3):
    """Feed a synthetic run of turns about X, Y, Z through a monitor; returns it."""
    run = synthetic_run(seed, fog, StarTrackerParams(), plan=out_and_back_plan(
        angle_deg=60.0, rate_deg_s=1.0, accel_deg_s2=0.02, dwell_s=40.0), hold0_s=60.0)
    sigma = fog.arw_rad_rt_s * math.sqrt(fog.rate_hz)
    mon = ChannelMonitor(fog.nominal_axes, datasheet_defaults().arw_rad_rt_s
                         * math.sqrt(fog.rate_hz))
    starts = [(int(round(t0 * 1e9)), kind) for kind, t0, _t1, _axis in run['segments']]
    for item in interleave(run):
        t = item[1]
        while starts and starts[0][0] < t:
            mon.begin_segment(starts[0][1], starts[0][0])
            starts.pop(0)
        if item[0] == 'gyro':
            mon.add_gyro(t, correct(item[2]), item[3])
        elif np.linalg.norm(item[2]) > 0.5:
            mon.add_star_tracker(t, item[2])
    mon.finish()
    return mon, sigma


def test_uncalibrated_channels_flagged_and_worst_is_z():
    fog = dataclasses.replace(datasheet_defaults(), bias_instability_rad_s=np.zeros(3))
    nominal_inv = np.linalg.inv(fog.nominal_axes)
    mon, _ = run_monitor(fog, lambda r: nominal_inv @ r)
    status = mon.status()
    # Channel 3's errors (2500 ppm, 2.5 and 3 mrad) give about 3e-3 deg/s in 1 deg/s turns.
    assert status[2].level == ERROR
    assert abs(status[2].mismatch_rad_s) > 2e-3 * DEG
    assert mon.worst_channel() == 2
    assert all(s.level > OK for s in status)


def test_calibrated_channels_ok_and_noise_sigma_robust_to_slews():
    fog = dataclasses.replace(datasheet_defaults(), bias_instability_rad_s=np.zeros(3))
    g = measurement_matrix(fog)
    g_inv = np.linalg.inv(g)
    mon, sigma = run_monitor(fog, lambda r: g_inv @ (r - fog.bias_rad_s))
    status = mon.status()
    assert [s.level for s in status] == [OK, OK, OK]
    # A 40 s hold fitted through 200 star-tracker samples with 30" about the boresight gives
    # a slope sigma near 5e-5 deg/s; the largest of 13 segments stays within 4 sigma.
    for s in status:
        assert abs(s.mismatch_rad_s) < 2e-4 * DEG
    # 600 samples of a median estimate: about 5 % 1-sigma; the slews must not inflate it.
    assert np.allclose(mon.noise_sigma(), sigma, rtol=0.2)


def test_noisy_channel_is_error():
    base = dataclasses.replace(datasheet_defaults(), bias_instability_rad_s=np.zeros(3))
    fog = dataclasses.replace(base, arw_rad_rt_s=base.arw_rad_rt_s * np.array([1.0, 4.0, 1.0]))
    g = measurement_matrix(fog)
    g_inv = np.linalg.inv(g)
    mon, _ = run_monitor(fog, lambda r: g_inv @ (r - fog.bias_rad_s))
    levels = [s.level for s in mon.status()]
    assert levels[1] == ERROR and levels[0] == OK and levels[2] == OK
