"""Kinematic test data: FOG readings and star-tracker attitudes along eigenaxis turns.

No dynamics: the body rests, then follows a plan of rate- and acceleration-limited
eigenaxis turns (common.slew.SlewProfile) separated by dwells, so the true attitude and
mean rates are known in closed form. Optionally the turn axis wanders in the body frame, as
it does in closed loop: during a turn of angle Theta the body rate is
    w(t) = |w_slew(t)| (cos(d s) a + sin(d s) m),  s = sin(2 pi |theta(t)| / Theta),
a the signed turn axis, m = wander_direction(axis) (perpendicular to it) and d =
wander_rad: the rate direction swings by up to d towards m and back, once each way, and its
body-frame integral is int (cos(d s) a + sin(d s) m) dtheta (Gauss-Legendre in theta,
exact to rounding). The attitude is then integrated from the rate, q <- q (x) exp(dPhi)
with dPhi the exact body integral over steps of at most 0.1 s; the coning left out within
a step, h^3 / 12 |w x w'|, is 2e-12 rad per step for 150 arcsec at 1 deg/s over 60 deg,
2e-9 rad over the turn. To first order in d and to leading order in Theta the finite
rotation of such a turn exceeds its body integral by -(d Theta^2 / (2 pi)) (a x m), the
Bortz coning term (26 arcsec for 150 arcsec over 60 deg). Readings follow the project's FOG
error model (plant.fog.FogModel, same random stream, vectorised) and star-tracker samples
its noise model (q_true (x) exp(eps), eps in the body frame); invalid samples are all-zero
quaternions.
Times are integer nanoseconds from t = 0; rates rad/s; quaternions (x, y, z, w), body in ECI.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.geometry import boresight_frame, sensitive_axes
from aist_selfdiag.common.quaternion import qexp, qmul
from aist_selfdiag.common.slew import SlewProfile
from aist_selfdiag.plant.fog import FogModel, FogParams
from aist_selfdiag.plant.star_tracker import StarTrackerParams

# One turn of a plan: (axis (3,) body, angle deg, cruise rate deg/s, accel deg/s^2, dwell s).
PlanItem = tuple[Sequence[float], float, float, float, float]


def out_and_back_plan(
    angle_deg: float = 20.0,
    rate_deg_s: float = 1.0,
    accel_deg_s2: float = 0.5,
    dwell_s: float = 5.0,
    axes: Sequence[Sequence[float]] = (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2]),
) -> list[PlanItem]:
    """Turns out by angle_deg and back about each axis in turn, each followed by a dwell."""
    plan: list[PlanItem] = []
    for axis in axes:
        for sign in (1.0, -1.0):
            plan.append((tuple(axis), sign * angle_deg, rate_deg_s, accel_deg_s2, dwell_s))
    return plan


def build_profiles(
    plan: Sequence[PlanItem], hold0_s: float, q0: np.ndarray | None = None
) -> tuple[list[SlewProfile], list[tuple[str, float, float, np.ndarray]], float]:
    """Slew profiles, the segment list (kind, t0 s, t1 s, axis) and the plan's end time (s)."""
    q = np.array([0.0, 0.0, 0.0, 1.0]) if q0 is None else np.asarray(q0, dtype=float)
    t = float(hold0_s)
    profiles: list[SlewProfile] = []
    segments: list[tuple[str, float, float, np.ndarray]] = [("hold", 0.0, t, np.zeros(3))]
    for axis, angle_deg, rate_deg_s, accel_deg_s2, dwell_s in plan:
        prof = SlewProfile(
            q, np.asarray(axis, dtype=float), math.radians(angle_deg),
            math.radians(rate_deg_s), math.radians(accel_deg_s2), t,
        )
        profiles.append(prof)
        segments.append(("slew", prof.t_start, prof.t_end, prof.axis * np.sign(prof.angle)))
        segments.append(("hold", prof.t_end, prof.t_end + float(dwell_s), np.zeros(3)))
        q, t = prof.q_end, prof.t_end + float(dwell_s)
    return profiles, segments, t


