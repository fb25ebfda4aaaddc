#!/usr/bin/env python3
"""The noise estimator's rate filter without ROS: CPU per 10 Hz sample, this tree's code
against an older commit's (default: before the fast form).

Both forms run in lockstep over the same slews on the wheels (plant.wheel_slews), each
sample timed on its own (perf_counter_ns, the two forms alternating which goes first), so
a busy machine slows both alike: the filter step (predict + update), and with --node the
node's whole per-sample path (the wheel command and momentum messages of a control
period, the calibrated rate message decoded, the gravity-gradient model, the filter, the
filtered rate encoded), the node built on a stand-in for SimNode that keeps no ROS
publishers. Prints median and mean microseconds per sample of each and their ratio, and
the largest difference of the filtered rates relative to |rate| + sigma. The older code is
read with `git show COMMIT:path`. Nothing here is a test: it prints figures.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from aist_selfdiag.onboard import noise as new_noise  # noqa: E402
from aist_selfdiag.plant.wheel_slews import wheel_slew_inputs  # noqa: E402
from aist_selfdiag.runtime import graph, wire  # noqa: E402
from aist_selfdiag.runtime.config import load_params  # noqa: E402

BASE = '2860211'  # the last commit with the per-sample form
J_NOMINAL = np.array([[420.0, 2.0, -3.0], [2.0, 470.0, 1.5], [-3.0, 1.5, 330.0]])  # kg m^2
SIGMA = 2.76e-6  # rad/s, the gyro noise per sample
NODE = 'aist_selfdiag/nodes/noise_estimator.py'


def git_module(commit: str, path: str, name: str, replace: dict[str, str] | None = None
               ) -> types.ModuleType:
    """The module at path as of commit, imported under name (text replaced first)."""
    src = subprocess.run(['git', 'show', f'{commit}:{path}'], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    for a, b in (replace or {}).items():
        src = src.replace(a, b)
    mod = types.ModuleType(name)
    mod.__file__ = f'{commit}:{path}'
    sys.modules[name] = mod
    exec(compile(src, mod.__file__, 'exec'), mod.__dict__)
    return mod


class BenchSimNode:
    """What NoiseEstimatorNode takes from SimNode, without ROS: the run's parameters,
    publishers that encode (wire.to_bytes) and drop, subscriptions kept as handlers of CDR
    bytes (decoded by wire.decoder unless raw), no status."""

    side = 'onboard'
    params: dict = {}

    def __init__(self, name: str) -> None:
        self.handlers: dict = {}
        self.sent: dict[str, list[bytes]] = {}

    def publisher(self, name: str):
        sent = self.sent.setdefault(name, []).append
        to_bytes = wire.to_bytes
        return lambda msg: sent(to_bytes(msg))

    def subscribe(self, name: str, msg_class: type, callback, raw: bool = False) -> None:
        if raw:
            self.handlers[name] = callback
            return
        decode = wire.decoder(graph.topic(name).msgtype)
        self.handlers[name] = lambda data: callback(decode(data))

    def send_status(self, *args) -> None:
        pass


def node_class(noise_module: str, commit: str | None) -> type:
    """NoiseEstimatorNode on BenchSimNode, with the filter from noise_module; the node's
    code of commit, or this tree's (None)."""
    bench = types.ModuleType('filterbench_sim_node')
    bench.SimNode = BenchSimNode
    bench.run_node = lambda cls: None
    sys.modules['filterbench_sim_node'] = bench
    replace = {'from aist_selfdiag.runtime.sim_node import': 'from filterbench_sim_node import',
               'from aist_selfdiag.onboard.noise import': f'from {noise_module} import'}
    if commit is None:
        src = (ROOT / NODE).read_text()
        for a, b in replace.items():
            src = src.replace(a, b)
        mod = types.ModuleType('filterbench_node_new')
        exec(compile(src, str(ROOT / NODE), 'exec'), mod.__dict__)
    else:
        mod = git_module(commit, NODE, 'filterbench_node_old', replace)
    return mod.NoiseEstimatorNode


def node_messages(data: dict, p: dict) -> list[list[tuple[str, bytes]]]:
    """Per sample the CDR bytes the node takes: at a control period's start the wheel
    command and momentum report, then the calibrated rate with its attitude."""
    from aist_selfdiag.runtime.config import Timing
    timing = Timing(p)
    per = timing.steps_per_control
    out = []
    for k in range(len(data['z'])):
        t = (k + 1) * timing.step_ns
        msgs = []
        if k % per == 0:
            t_c = k * timing.step_ns
            header = wire.Header(stamp=wire.stamp(t_c), frame_id='body')
            for topic, v in (('/rw/torque_cmd', data['tau'][k]),
                             ('/rw/momentum', data['h'][k])):
                msgs.append((topic, wire.to_bytes(wire.make(
                    'geometry_msgs/msg/Vector3Stamped', header=header,
                    vector=wire.vector3(v)))))
        imu = wire.make('sensor_msgs/msg/Imu')
        imu.header = wire.Header(stamp=wire.stamp(t), frame_id='body')
        imu.angular_velocity = wire.vector3(data['z'][k])
        imu.orientation = wire.quaternion(data['q'][k])
        imu.linear_acceleration_covariance[0] = -1.0
        msgs.append(('/fog/imu_calibrated', wire.to_bytes(imu)))
        out.append(msgs)
    return out


