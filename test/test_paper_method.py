"""The paper's interval calibration when the turn axis wanders in the body frame.

The data are the quick scenario's turns (60 deg about X, Y and Z out and back, then three
calibration turns about Z, 1 deg/s, 0.02 deg/s^2) from the synthetic generator, whose turn
axis swings by up to WANDER_RAD = 150 arcsec in the body frame, as in closed loop.
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.units import ARCSEC
from aist_selfdiag.onboard.calibration import PaperCalibrator
from aist_selfdiag.onboard.calibration.paper import rotvec_jacobians
from aist_selfdiag.plant.fog import datasheet_defaults
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import (
    build_profiles,
    feed,
    out_and_back_plan,
    synthetic_run,
    wander_direction,
)

FOG = datasheet_defaults()
ST = StarTrackerParams()
WANDER_RAD = 150.0 * ARCSEC
PLAN = out_and_back_plan(60.0, 1.0, 0.02, 15.0) + [
    ((0.0, 0.0, 1.0), angle, 1.0, 0.02, 10.0) for angle in (60.0, -60.0, 60.0)]
HOLD0_S = 100.0
SEEDS = range(30)
NAMES = ["dk1", "dk2", "dk3", "b1", "b2", "b3", "a1", "be1", "a2", "be2", "a3", "be3"]
# The wander swings a turn about X towards Y, about Y towards Z, about Z towards X
# (wander_direction); its coning term lies along turn axis x m: Z, X and Y. It therefore
# enters FOG 3 in the X turns (alpha_3), FOG 1 in the Y turns (alpha_1) and FOG 2 in the
# Z turns (alpha_2).
WANDERED = {"a1": 6, "a2": 8, "a3": 10}
QUIET_FOG = dataclasses.replace(FOG, arw_rad_rt_s=np.zeros(3),
                                bias_instability_rad_s=np.zeros(3))
QUIET_ST = dataclasses.replace(ST, sigma_cross_rad=0.0, sigma_about_rad=0.0)


def calibrate(run: dict, reference: str = "summed") -> PaperCalibrator:
    """A PaperCalibrator told the datasheet noise, fed a run with its plan's segments."""
    cal = PaperCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                          ST.sigma_cross_rad, ST.sigma_about_rad, ST.boresight_body,
                          reference=reference)
    for seg in run["segments"]:
        cal.add_segment(*seg)
    feed(run, cal)
    return cal


def errors_and_sigmas(cal: PaperCalibrator, truth: dict) -> tuple[np.ndarray, np.ndarray]:
    """(estimate - truth, 1-sigma), each (12,) in the order of NAMES."""
    est = cal.estimate()
    err = np.concatenate([est.scale_factor_error - truth["scale_factor_error"],
                          est.bias_rad_s - truth["bias_rad_s"],
                          (est.misalignment_rad - truth["misalignment_rad"]).ravel()])
    sig = np.concatenate([est.sigma_scale_factor_error, est.sigma_bias_rad_s,
                          est.sigma_misalignment_rad.ravel()])
    return err, sig


def coning_first_order(theta: float, a_hat: np.ndarray, m: np.ndarray,
                       wander_rad: float) -> np.ndarray:
    """rotvec(end attitude) - body integral of the rate for one wandering turn, first order
    in the wander, derived independently of the generator.

    With n = a_hat + d s m (s = sin(2 pi x / Theta)) the body rotation W(x) obeys
    dW/dx = W [n]x; writing W = exp(x a_hat) (I + d [v]x) gives v' = -a_hat x v + s m, so
    v(Theta) = int_0^Theta R(-(Theta - x) a_hat) m s(x) dx, rotvec(W(Theta)) = Theta a_hat
    + d J_r^-1(Theta a_hat) v(Theta), while the body integral is Theta a_hat + d m int s = Theta
    a_hat.
    """
    def s(x: float) -> float:
        return math.sin(2.0 * math.pi * x / theta)

    c_m = quad(lambda x: math.cos(theta - x) * s(x), 0.0, theta, epsabs=1e-15)[0]
    c_am = quad(lambda x: math.sin(theta - x) * s(x), 0.0, theta, epsabs=1e-15)[0]
    v = c_m * m - c_am * np.cross(a_hat, m)
    jr_inv, _ = rotvec_jacobians(theta * a_hat)
    return wander_rad * (jr_inv @ v)


@pytest.fixture(scope="module")
def runs() -> list[dict]:
    return [synthetic_run(seed, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S, wander_rad=WANDER_RAD)
            for seed in SEEDS]


