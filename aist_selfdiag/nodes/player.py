"""player: a recorded bag's gyro and attitude messages, replayed to the calibrator.

Publishes the bag's raw messages unchanged, in stamp order, on /fog/imu and
/star_tracker/attitude (and /maneuver/phase when the bag has it), with /clock driven from
the stamps. It runs as fast as the calibrator consumes: it stays at most
replay.window_s of bag time ahead of the calibrator's reported progress (or sends on when
the calibrator says it holds everything sent and still waits), so nothing queues up or
is dropped. When every message is out it says so on /sim/status, with the
number of messages sent.
"""

from __future__ import annotations

from geometry_msgs.msg import QuaternionStamped
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import Imu

from aist_selfdiag.bag.input import open_bag
from aist_selfdiag.runtime import graph, wire
from aist_selfdiag.runtime.config import num
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag_msgs.msg import ManeuverPhase, SimCommand, SimStatus

BURST = 256  # messages published per slice of work between spins


class PlayerNode(SimNode):
    """Replays a bag through the graph's sensor topics with flow control."""

    def __init__(self) -> None:
        super().__init__('player')
        p = self.params
        bag = open_bag(p['replay.bag'])
        imu, att = p['replay.imu_topic'], p['replay.attitude_topic']
        bag.check(imu, att)
        phase_topic = '/maneuver/phase' if p.get('replay.use_phases', True) else None
        # Stream the events (kind, stamp, ..., raw) with one of lookahead, not a list.
        self.events = bag.samples(imu, att, phase_topic)
        self.head = next(self.events, None)
        self.t0 = self.head[1] if self.head is not None else 0
        self.last_t = self.t0
        self.next = 0  # events sent
        self.window_ns = int(round(num(p, 'replay.window_s') * 1e9))
        self.clock_ns = int(round(num(p, 'sim.clock_period_s') * 1e9))
        self.next_clock = None
        self.progress_ns = -1
        self.consumer_has = 0  # messages the calibrator says it holds while it waits
        self.running = False
        self.done_sent = False
        self.pub = {
            'gyro': self.raw_publisher('/fog/imu', Imu),
            'attitude': self.raw_publisher('/star_tracker/attitude', QuaternionStamped),
        }
        if phase_topic is not None:
            self.pub['phase'] = self.raw_publisher('/maneuver/phase', ManeuverPhase)
        self.pub_clock = self.publisher('/clock')
        self._clock = wire.make('rosgraph_msgs/msg/Clock')
        self.create_subscription(SimStatus, graph.STATUS_TOPIC, self.on_status,
                                 graph.CONTROL_QOS)
        self.create_timer(0.5, self.repeat_done, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def raw_publisher(self, name: str, msg_class: type):
        """Publishes already-serialised CDR bytes, counted."""
        pub = self.create_publisher(msg_class, name, graph.DATA_QOS)
        self._pubs[name] = pub
        self.counts[name] = 0
        counts = self.counts

        def send(raw: bytes) -> None:
            pub.publish(raw)
            counts[name] += 1

        return send

    def on_status(self, msg: SimStatus) -> None:
        if msg.node == 'calibrator':
            self.progress_ns = max(self.progress_ns, int(round(msg.sim_time * 1e9)))
            if msg.state == 'waiting':
                self.consumer_has = max(self.consumer_has, int(msg.steps))

    def on_command(self, cmd: SimCommand) -> None:
        if cmd.command == 'run_until':
            self.running = True

    def has_work(self) -> bool:
        return self.running and not self.done_sent and self._allowed()

    def repeat_done(self) -> None:
        """Say 'done' again now and then, in case a reader's queue dropped it."""
        if self.done_sent:
            self.finish()

    def _allowed(self) -> bool:
        if self.head is None:
            return True
        t0 = self.t0
        t = self.head[1]
        # Within the window ahead of the calibrator; or it has all that was sent and
        # still waits (a gap in one stream longer than the window).
        return (t - max(self.progress_ns, t0) <= self.window_ns
                or self.consumer_has >= self.next)

    def work(self) -> None:
        if not self.running or self.done_sent:
            return
        pub = self.pub
        for _ in range(BURST):
            if self.head is None:
                self.finish()
                return
            if not self._allowed():
                return
            ev = self.head
            self.head = next(self.events, None)
            self.next += 1
            t = self.last_t = ev[1]
            if self.next_clock is None:
                self.next_clock = (t // self.clock_ns + 1) * self.clock_ns
            while t >= self.next_clock:
                self._clock.clock = wire.stamp(self.next_clock)
                self.pub_clock(self._clock)
                self.next_clock += self.clock_ns
            pub[ev[0]](ev[-1])

    def finish(self) -> None:
        self.done_sent = True
        sent = sum(self.counts.get(t, 0) for t in ('/fog/imu', '/star_tracker/attitude',
                                                   '/maneuver/phase'))
        self.send_status('done', 0, self.last_t, sent)


def main() -> None:
    run_node(PlayerNode)


if __name__ == '__main__':
    main()
