"""player: a recorded bag's gyro and attitude messages, replayed to the calibrator.

Publishes the bag's raw messages unchanged, in stamp order, on /fog/imu and
/star_tracker/attitude (and /maneuver/phase when the bag has it), with /clock driven from
the stamps. It runs as fast as the calibrator consumes: it stays at most
replay.window_s of bag time ahead of the calibrator's reported progress, and has at most
replay.max_in_flight messages sent that the calibrator has not said it received (its
statuses carry that count), below the data topics' history depth, so that nothing is
dropped however fast the bag's sensors are.

A gap in one stream longer than the window (a star-tracker outage) would stop both: the
calibrator holds the other stream's samples until a later sample of the gapped one
arrives, and that sample lies beyond the window. So when the window stops the player it
says 'held' on /sim/status with the number of messages sent; once the calibrator has
all of them it answers 'waiting' with that number and its exact progress. If the next
message still lies beyond the window, the calibrator cannot go on without it, and the
player grants itself one more window from the last stamp sent. A long gap costs one
such exchange per window of bag time, not one per message. When every message is out
it says 'done', with the number of messages sent.
"""

from __future__ import annotations

from rclpy.clock import Clock, ClockType

from aist_selfdiag.bag.input import open_bag
from aist_selfdiag.runtime import graph, wire
from aist_selfdiag.runtime.config import num
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag_msgs.msg import SimCommand, SimStatus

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
        self.max_in_flight = int(num(p, 'replay.max_in_flight'))
        self.received = 0  # messages the calibrator has said it received
        self.clock_ns = int(round(num(p, 'sim.clock_period_s') * 1e9))
        self.next_clock = None
        self.progress_ns = -1
        self.grant_ns = -1  # the window also counts from here (the calibrator waits)
        self.held_at = -1  # messages sent when the window last stopped the player
        self.running = False
        self.done_sent = False
        self.pub = {
            'gyro': self.publisher('/fog/imu'),
            'attitude': self.publisher('/star_tracker/attitude'),
        }
        if phase_topic is not None:
            self.pub['phase'] = self.publisher('/maneuver/phase')
        self.pub_clock = self.publisher('/clock')
        self._clock = wire.make('rosgraph_msgs/msg/Clock')
        self.create_subscription(SimStatus, graph.STATUS_TOPIC, self.on_status,
                                 graph.CONTROL_QOS)
        self.create_timer(0.5, self.repeat_done, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_status(self, msg: SimStatus) -> None:
        if msg.node == 'calibrator':
            self.progress_ns = max(self.progress_ns, int(round(msg.sim_time * 1e9)))
            self.received = max(self.received, int(msg.steps))
            if msg.state == 'waiting' and int(msg.steps) >= self.next and not self._allowed():
                # It holds everything sent and, even so, the next message lies beyond the
                # window: it waits for a sample past a gap. One more window.
                self.grant_ns = max(self.grant_ns, self.last_t)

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
        """Whether the next message lies within the window ahead of the calibrator's
        progress (or of the last grant, see the module doc), with fewer than
        max_in_flight messages on their way."""
        if self.head is None:
            return True
        if self.next - self.received >= self.max_in_flight:
            return False
        return self.head[1] - max(self.progress_ns, self.grant_ns, self.t0) <= self.window_ns

    def _held(self) -> None:
        """The window stops the player: say so once, with the count sent."""
        if self.held_at != self.next:
            self.held_at = self.next
            self.send_status('held', 0, self.last_t, self.next)

    def work(self) -> None:
        if not self.running or self.done_sent:
            return
        pub = self.pub
        for _ in range(BURST):
            if self.head is None:
                self.finish()
                return
            if not self._allowed():
                self._held()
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
