"""A stranger on the graph's network: listens to the graph's topics and publishes into it.

    python test/dds_probe.py NAME OUT_JSON [--inject]

Subscribes to /fog/imu, /clock, /star_tracker/attitude and /sim/status (counting what
arrives) and to /probe/hello (noting each sender's NAME); publishes /probe/hello with its
NAME every 0.1 s and, with --inject, also a /diagnostics array whose hardware_id is NAME
(a message the run's bag would record if it got in). Runs until SIGINT or SIGTERM, then
writes {received: {topic: count}, hello_from: [names], published: n} to OUT_JSON. DDS
settings come from the environment (the run's profile, certificates and ROS_DOMAIN_ID).
"""

from __future__ import annotations

import json
import signal
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import QuaternionStamped
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import String

from aist_selfdiag.runtime import graph
from aist_selfdiag_msgs.msg import SimStatus


def main() -> None:
    name, out = sys.argv[1], sys.argv[2]
    inject = '--inject' in sys.argv[3:]
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node(f'probe_{name}')
    received = {'/fog/imu': 0, '/clock': 0, '/star_tracker/attitude': 0, '/sim/status': 0}
    hello_from: set[str] = set()

    def counter(topic: str):
        def cb(_msg) -> None:
            received[topic] += 1
        return cb

    node.create_subscription(Imu, '/fog/imu', counter('/fog/imu'), graph.DATA_QOS)
    node.create_subscription(Clock, '/clock', counter('/clock'), graph.DATA_QOS)
    node.create_subscription(QuaternionStamped, '/star_tracker/attitude',
                             counter('/star_tracker/attitude'), graph.DATA_QOS)
    node.create_subscription(SimStatus, graph.STATUS_TOPIC, counter('/sim/status'),
                             graph.CONTROL_QOS)
    node.create_subscription(String, '/probe/hello', lambda m: hello_from.add(m.data), 10)
    hello = node.create_publisher(String, '/probe/hello', 10)
    diag = node.create_publisher(DiagnosticArray, '/diagnostics', graph.DATA_QOS)
    published = [0]

    def publish() -> None:
        hello.publish(String(data=name))
        published[0] += 1
        if not inject:
            return
        arr = DiagnosticArray()
        arr.status = [DiagnosticStatus(level=DiagnosticStatus.ERROR, name=f'probe {name}',
                                       hardware_id=name, message='injected')]
        diag.publish(arr)

    node.create_timer(0.1, publish)
    print('probing', flush=True)
    while not stop:
        rclpy.spin_once(node, timeout_sec=0.1)
    with open(out, 'w') as f:
        json.dump({'received': received, 'hello_from': sorted(hello_from),
                   'published': published[0]}, f)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
