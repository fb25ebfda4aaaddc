"""FOG triad: axis geometry, measurement matrix, bias and noise statistics."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.geometry import axis_partials, mounting_matrices, sensitive_axes
from aist_selfdiag.common.units import DEG_H
from aist_selfdiag.plant.fog import FogModel, FogParams, datasheet_defaults, measurement_matrix

MIS = np.array([[1.0e-3, -1.5e-3], [2.0e-3, 1.0e-3], [-2.5e-3, 3.0e-3]])


def test_identity_mounting_is_cyclic():
    c = mounting_matrices(np.eye(3))
    x, y, z = np.eye(3)
    for i, frame in enumerate([(x, y, z), (y, z, x), (z, x, y)]):
        np.testing.assert_array_equal(c[i], np.column_stack(frame))


def test_mountings_are_rotations_for_any_nominal():
    nominal = Rotation.from_rotvec([0.3, -0.5, 0.9]).as_matrix().T  # rows: rotated axes
    nominal = np.vstack([nominal[:2], nominal[0]])  # a redundant pair: fallback rule used
    for c in mounting_matrices(nominal):
        np.testing.assert_allclose(c.T @ c, np.eye(3), atol=1e-14)
        assert np.linalg.det(c) == pytest.approx(1.0, abs=1e-14)


def test_zero_misalignment_gives_nominal_axes():
    np.testing.assert_array_equal(sensitive_axes(np.eye(3), np.zeros((3, 2))), np.eye(3))
    nominal = Rotation.from_rotvec([0.2, 0.1, -0.4]).as_matrix().T
    np.testing.assert_allclose(sensitive_axes(nominal, np.zeros((3, 2))), nominal, atol=1e-15)


def test_small_misalignment_tilts_toward_instrument_y_and_z():
    e = sensitive_axes(np.eye(3), MIS)
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-15)
    # First order: e_i = x_i + alpha_i y_i + beta_i z_i with the cyclic instrument frames.
    first_order = np.array(
        [[1.0, MIS[0, 0], MIS[0, 1]], [MIS[1, 1], 1.0, MIS[1, 0]], [MIS[2, 0], MIS[2, 1], 1.0]]
    )
    np.testing.assert_allclose(e, first_order, atol=1e-5)  # second-order terms ~ (3e-3)^2


def test_axis_partials_match_finite_differences():
    nominal = Rotation.from_rotvec([0.2, 0.1, -0.4]).as_matrix().T
    mis = 20.0 * MIS  # larger angles so the derivatives differ from the nominal ones
    da, db = axis_partials(nominal, mis)
    eps = 1e-6
    for col, analytic in ((0, da), (1, db)):
        step = np.zeros((3, 2))
        step[:, col] = eps
        numeric = (sensitive_axes(nominal, mis + step) - sensitive_axes(nominal, mis - step)) / (
            2 * eps
        )
        # Central differences: truncation ~ eps^2 / 6, rounding ~ 1e-16 / eps.
        np.testing.assert_allclose(analytic, numeric, atol=1e-9)


# The identity mounting's instrument frames (x = nominal axis, then y, z), as in the
# geometry's definition: FOG 1 (X, Y, Z), FOG 2 (Y, Z, X), FOG 3 (Z, X, Y).
FRAMES = [np.eye(3)[[0, 1, 2]].T, np.eye(3)[[1, 2, 0]].T, np.eye(3)[[2, 0, 1]].T]


def axes_from_rotations(mis: np.ndarray) -> np.ndarray:
    """Sensitive axes by explicit rotations of each instrument x-axis: by beta about -y
    (tilting it towards z), then by alpha about z (towards y)."""
    rows = []
    for c, (alpha, beta) in zip(FRAMES, mis):
        tilt = Rotation.from_rotvec([0.0, 0.0, alpha]) * Rotation.from_rotvec([0.0, -beta, 0.0])
        rows.append(c @ tilt.apply([1.0, 0.0, 0.0]))
    return np.array(rows)


def test_sensitive_axes_are_the_rotated_instrument_axes():
    for mis in (MIS, 100.0 * MIS):  # small and large (0.1-0.3 rad) angles
        np.testing.assert_allclose(sensitive_axes(np.eye(3), mis), axes_from_rotations(mis),
                                   rtol=0.0, atol=1e-15)


def test_measurement_matrix():
    p = datasheet_defaults()
    expected = (1.0 + p.scale_factor_error)[:, None] * axes_from_rotations(p.misalignment_rad)
    np.testing.assert_allclose(measurement_matrix(p), expected, rtol=0.0, atol=1e-15)


def test_datasheet_defaults_units():
    p = datasheet_defaults()
    np.testing.assert_allclose(p.bias_rad_s, np.radians([2.0, -3.0, 4.0]) / 3600.0)
    assert p.bias_rad_s[2] == pytest.approx(1.9393e-5, rel=1e-4)
    assert p.arw_rad_rt_s[0] == pytest.approx(math.radians(0.003) / 60.0)  # 8.73e-7 rad/rt(s)
    assert p.bias_instability_rad_s[0] == pytest.approx(0.02 * DEG_H)
    assert np.argmax(np.abs(p.scale_factor_error)) == 2 and p.rate_hz == 10.0


def quiet_params(**kw) -> FogParams:
    base = dict(
        scale_factor_error=np.array([1.5e-3, -1.0e-3, 2.5e-3]),
        misalignment_rad=MIS,
        bias_rad_s=np.array([2.0, -3.0, 4.0]) * DEG_H,
        arw_rad_rt_s=np.full(3, math.radians(0.003) / 60.0),
        bias_instability_rad_s=np.zeros(3),
    )
    base.update(kw)
    return FogParams(**base)


def run(model: FogModel, omega: np.ndarray, n: int, dt: float) -> np.ndarray:
    return np.array([model.sample(omega, dt) for _ in range(n)])


def test_stationary_mean_and_noise():
    p = quiet_params()
    n, dt = 200_000, 0.1
    y = run(FogModel(p, np.random.default_rng(1)), np.zeros(3), n, dt)
    sigma = p.arw_rad_rt_s * math.sqrt(p.rate_hz)  # ARW sqrt(f_s) = 2.76e-6 rad/s
    # Mean within 4 standard errors of the bias (fails by chance with p ~ 6e-5 per channel).
    assert np.all(np.abs(y.mean(axis=0) - p.bias_rad_s) < 4 * sigma / math.sqrt(n))
    # Sample std: standard error sigma / sqrt(2n) = 0.16 %; 1 % is a 6-sigma bound.
    np.testing.assert_allclose(y.std(axis=0), sigma, rtol=0.01)


def test_mean_reading_under_rotation():
    p = quiet_params()
    n, dt = 20_000, 0.1
    omega = np.radians([1.0, -0.5, 0.8])
    y = run(FogModel(p, np.random.default_rng(2)), omega, n, dt)
    expected = (1 + p.scale_factor_error) * (axes_from_rotations(MIS) @ omega)
    expected = expected + p.bias_rad_s
    sigma = p.arw_rad_rt_s * math.sqrt(p.rate_hz)
    assert np.all(np.abs(y.mean(axis=0) - expected) < 4 * sigma / math.sqrt(n))
    # The error terms matter at this level: they exceed the tolerance by far.
    assert np.all(np.abs(omega - expected) > 100 * sigma / math.sqrt(n))


def test_noise_scales_with_sample_interval():
    p = quiet_params(bias_rad_s=np.zeros(3))
    y = run(FogModel(p, np.random.default_rng(3)), np.zeros(3), 20_000, 0.01)
    # Mean of a white angle noise over dt: sigma = ARW / sqrt(dt); 3 % ~ 6 standard errors.
    np.testing.assert_allclose(y.std(axis=0), p.arw_rad_rt_s / math.sqrt(0.01), rtol=0.03)


def test_gauss_markov_bias_statistics():
    sig, tau, dt = 1e-5, 50.0, 1.0
    p = quiet_params(
        arw_rad_rt_s=np.zeros(3),
        bias_rad_s=np.zeros(3),
        bias_instability_rad_s=np.full(3, sig),
        bias_correlation_time_s=tau,
    )
    model = FogModel(p, np.random.default_rng(4))
    b = np.array([model.sample(np.zeros(3), dt) for _ in range(50_000)])
    # About n dt / (2 tau) = 500 independent values per channel: the standard error of the
    # std is ~3 % (bound 15 %), of the lag-1 correlation sqrt((1 - rho^2) / n) ~ 1e-3.
    np.testing.assert_allclose(b.std(axis=0), sig, rtol=0.15)
    rho = [np.corrcoef(b[:-1, i], b[1:, i])[0, 1] for i in range(3)]
    np.testing.assert_allclose(rho, math.exp(-dt / tau), atol=0.01)
    np.testing.assert_allclose(model.bias_now, b[-1], rtol=0, atol=0)


def test_seeded_streams_are_deterministic_and_aligned():
    p_on = datasheet_defaults()
    p_off = quiet_params()  # bias instability disabled: the same numbers are still drawn
    a = FogModel(p_on, np.random.default_rng(7))
    b = FogModel(p_on, np.random.default_rng(7))
    c = FogModel(p_off, np.random.default_rng(7))
    omega = np.radians([0.3, 0.1, -0.2])
    ya, yb = run(a, omega, 100, 0.1), run(b, omega, 100, 0.1)
    np.testing.assert_array_equal(ya, yb)
    yc = run(c, omega, 100, 0.1)
    # Same white noise in both configurations (the streams stay aligned): the difference
    # is the bias, whose sample-to-sample change (~7e-10 rad/s) is far below the noise.
    sigma = p_on.arw_rad_rt_s[0] * math.sqrt(10.0)
    diff = (ya - a.matrix @ omega) - (yc - c.matrix @ omega)
    assert np.max(np.abs(np.diff(diff, axis=0))) < 1e-3 * sigma
