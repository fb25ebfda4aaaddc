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


def test_paper_recursion_equals_its_direct_evaluation():
    """M_1 = 0, M_n = mean of the first n (n >= 2); n Dbar_n = 2 D_2 + sum_(k>=3) D_k."""
    x = rate_like_data(400, seed=4)
    rm = RecursiveMoments()
    d = np.zeros_like(x)  # D_k, row k - 1
    for n in range(1, len(x) + 1):
        rm.update(x[n - 1])
        m_direct = x[:n].mean(axis=0) if n >= 2 else np.zeros(3)
        if n >= 2:
            d[n - 1] = (x[n - 1] - m_direct) ** 2
        dbar_direct = (d[1] + d[1:n].sum(axis=0)) / n if n >= 2 else np.zeros(3)
        np.testing.assert_allclose(rm.mean, m_direct, rtol=1e-12, atol=0.0)
        # w - M loses log10(|M| / spread) ~ 3.5 digits on the X axis: 1e-10, not 1e-12.
        np.testing.assert_allclose(rm.variance, dbar_direct, rtol=1e-10, atol=0.0)
    # Stated relation to the exact variance: Dbar_n = var_n - (1/n) sum_(k=3..n) D_k/(k-1).
    n = len(x)
    k = np.arange(3, n + 1)[:, None]
    deficit = (d[2:] / (k - 1)).sum(axis=0) / n
    np.testing.assert_allclose(rm.variance, x.var(axis=0) - deficit, rtol=1e-9)
    np.testing.assert_allclose(rm.sigma, np.sqrt(rm.variance), rtol=1e-15)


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


def simulate(seed: int, duration_s: float, gravity_gradient: bool, noise: float) -> dict:
    """Truth mean rates, gyro samples, wheel inputs, and the gravity-gradient model computed
    from the star tracker's attitude (5 Hz, propagated to mid-interval with the gyro)."""
    params = SpacecraftParams(
        inertia=J, gravity_gradient=gravity_gradient, disturbance_torque_body=DISTURBANCE
    )
    q0 = Rotation.from_rotvec([0.2, -0.3, 0.5]).as_quat()
    dyn = SpacecraftDynamics(params, q0, np.radians([0.01, -0.02, 0.015]))
    tracker = StarTrackerModel(StarTrackerParams(), np.random.default_rng(seed + 100))
    rng = np.random.default_rng(seed)
    plan = turn_schedule()
    turns = [(plan[i][0], plan[i + 1][1]) for i in range(0, len(plan), 2)]  # start, stop
    n = int(round(duration_s / DT))
    out = {k: np.zeros((n, 3)) for k in ("truth", "z", "torque", "momentum", "ext")}
    out["t"] = np.zeros(n)
    out["turn"] = np.zeros(n, dtype=bool)
    q_st, t_st = None, 0.0
    for k in range(n):
        t = k * DT
        tau = np.zeros(3)
        for t0, t1, axis, value in plan:
            if t0 <= t + 1e-9 < t1:
                tau[axis] = value
        out["turn"][k] = any(a <= t < b for a, b in turns)
        out["momentum"][k] = dyn.wheel_axes @ dyn.h  # at the start of the interval
        out["torque"][k] = tau
        out["truth"][k] = dyn.step(DT, tau)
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
    data: dict, use_model: bool = True, torque0: np.ndarray | None = None, **kw
) -> tuple[np.ndarray, np.ndarray]:
    """Filter outputs (mean rate, 1-sigma), each (N, 3) rad/s, over a simulated case."""
    kf = RateKalmanFilter(J, np.full(3, SIGMA**2), **kw)
    kf.reset(torque0=torque0)
    rate = np.zeros_like(data["z"])
    sigma = np.zeros_like(data["z"])
    for k in range(len(rate)):
        ext = data["ext"][k] if use_model else None
        rate[k], sigma[k] = kf.step(data["z"][k], DT, data["torque"][k], data["momentum"][k], ext)
    return rate, sigma


@pytest.fixture(scope="module")
def turns_case() -> dict:
    return simulate(seed=0, duration_s=1500.0, gravity_gradient=True, noise=SIGMA)


def rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x**2, axis=0))


def test_filtered_rate_rms_at_most_1e5_deg_s_including_turns(turns_case):
    """After noise removal the rms is at most 1e-5 deg/s (per axis, after 200 s settling),
    also inside the turns; the filter's 1-sigma agrees with its error within x1.5."""
    rate, sigma = run_filter(turns_case)
    err = rate - turns_case["truth"]
    after = turns_case["t"] > SETTLE_S
    turn = after & turns_case["turn"]
    raw = rms((turns_case["z"] - turns_case["truth"])[after]) / DEG
    np.testing.assert_allclose(raw, SIGMA / DEG, rtol=0.03)  # 1.58e-4 deg/s before
    assert np.all(rms(err[after]) / DEG <= 1e-5)  # measured 6.4e-6, 4.7e-6, 6.8e-6
    assert np.all(rms(err[turn]) / DEG <= 1e-5)
    ratio = rms(err[after]) / rms(sigma[after])
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio
    normalised = rms(err[after] / sigma[after])
    assert np.all((normalised > 1 / 1.5) & (normalised < 1.5)), normalised


def test_without_gravity_gradient_model_the_target_is_missed(turns_case):
    """The unmodelled gravity-gradient change in 1 deg/s turns (~4e-6 N m/s) limits a
    random-walk disturbance state: the best density leaves ~2.5e-5 deg/s, not 1e-5."""
    after = turns_case["t"] > SETTLE_S
    best = min(
        rms((run_filter(turns_case, False, torque_psd=q)[0] - turns_case["truth"])[after]).max()
        for q in (1e-12, 1e-11, 1e-10)
    )
    assert 1e-5 < best / DEG < 5e-5


def test_exact_model_noiseless_output_is_the_mean_rate():
    """With the model exact and no noise the output is the interval-mean rate to < 1e-7
    deg/s (measured 5e-8, from initialising on a mean), also while accelerating, where the
    end-of-interval rate differs from the mean by alpha dt / 2 = 8e-4 deg/s."""
    data = simulate(seed=1, duration_s=400.0, gravity_gradient=False, noise=0.0)
    rate, _ = run_filter(data, torque0=DISTURBANCE)
    err = np.abs(rate - data["truth"]) / DEG
    assert err.max() < 1e-7


def test_restart_rate_keeps_the_disturbance_estimate():
    kf = RateKalmanFilter(J, np.full(3, SIGMA**2))
    kf.reset(omega0=np.zeros(3), torque0=[1e-5, 2e-5, 3e-5])
    for _ in range(10):
        kf.step(np.zeros(3), DT, np.zeros(3), np.zeros(3))
    tau, p_tau = kf.disturbance_torque, kf.covariance[3:, 3:]
    kf.restart_rate()
    rate, sigma = kf.step(np.full(3, 1e-3), DT, np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(rate, np.full(3, 1e-3))
    np.testing.assert_allclose(sigma, SIGMA)
    np.testing.assert_array_equal(kf.disturbance_torque, tau)
    np.testing.assert_array_equal(kf.covariance[3:, 3:], p_tau)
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
