"""Noise removal under model error: a closed-loop sweep without ROS.

The truth is SpacecraftDynamics with its own inertia (the design tensor), wheels that apply
(1 + scale error) x the command (and, in one case, friction), an attitude-dependent
disturbance torque, and the gravity gradient. The on-board side is the attitude controller
with the maneuver sequencer flying a 120 deg slew at 1 deg/s (0.02 deg/s^2), a hold, the
return slew and a hold, at 1 Hz, on the gyro (true mean rate + white noise, 10 Hz) and a
star tracker. The rate filter knows an inertia off by the case's error, the command, the
momentum reports (2e-4 N m s noise, 1e-3 N m s quantisation), the gravity gradient
modelled from its own inertia, and its default stated uncertainties; it never sees the
truth.

Requirements checked per case and axis, after SETTLE_S: the denoised rms error (against
the true mean rate) is not above the gyro's own, in every phase (hold, accelerating,
coasting); the ratio rms error / rms reported sigma lies in [0.7, 1.4]; the denoised rms
is at most half the gyro's over the window (the paper scenario's need). With the true ARW
1.2x and 0.8x the datasheet, R follows formula (11) to the true noise.

`python test/test_noise_filter_sweep.py` prints the table of all cases.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.nominal import default_inertia
from aist_selfdiag.common.orbit import body_from_eci
from aist_selfdiag.common.units import DEG, DEG_RT_H
from aist_selfdiag.onboard.control import AttitudeController, ControllerParams, ManeuverSequencer
from aist_selfdiag.onboard.noise import RateKalmanFilter
from aist_selfdiag.plant.dynamics import SpacecraftDynamics, SpacecraftParams
from aist_selfdiag.plant.star_tracker import StarTrackerModel, StarTrackerParams

RATE_HZ = 10.0
DT = 1.0 / RATE_HZ
CONTROL_PERIOD = int(round(RATE_HZ))  # samples per 1 s control period
SIGMA = 0.003 * DEG_RT_H * math.sqrt(RATE_HZ)  # datasheet gyro noise, 1.58e-4 deg/s
J_TRUE = default_inertia()  # the truth's inertia; the filter's is off from it
DIST_UNIT = 1e-5  # N m, the disturbance level "x1"
MOMENTUM_NOISE = 2e-4  # N m s, 1-sigma wheel-speed noise of a report
MOMENTUM_QUANTUM = 1e-3  # N m s
HOLD0_S, DWELL_S, LAST_S = 120.0, 120.0, 100.0
SLEW_DEG, SLEW_RATE, SLEW_ACCEL = 120.0, DEG, 0.02 * DEG
SETTLE_S = 60.0  # filter settling, excluded from the statistics
RATIO_BAND = (0.7, 1.4)


class TruthDynamics(SpacecraftDynamics):
    """The plant plus an unmodelled disturbance torque that depends on time and attitude:
    level x DIST_UNIT x (body-fixed part with a twice-per-orbit term, like a residual dipole
    in the geomagnetic field, + arm x sun direction in the body, like solar pressure)."""

    def __init__(self, params: SpacecraftParams, q0, w0, level: float, rng) -> None:
        super().__init__(params, q0, w0)
        self.level = level
        self.amp = rng.uniform(0.3, 0.6, (3, 2)) * rng.choice([-1.0, 1.0], (3, 2))
        self.phase = rng.uniform(0.0, 2.0 * math.pi, 3)
        arm = rng.uniform(-1.0, 1.0, 3)
        self.arm = 0.8 * arm / np.linalg.norm(arm)
        sun = rng.standard_normal(3)
        self.sun_eci = sun / np.linalg.norm(sun)

    def disturbance(self, t: float, q: np.ndarray) -> np.ndarray:
        """N m, body frame."""
        n = self.orbit.mean_motion
        fixed = self.amp[:, 0] + self.amp[:, 1] * np.sin(2.0 * n * t + self.phase)
        return self.level * DIST_UNIT * (fixed + np.cross(self.arm, body_from_eci(q, self.sun_eci)))

    def step(self, dt: float, wheel_torque_cmd: np.ndarray) -> np.ndarray:
        self._disturbance = self.disturbance(self.t + 0.5 * dt, self.q)  # held over the step
        return super().step(dt, wheel_torque_cmd)


@dataclass(frozen=True)
class Truth:
    """What the world does; all of it unknown to the filter."""

    scale_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    disturbance: float = 0.0  # x DIST_UNIT
    arw_factor: float = 1.0  # true gyro noise / datasheet
    friction_nm: float = 0.0  # Coulomb, N m, reversing as tanh(h / friction_band_nms)
    friction_band_nms: float = 1e-3
    viscous_per_s: float = 0.0  # viscous friction, N m per N m s of momentum
    axis: tuple[float, float, float] = (1.0, 1.0, 1.0)  # slew axis, body
    seed: int = 0


@functools.lru_cache(maxsize=None)
def simulate(truth: Truth) -> dict:
    """Closed-loop run; per 10 Hz sample k (interval (t_k - dt, t_k]): the true mean rate,
    the gyro z, the command and the reported momentum as the node gives them, the body-frame
    orbit direction for the gravity-gradient model, and the reference phase."""
    rng = np.random.default_rng(truth.seed)
    q0 = Rotation.from_rotvec([0.2, -0.3, 0.5]).as_quat()
    dyn = TruthDynamics(SpacecraftParams(inertia=J_TRUE), q0, np.radians([2e-3, -1e-3, 1.5e-3]),
                        truth.disturbance, rng)
    tracker = StarTrackerModel(StarTrackerParams(), np.random.default_rng(truth.seed + 1000))
    controller = AttitudeController(ControllerParams())
    axis = np.asarray(truth.axis) / np.linalg.norm(truth.axis)
    slews = [dict(kind="axis", axis=axis, angle_rad=SLEW_DEG * DEG, rate_rad_s=SLEW_RATE,
                  dwell_s=DWELL_S), dict(kind="return", rate_rad_s=SLEW_RATE, dwell_s=LAST_S)]
    seq = ManeuverSequencer(q0, 0.0, HOLD0_S, slews, SLEW_ACCEL, q0)
    slew_s = SLEW_DEG * DEG / SLEW_RATE + SLEW_RATE / SLEW_ACCEL  # 170 s
    duration = HOLD0_S + DWELL_S + LAST_S + 2.0 * slew_s
    n = int(round(duration / DT))
    out = {k: np.zeros((n, 3)) for k in ("truth", "z", "tau", "h")}
    out["q_end"] = np.zeros((n, 4))
    out["t"], out["phase"] = np.zeros(n), np.zeros(n, dtype="<U5")
    scale = 1.0 + np.asarray(truth.scale_error)
    sigma = SIGMA * truth.arw_factor
    tau, h_report, z = np.zeros(3), np.zeros(3), np.zeros(3)
    for k in range(n):
        t0 = k * DT
        if k % CONTROL_PERIOD == 0:
            h_report = MOMENTUM_QUANTUM * np.round(
                (dyn.h + MOMENTUM_NOISE * rng.standard_normal(3)) / MOMENTUM_QUANTUM)
            q_meas = tracker.measure(dyn.q, dyn.omega)
            q_ref, w_ref, a_ref = seq.reference(t0, horizon_s=1.0)
            if k > 0:
                tau = controller.command(t0, q_meas, z, q_ref, w_ref, a_ref, h_report)
            t_c = t0
        _, w_ref, a_ref = seq.reference(t0 + 0.5 * DT)
        out["phase"][k] = "hold" if not w_ref.any() else ("accel" if a_ref.any() else "coast")
        out["tau"][k] = tau
        out["h"][k] = h_report + tau * (t0 - t_c)  # last report, extrapolated (as the node)
        friction = (truth.friction_nm * np.tanh(dyn.h / truth.friction_band_nms)
                    + truth.viscous_per_s * dyn.h)  # opposing the wheels' spin
        out["truth"][k] = dyn.step(DT, scale * tau - friction)
        z = out["truth"][k] + sigma * rng.standard_normal(3)
        out["z"][k], out["t"][k], out["q_end"][k] = z, dyn.t, dyn.q
    # Orbit direction in the body at mid-interval (the end attitude: 0.05 s at 1 deg/s moves
    # it by 9e-4 rad, well inside what the filter's disturbance statement covers).
    r_eci = np.array([dyn.orbit.unit_position_eci(t - 0.5 * DT) for t in out["t"]])
    out["r_body"] = Rotation.from_quat(out["q_end"]).inv().apply(r_eci)
    out["mean_motion"] = dyn.orbit.mean_motion
    return out


def gravity_gradient(data: dict, inertia: np.ndarray) -> np.ndarray:
    """Modelled gravity gradient 3 n^2 r x (J r) per sample (N, 3), N m, from the filter's J."""
    r = data["r_body"]
    return 3.0 * data["mean_motion"] ** 2 * np.cross(r, r @ inertia.T)


