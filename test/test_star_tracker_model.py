"""Star tracker: noise statistics across/about the boresight, rate limit, stream alignment."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.geometry import boresight_frame
from aist_selfdiag.common.units import ARCSEC
from aist_selfdiag.plant.star_tracker import StarTrackerModel, StarTrackerParams


def errors(params: StarTrackerParams, n: int, seed: int) -> np.ndarray:
    """Body-frame error rotation vectors rotvec(q_true^-1 q_meas) at random attitudes, rad."""
    model = StarTrackerModel(params, np.random.default_rng(seed))
    q_true = Rotation.random(n, random_state=seed).as_quat()
    q_meas = np.array([model.measure(q, np.zeros(3)) for q in q_true])
    assert np.all(q_meas[:, 3] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q_meas, axis=1), 1.0, atol=1e-15)
    return (Rotation.from_quat(q_true).inv() * Rotation.from_quat(q_meas)).as_rotvec()


@pytest.mark.parametrize("boresight", [[0.0, 0.0, 1.0], [1.0, 1.0, 0.0]])
def test_error_statistics_across_and_about_boresight(boresight):
    params = StarTrackerParams(boresight_body=np.array(boresight))
    n = 20_000
    e = errors(params, n, seed=11) @ boresight_frame(params.boresight_body).T  # (u1, u2, b)
    # Standard error of a std is sigma / sqrt(2n) = 0.5 %: 3 % is a 6-sigma bound.
    np.testing.assert_allclose(e[:, 0].std(), 5.0 * ARCSEC, rtol=0.03)
    np.testing.assert_allclose(e[:, 1].std(), 5.0 * ARCSEC, rtol=0.03)
    np.testing.assert_allclose(e[:, 2].std(), 30.0 * ARCSEC, rtol=0.03)
    # Means within 5 standard errors of zero; the components are uncorrelated.
    sig = np.array([5.0, 5.0, 30.0]) * ARCSEC
    assert np.all(np.abs(e.mean(axis=0)) < 5 * sig / math.sqrt(n))
    assert abs(np.corrcoef(e[:, 0], e[:, 2])[0, 1]) < 5 / math.sqrt(n)


def test_boresight_frame_is_right_handed():
    f = boresight_frame(np.array([0.3, -0.4, 0.8]))
    np.testing.assert_allclose(f @ f.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(f) == pytest.approx(1.0)
    np.testing.assert_allclose(f[2], np.array([0.3, -0.4, 0.8]) / math.sqrt(0.89))


def test_no_output_above_max_rate_and_streams_stay_aligned():
    params = StarTrackerParams()
    a = StarTrackerModel(params, np.random.default_rng(5))
    b = StarTrackerModel(params, np.random.default_rng(5))
    q = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_quat()
    fast = np.array([0.0, math.radians(2.5), 0.0])
    slow = np.array([0.0, math.radians(1.9), 0.0])
    assert a.measure(q, fast) is None
    assert b.measure(q, slow) is not None
    # Both drew the same three numbers, so the next outputs are identical.
    np.testing.assert_array_equal(a.measure(q, slow), b.measure(q, slow))
