"""Writes every /sim/status message of a run, one line each: node state sim_time steps.

Started by a test before the run, on the run's ROS_DOMAIN_ID (from the environment);
says 'listening' on stdout once subscribed, and runs until it is ended (SIGTERM).

    python test/status_listener.py OUT_FILE
"""

from __future__ import annotations

import signal
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from aist_selfdiag.runtime import graph
from aist_selfdiag_msgs.msg import SimStatus


def main() -> None:
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node('status_listener')
    with open(sys.argv[1], 'w') as out:
        def on_status(m: SimStatus) -> None:
            out.write(f'{m.node} {m.state} {m.sim_time!r} {m.steps}\n')

        node.create_subscription(SimStatus, graph.STATUS_TOPIC, on_status, graph.CONTROL_QOS)
        print('listening', flush=True)
        while not stop:
            rclpy.spin_once(node, timeout_sec=0.1)
        # Ended: what has arrived still goes to the file (until 0.5 s without a message).
        quiet_since = time.monotonic()
        while time.monotonic() - quiet_since < 0.5:
            before = out.tell()
            rclpy.spin_once(node, timeout_sec=0.1)
            if out.tell() != before:
                quiet_since = time.monotonic()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