def run_filter(data: dict, inertia: np.ndarray, **stated) -> tuple[np.ndarray, np.ndarray,
                                                                  RateKalmanFilter]:
    """Filter outputs (mean rate, 1-sigma), each (N, 3) rad/s, and the filter at the end."""
    kf = RateKalmanFilter(inertia, np.full(3, SIGMA**2), **stated)
    ext = gravity_gradient(data, inertia)
    rate, sigma = np.zeros_like(data["z"]), np.zeros_like(data["z"])
    for k in range(len(rate)):
        rate[k], sigma[k] = kf.step(data["z"][k], DT, data["tau"][k], data["h"][k], ext[k])
    return rate, sigma, kf


def rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x**2, axis=0))


@dataclass(frozen=True)
class Case:
    name: str
    truth: Truth
    inertia_error: float | tuple[float, ...] = 0.0  # relative (all), or (xx, yy, zz, xy, xz, yz)

    def filter_inertia(self) -> np.ndarray:
        """The filter's inertia, kg m^2: relative moments and absolute products off."""
        e = self.inertia_error
        if isinstance(e, float):
            return J_TRUE * (1.0 + e)
        xx, yy, zz, xy, xz, yz = e
        dj = np.array([[xx * J_TRUE[0, 0], xy, xz], [xy, yy * J_TRUE[1, 1], yz],
                       [xz, yz, zz * J_TRUE[2, 2]]])
        return J_TRUE + dj


