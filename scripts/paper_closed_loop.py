#!/usr/bin/env python3
"""The paper's calibration in closed loop, without ROS: errors against sigma over seeds.

The quick scenario's turns (60 deg about X, Y and Z out and back at 1 deg/s, 0.02 deg/s^2,
then three calibration turns about Z) flown by the attitude controller on the
uncalibrated FOG readings mapped through the nominal axes, as the attitude_controller node
does (last valid star-tracker attitude propagated with the gyro mean rates, wheel momentum
from the integrated command). The plant is SpacecraftDynamics with gravity gradient, the
FOG model with its datasheet errors and the star-tracker model at 10 Hz / 5 Hz. The
PaperCalibrator gets the maneuver sequencer's segments up to the end of the calibrate
phase; the script prints every estimate's error / sigma per seed and the fraction within
3 sigma, for the summed reference and for the finite rotation of formula (5) as printed.
A benchmark-style check, not a unit test: about 5 s per seed.

    .venv/bin/python scripts/paper_closed_loop.py --seeds 10
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.common.units import ARCSEC, DEG, DEG_H  # noqa: E402
from aist_selfdiag.onboard.calibration import PaperCalibrator  # noqa: E402
from aist_selfdiag.onboard.control import (  # noqa: E402
    AttitudeController,
    ControllerParams,
    ManeuverSequencer,
)
from aist_selfdiag.plant.dynamics import SpacecraftDynamics, SpacecraftParams  # noqa: E402
from aist_selfdiag.plant.fog import (  # noqa: E402
    FogModel,
    FogParams,
    datasheet_defaults,
    measurement_matrix,
)
from aist_selfdiag.plant.star_tracker import StarTrackerModel, StarTrackerParams  # noqa: E402
from aist_selfdiag.plant.synthetic import feed  # noqa: E402
from aist_selfdiag.runtime.scenario import load_scenario, resolve_axis  # noqa: E402

NAMES = ["dk1", "dk2", "dk3", "b1", "b2", "b3", "a1", "be1", "a2", "be2", "a3", "be3"]
STEP_NS, ST_NS, CONTROL_NS = 100_000_000, 200_000_000, 1_000_000_000


def _plans(scenario: str, t_stop_s: float) -> list[tuple[object, float, float, list[dict]]]:
    """(phase, t_start, t_end, slews) of the phases starting before t_stop_s; 'worst' is Z."""
    out = []
    for ph in load_scenario(scenario).phases:
        if ph.start_s >= t_stop_s:
            break
        slews = [dict(kind=s.kind, axis=np.array(resolve_axis(s, None, ph.fallback_axis)),
                      angle_rad=s.angle_deg * DEG, rate_rad_s=s.rate_deg_s * DEG,
                      dwell_s=s.dwell_s) for s in ph.slews]
        out.append((ph, ph.start_s, min(ph.end_s, t_stop_s), slews))
    return out


def closed_loop_run(seed: int, scenario: str = "quick", t_stop_s: float = 1400.0,
                    fog_p: FogParams | None = None, st_p: StarTrackerParams | None = None) -> dict:
    """Sensor streams, segments and truth of one closed-loop run (keys as synthetic_run);
    the sensors as built are fog_p and st_p (default: datasheet values)."""
    fog_p = datasheet_defaults() if fog_p is None else fog_p
    st_p = StarTrackerParams() if st_p is None else st_p
    sc_p, c_p = SpacecraftParams(), ControllerParams()
    fog_ss, st_ss = np.random.SeedSequence([seed, 7]).spawn(2)
    fog, st = FogModel(fog_p, np.random.default_rng(fog_ss)), \
        StarTrackerModel(st_p, np.random.default_rng(st_ss))
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    dyn = SpacecraftDynamics(sc_p, q0, np.radians([0.05, -0.04, 0.03]))
    ctl = AttitudeController(c_p)
    e0_inv = np.linalg.inv(fog_p.nominal_axes)
    dt = STEP_NS * 1e-9
    plans = _plans(scenario, t_stop_s)
    n_steps = round(t_stop_s * 1e9) // STEP_NS
    t_gyro = np.arange(1, n_steps + 1, dtype=np.int64) * STEP_NS
    readings = np.zeros((n_steps, 3))
    t_st, q_st = [], []
    segments: list[tuple[str, float, float, np.ndarray]] = []
    h_est = np.zeros(3)
    st_valid: tuple[int, np.ndarray] | None = None
    fog_body: dict[int, np.ndarray] = {}
    seq, q_hold, phase_i = None, q0, -1
    k = 0
    for t_c in range(0, n_steps * STEP_NS, CONTROL_NS):
        t_s = t_c * 1e-9
        i = max(j for j, p in enumerate(plans) if p[1] <= t_s)
        if i != phase_i:
            ph, t0, t1, slews = plans[i]
            if seq is not None:
                q_hold = seq.q_final
            seq = ManeuverSequencer(q_hold, t0, ph.start_delay_s, slews,
                                    c_p.max_accel_rad_s2, q0)
            phase_i = i
            t = t0
            while t < t1:  # the segments the sequencer announces in this phase
                _, kind, s0, s1, axis, _, _ = seq.segment(t)
                segments.append((kind, max(s0, t0), min(s1, t1), axis))
                t = min(s1, t1)
        q_ref, w_ref, a_ref = seq.reference(t_s, horizon_s=CONTROL_NS * 1e-9)
        if t_c == 0:
            tau = np.zeros(3)
        else:
            if st_valid is None:
                q_est = q_hold
            else:
                t_a, q_a = st_valid
                rot = Rotation.from_quat(q_a)
                for t in range(t_a + STEP_NS, t_c + 1, STEP_NS):
                    rot = rot * Rotation.from_rotvec(fog_body[t] * dt)
                q_est = rot.as_quat()
            tau = ctl.command(t_s, q_est, fog_body[t_c], q_ref, w_ref, a_ref, h_est)
            keep = st_valid[0] if st_valid is not None else t_c
            fog_body = {t: w for t, w in fog_body.items() if t >= min(keep, t_c)}
        h_est = h_est + np.clip(tau, -c_p.torque_limit, c_p.torque_limit) * CONTROL_NS * 1e-9
        for _ in range(CONTROL_NS // STEP_NS):
            mean_rate = dyn.step(dt, tau)
            y = fog.sample(mean_rate, dt)
            readings[k] = y
            t_now = int(t_gyro[k])
            fog_body[t_now] = e0_inv @ y
            k += 1
            if t_now % ST_NS == 0:
                q_m = st.measure(dyn.q, dyn.omega)
                t_st.append(t_now)
                q_st.append(np.zeros(4) if q_m is None else q_m)
                if q_m is not None:
                    st_valid = (t_now, q_m)
    e = measurement_matrix(fog_p) / (1.0 + fog_p.scale_factor_error)[:, None]
    truth = {"scale_factor_error": fog_p.scale_factor_error.copy(),
             "bias_rad_s": fog_p.bias_rad_s.copy(),
             "misalignment_rad": fog_p.misalignment_rad.copy(), "axes_body": e}
    return {"t_gyro_ns": t_gyro, "dt_s": dt, "readings": readings,
            "t_st_ns": np.array(t_st, dtype=np.int64), "q_st": np.array(q_st),
            "segments": segments, "truth": truth, "duration_s": t_stop_s}


def paper_z(run: dict, reference: str = "summed") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(error (12,), sigma (12,), error / sigma) of the PaperCalibrator on a run."""
    fog, st = datasheet_defaults(), StarTrackerParams()
    cal = PaperCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                          st.sigma_cross_rad, st.sigma_about_rad, st.boresight_body,
                          reference=reference)
    for seg in run["segments"]:
        cal.add_segment(*seg)
    feed(run, cal)
    est, tr = cal.estimate(), run["truth"]
    err = np.concatenate([est.scale_factor_error - tr["scale_factor_error"],
                          est.bias_rad_s - tr["bias_rad_s"],
                          (est.misalignment_rad - tr["misalignment_rad"]).ravel()])
    sig = np.concatenate([est.sigma_scale_factor_error, est.sigma_bias_rad_s,
                          est.sigma_misalignment_rad.ravel()])
    return err, sig, err / sig


