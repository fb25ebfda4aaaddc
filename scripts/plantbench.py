#!/usr/bin/env python3
"""Per-sample cost of the plant's hot paths: the code at 2860211 against the current one.

The old implementations are the verbatim copies kept as the reference in
test/test_plant_fast.py. Each figure is the median over BLOCKS blocks of the mean CPU time
per call within a block (us; old and new blocks interleaved), for a paper-like
configuration: a full inertia tensor, gravity gradient, wheels with scale error and
friction, the environment's disturbance torques, one RK4 substep per 0.1 s step; the star
tracker at 5 Hz with its latency and a rate-dependent noise, as its node does per sample;
the FOG triad with the datasheet's errors.

    .venv/bin/python scripts/plantbench.py [--blocks 15] [--calls 400]
"""

import argparse
import dataclasses
import importlib.util
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

import numpy as np  # noqa: E402

from aist_selfdiag.plant.disturbances import Disturbances  # noqa: E402
from aist_selfdiag.plant.dynamics import SpacecraftDynamics  # noqa: E402
from aist_selfdiag.plant.fog import FogModel, datasheet_defaults  # noqa: E402
from aist_selfdiag.plant.star_tracker import (  # noqa: E402
    StarTrackerModel,
    StarTrackerParams,
    rate_and_exposure,
)
from aist_selfdiag.plant.wheels import WheelModel  # noqa: E402


def reference():
    """test/test_plant_fast.py as a module (the old implementations live there)."""
    spec = importlib.util.spec_from_file_location('plant_reference',
                                                  ROOT / 'test' / 'test_plant_fast.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def pair_us(old, new, blocks: int, calls: int) -> tuple[float, float]:
    """Median over blocks of the mean CPU time per call within a block (us), old and new,
    their blocks interleaved (process CPU time: the machine may be shared)."""
    old(), new()  # warm
    t_old, t_new = [], []
    for _ in range(blocks):
        for fn, out in ((old, t_old), (new, t_new)):
            t0 = time.process_time()
            for _ in range(calls):
                fn()
            out.append((time.process_time() - t0) / calls * 1e6)
    return statistics.median(t_old), statistics.median(t_new)


def dynamics_pair(ref, disturbance: bool, wheels: bool, substeps: int = 1):
    case = dict(ref.CASES['gravity_disturbance_wheels_substeps'], substeps=substeps,
                disturbance=disturbance, wheels=ref.WHEELS if wheels else None)
    case['params'] = ref.SpacecraftParams(inertia=ref.FULL_J)  # default limits: no saturation
    old, new = ref.make_pair(case)
    assert isinstance(new, SpacecraftDynamics)
    return old, new


def stepper(dyn, n_wheels: int):
    cmds = [ref_command(k * 0.1, n_wheels) for k in range(64)]
    state = {'k': 0}

    def call():
        k = state['k'] = (state['k'] + 1) % 64
        dyn.step(0.1, cmds[k])
    return call


def ref_command(t: float, n: int) -> np.ndarray:
    return 0.05 * np.sin(t + np.arange(n))


def star_tracker_pair(ref):
    params = StarTrackerParams(noise_rate_scale_rad_s=np.radians(1.0), latency_s=0.04)
    period = 1.0 / params.rate_hz
    # a 1 deg/s slew (below the 2 deg/s limit: every sample is measured)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q_true = ref.Rotation.from_rotvec(np.outer(np.arange(256) * period, axis)
                                      * np.radians(1.0)).as_quat()
    old = ref.OldStarTrackerModel(params, np.random.default_rng(1))
    new = StarTrackerModel(params, np.random.default_rng(1))
    seq_np = [q for q in q_true]
    seq_t = [tuple(q.tolist()) for q in q_true]
    state = {'k': 1}

    def old_sample():  # nodes/star_tracker.py at 2860211, per /truth/attitude message
        k = state['k'] = state['k'] % 255 + 1
        prev, q = seq_np[k - 1], np.array(seq_t[k])
        omega = ref.old_node_rate(prev, q, period)
        return old.measure(ref.old_exposure_attitude(prev, q, period, params.latency_s), omega)

    def new_sample():  # nodes/star_tracker.py now
        k = state['k'] = state['k'] % 255 + 1
        omega, q_exp = rate_and_exposure(seq_t[k - 1], seq_t[k], period, params.latency_s)
        return new.measure(q_exp, omega)
    return old_sample, new_sample


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--blocks', type=int, default=15)
    ap.add_argument('--calls', type=int, default=400)
    args = ap.parse_args(argv)
    ref = reference()
    rows = []
    for label, dist, wheels, sub in (('dynamics step (paper-like)', True, True, 1),
                                     ('dynamics step (gravity gradient only)', False, False, 1),
                                     ('dynamics step (paper-like, 4 substeps)', True, True, 4)):
        old, new = dynamics_pair(ref, dist, wheels, sub)
        rows.append((label, *pair_us(stepper(old, 3), stepper(new, 3), args.blocks, args.calls)))
    table = ref.environment_table(3)
    q = np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9])
    d_old, d_new = ref.OldDisturbances(ref.DIST, table), Disturbances(ref.DIST, table)
    rows.append(('disturbance torque_body', *pair_us(lambda: d_old.torque_body(123.4, q),
                                                     lambda: d_new.torque_body(123.4, q),
                                                     args.blocks, args.calls)))
    w_old, w_new = ref.OldWheelModel(ref.WHEELS), WheelModel(ref.WHEELS)
    h, c = np.array([0.3, -0.2, 0.01]), np.array([0.05, -0.1, 0.02])
    hl, cl = h.tolist(), c.tolist()
    rows.append(('wheel applied torque', *pair_us(lambda: w_old.applied_torque(c, h),
                                                  lambda: w_new.applied_torque_floats(cl, hl),
                                                  args.blocks, args.calls)))
    st_old, st_new = star_tracker_pair(ref)
    rows.append(('star tracker sample (rate, exposure, measure)',
                 *pair_us(st_old, st_new, args.blocks, args.calls)))
    fog_p = dataclasses.replace(datasheet_defaults(),
                                asymmetric_scale_factor=np.array([5e-5, -4e-5, 6e-5]))
    f_old = ref.OldFogModel(fog_p, np.random.default_rng(2))
    f_new = FogModel(fog_p, np.random.default_rng(2))
    w_t = (1e-3, -2e-3, 5e-4)
    rows.append(('fog sample (as its node: the message floats)',
                 *pair_us(lambda: f_old.sample(np.array(w_t), 0.1),
                          lambda: f_new.sample(w_t, 0.1), args.blocks, args.calls)))
    print(f"{'path':48s} {'old us':>9s} {'new us':>9s} {'ratio':>7s}")
    for label, t_old, t_new in rows:
        print(f'{label:48s} {t_old:9.2f} {t_new:9.2f} {t_old / t_new:7.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
