"""Noise estimation and removal: formula (11), the rate Kalman filter, Allan deviation."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.units import DEG_H, DEG_RT_H
from aist_selfdiag.onboard.allan import allan_summary
from aist_selfdiag.onboard.noise import (
    RateKalmanFilter,
    RecursiveMoments,
    gravity_gradient_model,
    paper_variance_factor,
)
from aist_selfdiag.plant.dynamics import SpacecraftDynamics, SpacecraftParams
from aist_selfdiag.plant.fog import FogModel, FogParams
from aist_selfdiag.plant.star_tracker import StarTrackerModel, StarTrackerParams

DEG = math.pi / 180.0
J = np.array([[420.0, -5.0, 3.0], [-5.0, 470.0, -4.0], [3.0, -4.0, 330.0]])
ARW = 0.003 * DEG_RT_H  # rad/sqrt(s)
RATE_HZ = 10.0
DT = 1.0 / RATE_HZ
SIGMA = ARW * math.sqrt(RATE_HZ)  # 1.58e-4 deg/s per sample, in rad/s


def rate_like_data(n: int, seed: int) -> np.ndarray:
    """Body-rate-like samples (n, 3), rad/s: offsets far larger than the spread."""
    rng = np.random.default_rng(seed)
    return np.array([0.01, -0.02, 0.003]) + rng.standard_normal((n, 3)) * [3e-6, 1e-4, 1e-3]


def loop_moments(x: np.ndarray) -> RecursiveMoments:
    rm = RecursiveMoments()
    for row in x:
        rm.update(row)
    return rm


# --- formula (11) ----------------------------------------------------------------------


def test_welford_moments_equal_numpy():
    """welford_mean = np.mean, welford_variance = np.var(ddof=0), sample: ddof=1."""
    x = rate_like_data(5001, seed=3)
    rm = loop_moments(x)
    assert rm.n == len(x)
    np.testing.assert_allclose(rm.welford_mean, x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(rm.welford_variance, x.var(axis=0, ddof=0), rtol=1e-12)
    np.testing.assert_allclose(rm.welford_sample_variance, x.var(axis=0, ddof=1), rtol=1e-12)
    np.testing.assert_allclose(rm.welford_sigma, x.std(axis=0), rtol=1e-12)


def harmonic(n: int) -> float:
    """H_n = sum_(k=1..n) 1/k, summed exactly rounded (math.fsum)."""
    return math.fsum(1.0 / k for k in range(1, n + 1))


@pytest.mark.parametrize("n, seeds, batch", [(2, 3000, False), (3, 3000, False),
                                             (10, 2000, False), (200, 1500, True)])
def test_paper_variance_expectation_is_the_closed_form(n, seeds, batch):
    """Over many white-noise series of variance s^2, the mean of formula (11)'s Dbar_n is
    s^2 (n + 1/2 - H_n) / n and that of the sample variance (ddof = 1) is s^2, each within
    4 standard errors of the mean over the series. For n > 2 the two expectations differ by
    more than 8 standard errors (by 17 % at n = 3, 2.7 % at n = 200), so the paper's start
    values (M_1 = 0, Dbar_2 = D_2) are checked, not re-encoded."""
    s = 3e-6  # rad/s
    rng = np.random.default_rng(100 + n)
    dbar, sample_var = [], []
    for _ in range(seeds):
        x = s * rng.standard_normal((n, 3))
        if batch:
            rm = RecursiveMoments()
            rm.update_many(x)
        else:
            rm = loop_moments(x)
        dbar.append(rm.variance)
        sample_var.append(rm.welford_sample_variance)
    dbar, sample_var = np.ravel(dbar), np.ravel(sample_var)
    expected_dbar = s**2 * (n + 0.5 - harmonic(n)) / n
    for values, expected in ((dbar, expected_dbar), (sample_var, s**2)):
        stderr = values.std(ddof=1) / math.sqrt(values.size)
        assert abs(values.mean() - expected) < 4.0 * stderr, (values.mean(), expected, stderr)
    if n > 2:
        assert s**2 - expected_dbar > 8.0 * dbar.std(ddof=1) / math.sqrt(dbar.size)


@pytest.mark.parametrize("n", [2, 3, 10, 1000, 1001, 50_000])
def test_paper_variance_factor_is_the_closed_form(n):
    """The factor E[Dbar_n] / s^2 that unbiases formula (11) in the filter, against the
    directly summed H_n (the module switches to the asymptotic series above n = 1000)."""
    assert paper_variance_factor(n) == pytest.approx((n + 0.5 - harmonic(n)) / n, rel=1e-12)


def test_first_two_samples_follow_the_paper():
    rm = RecursiveMoments()
    rm.update([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(rm.mean, np.zeros(3))  # paper's M_1 = 0
    np.testing.assert_array_equal(rm.variance, np.zeros(3))
    np.testing.assert_array_equal(rm.welford_mean, [1.0, 2.0, 3.0])
    assert np.all(np.isnan(rm.welford_sample_variance))
    rm.update([3.0, 2.0, 0.0])
    np.testing.assert_allclose(rm.mean, [2.0, 2.0, 1.5])
    np.testing.assert_allclose(rm.variance, [1.0, 0.0, 2.25])  # D_2 = var of two samples
    np.testing.assert_allclose(rm.welford_variance, rm.variance)


@pytest.mark.parametrize("chunks", [[1, 1, 798], [2, 500, 298], [800], [3, 1, 1, 795]])
def test_update_many_equals_loop(chunks):
    x = rate_like_data(800, seed=5)
    ref = loop_moments(x)
    rm = RecursiveMoments()
    start = 0
    for size in chunks:
        rm.update_many(x[start : start + size])
        start += size
    assert rm.n == ref.n
    for name in ("mean", "variance", "welford_mean", "welford_variance", "sigma"):
        np.testing.assert_allclose(getattr(rm, name), getattr(ref, name), rtol=1e-12)


def test_update_many_short_batches_match_loop():
    x = rate_like_data(2, seed=6)
    for count in (1, 2):
        rm = RecursiveMoments()
        rm.update_many(x[:count])
        ref = loop_moments(x[:count])
        np.testing.assert_allclose(rm.mean, ref.mean, rtol=1e-15)
        np.testing.assert_allclose(rm.variance, ref.variance, rtol=1e-15)
    rm.update_many(np.empty((0, 3)))
    assert rm.n == 2


def test_stationary_gyro_sigma_within_5_percent_of_configured_noise():
    """On stationary data the estimated sigma is within 5 % of the configured noise."""
    params = FogParams(
        bias_rad_s=np.array([2.0, -3.0, 4.0]) * DEG_H,
        bias_instability_rad_s=np.zeros(3),
        arw_rad_rt_s=np.full(3, ARW),
        rate_hz=RATE_HZ,
    )
    fog = FogModel(params, np.random.default_rng(11))
    x = np.array([fog.sample(np.zeros(3), DT) for _ in range(50_000)])
    rm = RecursiveMoments()
    rm.update_many(x)
    for sigma in (rm.sigma, rm.welford_sigma):
        np.testing.assert_allclose(sigma, SIGMA, rtol=0.05)
    np.testing.assert_allclose(rm.mean, params.bias_rad_s, atol=5 * SIGMA / math.sqrt(len(x)))


# --- rate Kalman filter ------------------------------------------------------------------

SETTLE_S = 200.0  # filter settling excluded from the statistics
DISTURBANCE = np.array([1e-5, -1e-5, 1e-5])  # N m, constant, unknown to the filter
SCALE_ERROR = np.array([0.02, -0.03, 0.01])  # wheel torque applied / commanded - 1
# The filter's inertia in the realistic cases: moments off by 2 sigma, products by 1 sigma
# of the default statement (2 %, 3 kg m^2).
J_FILTER = J + np.array([[0.04 * J[0, 0], 3.0, -2.0], [3.0, -0.03 * J[1, 1], 2.0],
                         [-2.0, 2.0, 0.02 * J[2, 2]]])
# The ideal case's statement: the model is exact and the disturbance constant but unknown
# (random-walk density 2 sigma^2 / T = 1e-15 N^2 m^2 / s).
EXACT = dict(inertia_rel_sigma=0.0, inertia_product_sigma=0.0, wheel_scale_sigma=0.0,
             friction_sigma=0.0, viscous_sigma=0.0, momentum_sigma=1e-9,
             disturbance_sigma=1e-4, disturbance_time_s=2e7, disturbance_angle_rad=1e12)
MOMENTUM_NOISE, MOMENTUM_QUANTUM = 2e-4, 1e-3  # N m s, of a 1 Hz wheel-momentum report


def turn_schedule() -> list[tuple[float, float, int, float]]:
    """Open-loop 60 deg turns at 1 deg/s about X, Y, Z, out and back: (t0, t1, axis,
    wheel torque N m); 60 s accelerate, 60 s coast, 60 s decelerate, 40 s rest."""
    plan, t0 = [], 200.0
    for axis in range(3):
        for sign in (1.0, -1.0):
            torque = J[axis, axis] * DEG / 60.0  # 1 deg/s after 60 s
            plan.append((t0, t0 + 60.0, axis, -sign * torque))
            plan.append((t0 + 120.0, t0 + 180.0, axis, sign * torque))
            t0 += 220.0
    return plan


def simulate(seed: int, duration_s: float, gravity_gradient: bool, noise: float,
             scale_error: np.ndarray | None = None) -> dict:
    """Truth mean rates, gyro samples, wheel command and momentum (exact, and as 1 Hz
    reports with noise and quantisation extrapolated with the command), and the gravity-
    gradient model computed from the star tracker's attitude (5 Hz, propagated to mid-
    interval with the gyro). The wheels apply (1 + scale_error) x the command."""
    params = SpacecraftParams(
        inertia=J, gravity_gradient=gravity_gradient, disturbance_torque_body=DISTURBANCE
    )
    scale = 1.0 + (np.zeros(3) if scale_error is None else np.asarray(scale_error))
    q0 = Rotation.from_rotvec([0.2, -0.3, 0.5]).as_quat()
    dyn = SpacecraftDynamics(params, q0, np.radians([0.01, -0.02, 0.015]))
    tracker = StarTrackerModel(StarTrackerParams(), np.random.default_rng(seed + 100))
    rng = np.random.default_rng(seed)
    plan = turn_schedule()
    turns = [(plan[i][0], plan[i + 1][1]) for i in range(0, len(plan), 2)]  # start, stop
    n = int(round(duration_s / DT))
    keys = ("truth", "z", "torque", "momentum", "reported", "ext")
    out = {k: np.zeros((n, 3)) for k in keys}
    out["t"] = np.zeros(n)
    out["turn"] = np.zeros(n, dtype=bool)
    q_st, t_st, report = None, 0.0, np.zeros(3)
    for k in range(n):
        t = k * DT
        tau = np.zeros(3)
        for t0, t1, axis, value in plan:
            if t0 <= t + 1e-9 < t1:
                tau[axis] = value
        out["turn"][k] = any(a <= t < b for a, b in turns)
        out["momentum"][k] = dyn.wheel_axes @ dyn.h  # at the start of the interval
        if k % 10 == 0:
            h = out["momentum"][k] + MOMENTUM_NOISE * rng.standard_normal(3)
            report = MOMENTUM_QUANTUM * np.round(h / MOMENTUM_QUANTUM)
        out["reported"][k] = report + tau * (k % 10) * DT
        out["torque"][k] = tau
        out["truth"][k] = dyn.step(DT, scale * tau)
        out["z"][k] = out["truth"][k] + noise * rng.standard_normal(3)
        out["t"][k] = dyn.t
        if k % 2 == 1:
            q_st, t_st = tracker.measure(dyn.q, dyn.omega), dyn.t
        if q_st is not None and gravity_gradient:
            t_mid = dyn.t - 0.5 * DT
            q_mid = Rotation.from_quat(q_st) * Rotation.from_rotvec(out["z"][k] * (t_mid - t_st))
            out["ext"][k] = gravity_gradient_model(J, q_mid.as_quat(), dyn.orbit, t_mid)
    return out


def run_filter(
    data: dict, inertia: np.ndarray = J, use_model: bool = True, momentum: str = "momentum",
    torque0: np.ndarray | None = None, **stated
) -> tuple[np.ndarray, np.ndarray]:
    """Filter outputs (mean rate, 1-sigma), each (N, 3) rad/s, over a simulated case; the
    gravity-gradient model is used if use_model, the momentum input is data[momentum]."""
    kf = RateKalmanFilter(inertia, np.full(3, SIGMA**2), **stated)
    if torque0 is not None:
        kf.x[3:6] = torque0  # the ideal case: the disturbance known from the start
    rate = np.zeros_like(data["z"])
    sigma = np.zeros_like(data["z"])
    for k in range(len(rate)):
        ext = data["ext"][k] if use_model else None
        rate[k], sigma[k] = kf.step(data["z"][k], DT, data["torque"][k], data[momentum][k], ext)
    return rate, sigma


@pytest.fixture(scope="module")
def turns_case() -> dict:
    """The ideal case's truth: wheels apply the command exactly."""
    return simulate(seed=0, duration_s=1500.0, gravity_gradient=True, noise=SIGMA)