SCALE = (0.03, -0.03, 0.02)
TRUTH_X1 = Truth(scale_error=SCALE, disturbance=1.0, seed=1)
TRUTH_X10 = Truth(scale_error=(0.03, 0.03, -0.03), disturbance=10.0, seed=2)
REALISTIC_TENSOR = (0.04, -0.03, 0.02, 3.0, -2.0, 2.0)  # 2-sigma moments, 1-sigma products
CASES = [
    Case("ideal: exact model, no disturbance", Truth(seed=3)),
    Case("J -5 %, dist x1, scale 3 %", TRUTH_X1, -0.05),
    Case("J -2 %, dist x1, scale 3 %", TRUTH_X1, -0.02),
    Case("J 0, dist x1, scale 3 %", TRUTH_X1, 0.0),
    Case("J +2 %, dist x1, scale 3 %", TRUTH_X1, 0.02),
    Case("J +5 %, dist x1, scale 3 %", TRUTH_X1, 0.05),
    Case("J -5 %, dist x10, scale 3 %", TRUTH_X10, -0.05),
    Case("J +5 %, dist x10, scale 3 %", TRUTH_X10, 0.05),
    Case("J tensor, dist x3, scale 2 %, about Z",
         Truth(scale_error=(0.02, -0.02, 0.02), disturbance=3.0, axis=(0.0, 0.0, 1.0), seed=4),
         REALISTIC_TENSOR),
    Case("J tensor, dist x3, friction 1 mN m",
         Truth(scale_error=(-0.02, 0.01, 0.02), disturbance=3.0, friction_nm=1e-3,
               friction_band_nms=2e-3, viscous_per_s=2e-4, seed=5), REALISTIC_TENSOR),
]
ARW_CASES = [
    Case("ARW x1.2, J tensor, dist x3", Truth(scale_error=SCALE, disturbance=3.0,
                                              arw_factor=1.2, seed=6), REALISTIC_TENSOR),
    Case("ARW x0.8, J tensor, dist x3", Truth(scale_error=SCALE, disturbance=3.0,
                                              arw_factor=0.8, seed=7), REALISTIC_TENSOR),
]


