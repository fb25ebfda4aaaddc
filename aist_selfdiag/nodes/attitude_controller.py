"""attitude_controller: quaternion feedback with integral term on the reaction wheels.

At every control instant t_c it waits, deterministically, for the FOG sample stamped t_c,
the star-tracker sample at or just before t_c and a maneuver plan covering t_c; then it
estimates the attitude (last valid star-tracker attitude propagated with the gyro rates),
computes the wheel-torque command for [t_c, t_c + period) and publishes it stamped t_c.
It states the maneuver segment in progress on /maneuver/phase at every control instant.
At t = 0, before any sample exists, it commands zero torque.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import QuaternionStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu

from aist_selfdiag.onboard.control import AttitudeController, ManeuverSequencer
from aist_selfdiag.runtime import wire
from aist_selfdiag.runtime.config import Timing, controller_params, num, vec
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag.runtime.stamps import from_msg
from aist_selfdiag_msgs.msg import ManeuverPlan


class AttitudeControllerNode(SimNode):
    """Wires the controller and the maneuver sequencer to the sensors and the wheels."""

    def __init__(self) -> None:
        super().__init__('attitude_controller')
        p = self.params
        self.timing = Timing(p)
        self.cparams = controller_params(p)
        self.controller = AttitudeController(self.cparams)
        self.nominal_inv = np.linalg.inv(vec(p, 'fog.nominal_axes', 9).reshape(3, 3))
        q0 = vec(p, 'spacecraft.initial_attitude_xyzw', 4)
        self.q_initial = q0 / np.linalg.norm(q0)
        self.h_est = vec(p, 'wheels.initial_momentum_nms', 3)
        self.torque_limit = num(p, 'wheels.torque_limit_nm')
        self.t_c = 0
        self.fog: dict[int, np.ndarray] = {}
        self.st_valid: tuple[int, np.ndarray] | None = None
        self.st_latest = -1
        self.plans: list[ManeuverPlan] = []
        self.sequencer: ManeuverSequencer | None = None
        self.active_phase = -1
        self.q_hold = self.q_initial
        self.pub_cmd = self.publisher('/rw/torque_cmd')
        self.pub_phase = self.publisher('/maneuver/phase')
        self.subscribe('/fog/imu', Imu, self.on_fog)
        self.subscribe('/star_tracker/attitude', QuaternionStamped, self.on_star_tracker)
        self.subscribe('/maneuver/plan', ManeuverPlan, self.on_plan)

    # --- inputs -----------------------------------------------------------------------
    def on_fog(self, msg: Imu) -> None:
        w = msg.angular_velocity
        self.fog[from_msg(msg.header.stamp)] = self.nominal_inv @ np.array((w.x, w.y, w.z))
        self.try_control()

    def on_star_tracker(self, msg: QuaternionStamped) -> None:
        t = from_msg(msg.header.stamp)
        q = msg.quaternion
        quat = np.array((q.x, q.y, q.z, q.w))
        if np.linalg.norm(quat) > 0.5:
            self.st_valid = (t, quat / np.linalg.norm(quat))
        self.st_latest = t
        self.try_control()

    def on_plan(self, msg: ManeuverPlan) -> None:
        self.plans.append(msg)
        self.try_control()

    # --- control ----------------------------------------------------------------------
    def plan_at(self, t_s: float) -> ManeuverPlan | None:
        for plan in self.plans:
            if plan.t_start <= t_s < plan.t_end:
                return plan
        return None

    def try_control(self) -> None:
        while True:
            t_c = self.t_c
            if t_c > 0 and (t_c not in self.fog
                            or self.st_latest < self.timing.last_st_stamp(t_c)):
                return
            plan = self.plan_at(t_c * 1e-9)
            if plan is None:
                return
            self.control(t_c, plan)
            self.t_c += self.timing.control_ns

    def start_phase(self, plan: ManeuverPlan) -> None:
        if self.sequencer is not None:
            self.q_hold = self.sequencer.q_final
        slews = [dict(kind=s.kind, axis=np.array((s.axis.x, s.axis.y, s.axis.z)),
                      angle_rad=s.angle_rad, rate_rad_s=s.rate_rad_s, dwell_s=s.dwell_s)
                 for s in plan.slews]
        self.sequencer = ManeuverSequencer(self.q_hold, plan.t_start, plan.start_delay_s,
                                           slews, self.cparams.max_accel_rad_s2,
                                           self.q_initial)
        self.active_phase = plan.phase_index

    def attitude_estimate(self, t_c: int) -> np.ndarray:
        """Last valid star-tracker attitude propagated to t_c with the gyro mean rates."""
        if self.st_valid is None:
            return self.q_hold
        t_s, q = self.st_valid
        rot = Rotation.from_quat(q)
        dt = self.timing.dt
        t = t_s + self.timing.step_ns
        while t <= t_c:
            rot = rot * Rotation.from_rotvec(self.fog[t] * dt)
            t += self.timing.step_ns
        return rot.as_quat()

    def control(self, t_c: int, plan: ManeuverPlan) -> None:
        if plan.phase_index != self.active_phase:
            self.start_phase(plan)
        t_s = t_c * 1e-9
        self.announce_segment(plan, t_c)
        q_ref, w_ref, a_ref = self.sequencer.reference(t_s, horizon_s=self.timing.control_ns * 1e-9)
        if t_c == 0:
            tau = np.zeros(3)  # no measurement exists before the first sample
        else:
            q_est = self.attitude_estimate(t_c)
            tau = self.controller.command(t_s, q_est, self.fog[t_c], q_ref, w_ref, a_ref,
                                          self.h_est)
        self.h_est = self.h_est + np.clip(tau, -self.torque_limit, self.torque_limit) \
            * (self.timing.control_ns * 1e-9)
        keep = self.st_valid[0] if self.st_valid is not None else t_c
        self.fog = {t: w for t, w in self.fog.items() if t > min(keep, t_c)}
        msg = wire.make('geometry_msgs/msg/Vector3Stamped', vector=wire.vector3(tau))
        msg.header = wire.Header(stamp=wire.stamp(t_c), frame_id='body')
        self.pub_cmd(msg)

    def announce_segment(self, plan: ManeuverPlan, t_c: int) -> None:
        """The segment in progress at t_c; every control instant, so followers can tell
        which segment each sample (t_c - period, t_c] belongs to without waiting."""
        index, kind, t0, t1, axis, angle, rate = self.sequencer.segment(t_c * 1e-9)
        msg = wire.make(
            'aist_selfdiag_msgs/msg/ManeuverPhase',
            header=wire.Header(stamp=wire.stamp(t_c), frame_id='body'),
            phase=plan.phase, phase_index=plan.phase_index, segment=kind,
            segment_index=index, t_start=float(max(t0, plan.t_start)),
            t_end=float(min(t1, plan.t_end)), axis_body=wire.vector3(axis),
            angle_rad=float(angle), rate_rad_s=float(rate))
        self.pub_phase(msg)


def main() -> None:
    run_node(AttitudeControllerNode)


if __name__ == '__main__':
    main()