@pytest.fixture(scope="module")
def turns_realistic() -> dict:
    """The same turns with the wheels' scale off by SCALE_ERROR."""
    return simulate(seed=2, duration_s=1500.0, gravity_gradient=True, noise=SIGMA,
                    scale_error=SCALE_ERROR)


def rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x**2, axis=0))


def check_honest(err: np.ndarray, sigma: np.ndarray, band: tuple[float, float]) -> None:
    """rms error / rms sigma, and the rms of error / sigma, per axis inside band."""
    lo, hi = band
    for ratio in (rms(err) / rms(sigma), rms(err / sigma)):
        assert np.all((ratio > lo) & (ratio < hi)), ratio


def test_ideal_case_exact_model_at_most_1e5_deg_s_including_turns(turns_case):
    """Ideal case (the filter told its model is exact, the paper's own simulation): after
    noise removal the rms is at most 1e-5 deg/s (per axis, after 200 s settling), also in
    the turns, and the 1-sigma agrees with the error within x1.5. The realistic counterpart
    is the next test."""
    rate, sigma = run_filter(turns_case, **EXACT)
    err = rate - turns_case["truth"]
    after = turns_case["t"] > SETTLE_S
    turn = after & turns_case["turn"]
    raw = rms((turns_case["z"] - turns_case["truth"])[after]) / DEG
    np.testing.assert_allclose(raw, SIGMA / DEG, rtol=0.03)  # 1.58e-4 deg/s before
    assert np.all(rms(err[after]) / DEG <= 1e-5)  # measured 6.4e-6, 4.7e-6, 6.8e-6
    assert np.all(rms(err[turn]) / DEG <= 1e-5)
    check_honest(err[after], sigma[after], (1 / 1.5, 1.5))


