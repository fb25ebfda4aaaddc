"""In-process delivery (runtime/inproc.py): order, no recursion, and DDS only for readers
outside the process."""

from __future__ import annotations

import time

import pytest
import rclpy
from rclpy.node import Node
from rclpy.publisher import Publisher
from sensor_msgs.msg import Imu

from aist_selfdiag.runtime import graph, sim_node, wire
from aist_selfdiag.runtime.inproc import LocalDelivery
from aist_selfdiag.runtime.lean_executor import LeanExecutor
from aist_selfdiag.runtime.processes import DomainLease
from aist_selfdiag_msgs.msg import ManeuverPlan


def test_topics_served_in_the_process_follow_the_graph_table():
    local = LocalDelivery(['fog', 'calibrator'])
    assert local.serves('/fog/imu')                 # fog publishes it
    assert local.serves('/fog/imu_calibrated')      # the calibrator does
    assert not local.serves('/rw/torque_cmd')       # the controller is elsewhere
    assert not local.serves('/maneuver/plan')       # the orchestrator's
    assert not local.serves(graph.STATUS_TOPIC)     # control topics are not in the table


class _NoReader:
    def get_subscription_count(self) -> int:
        return 0


def test_deliveries_are_first_in_first_out_and_never_recurse():
    local = LocalDelivery(['fog', 'calibrator'])
    imu_subs, _ = local.add_publisher('/fog/imu', _NoReader())
    out_subs, _ = local.add_publisher('/fog/imu_calibrated', _NoReader())
    log: list[tuple[str, bytes]] = []
    depth = [0]

    def calibrator(data: bytes) -> None:  # publishes while it is called
        assert depth[0] == 0
        depth[0] += 1
        log.append(('calibrator', data))
        local.queue.append((out_subs, b'cal' + data))
        depth[0] -= 1

    local.add_subscriber('/fog/imu', calibrator)
    local.add_subscriber('/fog/imu', lambda d: log.append(('recorder', d)))
    local.add_subscriber('/fog/imu_calibrated', lambda d: log.append(('noise', d)))
    for data in (b'1', b'2', b'3'):
        local.queue.append((imu_subs, data))
    assert local.drain(4) == 4  # at most the limit, what callbacks add included
    assert local.pending
    assert local.drain(100) == 2 and not local.pending
    assert log == [('calibrator', b'1'), ('recorder', b'1'), ('calibrator', b'2'),
                   ('recorder', b'2'), ('calibrator', b'3'), ('recorder', b'3'),
                   ('noise', b'cal1'), ('noise', b'cal2'), ('noise', b'cal3')]


class _Fog(sim_node.SimNode):
    def __init__(self) -> None:
        super().__init__('fog')
        self.send = self.publisher('/fog/imu')


class _Calibrator(sim_node.SimNode):
    def __init__(self) -> None:
        super().__init__('calibrator')
        self.raw: list[bytes] = []
        self.subscribe('/fog/imu', Imu, self.raw.append, raw=True)


class _Controller(sim_node.SimNode):
    def __init__(self) -> None:
        super().__init__('attitude_controller')
        self.msgs: list = []
        self.subscribe('/fog/imu', Imu, self.msgs.append)
        self.subscribe('/maneuver/plan', ManeuverPlan, self.msgs.append)  # not served: DDS


@pytest.fixture
def ros_domain(monkeypatch):
    lease = DomainLease()
    env = lease.env()
    for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'RMW_IMPLEMENTATION',
              'FASTRTPS_DEFAULT_PROFILES_FILE'):
        monkeypatch.setenv(k, env[k])
    rclpy.init(args=['--ros-args', '-p', 'graph.nodes:=[fog,calibrator,attitude_controller]'])
    try:
        yield
    finally:
        rclpy.shutdown()
        lease.release()


def _imu(t_ns: int, x: float):
    msg = wire.make('sensor_msgs/msg/Imu')
    msg.header.stamp = wire.stamp(t_ns)
    msg.angular_velocity = wire.vector3((x, -x, 2.0 * x))
    return msg


def test_served_topic_reaches_dds_only_while_a_reader_outside_is_matched(ros_domain,
                                                                         monkeypatch):
    sent_on_dds: list[bytes] = []
    real_publish = Publisher.publish

    def publish(self, msg):
        if self.topic_name == '/fog/imu':
            sent_on_dds.append(msg)
        return real_publish(self, msg)

    monkeypatch.setattr(Publisher, 'publish', publish)
    local = LocalDelivery(['fog', 'calibrator', 'attitude_controller'])
    monkeypatch.setattr(sim_node, '_local', local)
    fog, cal, ctrl = _Fog(), _Calibrator(), _Controller()
    monkeypatch.setattr(sim_node, '_local', None)
    nodes = [fog, cal, ctrl]
    executor = LeanExecutor(nodes, 0.0, local)
    # Served: no DDS subscription in the process; matched with the process's own peers.
    assert [s.topic_name for s in ctrl.subscriptions if s.topic_name.startswith('/fog')] == []
    assert '/maneuver/plan' in [s.topic_name for s in ctrl.subscriptions]
    assert fog._matched() and cal._matched()

    first = _imu(100_000_000, 0.01)
    fog.send(first)
    assert executor.spin_once(0.0) >= 1
    assert cal.raw == [wire.to_bytes(first)]
    assert [wire.stamp_ns(m.header) for m in ctrl.msgs] == [100_000_000]
    assert ctrl.msgs[0].angular_velocity.z == 2.0 * 0.01
    assert sent_on_dds == []  # nobody outside the process

    outside = Node('outside')
    heard: list[bytes] = []
    outside.create_subscription(Imu, '/fog/imu', heard.append, graph.DATA_QOS, raw=True)
    spin_outside = LeanExecutor(outside)
    deadline = time.monotonic() + 20.0
    while fog._pubs['/fog/imu'].get_subscription_count() < 1:
        assert time.monotonic() < deadline, 'the outside reader was not matched'
        spin_outside.spin_once(0.05)
    executor.spin_once(0.0)  # the publishers learn of it at the start of a spin
    second = _imu(200_000_000, 0.03)
    fog.send(second)
    executor.spin_once(0.0)
    while not heard and time.monotonic() < deadline:
        spin_outside.spin_once(0.05)
    assert heard == [wire.to_bytes(second)] == sent_on_dds
    assert cal.raw == [wire.to_bytes(first), wire.to_bytes(second)]  # once each
    assert len(ctrl.msgs) == 2
    assert fog.counts['/fog/imu'] == 2
    for n in (*nodes, outside):
        n.destroy_node()
