"""fog: three single-axis fibre-optic gyros reading the spacecraft's mean body rate.

For each truth sample (the mean body rate over the last sample interval) it publishes one
sensor_msgs/Imu whose angular_velocity.x/y/z are the readings of FOG 1, 2, 3 along their
own sensitive axes (frame_id "fog"); orientation and linear acceleration are unreported.
The scenario's FOG faults (parameter truth.faults.events, see plant.faults) act on the
readings after the model has drawn them.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Vector3Stamped

from aist_selfdiag.plant.faults import PARAM, FogFaults, from_param
from aist_selfdiag.plant.fog import FogModel
from aist_selfdiag.plant.truth import fog_truth
from aist_selfdiag.runtime import wire
from aist_selfdiag.runtime.config import RandomStream, Timing, seed_sequence
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag.runtime.stamps import from_msg


class FogNode(SimNode):
    """Wires the FOG model between /truth/angular_velocity and /fog/imu."""

    side = 'plant'

    def __init__(self) -> None:
        super().__init__('fog')
        params = fog_truth(self.params)
        self.dt = Timing(self.params).dt
        self.model = FogModel(params, np.random.default_rng(
            seed_sequence(self.params, RandomStream.FOG)))
        self.faults = FogFaults(from_param(self.params.get(PARAM)))
        self.pub = self.publisher('/fog/imu')
        self.subscribe('/truth/angular_velocity', Vector3Stamped, self.on_rate)
        self.msg = wire.make('sensor_msgs/msg/Imu')
        self.msg.header.frame_id = 'fog'
        self.msg.orientation_covariance[0] = -1.0
        self.msg.linear_acceleration_covariance[0] = -1.0
        self.msg.angular_velocity_covariance = np.diag(params.arw_rad_rt_s ** 2
                                                       / self.dt).reshape(-1)

    def on_rate(self, truth: Vector3Stamped) -> None:
        v = truth.vector
        reading = self.model.sample((v.x, v.y, v.z), self.dt)
        t = from_msg(truth.header.stamp)
        if self.faults:
            reading = self.faults.apply(t, reading, self.model.white_noise)
        # The message is serialised when published, so its fields are set in place.
        stamp = self.msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(t, 1_000_000_000)
        v = self.msg.angular_velocity
        v.x, v.y, v.z = reading.tolist()
        self.pub(self.msg)


def main() -> None:
    run_node(FogNode)


if __name__ == '__main__':
    main()