@pytest.mark.parametrize("use_model", [True, False], ids=["gravity gradient modelled",
                                                          "no external torque model"])
def test_realistic_counterpart_halves_the_noise_and_stays_honest(turns_realistic, use_model):
    """Realistic counterpart on the same turns: the filter's inertia off (moments by 2
    sigma, products by 1 sigma of its statement), the wheels' scale 1-3 % off, momentum
    from 1 Hz reports (2e-4 N m s noise, 1e-3 N m s quantisation), default statement.
    The rms is at most half the gyro's in the turns and outside (measured 0.25-0.33), and
    the sigma is honest within [0.7, 1.4]. Without the gravity-gradient model (2.5e-4 N m,
    changing by its size over a radian of turn) the disturbance statement covers it."""
    data = turns_realistic
    rate, sigma = run_filter(data, J_FILTER, use_model, momentum="reported")
    err, raw = rate - data["truth"], data["z"] - data["truth"]
    after = data["t"] > SETTLE_S
    for part in (after & data["turn"], after & ~data["turn"]):
        assert np.all(rms(err[part]) <= 0.5 * rms(raw[part])), rms(err[part]) / rms(raw[part])
    check_honest(err[after], sigma[after], (0.7, 1.4))


def test_ideal_case_noiseless_output_is_the_mean_rate():
    """Ideal case, exact model and no noise: the output is the interval-mean rate to
    < 1e-7 deg/s (measured 5e-8, from initialising on a mean), also while accelerating,
    where the end-of-interval rate differs from the mean by alpha dt / 2 = 8e-4 deg/s."""
    data = simulate(seed=1, duration_s=400.0, gravity_gradient=False, noise=0.0)
    rate, _ = run_filter(data, torque0=DISTURBANCE, adapt_noise=False, **EXACT)
    err = np.abs(rate - data["truth"]) / DEG
    assert err.max() < 1e-7