@pytest.fixture(scope="module")
def results(runs) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """reference -> (errors (N, 12), sigmas (N, 12)) over the seeds."""
    out = {}
    for reference in ("summed", "finite"):
        es, ss = zip(*(errors_and_sigmas(calibrate(run, reference), run["truth"])
                       for run in runs))
        out[reference] = (np.array(es), np.array(ss))
    return out


# --- building blocks -------------------------------------------------------------------------
@pytest.mark.parametrize("angle", [0.0, 1e-6, 3.5e-3, 0.3, 2.0, 3.0])
def test_rotvec_jacobians_match_finite_differences(angle):
    rng = np.random.default_rng(11)
    axis = rng.normal(size=3)
    phi = angle * axis / np.linalg.norm(axis)
    jr_inv, jl_inv = rotvec_jacobians(phi)
    r, h = Rotation.from_rotvec(phi), 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        right = ((r * Rotation.from_rotvec(e)).as_rotvec()
                 - (r * Rotation.from_rotvec(-e)).as_rotvec()) / (2.0 * h)
        left = ((Rotation.from_rotvec(e) * r).as_rotvec()
                - (Rotation.from_rotvec(-e) * r).as_rotvec()) / (2.0 * h)
        # Central differences: truncation ~ h^2, rounding ~ 1e-16 / h.
        np.testing.assert_allclose(jr_inv[:, k], right, atol=1e-8)
        np.testing.assert_allclose(jl_inv[:, k], left, atol=1e-8)


def test_generator_wanders_the_turn_axis_by_the_stated_angle():
    run = synthetic_run(0, QUIET_FOG, QUIET_ST, 10.0, 5.0, PLAN, HOLD0_S,
                        wander_rad=WANDER_RAD)
    profiles, _, _ = build_profiles(PLAN, HOLD0_S)
    t_gyro, t_st = run["t_gyro_ns"] * 1e-9, run["t_st_ns"] * 1e-9
    rot_true, h = Rotation.from_quat(run["q_true"]), run["dt_s"]
    for prof in profiles:
        a_hat = prof.axis * np.sign(prof.angle)
        g0, g1 = np.searchsorted(t_gyro, [prof.t_start + 1e-6, prof.t_end + 1e-6])
        w = run["omega_mean"][g0:g1]  # the mean rates of the turn's gyro samples
        tilt = np.arccos(np.clip(w @ a_hat / np.linalg.norm(w, axis=1), -1.0, 1.0))
        # 0.1 s samples of a swing once each way: the largest sampled tilt is within
        # 1 - cos(2 pi 0.1 s / 110 s) = 3e-5 of the peak.
        assert WANDER_RAD * (1.0 - 1e-4) <= tilt.max() <= WANDER_RAD * (1.0 + 1e-9)
        m = wander_direction(prof.axis)
        assert float(m @ a_hat) == pytest.approx(0.0, abs=1e-15)
        # Consistency: the star tracker's attitude is the gyro's mean rates integrated
        # sample by sample (the generator's steps are the gyro samples), to rounding.
        s0, s1 = np.searchsorted(t_st, [prof.t_start - 1e-6, prof.t_end + 1e-6])
        rot = rot_true[s0]
        for k in range(s0, s1 - 1):
            for g in (2 * k, 2 * k + 1):  # gyro samples over (t_st[k], t_st[k + 1]]
                rot = rot * Rotation.from_rotvec(run["omega_mean"][g] * h)
            assert (rot.inv() * rot_true[k + 1]).magnitude() < 1e-12
        # The finite rotation exceeds the body integral by the first-order coning term;
        # the neglected remainder is of order (wander Theta)^2 = 6e-7 rad.
        finite = (rot_true[s0].inv() * rot_true[s1 - 1]).as_rotvec()
        integral = w.sum(axis=0) * h
        expected = coning_first_order(abs(prof.angle), a_hat, m, WANDER_RAD)
        assert np.linalg.norm(expected) > 25.0 * ARCSEC
        np.testing.assert_allclose(finite - integral, expected,
                                   atol=(WANDER_RAD * abs(prof.angle)) ** 2)


