"""recorder: every graph topic, as raw CDR, into a rosbag2 bag (MCAP storage, version 9).

Messages are written undeserialised, with the log time set to their own stamp (simulation
time), in the canonical order of ``bag.writer.OrderedBagWriter``: held for
``recorder.order_window_s`` of stamp time, then sorted by stamp and topic, so the file is
the same, byte for byte, whichever graph mode recorded it. It reports how far it has got
on /sim/status (from the /fog/imu stamps) so that the dynamics can wait for it, and its
per-topic counts on request.
"""

from __future__ import annotations

import struct
from pathlib import Path

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from aist_selfdiag.bag.types import typestore
from aist_selfdiag.bag.writer import OrderedBagWriter
from aist_selfdiag.runtime import graph
from aist_selfdiag.runtime.config import num
from aist_selfdiag.runtime.sim_node import SimNode, ros_class, run_node

STAMP = struct.Struct('<iI')
PROGRESS_TOPIC = '/fog/imu'  # its stamps tell the dynamics how far the recorder has got


_INFINITE = QosTime(sec=9223372036, nsec=854775807)
BAG_QOS = [Qos(history=QosHistory.KEEP_LAST, depth=graph.DATA_QOS.depth,
               reliability=QosReliability.RELIABLE, durability=QosDurability.VOLATILE,
               deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)]


class RecorderNode(SimNode):
    """Raw subscriptions on every recorded topic, written straight into the bag."""

    def __init__(self) -> None:
        super().__init__('recorder')
        self.bag_path = Path(self.params['recorder.bag_path'])
        window_ns = int(round(num(self.params, 'recorder.order_window_s') * 1e9))
        self.writer = OrderedBagWriter(self.bag_path, window_ns)
        store = typestore()
        self.send_status('ready', 0, 0)
        self.written = 0
        self.status_ns = int(round(num(self.params, 'sim.follower_status_period_s') * 1e9))
        for t in graph.recorded_topics(self.graph_nodes):
            conn = self.writer.add_connection(t.name, t.msgtype, typestore=store,
                                              offered_qos_profiles=BAG_QOS)
            self.counts[t.name] = 0
            self.subscribe(t.name, ros_class(t.msgtype), self._writer_for(t.name, conn),
                           raw=True)

    def expected_publishers(self, name: str) -> int:
        return 1

    def _writer_for(self, name: str, conn):
        write = self.writer.add
        counts = self.counts
        is_progress = name == PROGRESS_TOPIC

        def on_raw(data: bytes) -> None:
            sec, nsec = STAMP.unpack_from(data, 4)
            t_ns = sec * 1_000_000_000 + nsec
            write(conn, t_ns, data)
            counts[name] += 1
            self.written += 1
            if is_progress and t_ns % self.status_ns == 0:
                self.send_status('running', 0, t_ns, self.written)

        return on_raw

    def _matched(self) -> bool:
        return all(sub.get_publisher_count() >= 1 for sub in self._subs.values())

    def on_shutdown(self) -> None:
        self.writer.close()
        if self.writer.late:
            self.get_logger().warning(
                f'{self.writer.late} messages arrived more than recorder.order_window_s behind '
                'the latest stamp: all are in the bag, in arrival order')


def main() -> None:
    run_node(RecorderNode)


if __name__ == '__main__':
    main()