@pytest.mark.parametrize("noise_factor", [1.3, 0.7])
def test_measurement_variance_unbiased_when_the_filter_removes_much(noise_factor):
    """R ends at the true noise variance (1.3^2 or 0.7^2 x the datasheet's it starts from)
    within 4 sigma of a variance from n samples (relative sqrt(2 / n)), while the
    residual z - output, 13-17 % of whose variance the filter removes here, falls short
    by more. The correction (+ mean H P+ H^T) is right when the filter's P is, so the
    truth is the filter's own model: at rest, a random-walk torque of the stated density,
    no other error stated. (Started far from the truth, the cumulative formula (11) mixes
    in residuals from while R was wrong: with a filter that removes 30 % that leaves
    about 4 %; in the closed-loop sweep (default statement, 2-4 % removed) sqrt(R) ends
    within 1 % of the realised noise.)"""
    sigma_d, t_d = 0.01, 600.0  # N m, s: density 2 sigma_d^2 / T_d
    exact_but_d = dict(EXACT, disturbance_sigma=sigma_d, disturbance_time_s=t_d)
    kf = RateKalmanFilter(J, np.full(3, SIGMA**2), **exact_but_d)
    rng = np.random.default_rng(40)
    true_var = (noise_factor * SIGMA) ** 2
    n = 12_000
    w, d = np.zeros(3), np.zeros(3)
    residual = np.zeros((n, 3))
    for k in range(n):
        d = d + math.sqrt(2.0 * sigma_d**2 / t_d * DT) * rng.standard_normal(3)
        acc = np.linalg.solve(J, d)  # at rest the gyroscopic torque is negligible
        z = w + 0.5 * DT * acc + math.sqrt(true_var) * rng.standard_normal(3)  # mean rate
        w = w + DT * acc
        rate, _ = kf.step(z, DT, np.zeros(3), np.ones(3))
        residual[k] = z - rate
    tolerance = 4.0 * math.sqrt(2.0 / n)  # 5.2 %
    np.testing.assert_allclose(np.diagonal(kf.R), true_var, rtol=tolerance)
    np.testing.assert_allclose(kf.noise_variance, true_var, rtol=tolerance)
    assert np.all(residual.var(axis=0) < (1.0 - 2.0 * tolerance) * true_var)


