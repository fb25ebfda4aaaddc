#!/usr/bin/env python3
"""CPU per simulated second of the calibrator and the attitude controller nodes, fed a
recorded run's messages in one process.

Each node class is made as in ``--single-process`` (its graph topics served in the process,
``inproc``) from the run's params.yaml, and handed every message its subscriptions take,
as the recorded CDR bytes in stamp order (/maneuver/plan included); the calibrator also
gets the orchestrator's checkpoints (apply_calibration at the start of a plan that applies
one, sync at the end of the others, finish at the end). Prints the process CPU time per
simulated second of each node (median of --repeat runs). --tree DIR imports aist_selfdiag
from another checkout (e.g. ``git archive REV aist_selfdiag | tar -x -C DIR``), so old and
new code are timed on the same messages; --compare DIR does both and prints the ratios.
Nothing here is a test: it prints figures.

    scripts/nodebench.py RUN_DIR [--repeat 5] [--compare OLD_TREE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

NODES = ('calibrator', 'attitude_controller')


def measure(run: Path, repeat: int, nodes: tuple[str, ...]) -> dict[str, list[float]]:
    """Per node, the CPU seconds per simulated second of each repetition."""
    import rclpy
    from rosbags.highlevel import AnyReader

    from aist_selfdiag.bag.types import typestore
    from aist_selfdiag.runtime import graph, sim_node
    from aist_selfdiag.runtime.composed import node_class
    from aist_selfdiag.runtime.inproc import LocalDelivery
    from aist_selfdiag_msgs.msg import SimCommand

    messages: list[tuple[int, str, bytes]] = []
    with AnyReader([run / 'bag'], default_typestore=typestore()) as reader:
        for conn, t, raw in reader.messages():
            messages.append((t, conn.topic, bytes(raw)))
    plans = []
    with AnyReader([run / 'bag'], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == '/maneuver/plan']
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            plans.append((m.t_start, m.t_end, bool(m.apply_calibration)))
    span_s = (messages[-1][0] - messages[0][0]) * 1e-9
    commands = []  # (t_ns, command)
    for t0, t1, apply in plans:
        if apply:
            commands.append((int(round(t0 * 1e9)), 'apply_calibration'))
        else:
            commands.append((int(round(t1 * 1e9)), 'sync'))
    commands.sort()
    t_end = messages[-1][0]
    rclpy.init(args=['bench', '--ros-args', '--params-file', str(run / 'params.yaml')])
    out: dict[str, list[float]] = {n: [] for n in nodes}
    names = tuple(json.loads((run / 'report.json').read_text()).get('graph_nodes', ())) \
        or graph.LIVE_NODES
    try:
        for _ in range(repeat):
            for name in nodes:
                local = LocalDelivery(names)
                sim_node._local = local
                node = node_class(name)()
                sim_node._local = None
                subs = dict(local.subscribers)
                for topic, sub in node._subs.items():  # over DDS in a run (/maneuver/plan)
                    if not subs.get(topic) and hasattr(sub, 'callback'):
                        subs[topic] = [sub.callback]
                feed = [(t, subs[topic], data) for t, topic, data in messages
                        if subs.get(topic)]
                queue = local.queue
                cmds = list(commands) if name == 'calibrator' else []
                seq = 0
                t0 = time.process_time()
                for t, handlers, data in feed:
                    while cmds and cmds[0][0] < t:
                        seq += 1
                        tc, what = cmds.pop(0)
                        node.on_command(SimCommand(command=what, seq=seq, t_end=tc * 1e-9))
                    for h in handlers:
                        h(data)
                    if len(queue) > 4096:
                        queue.clear()
                    if node.has_work():
                        node.work()
                if name == 'calibrator':
                    node.on_command(SimCommand(command='finish', seq=seq + 1,
                                               t_end=t_end * 1e-9))
                cpu = time.process_time() - t0
                out[name].append(cpu / span_s)
                node.destroy_node()
    finally:
        rclpy.shutdown()
    return out


def _run_tree(tree: Path | None, run: Path, repeat: int) -> dict[str, list[float]]:
    """measure() in a fresh interpreter with aist_selfdiag from tree (None: this one)."""
    env = dict(os.environ)
    argv = [sys.executable, __file__, str(run), '--repeat', str(repeat), '--json']
    if tree is not None:
        argv += ['--tree', str(tree)]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('run', type=Path, help="a run's output folder (bag/, params.yaml)")
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--tree', type=Path, help='import aist_selfdiag from this folder')
    ap.add_argument('--compare', type=Path, metavar='OLD_TREE',
                    help='time the code in OLD_TREE too and print old vs new')
    ap.add_argument('--json', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.tree is not None:
        sys.path.insert(0, str(args.tree.resolve()))
    else:
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    if args.json:
        print(json.dumps(measure(args.run, args.repeat, NODES)))
        return 0
    import statistics
    if args.compare is None:
        res = measure(args.run, args.repeat, NODES)
        for n, v in res.items():
            print(f'{n:>20}: {statistics.median(v) * 1e3:7.3f} ms CPU per simulated s '
                  f'(median of {len(v)})')
        return 0
    old: dict[str, list[float]] = {n: [] for n in NODES}
    new: dict[str, list[float]] = {n: [] for n in NODES}
    for _ in range(args.repeat):  # old and new in turn, so a change of load hits both
        for tree, acc in ((args.compare, old), (None, new)):
            for n, v in _run_tree(tree, args.run, 1).items():
                acc[n] += v
    print(f'{"node":>20}  {"old ms/s":>9}  {"new ms/s":>9}  {"old/new":>7}  '
          f'(CPU per simulated second, median of {args.repeat})')
    for n in NODES:
        a, b = statistics.median(old[n]), statistics.median(new[n])
        print(f'{n:>20}  {a * 1e3:9.3f}  {b * 1e3:9.3f}  {a / b:7.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
