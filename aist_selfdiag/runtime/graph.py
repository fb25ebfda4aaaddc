"""The node graph: which node publishes and subscribes to which topic, with what type.

One table serves the nodes (to wait for their peers before the run starts), the recorder
(what to record) and the orchestrator (what to start and what to count).
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

MSGS = 'aist_selfdiag_msgs/msg/'


@dataclass(frozen=True)
class Topic:
    """A recorded topic: its ROS type and the node that publishes it."""

    name: str
    msgtype: str
    publisher: str


TOPICS: tuple[Topic, ...] = (
    Topic('/clock', 'rosgraph_msgs/msg/Clock', 'dynamics'),
    Topic('/truth/attitude', 'geometry_msgs/msg/QuaternionStamped', 'dynamics'),
    Topic('/truth/angular_velocity', 'geometry_msgs/msg/Vector3Stamped', 'dynamics'),
    Topic('/rw/momentum', 'geometry_msgs/msg/Vector3Stamped', 'dynamics'),
    Topic('/fog/imu', 'sensor_msgs/msg/Imu', 'fog'),
    Topic('/star_tracker/attitude', 'geometry_msgs/msg/QuaternionStamped', 'star_tracker'),
    Topic('/rw/torque_cmd', 'geometry_msgs/msg/Vector3Stamped', 'attitude_controller'),
    Topic('/maneuver/phase', MSGS + 'ManeuverPhase', 'attitude_controller'),
    Topic('/attitude/reference', 'geometry_msgs/msg/QuaternionStamped', 'attitude_controller'),
    Topic('/maneuver/plan', MSGS + 'ManeuverPlan', 'orchestrator'),
    Topic('/fog/imu_calibrated', 'sensor_msgs/msg/Imu', 'calibrator'),
    Topic('/calibration/result', MSGS + 'CalibrationResult', 'calibrator'),
    Topic('/calibration/turn', MSGS + 'TurnDecision', 'calibrator'),
    Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'calibrator'),
    Topic('/noise/estimate', MSGS + 'NoiseEstimate', 'noise_estimator'),
    Topic('/fog/rate_filtered', 'sensor_msgs/msg/Imu', 'noise_estimator'),
)

# What each simulation node subscribes to (besides /sim/command).
SUBSCRIPTIONS: dict[str, tuple[str, ...]] = {
    'dynamics': ('/rw/torque_cmd',),
    'fog': ('/truth/angular_velocity',),
    'star_tracker': ('/truth/attitude',),
    'attitude_controller': ('/fog/imu', '/star_tracker/attitude', '/rw/momentum',
                            '/maneuver/plan', '/calibration/result'),
    'calibrator': ('/fog/imu', '/star_tracker/attitude', '/maneuver/phase'),
    'noise_estimator': ('/fog/imu_calibrated', '/rw/torque_cmd', '/rw/momentum',
                        '/calibration/result', '/maneuver/plan'),
    'orchestrator': ('/diagnostics', '/calibration/result', '/calibration/turn'),
}

LIVE_NODES: tuple[str, ...] = ('recorder', 'dynamics', 'fog', 'star_tracker',
                               'attitude_controller', 'calibrator', 'noise_estimator')
# Nodes that only follow the data; the dynamics waits when one lags too far behind.
FOLLOWERS: tuple[str, ...] = ('recorder', 'calibrator', 'noise_estimator')

# Control topics between the orchestrator and the nodes; never recorded.
COMMAND_TOPIC = '/sim/command'
STATUS_TOPIC = '/sim/status'
REPORT_TOPIC = '/sim/node_report'

# A data topic's history: a reader further behind than this many messages loses the oldest
# (the player keeps its messages in flight below it: replay.max_in_flight).
DATA_DEPTH = 10000
DATA_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=DATA_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
CONTROL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def topic(name: str) -> Topic:
    """The table entry of a topic."""
    for t in TOPICS:
        if t.name == name:
            return t
    raise KeyError(name)


def published_by(node: str) -> list[Topic]:
    """Recorded topics a node publishes."""
    return [t for t in TOPICS if t.publisher == node]


def recorded_topics(nodes: tuple[str, ...]) -> list[Topic]:
    """Topics published by the given set of nodes (the orchestrator always counts)."""
    active = set(nodes) | {'orchestrator'}
    return [t for t in TOPICS if t.publisher in active]


def expected_subscribers(name: str, nodes: tuple[str, ...]) -> int:
    """How many subscriptions a topic must have matched before the run starts."""
    n = sum(1 for node in (*nodes, 'orchestrator') if name in SUBSCRIPTIONS.get(node, ()))
    return n + (1 if 'recorder' in nodes else 0)


# Replay: the player stands in for the nodes that published the sensor topics.
REPLAY_NODES: tuple[str, ...] = ('player', 'calibrator')
# The topics the player replays (the calibrator's inputs; /clock is not one of them).
REPLAYED_TOPICS: tuple[str, ...] = ('/fog/imu', '/star_tracker/attitude', '/maneuver/phase')