# --- the acceptance test -------------------------------------------------------------------
def test_paper_method_is_honest_when_the_turn_axis_wanders(results):
    """Over 30 seeds: at least 95 % of the errors within 3 sigma (99.7 % if sigma is
    honest), none beyond 4.5 sigma, no parameter's mean error / sigma beyond 3.5 of its
    standard error 1 / sqrt(30) (a bias of 0.64 sigma would show)."""
    err, sig = results["summed"]
    z = err / sig
    assert np.all(np.isfinite(z))
    assert np.mean(np.abs(z) <= 3.0) >= 0.95
    assert np.all(np.abs(z) < 4.5)
    bound = 3.5 / math.sqrt(len(SEEDS))
    for name, mean in zip(NAMES, z.mean(axis=0)):
        assert abs(mean) < bound, (name, mean)


def test_finite_rotation_reference_is_biased_by_the_wander(results):
    """Formula (5) as printed, on the same data: the three parameters the wander enters are
    off by the coning term, many standard errors; alpha_2 by more than 3 sigma per seed."""
    err_f, sig_f = results["finite"]
    err_s, _ = results["summed"]
    z_f = err_f / sig_f
    bound = 3.5 / math.sqrt(len(SEEDS))
    for name, col in WANDERED.items():
        assert abs(z_f[:, col].mean()) > bound, name
    assert np.all(np.abs(z_f[:, WANDERED["a2"]]) > 3.0)
    # The difference between the two references is the predicted coning bias: per turn
    # about axis j, channel i sees -e0_i . C (C = coning_first_order), sign-folded and
    # divided by the turned angle.
    profiles, _, _ = build_profiles(PLAN, HOLD0_S)
    num, den = np.zeros((3, 3)), np.zeros(3)
    for prof in profiles:
        j = int(np.argmax(np.abs(prof.axis)))
        a_hat = prof.axis * np.sign(prof.angle)
        c = coning_first_order(abs(prof.angle), a_hat, wander_direction(prof.axis), WANDER_RAD)
        num[:, j] -= np.sign(a_hat[j]) * c
        den[j] += abs(prof.angle)
    rho = num / den  # [channel, turn axis]
    predicted = {"a1": rho[0, 1], "a2": rho[1, 2], "a3": rho[2, 0]}
    for name, col in WANDERED.items():
        diff = err_f[:, col] - err_s[:, col]
        tol = 3.5 * diff.std(ddof=1) / math.sqrt(len(SEEDS)) + 0.02 * abs(predicted[name])
        assert abs(diff.mean() - predicted[name]) < tol, (name, diff.mean(), predicted[name])


# --- noiseless data: exact up to the stated bounds ------------------------------------------
def _quiet_run(wander_rad: float, gap_s: float = 0.0) -> dict:
    """Noiseless sensors; gap_s of star-tracker samples blanked in the middle of each turn."""
    run = synthetic_run(3, QUIET_FOG, QUIET_ST, 10.0, 5.0, PLAN, HOLD0_S,
                        wander_rad=wander_rad)
    if gap_s > 0.0:
        t = run["t_st_ns"] * 1e-9
        for kind, t0, t1, _ in run["segments"]:
            if kind == "slew":
                mid = 0.5 * (t0 + t1)
                run["q_st"][(t > mid - 0.5 * gap_s) & (t < mid + 0.5 * gap_s)] = 0.0
    return run


def _gap_coning(run: dict, gap_s: float) -> float:
    """Largest |coning| of the true motion over a gap of gap_s in the middle of a turn, rad:
    sum u - rotvec(prod exp(u)) of the true 0.1 s body angles u."""
    t = run["t_gyro_ns"] * 1e-9
    out = 0.0
    for kind, t0, t1, _ in run["segments"]:
        if kind == "slew":
            mid = 0.5 * (t0 + t1)
            u = run["omega_mean"][(t > mid - 0.5 * gap_s) & (t <= mid + 0.5 * gap_s)]
            u = u * run["dt_s"]
            rot = Rotation.identity()
            for d in u:
                rot = rot * Rotation.from_rotvec(d)
            out = max(out, float(np.linalg.norm(u.sum(axis=0) - rot.as_rotvec())))
    return out


