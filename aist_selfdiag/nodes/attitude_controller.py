"""attitude_controller: quaternion feedback with integral term on the reaction wheels.

At every control instant t_c it waits, deterministically, for the FOG sample stamped t_c,
the star-tracker sample at or just before t_c, the wheel momentum reported at t_c and a
maneuver plan covering t_c; then it estimates the attitude (last valid star-tracker
attitude propagated with the body rates), computes the wheel-torque command for
[t_c, t_c + period) and publishes it stamped t_c. It states the maneuver segment in
progress on /maneuver/phase and the reference attitude on /attitude/reference at every
control instant. At t = 0, before any sample exists,
it commands zero torque.

It is on-board software: it knows the design inertia and the nominal mounting, and flies on
the body rate of onboard.rate_source: the raw readings through the nominal axes until a
calibration is applied, then through the applied calibration. A plan marked
apply_calibration (the orchestrator has had the calibrator apply its estimate at the
plan's start, t_a) makes it wait for that applied /calibration/result (least squares,
stamped t_a) before its first command after t_a; with calibrator.track_after_apply the
refresh the calibrator applies at each result period g (stamped g) is flown from
t_c >= g + controller.calibration_latency_s, waiting for it if it has not come yet. A FOG
channel its own run of the self-diagnosis' fault checks finds faulty is replaced by the
star-tracker rate about that axis from the sample that decided the fault on.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
from sensor_msgs.msg import Imu

from aist_selfdiag.common.quaternion import qexp, qmul
from aist_selfdiag.onboard.calibration import star_tracker_covariance
from aist_selfdiag.onboard.control import AttitudeController, ManeuverSequencer
from aist_selfdiag.onboard.faults import FaultDetector
from aist_selfdiag.onboard.nominal import (
    controller_params,
    fault_thresholds,
    nominal_fog,
    nominal_star_tracker,
)
from aist_selfdiag.onboard.rate_source import BodyRateSource
from aist_selfdiag.runtime import wire
from aist_selfdiag.runtime.config import Timing, num, vec
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag.runtime.stamps import from_msg
from aist_selfdiag_msgs.msg import CalibrationResult, ManeuverPlan


class AttitudeControllerNode(SimNode):
    """Wires the controller and the maneuver sequencer to the sensors and the wheels."""

    side = 'onboard'

    def __init__(self) -> None:
        super().__init__('attitude_controller')
        p = self.params
        self.timing = Timing(p)
        self.cparams = controller_params(p)
        self.controller = AttitudeController(self.cparams)
        fog, st = nominal_fog(p), nominal_star_tracker(p)
        detector = FaultDetector(fog.nominal_axes, fog.sigma_per_sample(self.timing.dt),
                                 self.timing.dt, fault_thresholds(p))
        self.rates = BodyRateSource(
            fog.nominal_axes, detector,
            star_tracker_covariance(st.sigma_cross_rad, st.sigma_about_rad, st.boresight_body),
            replace_faulty=bool(p['controller.replace_faulty_channels']))
        q0 = vec(p, 'spacecraft.initial_attitude_xyzw', 4)
        self.q_initial = q0 / np.linalg.norm(q0)
        self.result_ns = int(round(num(p, 'calibrator.result_period_s') * 1e9))
        self.tracking = bool(p.get('calibrator.track_after_apply', True))
        self.latency_ns = int(round(num(p, 'controller.calibration_latency_s') * 1e9))
        self.t_c = 0
        self.t_fed = 0                       # samples up to here went to the rate source
        self.fog: dict[int, np.ndarray] = {}  # raw readings by stamp, until fed
        self.star: deque = deque()            # (stamp, quaternion) until fed
        self.body: dict[int, np.ndarray] = {}  # body rates by stamp, since the last fix
        self.momentum: dict[int, np.ndarray] = {}
        self.applied: dict[int, CalibrationResult] = {}  # first applied lsq result per stamp
        self.apply_ns: int | None = None
        self.st_valid: tuple[int, np.ndarray] | None = None
        self.st_latest = -1
        self.plans: list[ManeuverPlan] = []
        self.sequencer: ManeuverSequencer | None = None
        self.active_phase = -1
        self.q_hold = self.q_initial
        self.pub_cmd = self.publisher('/rw/torque_cmd')
        self.pub_phase = self.publisher('/maneuver/phase')
        self.pub_ref = self.publisher('/attitude/reference')
        self.ref_msg = wire.make('geometry_msgs/msg/QuaternionStamped')
        self.ref_msg.header.frame_id = 'eci'
        self.subscribe('/fog/imu', Imu, self.on_fog)
        self.subscribe('/star_tracker/attitude', QuaternionStamped, self.on_star_tracker)
        self.subscribe('/rw/momentum', Vector3Stamped, self.on_momentum)
        self.subscribe('/maneuver/plan', ManeuverPlan, self.on_plan)
        self.subscribe('/calibration/result', CalibrationResult, self.on_calibration)

    def expected_publishers(self, name: str) -> int:
        # Without a calibrator in the graph it flies on the nominal axes throughout.
        if name == '/calibration/result':
            return 1 if 'calibrator' in self.graph_nodes else 0
        return 1

    # --- inputs -----------------------------------------------------------------------
    def on_fog(self, msg: Imu) -> None:
        w = msg.angular_velocity
        self.fog[from_msg(msg.header.stamp)] = np.array((w.x, w.y, w.z))
        self.try_control()

    def on_star_tracker(self, msg: QuaternionStamped) -> None:
        t = from_msg(msg.header.stamp)
        q = msg.quaternion
        self.star.append((t, np.array((q.x, q.y, q.z, q.w))))
        self.st_latest = t
        self.try_control()

    def on_momentum(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        self.momentum[from_msg(msg.header.stamp)] = np.array((v.x, v.y, v.z))
        self.try_control()

    def on_plan(self, msg: ManeuverPlan) -> None:
        self.plans.append(msg)
        self.try_control()

    def on_calibration(self, msg: CalibrationResult) -> None:
        if msg.method == 'lsq' and msg.applied:
            self.applied.setdefault(from_msg(msg.header.stamp), msg)
            self.try_control()

    # --- control ----------------------------------------------------------------------
    def plan_at(self, t_s: float) -> ManeuverPlan | None:
        for plan in self.plans:
            if plan.t_start <= t_s < plan.t_end:
                return plan
        return None

    def calibration_due(self, t_c: int) -> int | None:
        """Stamp of the applied calibration to fly on at t_c (None: the nominal axes)."""
        if self.apply_ns is None or t_c <= self.apply_ns:
            return None
        if not self.tracking:
            return self.apply_ns
        g = ((t_c - self.latency_ns) // self.result_ns) * self.result_ns
        return g if g > self.apply_ns else self.apply_ns

    def try_control(self) -> None:
        while True:
            t_c = self.t_c
            plan = self.plan_at(t_c * 1e-9)
            if plan is None:
                return
            if t_c > 0 and (t_c not in self.fog or t_c not in self.momentum
                            or self.st_latest < self.timing.last_st_stamp(t_c)):
                return
            if plan.apply_calibration and t_c >= int(round(plan.t_start * 1e9)):
                self.apply_ns = int(round(plan.t_start * 1e9))
            due = self.calibration_due(t_c)
            if due is not None and due != self.rates.applied_ns:
                if due not in self.applied:
                    return
                self._fly_on(due)
            self.control(t_c, plan)
            self.t_c += self.timing.control_ns

    def _fly_on(self, t_ns: int) -> None:
        msg = self.applied[t_ns]
        self.rates.apply(np.asarray(msg.measurement_matrix, float),
                         np.asarray(msg.bias_now_rad_s, float), t_ns,
                         np.asarray(msg.asymmetric_scale_factor, float),
                         np.asarray(msg.axes_body, float).reshape(3, 3))
        self.applied = {t: m for t, m in self.applied.items() if t >= t_ns}

    def feed(self, t_c: int) -> None:
        """Every raw sample up to t_c to the rate source, in stamp order (gyro first)."""
        step = self.timing.step_ns
        t = self.t_fed + step
        while t <= t_c:
            while self.star and self.star[0][0] < t:
                self._star(*self.star.popleft())
            self.body[t], _ = self.rates.add_gyro(t, self.fog.pop(t))
            while self.star and self.star[0][0] == t:
                self._star(*self.star.popleft())
            t += step
        while self.star and self.star[0][0] <= t_c:
            self._star(*self.star.popleft())
        self.t_fed = t_c

    def _star(self, t: int, q: np.ndarray) -> None:
        self.rates.add_star_tracker(t, q)
        n = float(np.linalg.norm(q))
        if n > 0.5:
            self.st_valid = (t, q / n)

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
        """Last valid star-tracker attitude propagated to t_c with the body rates."""
        if self.st_valid is None:
            return self.q_hold
        t_s, q = self.st_valid
        x, y, z, w = q.tolist()
        n = math.sqrt(x * x + y * y + z * z + w * w)
        q = [x / n, y / n, z / n, w / n]
        dt = self.timing.dt
        t = t_s + self.timing.step_ns
        while t <= t_c:
            b0, b1, b2 = self.body[t].tolist()
            q = qmul(q, qexp(b0 * dt, b1 * dt, b2 * dt))
            t += self.timing.step_ns
        return np.array(q)

    def control(self, t_c: int, plan: ManeuverPlan) -> None:
        if plan.phase_index != self.active_phase:
            self.start_phase(plan)
        t_s = t_c * 1e-9
        self.announce_segment(plan, t_c)
        q_ref, w_ref, a_ref = self.sequencer.reference(t_s, horizon_s=self.timing.control_ns * 1e-9)
        self.ref_msg.header.stamp = wire.stamp(t_c)
        self.ref_msg.quaternion = wire.quaternion(q_ref)
        self.pub_ref(self.ref_msg)
        if t_c == 0:
            tau = np.zeros(3)  # no measurement exists before the first sample
        else:
            self.feed(t_c)
            q_est = self.attitude_estimate(t_c)
            tau = self.controller.command(t_s, q_est, self.body[t_c], q_ref, w_ref, a_ref,
                                          self.momentum.pop(t_c))
        keep = self.st_valid[0] if self.st_valid is not None else t_c
        self.body = {t: w for t, w in self.body.items() if t > min(keep, t_c)}
        self.momentum = {t: h for t, h in self.momentum.items() if t > t_c}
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