def summary(name: str, z: np.ndarray) -> None:
    """Prints the fraction within 3 sigma, the largest |z| and per parameter rms and mean z."""
    a = np.abs(z)
    print(f"{name}: within 3 sigma {np.mean(a <= 3.0):.1%} of {a.size}, max |error/sigma| "
          f"{a.max():.2f}")
    print("  rms  " + " ".join(f"{n}={v:.2f}" for n, v in zip(NAMES, np.sqrt(np.mean(z**2, 0)))))
    print("  mean " + " ".join(f"{n}={v:+.2f}" for n, v in zip(NAMES, z.mean(axis=0))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    args = ap.parse_args()
    unit = np.array([1e-6] * 3 + [DEG_H] * 3 + [ARCSEC] * 6)  # ppm, deg/h, arcsec
    zs, zf = [], []
    print("seed  " + " ".join(f"{n:>6}" for n in NAMES) + "   (error / sigma, summed reference)")
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        t0 = time.perf_counter()
        run = closed_loop_run(seed)
        t1 = time.perf_counter()
        err, sig, z = paper_z(run)
        t2 = time.perf_counter()
        zs.append(z)
        zf.append(paper_z(run, "finite")[2])
        print(f"{seed:4d}  " + " ".join(f"{v:6.2f}" for v in z)
              + f"   sim {t1 - t0:.1f} s, calibration {t2 - t1:.2f} s")
        if seed == args.first_seed:
            print("      sigma (ppm, deg/h, arcsec): "
                  + " ".join(f"{v:.3g}" for v in sig / unit))
            print("      error (ppm, deg/h, arcsec): "
                  + " ".join(f"{v:.3g}" for v in err / unit))
    summary("summed reference (this method)", np.array(zs))
    summary("finite rotation, formula (5) as printed", np.array(zf))
    return 0


if __name__ == "__main__":
    sys.exit(main())