def test_restart_rate_keeps_the_torque_estimates():
    kf = RateKalmanFilter(J, np.full(3, SIGMA**2))
    tau = np.full(3, 1e-3)
    for k in range(30):  # momentum: one report, then its extrapolation (no new report)
        kf.step(np.full(3, 1e-6 * k), DT, tau, 1.0 + tau * k * DT)
    torques, p_torques = kf.x[3:].copy(), kf.P[3:, 3:].copy()
    assert np.all(torques[:15] != 0.0)
    kf.restart_rate()
    rate, sigma = kf.step(np.full(3, 1e-3), DT, np.zeros(3), 1.0 + tau * 30 * DT)
    np.testing.assert_array_equal(rate, np.full(3, 1e-3))  # the rate from the sample
    np.testing.assert_allclose(sigma, SIGMA)  # with the measurement's 1-sigma
    np.testing.assert_array_equal(kf.x[3:18], torques[:15])  # d, dJ, ds, f kept
    np.testing.assert_array_equal(kf.P[3:18, 3:18], p_torques[:15, :15])
    torques = kf.x[3:].copy()
    kf.restart_rate(torque=True)  # estimates kept, their covariance back to the prior
    np.testing.assert_array_equal(kf.x[3:], torques)
    prior = np.diag(np.r_[[1e-4] * 3, 0.02 * np.diagonal(J), [3.0] * 3, [0.02] * 3,
                          [1e-3] * 3] ** 2)  # the default statement's
    np.testing.assert_allclose(kf.P[3:18, 3:18], prior, rtol=1e-12)
    np.testing.assert_array_equal(kf.P[18:, 18:], p_torques[15:, 15:])  # momentum error kept
    with pytest.raises(ValueError):
        kf.set_measurement_variance([1.0, 0.0, 1.0])


# --- Allan deviation ---------------------------------------------------------------------


@pytest.mark.parametrize("bias_instability_deg_h", [0.0, 0.2])
def test_allan_summary_recovers_arw_on_the_minus_half_slope(bias_instability_deg_h):
    params = FogParams(
        arw_rad_rt_s=np.full(3, ARW),
        bias_instability_rad_s=np.full(3, bias_instability_deg_h * DEG_H),
        bias_correlation_time_s=600.0,
        rate_hz=RATE_HZ,
    )
    fog = FogModel(params, np.random.default_rng(21))
    x = np.array([fog.sample(np.zeros(3), DT) for _ in range(2**16)])
    out = allan_summary(x, RATE_HZ)
    taus, adev = out["taus_s"], out["adev"]
    assert adev.shape == (3, len(taus)) and taus[0] == pytest.approx(DT)
    np.testing.assert_allclose(out["arw_deg_rt_h"], 0.003, rtol=0.10)
    np.testing.assert_allclose(out["white_slope"], -0.5, atol=0.05)
    short = taus <= 10.0  # white noise dominates here in both cases
    np.testing.assert_allclose(adev[:, short] * np.sqrt(taus[short]), ARW, rtol=0.10)
    assert np.all(out["bias_instability_deg_h"] > 0.0)
    if bias_instability_deg_h == 0.0:
        assert np.all(out["white_tau_max_s"] >= 100.0)  # the -1/2 slope runs on
    else:
        assert np.all(out["white_tau_max_s"] < 100.0)  # the bias bends it upwards
