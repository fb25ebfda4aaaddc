"""dynamics: the spacecraft's rigid-body motion, the simulation clock and the lockstep.

Each control period the node waits for the controller's wheel-torque command stamped with
the period's start, integrates the period in sensor-rate steps and publishes the truth at
the end of every step the mean body rate over the step (what an integrating gyro sees), at
the star tracker's instants the attitude, and at the period's end the wheel momentum (and
/clock every sim.clock_period_s). The first samples are stamped one step after t = 0, so
every stream holds exactly its rate times the simulated duration; the wheel momentum is
also reported at t = 0.

It is a plant node: it reads the run's drawn truth (true inertia, wheels as built,
disturbances from the environment table; plant.truth) besides the nominal parameters. The
wheel momentum it publishes is what the wheels report (noise, quantisation).
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Vector3Stamped

from aist_selfdiag.plant.disturbances import Disturbances
from aist_selfdiag.plant.dynamics import SpacecraftDynamics
from aist_selfdiag.plant.environment import EnvironmentTable
from aist_selfdiag.plant.truth import disturbance_truth, spacecraft_truth, wheel_truth
from aist_selfdiag.plant.wheels import WheelModel
from aist_selfdiag.runtime import graph, wire
from aist_selfdiag.runtime.config import (
    DEG,
    ConfigError,
    RandomStream,
    Timing,
    num,
    seed_sequence,
    vec,
)
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag.runtime.stamps import from_msg
from aist_selfdiag_msgs.msg import SimCommand, SimStatus


class DynamicsNode(SimNode):
    """Integrates the spacecraft and drives simulated time in lockstep with the controller."""

    side = 'plant'

    def __init__(self) -> None:
        super().__init__('dynamics')
        p = self.params
        self.timing = Timing(p)
        q0 = vec(p, 'spacecraft.initial_attitude_xyzw', 4)
        self.wheels = WheelModel(wheel_truth(p),
                                 np.random.default_rng(seed_sequence(p, RandomStream.WHEEL_SENSOR)))
        dist = disturbance_truth(p)
        disturbance = None
        if dist is not None:
            table = EnvironmentTable.load(p['truth.environment.table'])
            disturbance = Disturbances(dist, table).torque_body
        self.sim = SpacecraftDynamics(
            spacecraft_truth(p), q0 / np.linalg.norm(q0),
            vec(p, 'truth.spacecraft.initial_rate_deg_s', 3) * DEG,
            h0=vec(p, 'truth.wheels.initial_momentum_nms', 3),
            substeps=int(p.get('sim.dynamics_substeps', 1)),
            wheels=self.wheels, disturbance=disturbance)
        self.t_ns = 0
        self.t_end_ns = 0
        self.seq = 0
        self.started = False
        self.pending: dict[int, np.ndarray] = {}
        self.followers = {n: 0 for n in graph.FOLLOWERS
                          if n == 'recorder' or n in self.graph_nodes}
        self.max_lag_ns = int(num(p, 'sim.follower_max_lag_s') * 1e9)
        self.status_every = max(1, int(round(num(p, 'sim.status_period_s') * 1e9
                                             / self.timing.control_ns)))
        self.periods = 0
        self.clock_ns = int(round(num(p, 'sim.clock_period_s') * 1e9))
        if self.clock_ns <= 0 or self.clock_ns % self.timing.control_ns:
            raise ConfigError('parameter sim.clock_period_s must be a positive whole number '
                              'of control periods')
        self.pub_clock = self.publisher('/clock')
        self.pub_att = self.publisher('/truth/attitude')
        self.pub_rate = self.publisher('/truth/angular_velocity')
        self.pub_h = self.publisher('/rw/momentum')
        self.subscribe('/rw/torque_cmd', Vector3Stamped, self.on_torque)
        self.send_status('ready', 0, 0)
        self.create_subscription(SimStatus, graph.STATUS_TOPIC, self.on_status,
                                 graph.CONTROL_QOS)
        self._att = wire.make('geometry_msgs/msg/QuaternionStamped')
        self._att.header.frame_id = 'eci'
        self._rate = wire.make('geometry_msgs/msg/Vector3Stamped')
        self._rate.header.frame_id = 'body'
        self._h = wire.make('geometry_msgs/msg/Vector3Stamped')
        self._h.header.frame_id = 'body'
        self._clock = wire.make('rosgraph_msgs/msg/Clock')

    # --- commands ---------------------------------------------------------------------
    def on_command(self, cmd: SimCommand) -> None:
        if cmd.command != 'run_until':
            return
        self.seq = cmd.seq
        self.t_end_ns = int(round(cmd.t_end * 1e9))
        if not self.started and self.t_ns == 0:
            self.publish_momentum()  # the wheels report at t = 0 too
        self.started = True
        self.advance()

    def on_status(self, msg: SimStatus) -> None:
        if msg.node in self.followers:
            self.followers[msg.node] = int(round(msg.sim_time * 1e9))
            self.advance()

    def on_torque(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        self.pending[from_msg(msg.header.stamp)] = np.array((v.x, v.y, v.z))
        self.advance()

    # --- stepping ---------------------------------------------------------------------
    def advance(self) -> None:
        """Integrate every control period whose command has arrived, up to t_end."""
        while (self.started and self.t_ns < self.t_end_ns and self.t_ns in self.pending
               and min(self.followers.values()) >= self.t_ns - self.max_lag_ns):
            torque = self.pending.pop(self.t_ns)
            dt = self.timing.dt
            for _ in range(self.timing.steps_per_control):
                mean_rate = self.sim.step(dt, torque)
                self.t_ns += self.timing.step_ns
                self.publish_truth(mean_rate)
            self.publish_period_end()
            self.periods += 1
            if self.t_ns >= self.t_end_ns:
                self.report_progress('reached')
            elif self.periods % self.status_every == 0:
                self.report_progress('running')

    def publish_truth(self, mean_rate: np.ndarray) -> None:
        # The messages are serialised when published, so their fields are set in place.
        sec, nanosec = divmod(self.t_ns, 1_000_000_000)
        stamp = self._rate.header.stamp
        stamp.sec, stamp.nanosec = sec, nanosec
        v = self._rate.vector
        v.x, v.y, v.z = mean_rate.tolist()
        self.pub_rate(self._rate)
        if self.t_ns % self.timing.st_ns == 0:
            stamp = self._att.header.stamp
            stamp.sec, stamp.nanosec = sec, nanosec
            q = self._att.quaternion
            q.x, q.y, q.z, q.w = self.sim.q.tolist()
            self.pub_att(self._att)

    def publish_period_end(self) -> None:
        stamp = wire.stamp(self.t_ns)
        if self.t_ns % self.clock_ns == 0:
            self._clock.clock = stamp
            self.pub_clock(self._clock)
        self.publish_momentum()

    def publish_momentum(self) -> None:
        """The wheel momentum as the wheels report it, body frame, at the current time."""
        self._h.header.stamp = wire.stamp(self.t_ns)
        self._h.vector = wire.vector3(self.sim.params.wheel_axes
                                      @ self.wheels.reported_momentum(self.sim.h))
        self.pub_h(self._h)

    def report_progress(self, state: str) -> None:
        self.send_status(state, self.seq, self.t_ns, self.periods)


def main() -> None:
    run_node(DynamicsNode)


if __name__ == '__main__':
    main()