@functools.lru_cache(maxsize=None)
def evaluate(case: Case) -> dict:
    """Per-axis statistics of one case after SETTLE_S (rad/s), and per phase."""
    data = simulate(case.truth)
    rate, sigma, kf = run_filter(data, case.filter_inertia())
    after = data["t"] > SETTLE_S
    e_in, e_out = data["z"] - data["truth"], rate - data["truth"]
    phases = {p: after & (data["phase"] == p) for p in ("hold", "accel", "coast")}
    return dict(
        input=rms(e_in[after]), output=rms(e_out[after]),
        ratio=rms(e_out[after]) / rms(sigma[after]),
        phase_input={p: rms(e_in[m]) for p, m in phases.items()},
        phase_output={p: rms(e_out[m]) for p, m in phases.items()},
        residuals=kf.residual_moments.n, r_sigma=np.sqrt(np.diagonal(kf.R)),
        true_sigma=SIGMA * case.truth.arw_factor,
    )


@pytest.mark.parametrize("case", CASES + ARW_CASES, ids=lambda c: c.name)
def test_never_worse_than_the_gyro_and_sigma_honest(case):
    out = evaluate(case)
    assert np.all(out["output"] <= out["input"]), (out["output"], out["input"])
    for phase, e_in in out["phase_input"].items():  # also in each phase on its own
        assert np.all(out["phase_output"][phase] <= e_in), (phase, out["phase_output"][phase])
    lo, hi = RATIO_BAND
    assert np.all((out["ratio"] >= lo) & (out["ratio"] <= hi)), out["ratio"]


@pytest.mark.parametrize("case", CASES + ARW_CASES, ids=lambda c: c.name)
def test_at_most_half_the_gyro_noise_over_slew_and_holds(case):
    """The paper scenario needs the denoised rms at most half the calibrated rms on every
    axis over a window holding a 120 deg, 1 deg/s slew and holds (measured 0.14-0.22)."""
    out = evaluate(case)
    assert np.all(out["output"] <= 0.5 * out["input"]), out["output"] / out["input"]


@pytest.mark.parametrize("case", ARW_CASES, ids=lambda c: c.name)
def test_measurement_noise_follows_formula_11_off_the_datasheet(case):
    """R starts at the datasheet (20 % off the truth here) and ends at the true noise
    within 4 sigma of the estimate's statistics: a variance from n samples has relative
    1-sigma sqrt(2 / n), a standard deviation half of it."""
    out = evaluate(case)
    tolerance = 4.0 * math.sqrt(0.5 / out["residuals"])  # 3.4 % at n = 6,800
    np.testing.assert_allclose(out["r_sigma"], out["true_sigma"], rtol=tolerance)
    assert abs(case.truth.arw_factor - 1.0) > 5 * tolerance  # the datasheet would fail it


def table() -> str:
    """The sweep as text: per case, input rms, output rms (1e-5 deg/s), ratios per axis."""
    rows = [f"{'case':42s} {'input rms':>17s} {'denoised rms':>17s} {'out/in':>16s}"
            f" {'err/sigma':>16s}   (rms 1e-5 deg/s, axes x y z)"]
    for case in CASES + ARW_CASES:
        out = evaluate(case)
        f = lambda v, s=1e5 / DEG: " ".join(f"{x * s:5.2f}" for x in v)  # noqa: E731
        rows.append(f"{case.name:42s} {f(out['input'])} {f(out['output'])}"
                    f" {f(out['output'] / out['input'], 1.0)} {f(out['ratio'], 1.0)}")
    return "\n".join(rows)


if __name__ == "__main__":
    print(table())
