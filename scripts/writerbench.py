#!/usr/bin/env python3
"""The recorder's bag writer without ROS: CPU per message of rosbags' Writer.write against
bag.writer.OrderedBagWriter (held for its window, sorted, then written with one struct per
record), on the paper scenario's mix of 16 topics at 10, 5 and 1 Hz.

Both write the same messages into a fresh bag in a temporary folder, alternating which
goes first, several rounds; prints the median microseconds per message of each (open and
close included) and their ratio. Nothing here is a test: it prints figures.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402

from aist_selfdiag.bag.types import typestore  # noqa: E402
from aist_selfdiag.bag.writer import OrderedBagWriter  # noqa: E402

S = 1_000_000_000
# (period ns, payload bytes) per topic: the paper graph's recorded topics, roughly
MIX = [(S // 10, 340)] * 5 + [(S // 5, 110)] * 2 + [(S, 120)] * 7 + [(10 * S, 60), (10 * S, 900)]


def messages(sim_s: float) -> list[tuple[int, int, bytes]]:
    """(t_ns, topic index, payload) in stamp order, as a lockstep graph delivers them."""
    out = []
    for k, (period, size) in enumerate(MIX):
        payload = bytes(range(256)) * (size // 256) + bytes(size % 256)
        out += [(t, k, payload) for t in range(0, int(sim_s * S), period)]
    out.sort(key=lambda m: m[0])
    return out


def write(kind: str, msgs: list[tuple[int, int, bytes]], folder: Path) -> float:
    """Seconds of CPU to write msgs into a new bag with one writer."""
    store = typestore()
    t0 = time.process_time()
    if kind == 'rosbags':
        w = Writer(folder / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
        w.open()
        put = w.write
    else:
        w = OrderedBagWriter(folder / 'bag', window_ns=60 * S)
        put = w.add
    conns = [w.add_connection(f'/topic{k}', 'sensor_msgs/msg/Imu', typestore=store)
             for k in range(len(MIX))]
    for t, k, data in msgs:
        put(conns[k], t, data)
    w.close()
    return time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--sim-s', type=float, default=2000.0, help='simulated seconds of messages')
    ap.add_argument('--rounds', type=int, default=5)
    args = ap.parse_args()
    msgs = messages(args.sim_s)
    per = {'rosbags': [], 'ordered': []}
    for r in range(args.rounds):
        for kind in (('rosbags', 'ordered') if r % 2 == 0 else ('ordered', 'rosbags')):
            with tempfile.TemporaryDirectory() as tmp:
                per[kind].append(write(kind, msgs, Path(tmp)) / len(msgs) * 1e6)
    a, b = statistics.median(per['rosbags']), statistics.median(per['ordered'])
    print(f'{len(msgs)} messages on {len(MIX)} topics, {args.rounds} rounds')
    print(f'  rosbags Writer.write   {a:6.2f} us per message (median)')
    print(f'  OrderedBagWriter.add   {b:6.2f} us per message (median); ratio {a / b:.2f}')


if __name__ == '__main__':
    main()
