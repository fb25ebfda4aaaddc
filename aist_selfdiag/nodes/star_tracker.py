"""star_tracker: body attitude with small-rotation noise at the star tracker's rate.

A sample stamped t shows the attitude at its exposure's mid-time, t minus the star
tracker's latency (interpolated between the last two true attitudes), with a noise that
grows with the body rate (plant.star_tracker).

It measures each /truth/attitude sample (published at the tracker's rate). A sample with no
valid solution (body rate, from the last two attitudes, above the tracker's limit) is still
published, with the quaternion set to all zeros, so downstream nodes know the sample exists
and is invalid. During a scenario's star-tracker dropout (parameter truth.faults.events, see
plant.faults) every sample is such a "no solution" sample; the model still draws its
noise, so the random stream is the same as without the dropout.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import QuaternionStamped

from aist_selfdiag.plant.faults import PARAM, StarTrackerFaults, from_param
from aist_selfdiag.plant.star_tracker import StarTrackerModel, rate_and_exposure
from aist_selfdiag.plant.truth import star_tracker_truth
from aist_selfdiag.runtime import wire
from aist_selfdiag.runtime.config import RandomStream, Timing, seed_sequence
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag.runtime.stamps import from_msg

NO_SOLUTION = (0.0, 0.0, 0.0, 0.0)


class StarTrackerNode(SimNode):
    """Wires the star-tracker model between /truth/attitude and /star_tracker/attitude."""

    side = 'plant'

    def __init__(self) -> None:
        super().__init__('star_tracker')
        self.timing = Timing(self.params)
        rng = np.random.default_rng(seed_sequence(self.params, RandomStream.STAR_TRACKER))
        self.model = StarTrackerModel(star_tracker_truth(self.params), rng)
        self.faults = StarTrackerFaults(from_param(self.params.get(PARAM)))
        self.pub = self.publisher('/star_tracker/attitude')
        self.subscribe('/truth/attitude', QuaternionStamped, self.on_attitude)
        self.prev: tuple[float, ...] | None = None
        self.msg = wire.make('geometry_msgs/msg/QuaternionStamped')
        self.msg.header.frame_id = 'eci'

    def on_attitude(self, truth: QuaternionStamped) -> None:
        q = truth.quaternion
        q_true = (q.x, q.y, q.z, q.w)
        prev, self.prev = self.prev, q_true
        omega, q_exposure = rate_and_exposure(prev, q_true, self.timing.st_ns / 1e9,
                                              self.model.params.latency_s)
        meas = self.model.measure(q_exposure, omega)
        t = from_msg(truth.header.stamp)
        if self.faults.dropout(t):
            meas = None
        # The message is serialised when published, so its fields are set in place.
        stamp = self.msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(t, 1_000_000_000)
        out = self.msg.quaternion
        out.x, out.y, out.z, out.w = NO_SOLUTION if meas is None else meas.tolist()
        self.pub(self.msg)


def main() -> None:
    run_node(StarTrackerNode)


if __name__ == '__main__':
    main()
