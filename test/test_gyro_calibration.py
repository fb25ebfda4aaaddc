"""Gyro calibration against the star tracker: LSQ filter, paper method, segment detection."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.quaternion import qexp, qlog, qmatrix, qmul
from aist_selfdiag.common.slew import SlewProfile
from aist_selfdiag.common.units import ARCSEC, DEG_H
from aist_selfdiag.onboard.calibration import (
    LsqCalibrator,
    PaperCalibrator,
    SegmentDetector,
    identity_estimate,
    inv3,
    linear_to_physical,
    physical_to_linear,
)
from aist_selfdiag.plant.fog import FogModel, datasheet_defaults, measurement_matrix
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import (
    build_profiles,
    feed,
    feed_blocks,
    interleave,
    out_and_back_plan,
    synthetic_run,
)

FOG = datasheet_defaults()  # errors to find; bias instability on (truth: the constant part)
ST = StarTrackerParams()  # 5 arcsec across, 30 arcsec about the +Z boresight, 5 Hz
PLAN = out_and_back_plan(angle_deg=20.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=5.0)
HOLD0_S = 20.0
NAMES = ["dk1", "dk2", "dk3", "b1", "b2", "b3", "a1", "be1", "a2", "be2", "a3", "be3"]
GROUPS = {"scale factor": slice(0, 3), "bias": slice(3, 6), "misalignment": slice(6, 12)}


def make_lsq(fog=FOG, st=ST, **kw) -> LsqCalibrator:
    return LsqCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                         fog.bias_correlation_time_s, st.sigma_cross_rad, st.sigma_about_rad,
                         st.boresight_body, **kw)


def make_paper(fog=FOG, st=ST) -> PaperCalibrator:
    return PaperCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                           st.sigma_cross_rad, st.sigma_about_rad, st.boresight_body)


def errors_and_sigmas(est, truth) -> tuple[np.ndarray, np.ndarray]:
    """(estimate - truth, 1-sigma), each (12,) in the order of NAMES."""
    err = np.concatenate([est.scale_factor_error - truth["scale_factor_error"],
                          est.bias_rad_s - truth["bias_rad_s"],
                          (est.misalignment_rad - truth["misalignment_rad"]).ravel()])
    sig = np.concatenate([est.sigma_scale_factor_error, est.sigma_bias_rad_s,
                          est.sigma_misalignment_rad.ravel()])
    return err, sig


# --- building blocks -------------------------------------------------------------------------
def test_quaternion_helpers_match_rotation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = Rotation.random(2, random_state=rng)
        qa, qb = a.as_quat(), b.as_quat()
        np.testing.assert_allclose(Rotation.from_quat(qmul(qa, qb)).as_matrix(),
                                   (a * b).as_matrix(), atol=1e-14)
        rv = rng.normal(size=3) * rng.choice([1e-9, 1e-3, 1.0])
        np.testing.assert_allclose(Rotation.from_quat(qexp(*rv)).as_matrix(),
                                   Rotation.from_rotvec(rv).as_matrix(), atol=1e-14)
        np.testing.assert_allclose(qlog(qexp(*rv)), rv, rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(np.array(qmatrix(qa)).reshape(3, 3), a.as_matrix(),
                                   atol=1e-14)
    m = rng.normal(size=(3, 3)) + 3.0 * np.eye(3)
    np.testing.assert_allclose(inv3(m), np.linalg.inv(m), rtol=1e-12)


def test_linear_parameters_map_exactly_to_physical_ones():
    k, mis = FOG.scale_factor_error, 10.0 * FOG.misalignment_rad
    c = physical_to_linear(k, mis)
    k2, mis2, jac = linear_to_physical(c)
    np.testing.assert_allclose(k2, k, atol=1e-15)
    np.testing.assert_allclose(mis2, mis, atol=1e-15)
    h = 1e-7
    for comp in range(3):
        dc = np.zeros((3, 3))
        dc[:, comp] = h
        kp, mp, _ = linear_to_physical(c + dc)
        km, mm, _ = linear_to_physical(c - dc)
        numeric = np.column_stack([kp - km, (mp - mm)]) / (2.0 * h)
        np.testing.assert_allclose(jac[:, :, comp], numeric, atol=1e-7)


def test_synthetic_run_follows_the_project_models():
    plan = out_and_back_plan(90.0, 1.0, 0.02, 20.0, axes=[(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)])
    run = synthetic_run(5, FOG, ST, 10.0, 5.0, plan, hold0_s=20.0)
    assert 550.0 < run["duration_s"] < 700.0
    fog_ss, _ = np.random.SeedSequence(5).spawn(2)
    model = FogModel(FOG, np.random.default_rng(fog_ss))
    loop = np.array([model.sample(w, run["dt_s"]) for w in run["omega_mean"]])
    np.testing.assert_allclose(run["readings"], loop, rtol=0.0, atol=1e-15)
    profiles, _, _ = build_profiles(plan, 20.0)
    t_st = run["t_st_ns"] * 1e-9
    for prof in profiles:
        for t in np.linspace(prof.t_start, prof.t_end, 9):
            m = int(np.argmin(np.abs(t_st - t)))
            q_ref, _, _ = prof.reference(t_st[m])
            if prof.t_start <= t_st[m] < prof.t_end:
                d = Rotation.from_quat(q_ref).inv() * Rotation.from_quat(run["q_true"][m])
                assert d.magnitude() < 1e-12
    assert isinstance(profiles[0], SlewProfile)


# --- the LSQ estimator -----------------------------------------------------------------------
def test_lsq_recovers_noiseless_parameters():
    fog = dataclasses.replace(FOG, arw_rad_rt_s=np.zeros(3), bias_instability_rad_s=np.zeros(3))
    st = dataclasses.replace(ST, sigma_cross_rad=0.0, sigma_about_rad=0.0)
    run = synthetic_run(1, fog, st, 10.0, 5.0, PLAN, HOLD0_S)
    # Noiseless data; the filter is told of a noise 100 times below the datasheet's.
    sharp_fog = dataclasses.replace(FOG, arw_rad_rt_s=FOG.arw_rad_rt_s / 100,
                                    bias_instability_rad_s=FOG.bias_instability_rad_s / 100)
    sharp_st = dataclasses.replace(ST, sigma_cross_rad=ST.sigma_cross_rad / 100,
                                   sigma_about_rad=ST.sigma_about_rad / 100)
    cal = make_lsq(sharp_fog, sharp_st)
    feed(run, cal)
    est, truth = cal.estimate(), run["truth"]
    np.testing.assert_allclose(est.scale_factor_error, truth["scale_factor_error"], atol=1e-6)
    np.testing.assert_allclose(est.misalignment_rad, truth["misalignment_rad"],
                               atol=0.1 * ARCSEC)
    np.testing.assert_allclose(est.bias_rad_s, truth["bias_rad_s"], atol=1e-4 * DEG_H)
    np.testing.assert_allclose(est.measurement_matrix, truth["measurement_matrix"], atol=2e-6)
    assert est.samples == len(run["t_gyro_ns"]) and est.intervals == len(run["t_st_ns"]) - 1


def test_lsq_parameters_are_the_estimates_values():
    """parameters() (the diagnostics' cheap form) gives estimate()'s values exactly."""
    run = synthetic_run(2, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
    cal = make_lsq()
    feed(run, cal)
    k, b, mis = cal.parameters()
    est = cal.estimate()
    assert np.array_equal(k, est.scale_factor_error) and np.array_equal(b, est.bias_rad_s)
    assert np.array_equal(mis, est.misalignment_rad)
    assert np.all(k != 0.0) and mis.shape == (3, 2)


def test_lsq_sigma_is_honest():
    """Over 200 seeds at least 95 % of parameter errors fall within 3σ and the spread
    matches σ within 20 %."""
    errs, sigs = [], []
    for seed in range(200):
        run = synthetic_run(seed, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
        cal = make_lsq()
        feed(run, cal)
        e, s = errors_and_sigmas(cal.estimate(), run["truth"])
        errs.append(e)
        sigs.append(s)
    errs, sigs = np.array(errs), np.array(sigs)
    within = np.abs(errs) <= 3.0 * sigs
    assert within.mean() >= 0.95
    for group, cols in GROUPS.items():
        assert within[:, cols].mean() >= 0.95, group
    ratio = errs.std(axis=0) / np.sqrt(np.mean(sigs**2, axis=0))
    for name, r in zip(NAMES, ratio):
        assert 0.8 <= r <= 1.2, (name, r)


# A wander that dominates: 0.1 deg/h Gauss-Markov over 100 s against a quiet gyro.
WANDER_FOG = dataclasses.replace(FOG, arw_rad_rt_s=FOG.arw_rad_rt_s / 30,
                                 bias_instability_rad_s=np.full(3, 0.1 * DEG_H),
                                 bias_correlation_time_s=100.0)
WANDER_ST = dataclasses.replace(ST, sigma_about_rad=ST.sigma_cross_rad)  # 5 arcsec on all axes
WANDER_PLAN = out_and_back_plan(angle_deg=20.0, rate_deg_s=1.0, accel_deg_s2=0.5,
                                dwell_s=60.0)


def test_constant_bias_sigma_reaches_the_wanders_limit():
    """The bias is a constant plus a Gauss-Markov wander (sigma_bi, tau_b); even a perfect
    record of b(t) over T s fixes the constant only to the variance 2 sigma_bi^2 tau_b /
    (T + 2 tau_b) (the Fisher information of an Ornstein-Uhlenbeck mean: T / (2 sigma^2 tau)
    from the path, 1 / sigma^2 from the stationary start). With a quiet gyro the filter's
    sigma of the constant comes within 10 % above that limit, and never below it."""
    run = synthetic_run(0, WANDER_FOG, WANDER_ST, 5.0, 2.0, WANDER_PLAN, 60.0)
    cal = make_lsq(WANDER_FOG, WANDER_ST)
    feed_blocks(run, cal)
    T = (run["t_gyro_ns"][-1] - run["t_gyro_ns"][0]) * 1e-9
    sig, tau = 0.1 * DEG_H, 100.0
    limit = sig * math.sqrt(2.0 * tau / (T + 2.0 * tau))
    s = cal.estimate().sigma_bias_rad_s
    assert np.all(s >= 0.99 * limit) and np.all(s <= 1.10 * limit), (s / limit, T)


def test_constant_bias_sigma_is_honest_under_a_dominant_wander():
    """Over 60 seeds the constant bias's error spread matches its sigma: the ratio of the
    spread to the rms sigma within 1 +- 0.35 (3.8 times its standard error, 1/sqrt(2 n),
    for n = 60), at least 95 % of the errors within 3 sigma."""
    errs, sigs = [], []
    for seed in range(60):
        run = synthetic_run(500 + seed, WANDER_FOG, WANDER_ST, 5.0, 2.0, WANDER_PLAN, 60.0)
        cal = make_lsq(WANDER_FOG, WANDER_ST)
        feed_blocks(run, cal)
        est = cal.estimate()
        errs.append(est.bias_rad_s - run["truth"]["bias_rad_s"])
        sigs.append(est.sigma_bias_rad_s)
    errs, sigs = np.array(errs), np.array(sigs)
    ratio = errs.std(axis=0) / np.sqrt(np.mean(sigs**2, axis=0))
    assert np.all(np.abs(ratio - 1.0) <= 0.35), ratio
    assert np.mean(np.abs(errs) <= 3.0 * sigs) >= 0.95


def test_lsq_handles_star_tracker_samples_between_gyro_samples():
    run = synthetic_run(3, FOG, ST, 10.0, 3.0, PLAN, HOLD0_S)  # 3 Hz: off the 0.1 s grid
    cal = make_lsq()
    feed(run, cal)
    err, sig = errors_and_sigmas(cal.estimate(), run["truth"])
    assert np.all(np.abs(err) <= 4.0 * sig)
    assert cal.updates == len(run["t_st_ns"]) - 1


# --- the paper's method ----------------------------------------------------------------------
def test_paper_method_errors_within_its_sigma():
    zs = []
    for seed in range(40):
        run = synthetic_run(seed, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
        cal = make_paper()
        for seg in run["segments"]:
            cal.add_segment(*seg)
        feed(run, cal)
        est = cal.estimate()
        assert est.method == "paper" and est.intervals == len(run["segments"])
        err, sig = errors_and_sigmas(est, run["truth"])
        zs.append(err / sig)
    zs = np.abs(np.array(zs))
    assert np.all(zs < 4.5)
    assert np.mean(zs <= 3.0) >= 0.95


def test_paper_method_with_detected_segments():
    plan = out_and_back_plan(30.0, 1.0, 0.1, 40.0)
    run = synthetic_run(2, FOG, ST, 10.0, 5.0, plan, hold0_s=40.0)
    cal = make_paper()
    det = SegmentDetector(on_open=cal.open_segment, on_segment=cal.add_segment)
    feed(run, det, cal)
    det.finish()
    est = cal.estimate()
    assert est.intervals == len(det.segments) == 13  # 6 slews, 7 holds
    err, sig = errors_and_sigmas(est, run["truth"])
    assert np.all(np.abs(err) <= 4.0 * sig)


def test_paper_method_reports_unobserved_parameters_as_nan():
    plan = out_and_back_plan(20.0, 1.0, 0.5, 5.0, axes=[(1.0, 0.0, 0.0)])  # X turns only
    run = synthetic_run(0, FOG, ST, 10.0, 5.0, plan, HOLD0_S)
    cal = make_paper()
    for seg in run["segments"]:
        cal.add_segment(*seg)
    feed(run, cal)
    est = cal.estimate()
    assert np.isfinite(est.sigma_scale_factor_error[0])
    assert np.isnan(est.sigma_scale_factor_error[1:]).all()
    assert np.isnan(est.sigma_misalignment_rad[0]).all()  # FOG 1: alpha (Y), beta (Z)
    assert np.isnan(est.sigma_misalignment_rad[1, 0])  # FOG 2 alpha: along Z
    assert np.isfinite(est.sigma_misalignment_rad[1, 1])  # FOG 2 beta: along X
    assert np.isfinite(est.sigma_misalignment_rad[2, 0])  # FOG 3 alpha: along X
    err, sig = errors_and_sigmas(est, run["truth"])
    ok = np.isfinite(sig)
    assert np.all(np.abs(err[ok]) <= 4.0 * sig[ok])
    assert est.to_dict()["sigma"]["scale_factor_error"][1] is None


@pytest.mark.parametrize("method", ["lsq", "paper"])
def test_rotated_nominal_mounting(method):
    nominal = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix().T  # rows: rotated FOG axes
    fog = dataclasses.replace(FOG, nominal_axes=nominal)
    plan = out_and_back_plan(20.0, 1.0, 0.5, 5.0, axes=nominal)  # turns about the FOG axes
    run = synthetic_run(8, fog, ST, 10.0, 5.0, plan, HOLD0_S)
    cal = make_lsq(fog) if method == "lsq" else make_paper(fog)
    if method == "paper":
        for seg in run["segments"]:
            cal.add_segment(*seg)
    feed(run, cal)
    est = cal.estimate()
    err, sig = errors_and_sigmas(est, run["truth"])
    assert np.all(np.abs(err) <= 4.0 * sig)
    np.testing.assert_allclose(est.axes_body, run["truth"]["axes_body"], atol=5.0 * sig.max())


# --- estimates and their use -----------------------------------------------------------------
def test_identity_estimate_and_correct_round_trip():
    ident = identity_estimate(np.eye(3))
    w = np.array([[0.01, -0.02, 0.005], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(ident.correct(w), w)
    np.testing.assert_array_equal(ident.measurement_matrix, np.eye(3))
    run = synthetic_run(4, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
    cal = make_lsq()
    feed(run, cal)
    est = cal.estimate()
    readings = w @ est.measurement_matrix.T + est.bias_now_rad_s  # the bias with its wander
    np.testing.assert_allclose(est.correct(readings), w, atol=1e-17)
    np.testing.assert_allclose(est.correct(readings[0]), w[0], atol=1e-17)


def hand_matrix(k: np.ndarray, mis: np.ndarray) -> np.ndarray:
    """diag(1 + k) E for the identity mounting, written out from the geometric definition:
    FOG 1 tilts from X towards Y (alpha) and Z (beta), FOG 2 from Y towards Z and X, FOG 3
    from Z towards X and Y."""
    (a1, b1), (a2, b2), (a3, b3) = mis
    c, s = math.cos, math.sin
    e = np.array([[c(b1) * c(a1), c(b1) * s(a1), s(b1)],
                  [s(b2), c(b2) * c(a2), c(b2) * s(a2)],
                  [c(b3) * s(a3), s(b3), c(b3) * c(a3)]])
    return (1.0 + np.asarray(k))[:, None] * e


def test_truth_matrix_predicts_the_noiseless_readings():
    """The generator's truth and the FOG model's matrix against the hand-written geometry:
    noiseless readings are G w + b for random rates w."""
    quiet = dataclasses.replace(FOG, arw_rad_rt_s=np.zeros(3), bias_instability_rad_s=np.zeros(3))
    expected = hand_matrix(quiet.scale_factor_error, quiet.misalignment_rad)
    np.testing.assert_allclose(measurement_matrix(quiet), expected, rtol=0.0, atol=1e-15)
    run = synthetic_run(4, quiet, ST, 10.0, 5.0, PLAN, HOLD0_S)
    np.testing.assert_allclose(run["truth"]["measurement_matrix"], expected, atol=1e-15)
    rng = np.random.default_rng(21)
    model = FogModel(quiet, np.random.default_rng(22))
    for w in rng.normal(scale=0.02, size=(20, 3)):
        np.testing.assert_allclose(model.sample(w, 0.1), expected @ w + quiet.bias_rad_s,
                                   rtol=0.0, atol=1e-17)


def test_scale_factor_k_is_the_reference_over_the_measured_rate():
    """Formula (4) on noiseless turns of axis-aligned FOGs without bias: K_i equals the
    reference rate (the generator's true mean rate) over the FOG's reading, summed over
    each turn about axis i; the estimate is exact up to its 1e-3 sigma noiseless error."""
    quiet = dataclasses.replace(FOG, misalignment_rad=np.zeros((3, 2)), bias_rad_s=np.zeros(3),
                                arw_rad_rt_s=np.zeros(3), bias_instability_rad_s=np.zeros(3))
    st = dataclasses.replace(ST, sigma_cross_rad=0.0, sigma_about_rad=0.0)
    run = synthetic_run(5, quiet, st, 10.0, 5.0, PLAN, HOLD0_S)
    ratio = np.zeros(3)
    for i in range(3):
        turning = np.abs(run["omega_mean"][:, i]) > 0.0
        ratio[i] = (np.abs(run["omega_mean"][turning, i]).sum()
                    / np.abs(run["readings"][turning, i]).sum())
    assert np.all(np.abs(ratio - 1.0) > 5e-4)  # the scale-factor errors show
    cal = make_paper()
    for seg in run["segments"]:
        cal.add_segment(*seg)
    feed(run, cal)
    est = cal.estimate()
    np.testing.assert_allclose(est.scale_factor_k, ratio,
                               atol=1e-3 * float(est.sigma_scale_factor_error.min()))


def test_to_dict_has_the_cal_shape():
    d = identity_estimate(np.eye(3)).to_dict(source="run.mcap")
    for key in ("method", "source", "samples", "intervals", "scale_factor_error",
                "scale_factor_K", "bias_rad_s", "misalignment_rad", "axes_body",
                "measurement_matrix", "sigma"):
        assert key in d
    assert d["source"] == "run.mcap"
    assert np.shape(d["misalignment_rad"]) == (3, 2) and np.shape(d["axes_body"]) == (3, 3)
    assert set(d["sigma"]) == {"scale_factor_error", "bias_rad_s", "misalignment_rad",
                               "bias_now_rad_s"}
    assert d["sigma"]["bias_rad_s"] == [None, None, None]


# --- interval detection ----------------------------------------------------------------------
def test_segment_detector_finds_the_slews():
    plan = out_and_back_plan(30.0, 1.0, 0.1, 40.0)
    run = synthetic_run(1, FOG, ST, 10.0, 5.0, plan, hold0_s=40.0)
    got = []
    det = SegmentDetector(on_segment=lambda *seg: got.append(seg))
    feed(run, det)
    det.finish()
    assert got == det.segments
    slews = [s for s in det.segments if s[0] == "slew"]
    truth = [s for s in run["segments"] if s[0] == "slew"]
    assert len(slews) == len(truth) == 6
    for (_, t0, t1, axis), (_, r0, r1, r_axis) in zip(slews, truth):
        assert abs(t0 - r0) < 3.0 and abs(t1 - r1) < 3.0
        assert float(axis @ r_axis) > math.cos(math.radians(1.0))
    assert sum(s[0] == "hold" for s in det.segments) == 7


def test_segment_detector_splits_at_star_tracker_gaps():
    plan = [((0.0, 0.0, 1.0), 30.0, 1.0, 0.1, 100.0)]
    run = synthetic_run(1, FOG, ST, 10.0, 5.0, plan, hold0_s=10.0)
    t_st = run["t_st_ns"] * 1e-9
    gap = (t_st > 90.0) & (t_st < 95.0)  # inside the 100 s hold after the slew
    run["q_st"][gap] = 0.0
    det = SegmentDetector()
    feed(run, det)
    det.finish()
    holds = [s for s in det.segments if s[0] == "hold"]
    assert len(holds) == 2
    assert holds[0][2] <= 90.0 and holds[1][1] >= 95.0


# --- bad samples -----------------------------------------------------------------------------
@pytest.mark.parametrize("factory", [make_lsq, make_paper])
def test_invalid_star_tracker_samples_are_skipped_and_counted(factory):
    run = synthetic_run(0, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
    q = run["q_st"]
    q[10] = 0.0  # no solution
    q[11] *= 1.0005  # within tolerance: normalised and used
    q[12] *= 1.01  # off unit: skipped
    q[13] = np.nan
    cal = factory()
    if isinstance(cal, PaperCalibrator):
        for seg in run["segments"]:
            cal.add_segment(*seg)
    feed(run, cal)
    est = cal.estimate()
    assert est.skipped["st_invalid"] == 1
    assert est.skipped["st_bad_norm"] == 1
    assert est.skipped["st_bad_value"] == 1
    err, sig = errors_and_sigmas(est, run["truth"])
    assert np.all(np.abs(err) <= 4.5 * sig)
    if isinstance(cal, LsqCalibrator):
        assert cal.updates == len(run["t_st_ns"]) - 1 - 3


def test_samples_are_counted_in_time_order():
    run = synthetic_run(0, FOG, ST, 10.0, 5.0, PLAN, HOLD0_S)
    items = list(interleave(run))
    assert items[0][0] == "st" and items[0][1] == 0
    first_tie = next(i for i, it in enumerate(items) if it[0] == "st" and it[1] > 0)
    assert items[first_tie - 1][0] == "gyro" and items[first_tie - 1][1] == items[first_tie][1]