def make_node(cls: type, p: dict):
    BenchSimNode.params = p
    node = cls()
    plan = wire.make('aist_selfdiag_msgs/msg/ManeuverPlan', t_start=0.0, t_end=1e9)
    node.handlers['/maneuver/plan'](wire.to_bytes(plan))
    return node


def lockstep(steps: list, n: int) -> list[np.ndarray]:
    """Run steps[i](k) for k < n, each call timed (ns), the order alternating per sample."""
    times = [np.zeros(n, dtype=np.int64) for _ in steps]
    clock = time.perf_counter_ns
    order = list(range(len(steps)))
    for k in range(n):
        for i in (order if k % 2 == 0 else order[::-1]):
            t0 = clock()
            steps[i](k)
            times[i][k] = clock() - t0
    return times


def report(name: str, old: np.ndarray, new: np.ndarray, skip: int) -> None:
    o, w = old[skip:] / 1e3, new[skip:] / 1e3
    print(f'{name:>16}: old {np.median(o):8.1f} us, new {np.median(w):8.1f} us median '
          f'({np.median(o) / np.median(w):4.2f}x); mean {np.mean(o):8.1f} / {np.mean(w):8.1f} us '
          f'({np.mean(o) / np.mean(w):4.2f}x)')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--samples', type=int, default=3000, help='10 Hz samples (default 3000)')
    ap.add_argument('--base', default=BASE, help=f'the older commit (default {BASE})')
    ap.add_argument('--node', action='store_true', help="also the node's per-sample path")
    args = ap.parse_args()
    n = args.samples
    skip = min(100, n // 10)  # the first samples: initialisation, caches
    data = wheel_slew_inputs(n, 11, J_NOMINAL, 0.1, SIGMA)
    old_noise = git_module(args.base, 'aist_selfdiag/onboard/noise.py', 'filterbench_noise_old')
    sys.modules['filterbench_noise_new'] = new_noise
    var = np.full(3, SIGMA**2)
    filters = [old_noise.RateKalmanFilter(J_NOMINAL, var),
               new_noise.RateKalmanFilter(J_NOMINAL, var)]
    rates = [np.zeros((n, 3)) for _ in filters]
    sigmas = [np.zeros((n, 3)) for _ in filters]
    parts = [np.zeros((n, 2), dtype=np.int64) for _ in filters]  # predict, update (ns)

    def filter_step(i: int):
        kf, rate, sigma, part = filters[i], rates[i], sigmas[i], parts[i]
        z, tau, h, ext = data['z'], data['tau'], data['h'], data['ext']
        clock = time.perf_counter_ns

        def step(k: int) -> None:  # what kf.step does, its two halves timed
            t0 = clock()
            kf.predict(0.1, tau[k], h[k], ext[k])
            t1 = clock()
            kf.update(z[k])
            part[k] = (t1 - t0, clock() - t1)
            rate[k], sigma[k] = kf.rate, kf.rate_sigma
        return step

    t_old, t_new = lockstep([filter_step(0), filter_step(1)], n)
    print(f'{n} samples at 10 Hz, {args.base} (old) against this tree (new)')
    report('filter step', t_old, t_new, skip)
    report('predict', parts[0][:, 0], parts[1][:, 0], skip)
    report('update', parts[0][:, 1], parts[1][:, 1], skip)
    scale = np.abs(rates[0]) + sigmas[0]
    print(f'{"":>16}  largest rate difference / (|rate| + sigma): '
          f'{np.max(np.abs(rates[1] - rates[0]) / scale):.2g}')
    if args.node:
        p = load_params()
        msgs = node_messages(data, p)
        nodes = [make_node(node_class('filterbench_noise_old', args.base), p),
                 make_node(node_class('filterbench_noise_new', None), p)]

        def node_step(node):
            handlers = node.handlers

            def step(k: int) -> None:
                for topic, payload in msgs[k]:
                    handlers[topic](payload)
            return step

        t_old, t_new = lockstep([node_step(nodes[0]), node_step(nodes[1])], n)
        report('node per sample', t_old, t_new, skip)
        decode = wire.decoder('sensor_msgs/msg/Imu')
        worst = 0.0
        for a, b in zip(*(nd.sent['/fog/rate_filtered'] for nd in nodes), strict=True):
            ma, mb = decode(a), decode(b)
            va, vb = ma.angular_velocity, mb.angular_velocity
            ra, rb = np.array((va.x, va.y, va.z)), np.array((vb.x, vb.y, vb.z))
            ca, cb = ma.angular_velocity_covariance, mb.angular_velocity_covariance
            assert ma.header == mb.header
            worst = max(worst, float(np.max(np.abs(ra - rb) / (np.abs(ra) + np.sqrt(ca[::4])))),
                        float(np.max(np.abs(ca - cb)) / np.max(ca)))
        print(f'{"":>16}  /fog/rate_filtered, largest difference of the rate / (|rate| + '
              f'sigma) or of the covariance / its largest entry: {worst:.2g}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