@pytest.mark.parametrize("gap_s", [0.0, 30.0])
def test_noiseless_wandering_turns_are_calibrated_exactly(gap_s):
    """Noiseless sensors, the datasheet noise assumed: the summed reference leaves errors
    below 1e-3 sigma (the neglected coning inside a gyro sample is ~1e-9 rad). Across a
    30 s star-tracker gap in every turn the reference is bridged by the gyro's coning c over
    the gap (7 arcsec here), which the uncalibrated gyro sees as det(G) G^-T c: off by at
    most 2 |G - I| |c| (|G - I| = 4e-3), i.e. an axis or scale error of that over the 60 deg
    turn. The finite rotation is off by the whole coning term."""
    run = _quiet_run(WANDER_RAD, gap_s)
    cal = calibrate(run)
    err, sig = errors_and_sigmas(cal, run["truth"])
    assert cal.estimate().intervals == len(run["segments"])
    g_minus_i = np.linalg.norm(run["truth"]["measurement_matrix"] - np.eye(3), 2)
    bridge = 2.0 * g_minus_i * _gap_coning(run, gap_s) / math.radians(60.0)
    tol = 1e-3 * sig
    tol[[0, 1, 2, 6, 7, 8, 9, 10, 11]] += bridge  # scale factors and axes (not the bias)
    assert np.all(np.abs(err) < tol)
    err_f, sig_f = errors_and_sigmas(calibrate(run, "finite"), run["truth"])
    assert abs(err_f[WANDERED["a2"]]) > 3.0 * sig_f[WANDERED["a2"]]


def test_finite_rotation_is_exact_without_wander():
    """The finite rotation's bias is the wander's: without it both references agree with
    the truth to 1e-3 sigma on noiseless data."""
    run = _quiet_run(0.0)
    for reference in ("summed", "finite"):
        err, sig = errors_and_sigmas(calibrate(run, reference), run["truth"])
        assert np.all(np.abs(err) < 1e-3 * sig), reference


def test_a_gap_over_a_large_turn_breaks_the_chain():
    """A star-tracker gap over which the gyro turns more than 120 deg: the intervals across
    it are skipped (a rotation vector over it could wrap), the others still used."""
    plan = [((0.0, 0.0, 1.0), 150.0, 2.0, 0.5, 20.0), ((1.0, 0.0, 0.0), 30.0, 1.0, 0.5, 20.0)]
    run = synthetic_run(0, FOG, ST, 10.0, 5.0, plan, 20.0)
    slew = next(s for s in run["segments"] if s[0] == "slew")
    t = run["t_st_ns"] * 1e-9
    run["q_st"][(t > slew[1] + 5.0) & (t < slew[2] - 5.0)] = 0.0
    cal = calibrate(run)
    est = cal.estimate()
    assert est.skipped.get("interval_st_gap") == 1
    assert est.intervals == len(run["segments"]) - 1


def test_equations_covariance_stays_valid_when_the_noise_in_use_grows():
    """The star-tracker noise the calibrator follows (formula (11) on the innovations) can
    rise well above the one its closed intervals were weighted with, e.g. while an
    unmodelled stamp latency inflates the innovations of the first turns. The covariance of
    the equations must stay positive semidefinite: two adjacent holds share a sample whose
    noise cancels in their sum, and that shared term taken at the noise now in use (2.5x)
    made it indefinite (a negative variance, the run's calibrator stopped on it)."""
    from aist_selfdiag.onboard.calibration.estimate import DEFAULT_PRIOR_SIGMA

    run = synthetic_run(4, FOG, ST, 10.0, 5.0, out_and_back_plan(20.0, 1.0, 0.5, 5.0), 210.0)
    segments = [("hold", 0.0, 200.0, np.zeros(3)), ("hold", 200.0, 210.0, np.zeros(3))]
    cal = PaperCalibrator(FOG.nominal_axes, FOG.arw_rad_rt_s, FOG.bias_instability_rad_s,
                          ST.sigma_cross_rad, ST.sigma_about_rad, ST.boresight_body)
    for seg in segments + run["segments"][1:]:
        cal.add_segment(*seg)
    feed(run, cal)
    for k_cross, k_about in ((2.5, 2.5), (4.0, 1.0), (1.0, 4.0)):
        cal.set_noise(None, k_cross * ST.sigma_cross_rad, k_about * ST.sigma_about_rad)
        for i in range(3):
            _, _, cov_z, _, _ = cal._equations(list(cal._records), i,
                                               DEFAULT_PRIOR_SIGMA["bias_rad_s"] ** 2,
                                               DEFAULT_PRIOR_SIGMA["scale_factor_error"] ** 2)
            eig = np.linalg.eigvalsh(cov_z)
            assert eig.min() >= -1e-12 * eig.max(), (k_cross, k_about, i, eig)
        est = cal.estimate()
        assert np.all(np.isfinite(est.sigma_bias_rad_s) & (est.sigma_bias_rad_s > 0))