def profile_angle_rate(prof: SlewProfile, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed turn angle (rad) and rate (rad/s) of a trapezoidal slew at times t (s), vectorised.

    Zero before the slew, the full angle after it (the same profile as SlewProfile).
    """
    mag, rate, accel = abs(prof.angle), prof.rate, prof.accel
    if mag == 0.0:
        return np.zeros_like(t), np.zeros_like(t)
    if mag >= rate * rate / accel:
        t_acc, peak = rate / accel, rate
    else:
        t_acc = math.sqrt(mag / accel)
        peak = accel * t_acc
    tau = np.clip(t - prof.t_start, 0.0, prof.duration)
    rem = prof.duration - tau
    t_cr_end = prof.duration - t_acc
    theta = np.where(
        tau < t_acc, 0.5 * accel * tau * tau,
        np.where(tau < t_cr_end, 0.5 * peak * t_acc + peak * (tau - t_acc),
                 mag - 0.5 * accel * rem * rem),
    )
    w = np.where(tau < t_acc, accel * tau, np.where(tau < t_cr_end, peak, accel * rem))
    inside = (t >= prof.t_start) & (t < prof.t_end)
    sign = 1.0 if prof.angle >= 0.0 else -1.0
    return sign * theta, sign * np.where(inside, w, 0.0)


_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)  # nodes and weights on [-1, 1]
_WANDER_STEP_S = 0.1  # longest attitude integration step of a wandering turn


def wander_direction(axis_body: np.ndarray) -> np.ndarray:
    """Unit body vector m perpendicular to the turn axis towards which a wandering axis swings.

    m = the body axis after the one most aligned with the turn axis (X -> Y -> Z -> X), its
    component along the turn axis removed: a turn about X wanders towards Y, about Y towards
    Z, about Z towards X.
    """
    a = np.asarray(axis_body, dtype=float)
    a = a / np.linalg.norm(a)
    b = np.eye(3)[(int(np.argmax(np.abs(a))) + 1) % 3]
    m = b - (b @ a) * a
    return m / np.linalg.norm(m)


def _wander_angle(prof: SlewProfile, mag: np.ndarray, wander_rad: float) -> np.ndarray:
    """Body angle vector (N, 3) after turning by mag (N,) rad of a wandering turn (module doc)."""
    big = abs(prof.angle)
    a_hat = prof.axis * (1.0 if prof.angle >= 0.0 else -1.0)
    m = wander_direction(prof.axis)
    x = mag[:, None] * (0.5 * (1.0 + _GL_X))  # (N, 24) nodes on [0, mag]
    s = np.sin(2.0 * math.pi * x / big)
    along = 0.5 * mag * (np.cos(wander_rad * s) @ _GL_W)
    across = 0.5 * mag * (np.sin(wander_rad * s) @ _GL_W)
    return along[:, None] * a_hat + across[:, None] * m


def _wander_rotations(prof: SlewProfile, t: np.ndarray, wander_rad: float) -> Rotation:
    """Body rotation accumulated during a wandering turn up to times t (s), integrated."""
    n_steps = max(1, math.ceil(prof.duration / _WANDER_STEP_S))
    inside = t[(t > prof.t_start) & (t < prof.t_end)]
    grid = np.union1d(np.linspace(prof.t_start, prof.t_end, n_steps + 1), inside)
    theta, _ = profile_angle_rate(prof, grid)
    angle = _wander_angle(prof, np.abs(theta), wander_rad)
    q = [0.0, 0.0, 0.0, 1.0]
    quats = [q]
    for d in np.diff(angle, axis=0).tolist():
        q = qmul(q, qexp(d[0], d[1], d[2]))
        quats.append(q)
    idx = np.searchsorted(grid, np.clip(t, prof.t_start, prof.t_end))
    return Rotation.from_quat(np.array(quats)[idx])


def _kinematics(
    profiles: list[SlewProfile], q0: np.ndarray, t: np.ndarray, wander_rad: float = 0.0
) -> tuple[Rotation, np.ndarray, np.ndarray]:
    """(attitude at t, instantaneous body rate (N, 3), cumulative body angle vector (N, 3))."""
    rot = Rotation.from_quat(np.tile(q0, (len(t), 1)))
    rate = np.zeros((len(t), 3))
    angle = np.zeros((len(t), 3))
    for prof in profiles:
        theta, w = profile_angle_rate(prof, t)
        if wander_rad == 0.0 or prof.angle == 0.0:
            rot = rot * Rotation.from_rotvec(theta[:, None] * prof.axis)
            rate += w[:, None] * prof.axis
            angle += theta[:, None] * prof.axis
            continue
        rot = rot * _wander_rotations(prof, t, wander_rad)
        mag = np.abs(theta)
        s = np.sin(2.0 * math.pi * mag / abs(prof.angle))
        a_hat = prof.axis * (1.0 if prof.angle >= 0.0 else -1.0)
        m = wander_direction(prof.axis)
        rate += np.abs(w)[:, None] * (np.cos(wander_rad * s)[:, None] * a_hat
                                      + np.sin(wander_rad * s)[:, None] * m)
        angle += _wander_angle(prof, mag, wander_rad)
    return rot, rate, angle


def fog_readings(
    fog: FogParams, rng: np.random.Generator, omega_mean: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Readings (N, 3) rad/s and total bias (N, 3), drawn as N calls of FogModel.sample would."""
    model = FogModel(fog, rng)  # draws the stationary start of the Gauss-Markov bias
    n = len(omega_mean)
    z = rng.standard_normal((n, 6))
    const = np.asarray(fog.bias_rad_s, dtype=float)
    gm0 = model.bias_now - const
    sigma = np.asarray(fog.bias_instability_rad_s, dtype=float) * np.ones(3)
    tau = float(fog.bias_correlation_time_s)
    if tau > 0.0 and bool(np.any(sigma > 0.0)):
        phi = math.exp(-dt / tau)
        drive = sigma * math.sqrt(1.0 - phi * phi) * z[:, :3]
        gm = lfilter([1.0], [1.0, -phi], drive, axis=0, zi=(phi * gm0)[None, :])[0]
    else:
        gm = np.zeros((n, 3))
    arw = np.asarray(fog.arw_rad_rt_s, dtype=float) * np.ones(3)
    noise = arw * z[:, 3:] / math.sqrt(dt)
    bias = const + gm
    asym = np.asarray(fog.asymmetric_scale_factor, dtype=float) * np.ones(3)
    along = omega_mean @ sensitive_axes(fog.nominal_axes, fog.misalignment_rad).T
    return omega_mean @ model.matrix.T + asym * np.abs(along) + bias + noise, bias


def synthetic_run(
    seed: int,
    fog: FogParams,
    st: StarTrackerParams,
    gyro_hz: float = 10.0,
    st_hz: float = 5.0,
    plan: Sequence[PlanItem] = (),
    hold0_s: float = 30.0,
    q0: np.ndarray | None = None,
    wander_rad: float = 0.0,
) -> dict:
    """Readings and star-tracker samples for a rest of hold0_s then the plan's turns.

    wander_rad > 0: the axis of every turn wanders by up to this angle in the body frame
    (module doc); the segments keep the nominal turn axes.

    Gyro sample k (k = 1..N) at t_k = k / gyro_hz is the mean over (t_{k-1}, t_k]; star
    tracker samples at m / st_hz (m = 0..M-1), invalid (all zeros) above st.max_rate_rad_s.
    Keys: t_gyro_ns, dt_s, readings, omega_mean, bias_true, t_st_ns, q_st, q_true, st_valid,
    segments [(kind, t0 s, t1 s, axis)], truth {scale_factor_error, bias_rad_s,
    misalignment_rad, axes_body, measurement_matrix}, duration_s.
    """
    q0 = np.array([0.0, 0.0, 0.0, 1.0]) if q0 is None else np.asarray(q0, dtype=float)
    profiles, segments, t_end = build_profiles(plan, hold0_s, q0)
    fog_ss, st_ss = np.random.SeedSequence(seed).spawn(2)
    dt_ns = round(1e9 / gyro_hz)
    st_ns = round(1e9 / st_hz)
    n = int(t_end * 1e9 // dt_ns)
    t_gyro_ns = np.arange(1, n + 1, dtype=np.int64) * dt_ns
    dt = dt_ns * 1e-9
    t_edges = np.arange(0, n + 1, dtype=np.int64) * dt_ns * 1e-9
    _, _, angle = _kinematics(profiles, q0, t_edges, wander_rad)
    omega_mean = np.diff(angle, axis=0) / dt
    readings, bias = fog_readings(fog, np.random.default_rng(fog_ss), omega_mean, dt)

    m = int(t_end * 1e9 // st_ns) + 1
    t_st_ns = np.arange(m, dtype=np.int64) * st_ns
    # Each sample shows the attitude at its exposure's mid-time, st.latency_s before its
    # stamp, with a noise that grows with the body rate (plant.star_tracker).
    t_exp = np.maximum(t_st_ns * 1e-9 - st.latency_s, 0.0)
    rot_true, rate, _ = _kinematics(profiles, q0, t_exp, wander_rad)
    sig = np.array([st.sigma_cross_rad, st.sigma_cross_rad, st.sigma_about_rad])
    noise_map = boresight_frame(st.boresight_body).T * sig
    z = np.random.default_rng(st_ss).standard_normal((m, 3))
    speed = np.linalg.norm(rate, axis=1)
    grow = (np.sqrt(1.0 + (speed / st.noise_rate_scale_rad_s) ** 2)
            if st.noise_rate_scale_rad_s > 0.0 else np.ones(m))
    q_st = (rot_true * Rotation.from_rotvec((z @ noise_map.T) * grow[:, None])
            ).as_quat(canonical=True)
    valid = np.linalg.norm(rate, axis=1) <= st.max_rate_rad_s
    q_st[~valid] = 0.0

    e = sensitive_axes(fog.nominal_axes, fog.misalignment_rad)
    k = np.asarray(fog.scale_factor_error, dtype=float)
    truth = {
        "scale_factor_error": k.copy(),
        "bias_rad_s": np.asarray(fog.bias_rad_s, dtype=float).copy(),
        "misalignment_rad": np.asarray(fog.misalignment_rad, dtype=float).reshape(3, 2).copy(),
        "axes_body": e,
        "measurement_matrix": (1.0 + k)[:, None] * e,
        "asymmetric_scale_factor": np.asarray(fog.asymmetric_scale_factor, float) * np.ones(3),
        "time_offset_s": float(st.latency_s),
    }
    return {
        "t_gyro_ns": t_gyro_ns, "dt_s": dt, "readings": readings, "omega_mean": omega_mean,
        "bias_true": bias, "t_st_ns": t_st_ns, "q_st": q_st, "q_true": rot_true.as_quat(),
        "st_valid": valid, "segments": segments, "truth": truth, "duration_s": t_end,
    }


def interleave(run: dict) -> Iterator[tuple]:
    """The run's samples in time order, a gyro sample before a star-tracker one on a tie.

    Yields ('gyro', t_ns, reading (3,), dt_s) and ('st', t_ns, q (4,)).
    """
    tg, ts = run["t_gyro_ns"], run["t_st_ns"]
    keys = np.concatenate([tg * 2, ts * 2 + 1])
    order = np.argsort(keys, kind="stable")
    readings, q_st, dt = run["readings"], run["q_st"], run["dt_s"]
    ng = len(tg)
    for j in order.tolist():
        if j < ng:
            yield "gyro", int(tg[j]), readings[j], dt
        else:
            yield "st", int(ts[j - ng]), q_st[j - ng]


def feed_blocks(run: dict, consumer) -> None:
    """Passes the run's gyro samples in blocks between star-tracker samples (add_gyros),
    each valid star-tracker sample after the gyro samples up to its stamp."""
    tg, y, dt = run["t_gyro_ns"], run["readings"], run["dt_s"]
    j = 0
    for t_st, q, ok in zip(run["t_st_ns"], run["q_st"], run["st_valid"]):
        k = int(np.searchsorted(tg, t_st, side="right"))
        if k > j:
            consumer.add_gyros(tg[j:k], y[j:k], dt)
            j = k
        if ok:
            consumer.add_star_tracker(int(t_st), q)
    if j < len(tg):
        consumer.add_gyros(tg[j:], y[j:], dt)


def feed(run: dict, *consumers) -> None:
    """Passes the run's samples in time order to each consumer (add_gyro, add_star_tracker)."""
    for item in interleave(run):
        if item[0] == "gyro":
            for c in consumers:
                c.add_gyro(item[1], item[2], item[3])
        else:
            for c in consumers:
                c.add_star_tracker(item[1], item[2])
