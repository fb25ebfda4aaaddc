"""The sensor effects the issue on the calibration model adds to the plant, each against an
independent expectation: the star tracker's latency, its noise growing with the body rate,
and the FOGs' asymmetric scale factor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.units import ARCSEC, DEG
from aist_selfdiag.plant.fog import FogModel, FogParams
from aist_selfdiag.plant.star_tracker import StarTrackerModel, StarTrackerParams, exposure_attitude


def test_exposure_attitude_is_the_attitude_latency_before_the_stamp():
    # A constant rate about a fixed axis: the attitude at t - L is known in closed form.
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    w = 1.0 * DEG
    q = lambda t: Rotation.from_rotvec(axis * w * t).as_quat()  # noqa: E731
    t, period, latency = 10.0, 0.2, 0.04
    got = exposure_attitude(q(t - period), q(t), period, latency)
    want = q(t - latency)
    assert np.allclose(got, want, atol=1e-12) or np.allclose(got, -want, atol=1e-12)
    assert np.allclose(exposure_attitude(None, q(t), period, latency), q(t))


@pytest.mark.parametrize('rate_deg_s,scale_deg_s', [(0.0, 1.0), (1.0, 1.0), (2.0, 1.0),
                                                    (1.5, 0.0)])
def test_star_tracker_noise_grows_with_the_rate_by_its_law(rate_deg_s, scale_deg_s):
    p = StarTrackerParams(sigma_cross_rad=5 * ARCSEC, sigma_about_rad=30 * ARCSEC,
                          max_rate_rad_s=3 * DEG, noise_rate_scale_rad_s=scale_deg_s * DEG)
    model = StarTrackerModel(p, np.random.default_rng(4))
    omega = np.array([0.0, rate_deg_s * DEG, 0.0])
    n = 4000
    err = np.array([Rotation.from_quat(model.measure(np.array([0, 0, 0, 1.0]), omega))
                    .as_rotvec() for _ in range(n)])
    grow = math.sqrt(1 + (rate_deg_s / scale_deg_s) ** 2) if scale_deg_s > 0 else 1.0
    want = np.array([5, 5, 30]) * ARCSEC * grow
    # the sample sigma of n normals: relative 1-sigma 1 / sqrt(2 n), 4 sigma here
    assert np.all(np.abs(err.std(axis=0) / want - 1.0) < 4.0 / math.sqrt(2 * n))


def test_asymmetric_scale_factor_reads_differently_for_the_two_senses():
    a = np.array([5e-5, -4e-5, 6e-5])
    p = FogParams(scale_factor_error=np.array([1e-3, 2e-3, 3e-3]), asymmetric_scale_factor=a)
    model = FogModel(p, np.random.default_rng(1))  # no noise, no bias: exact readings
    for sense in (1.0, -1.0):
        w = sense * np.array([0.01, 0.02, -0.03])
        y = model.sample(w, 0.1)
        # scale factor k + a for a positive rate along the axis, k - a for a negative one
        k = p.scale_factor_error + a * np.sign(w)
        assert np.allclose(y, (1.0 + k) * w, rtol=0, atol=1e-15)
