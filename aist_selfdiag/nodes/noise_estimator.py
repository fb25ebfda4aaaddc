"""noise_estimator: the gyro noise estimated (formula (11)) and removed from the body rate.

The calibrated body rate goes through a Kalman filter whose process model is Euler's
equations with the design inertia, the wheel command and momentum reports, and the
gravity-gradient torque modelled from the calibrator's attitude estimate (the orientation
of /fog/imu_calibrated) and the orbit. It estimates what the model lacks (unmodelled
torque, inertia and wheel errors) from the stated uncertainties under noise.*, and its
measurement variance follows formula (11) on its residuals, corrected to be unbiased.
Publishes /fog/rate_filtered (the mean rate over each sample interval, like the input,
with its 1-sigma as covariance) and /noise/estimate (that noise estimate).

A sample of (t - dt, t] is filtered only once the wheel command and momentum of the
control period holding it and the maneuver plan of its phase have arrived, so the result
does not depend on arrival order: a plan marked apply_calibration says the calibrator
applies its estimate at the phase's start, and the filter switches to it (waiting for that
applied /calibration/result) from the first sample after.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from sensor_msgs.msg import Imu

from aist_selfdiag.onboard.noise import RateKalmanFilter, gravity_gradient_model
from aist_selfdiag.onboard.nominal import design_inertia, nominal_fog
from aist_selfdiag.runtime import wire
from aist_selfdiag.runtime.config import Timing, num, orbit_params
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag.runtime.stamps import from_msg
from aist_selfdiag_msgs.msg import CalibrationResult, ManeuverPlan, SimCommand


def rate_filter_statement(p: dict) -> dict:
    """The stated uncertainties of the on-board model (noise.*) as RateKalmanFilter's
    keyword arguments."""
    return dict(
        inertia_rel_sigma=num(p, 'noise.inertia_rel_sigma'),
        inertia_product_sigma=num(p, 'noise.inertia_product_sigma_kgm2'),
        wheel_scale_sigma=num(p, 'noise.wheel_scale_sigma'),
        friction_sigma=num(p, 'noise.wheel_friction_sigma_nm'),
        friction_band_nms=num(p, 'noise.wheel_friction_band_nms'),
        viscous_sigma=num(p, 'noise.wheel_viscous_sigma_per_s'),
        momentum_sigma=num(p, 'noise.momentum_sigma_nms'),
        disturbance_sigma=num(p, 'noise.disturbance_sigma_nm'),
        disturbance_time_s=num(p, 'noise.disturbance_time_s'),
        disturbance_angle_rad=num(p, 'noise.disturbance_angle_rad'),
        noise_min_samples=int(num(p, 'noise.variance_min_samples')),
        noise_every=int(num(p, 'noise.variance_every')),
    )


class NoiseEstimatorNode(SimNode):
    """Wires formula (11) and the rate filter between the calibrated and filtered rates."""

    side = 'onboard'

    def __init__(self) -> None:
        super().__init__('noise_estimator')
        p = self.params
        self.timing = Timing(p)
        fog = nominal_fog(p)
        self.dt = self.timing.dt
        self.datasheet_var = (fog.arw_rad_rt_s ** 2) * fog.rate_hz
        self.inertia = design_inertia(p)
        self.filter = RateKalmanFilter(self.inertia, self.datasheet_var,
                                       **rate_filter_statement(p))
        self.orbit = orbit_params(p)
        self.gravity_gradient = bool(p['noise.gravity_gradient_model'])
        self.samples: deque = deque()
        self.torque: dict[int, tuple[float, ...]] = {}  # wheel command by stamp, N m
        self.momentum: dict[int, tuple[float, ...]] = {}  # reported momentum by stamp, N m s
        self.apply_ns: list[int] = []  # calibration switches still ahead, in order
        self.plans: list[tuple[int, int]] = []  # (start, end) ns of the plans received
        self.result_ns = int(round(num(p, 'calibrator.result_period_s') * 1e9))
        self.tracking = bool(p.get('calibrator.track_after_apply', True))
        self.applied: dict[int, tuple[np.ndarray, ...]] = {}
        # identity: M, b, the asymmetric scale factors a and the axes e_i (reading = M w + b
        # + a |e.w|)
        self.calibration = (fog.nominal_axes.copy(), np.zeros(3), np.zeros(3),
                            fog.nominal_axes.copy())
        self.first_switch = True
        self.checkpoints: list[tuple[int, int]] = []
        self.finish_seqs: set[int] = set()
        self.done_ns = 0
        self.estimate_ns = int(round(num(p, 'noise.estimate_period_s') * 1e9))
        self.status_ns = int(round(num(p, 'sim.follower_status_period_s') * 1e9))
        self.pub_rate = self.publisher('/fog/rate_filtered')
        self.pub_noise = self.publisher('/noise/estimate')
        self.send_status('ready', 0, 0)
        self.subscribe('/rw/torque_cmd', Vector3Stamped, self.on_torque, raw=True)
        self.subscribe('/rw/momentum', Vector3Stamped, self.on_momentum, raw=True)
        self.subscribe('/fog/imu_calibrated', Imu, self.on_rate, raw=True)
        self.subscribe('/calibration/result', CalibrationResult, self.on_calibration)
        self.subscribe('/maneuver/plan', ManeuverPlan, self.on_plan)
        self.msg = wire.make('sensor_msgs/msg/Imu')
        self.msg.header.frame_id = 'body'
        self.msg.orientation_covariance[0] = -1.0
        self.msg.linear_acceleration_covariance[0] = -1.0
        self.plan_now: tuple[int, int] | None = None  # the plan that held the last sample

    def on_torque(self, data: bytes) -> None:
        t, v = _vector3_stamped(data)
        self.torque[t] = v
        self.process()

    def on_momentum(self, data: bytes) -> None:
        t, v = _vector3_stamped(data)
        self.momentum[t] = v
        self.process()

    def on_calibration(self, msg: CalibrationResult) -> None:
        if msg.applied and msg.method == 'lsq':
            t = from_msg(msg.header.stamp)
            a = np.asarray(msg.asymmetric_scale_factor, dtype=float)
            self.applied.setdefault(t, (np.asarray(msg.measurement_matrix).reshape(3, 3),
                                        np.asarray(msg.bias_now_rad_s, dtype=float),
                                        np.where(np.isfinite(a), a, 0.0),
                                        np.asarray(msg.axes_body, dtype=float).reshape(3, 3)))
            self.process()

    def on_rate(self, data: bytes) -> None:
        """A calibrated rate (Imu CDR bytes): its orientation is the attitude estimate
        unless its covariance's first entry is negative (none yet)."""
        got = wire.stamped_floats(data, wire.IMU_TO_ANGULAR_VELOCITY)
        if got is None:
            msg = wire.deserialize(data, 'sensor_msgs/msg/Imu')
            w, q = msg.angular_velocity, msg.orientation
            got = (from_msg(msg.header.stamp),
                   (q.x, q.y, q.z, q.w, msg.orientation_covariance[0]) + (0.0,) * 8
                   + (w.x, w.y, w.z))
        t, v = got
        att = None if v[4] < 0 else np.array(v[0:4])
        self.samples.append((t, np.array(v[13:16]), att))
        self.process()

    def on_plan(self, msg: ManeuverPlan) -> None:
        """A phase's plan: whether the calibration is applied at its start (the calibrator
        publishes that applied estimate stamped there)."""
        t0, t1 = int(round(msg.t_start * 1e9)), int(round(msg.t_end * 1e9))
        self.plans.append((t0, t1))
        if msg.apply_calibration:
            self.apply_ns = sorted(set(self.apply_ns) | {t0})
        self.process()

    def planned(self, t: int) -> bool:
        """Whether the plan of the phase holding the sample (t - dt, t] has arrived."""
        now = self.plan_now
        if now is not None and now[0] < t <= now[1]:
            return True
        for t0, t1 in self.plans:
            if t0 < t <= t1:
                self.plan_now = (t0, t1)
                return True
        return False

    def on_command(self, cmd: SimCommand) -> None:
        t = int(round(cmd.t_end * 1e9))
        if cmd.command in ('sync', 'finish'):
            if cmd.command == 'finish':
                self.finish_seqs.add(cmd.seq)
            self.checkpoints.append((t, cmd.seq))
            self.fire_checkpoints()

    def process(self) -> None:
        ctrl = self.timing.control_ns
        while self.samples:
            t, z, att = self.samples[0]
            t_c = ((t - 1) // ctrl) * ctrl
            if t_c not in self.torque or t_c not in self.momentum or not self.planned(t):
                return
            if self.apply_ns and t > self.apply_ns[0] and self.apply_ns[0] not in self.applied:
                return
            self.samples.popleft()
            self.filter_sample(t, z, t_c, att)

    def filter_sample(self, t: int, z: np.ndarray, t_c: int, att: np.ndarray | None) -> None:
        if self.apply_ns and t > self.apply_ns[0]:
            t_switch = self.apply_ns.pop(0)
            self.switch_calibration(t_switch, self.applied.pop(t_switch))
        tau = self.torque[t_c]
        s = (t - self.timing.step_ns - t_c) * 1e-9
        (m0, m1, m2), (a0, a1, a2) = self.momentum[t_c], tau
        h = (m0 + a0 * s, m1 + a1 * s, m2 + a2 * s)  # the report extrapolated to t - dt
        external = None
        if self.gravity_gradient and att is not None:
            external = gravity_gradient_model(self.inertia, att, self.orbit,
                                              (t - self.timing.step_ns / 2) * 1e-9)
        rate, sigma = self.filter.step(z, self.dt, tau, h, external)
        m = self.msg
        m.header.stamp = wire.stamp(t)
        m.angular_velocity = wire.vector3(rate.tolist())
        sx, sy, sz = sigma.tolist()
        m.angular_velocity_covariance = np.array(
            (sx * sx, 0.0, 0.0, 0.0, sy * sy, 0.0, 0.0, 0.0, sz * sz))  # diag(sigma^2)
        self.pub_rate(m)
        self.done_ns = t
        ctrl = self.timing.control_ns
        if t % ctrl == 0:
            self.torque.pop(t - ctrl, None)
            self.momentum.pop(t - ctrl, None)
        if t % self.estimate_ns == 0:
            self.publish_estimate(t)
        if t % self.status_ns == 0:
            self.send_status('running', 0, t)
        self.fire_checkpoints()

    def switch_calibration(self, t: int, new: tuple[np.ndarray, ...]) -> None:
        """The input's calibration changes after t.

        The first switch (identity to estimate): the filter ran on rates with the old
        calibration's errors, which its torque and inertia states partly absorbed, so the
        rate restarts and those states keep their estimates but take back their prior
        covariance (the wheel-momentum estimate is kept), and formula (11) starts again.
        Later refreshes are small: the same reading r = M_old w_old + b_old + a_old |e_old.
        w_old| = M_new w_new + b_new + a_new |e_new.w_new|, so the rate estimate is mapped
        through the change (|e_new.w_new| taken at w_old: the change is second order).
        """
        m_old, b_old, a_old, e_old = self.calibration
        m_new, b_new, a_new, e_new = new
        if self.first_switch:
            self.first_switch = False
            self.filter.restart_rate(torque=True)
            self.filter.restart_noise()
        else:
            w_old = self.filter.x[:3].copy()
            r = m_old @ w_old + b_old + a_old * np.abs(e_old @ w_old)
            self.filter.x[:3] = np.linalg.solve(m_new, r - b_new - a_new * np.abs(e_new @ w_old))
        self.calibration = new
        if self.tracking:
            self.apply_ns.append((t // self.result_ns + 1) * self.result_ns)

    def fire_checkpoints(self) -> None:
        self.checkpoints.sort()
        while self.checkpoints and self.checkpoints[0][0] <= self.done_ns:
            t, seq = self.checkpoints.pop(0)
            if seq in self.finish_seqs:  # at the end nothing lies beyond t; a sync may
                self.publish_estimate(t)  # come when later samples are already filtered
            self.send_status('finished' if seq in self.finish_seqs else 'synced', seq, t)

    def publish_estimate(self, t: int) -> None:
        m = self.filter.residual_moments
        var = self.filter.noise_variance if m.n else np.full(3, math.nan)
        self.pub_noise(wire.make(
            'aist_selfdiag_msgs/msg/NoiseEstimate',
            header=wire.Header(stamp=wire.stamp(t), frame_id='body'), samples=int(m.n),
            mean_rad_s=np.asarray(m.mean if m.n else np.full(3, math.nan), float),
            variance_rad2_s2=np.asarray(var, float),
            sigma_rad_s=np.sqrt(np.asarray(var, float))))



def _vector3_stamped(data: bytes) -> tuple[int, tuple[float, float, float]]:
    """(stamp ns, vector) of Vector3Stamped CDR bytes."""
    got = wire.stamped_floats(data, wire.VECTOR3_STAMPED)
    if got is not None:
        return got
    msg = wire.deserialize(data, 'geometry_msgs/msg/Vector3Stamped')
    v = msg.vector
    return from_msg(msg.header.stamp), (v.x, v.y, v.z)


def main() -> None:
    run_node(NoiseEstimatorNode)


if __name__ == '__main__':
    main()
