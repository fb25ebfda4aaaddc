"""calibrator: the gyros calibrated against the star tracker, and the self-diagnosis.

Runs both methods on the same data: the paper's (formulas 4-10, per maneuver segment) and
the streaming least-squares estimator of all twelve parameters with 1-sigma. Publishes the
corrected body rate on /fog/imu_calibrated (with the estimator's attitude as the
orientation, body in ECI, once it has one; with the identity calibration until the
orchestrator says "apply_calibration"; after that the estimate in use is refreshed at
every result period, so the bias's slow wander is followed), the estimates on
/calibration/result, and a verdict per FOG channel on /diagnostics.

Samples are processed strictly in stamp order (gyro, then segment start, then star
tracker at equal stamps), and only once every earlier sample of every stream is known to
have arrived, so the output never depends on arrival order (nodes.calibrator_inputs).
Without /maneuver/phase the segments come from the data.

Sensor faults (onboard.faults): the raw readings and every star-tracker sample go first
through the fast fault checks. A FOG channel found faulty is ERROR from then on and is
no longer used: both estimators go back to a copy from before the fault's onset bound
and replay the data since then without it (its parameters keep their last estimate),
the least-squares filter and the calibrated output take the body rate about that axis
from the star tracker, and /diagnostics is published at once with the fault's kind,
onset and detection time. A star-tracker dropout is reported as the status
'star_tracker' (ERROR while no valid attitude arrives); the estimators skip invalid
samples anyway.

Adaptive calibration phases (calibrator.adaptive_phases, written by the orchestrator from
the scenario): at the command "plan_turn" for time t, once every sample up to t is
handled, the turn planner (onboard.turn_planner) chooses the next turn from the
least-squares calibrator's state and publishes it on /calibration/turn stamped t.
"""

from __future__ import annotations

import math
from itertools import islice

import numpy as np
from geometry_msgs.msg import QuaternionStamped
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import Imu

from aist_selfdiag.common.quaternion import check_quaternion
from aist_selfdiag.common.units import DEG_RT_H
from aist_selfdiag.nodes.calibrator_inputs import GYRO, SEGMENT, StampOrderedInputs
from aist_selfdiag.nodes.calibrator_messages import (
    FieldReader,
    diagnostic_status,
    result_message,
    stamp_text,
    star_tracker_status,
)
from aist_selfdiag.onboard.calibration import (
    CalibrationEstimate,
    LsqCalibrator,
    PaperCalibrator,
    SegmentDetector,
    identity_estimate,
)
from aist_selfdiag.onboard.calibration.estimate import correct_rate_floats
from aist_selfdiag.onboard.diagnosis import (
    ERROR,
    LEVEL_NAMES,
    ChannelMonitor,
)
from aist_selfdiag.onboard.faults import (
    DESCRIPTION,
    EstimatorGuard,
    Fault,
    FaultDetector,
)
from aist_selfdiag.onboard.noise_levels import GyroNoiseMeter
from aist_selfdiag.onboard.nominal import (
    adaptive_angles_rad,
    adaptive_thresholds,
    diagnosis_thresholds,
    fault_thresholds,
    lsq_options,
    nominal_fog,
    nominal_star_tracker,
    planner_settings,
)
from aist_selfdiag.onboard.turn_planner import AdaptivePhase, TurnPlanner, candidate_turns
from aist_selfdiag.runtime import graph, wire
from aist_selfdiag.runtime.config import Timing, num
from aist_selfdiag.runtime.sim_node import SimNode, run_node
from aist_selfdiag.runtime.stamps import from_msg
from aist_selfdiag_msgs.msg import ManeuverPhase, SimCommand, SimStatus

DEG = math.pi / 180.0
RAD2DEG = 180.0 / math.pi
NO_ORIENTATION = np.array([-1.0] + [0.0] * 8)
_NO_ORIENTATION = tuple(NO_ORIENTATION.tolist())
_NO_ACCELERATION = (0.0, 0.0, 0.0, -1.0) + (0.0,) * 8  # linear acceleration and covariance
_ENCAP = b'\0\1\0\0'  # little-endian CDR
# header (frame 'body'), orientation, its covariance, rate, its covariance, acceleration, its
# covariance: 4 + 9 + 3 + 9 + 3 + 9 float64s
_IMU_PACK, _IMU_FID, _IMU_FID_LEN = wire._head('body', 37)
STALL_TICKS = 10  # replay: 0.1 s ticks without progress before the fallback report
MIN_BLOCK = 4  # replay: fewer gyro samples ready at once go one by one
# Replay: gyro samples handled between two spins at most. The queues are taken again in
# between, so the transport's receive buffers never fill while a long run is handled (a
# sample dropped there is resent only at the writer's next heartbeat, seconds later).
SPIN_BUDGET = 512


class CalibratorNode(SimNode):
    """Wires the calibration estimators and the channel monitor to the sensor streams."""

    side = 'onboard'

    def __init__(self) -> None:
        super().__init__('calibrator')
        p = self.params
        self.timing = Timing(p)
        fog = nominal_fog(p)
        st = nominal_star_tracker(p)
        self.nominal = fog.nominal_axes
        self.replay = bool(p.get('calibrator.replay', False))
        self.use_markers = bool(p.get('calibrator.use_markers', True))
        self.dt = (int(p['calibrator.gyro_period_ns']) / 1e9 if self.replay
                   else self.timing.dt)
        lsq = LsqCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                            fog.bias_correlation_time_s, st.sigma_cross_rad,
                            st.sigma_about_rad, st.boresight_body, **lsq_options(p))
        paper = PaperCalibrator(fog.nominal_axes, fog.arw_rad_rt_s,
                                fog.bias_instability_rad_s, st.sigma_cross_rad,
                                st.sigma_about_rad, st.boresight_body)
        self.guard = EstimatorGuard({'lsq': lsq, 'paper': paper},
                                    num(p, 'calibrator.fault_history_s'))
        # Datasheet noise of one reading at the data's own rate (a replayed bag's may differ).
        self.sigma_datasheet = fog.sigma_per_sample(self.dt)
        self.arw_datasheet = fog.arw_rad_rt_s
        self.noise_meter = GyroNoiseMeter(self.dt)
        self.noise_known = False
        self.monitor = ChannelMonitor(fog.nominal_axes, self.sigma_datasheet,
                                      diagnosis_thresholds(p))
        self.faults = FaultDetector(fog.nominal_axes, self.sigma_datasheet, self.dt,
                                    fault_thresholds(p))
        self.excluded: dict[int, Fault] = {}
        self.checkpoint_ns = -1  # stamp of the last sync/apply/finish acted on
        self.now_ns = 0  # stamp of the sample in hand
        self.detector = None
        if not self.use_markers:
            self.detector = SegmentDetector(fog.nominal_axes, on_open=self._detected_open,
                                            on_segment=self._detected_segment)
        self.applied: CalibrationEstimate = identity_estimate(fog.nominal_axes)
        self.is_applied = False
        self._set_output_covariance()
        self.inputs = StampOrderedInputs(self.timing, self.replay, self.use_markers)
        self.done_gyro_ns = 0
        self.received = 0
        self.reported = -1
        self.input_total: int | None = None  # replay: what the player says it sent
        self.next_out: dict[str, int] = {}
        self.result_ns = int(round(num(p, 'calibrator.result_period_s') * 1e9))
        self.tracking = bool(p.get('calibrator.track_after_apply', True))
        self.diag_ns = int(round(num(p, 'calibrator.diagnostics_period_s') * 1e9))
        self.status_ns = int(round(num(p, 'sim.follower_status_period_s') * 1e9))
        self.checkpoints: list[tuple[int, int, str]] = []  # (t_ns, seq, command)
        self.pub_imu = self.publisher('/fog/imu_calibrated')
        # Nobody takes the calibrated rate in a graph without a recorder or a noise
        # estimator (replay): it is then not published at all.
        self.publish_calibrated = graph.expected_subscribers('/fog/imu_calibrated',
                                                             self.graph_nodes) > 0
        # Replay without a per-sample output: the gyro samples that may go at once are
        # taken as blocks (see _gyro_block); live runs take them one by one.
        self.gyro_blocks = self.replay and not self.publish_calibrated
        self.deferred = False  # samples taken but not yet handled (replay, see work)
        self._star_since_gyro = False
        self.pub_result = self.publisher('/calibration/result')
        self.pub_diag = self.publisher('/diagnostics')
        self.planner = TurnPlanner(adaptive_thresholds(p), planner_settings(p))
        self.adaptive = adaptive_phases(p, self.planner)
        self.pub_turn = self.publisher('/calibration/turn')
        self.send_status('ready', 0, 0)
        if self.use_markers:
            self.subscribe('/maneuver/phase', ManeuverPhase, self.on_phase)
        if self.replay:
            self.create_subscription(SimStatus, graph.STATUS_TOPIC, self.on_status,
                                     graph.CONTROL_QOS)
            self._tick_done = -1
            self.player_held = -1  # messages sent when the player's window stopped it
            self.answered_held = -1
            self._still_ticks = 0
            self.create_timer(0.1, self._report_waiting,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._read_imu = FieldReader(wire.IMU_ANGULAR_VELOCITY, 'sensor_msgs/msg/Imu')
        self._read_star = FieldReader(wire.QUATERNION_STAMPED,
                                       'geometry_msgs/msg/QuaternionStamped')
        self.subscribe('/fog/imu', Imu, self.on_imu, raw=True)
        self.subscribe('/star_tracker/attitude', QuaternionStamped, self.on_star, raw=True)

    @property
    def lsq(self) -> LsqCalibrator:
        return self.guard['lsq']

    @property
    def paper(self) -> PaperCalibrator:
        return self.guard['paper']

    def _detected_open(self, kind: str, t0_s: float) -> None:
        self.guard.call(self.now_ns, 'open_segment', kind, t0_s)
        self.monitor.begin_segment(kind, int(round(t0_s * 1e9)))

    def _detected_segment(self, kind: str, t0_s: float, t1_s: float, axis: np.ndarray) -> None:
        self.guard.call(self.now_ns, 'add_segment', kind, t0_s, t1_s, axis)

    def _set_output_covariance(self) -> None:
        self.g_inv = g_inv = np.linalg.inv(self.applied.measurement_matrix)
        # reading = G w + b + a |e.w| (a: the applied asymmetric scale factors, zero when
        # unknown); the correction w = G^-1 (y - b - a |u|), u = e.G^-1 (y - b)
        self.asym = self.applied.asymmetric_correction()
        self.asym_on = bool(self.asym.any())
        self.axes_applied = self.applied.axes_body
        sigma2 = self.sigma_datasheet ** 2
        if self.excluded:
            sigma2 = sigma2.copy()
            for j in self.excluded:
                sigma2[j] = self.lsq.reference_variance(self.nominal[j]
                                                        / np.linalg.norm(self.nominal[j]))
        self.out_cov = (g_inv @ np.diag(sigma2) @ g_inv.T).reshape(-1)
        # the same as floats, for the per-sample path (_body, publish_calibrated_rate)
        self._gi = g_inv.ravel().tolist()
        self._bias = self.applied.bias_now_rad_s.tolist()
        self._asym = self.asym.tolist()
        self._axes = np.asarray(self.axes_applied, dtype=float).ravel().tolist()
        self._out_cov = self.out_cov.tolist()

    def _used_reading(self, reading: np.ndarray) -> np.ndarray:
        """The reading with each excluded channel replaced by what the applied calibration
        expects from the star tracker's body rate."""
        if not self.excluded:
            return reading
        out = reading.copy()
        w = self.lsq.reference_rate
        for j in self.excluded:
            out[j] = (self.applied.measurement_matrix[j] @ w + self.applied.bias_now_rad_s[j]
                      + self.asym[j] * abs(self.axes_applied[j] @ w))
        return out

    def _body(self, used: np.ndarray) -> tuple[float, float, float]:
        """The calibrated body rate (3,) of one used reading, rad/s (scalar arithmetic on
        the 3-vectors: _bodies' formula)."""
        y0, y1, y2 = used.tolist()
        return correct_rate_floats(self._gi, self._bias, self._asym if self.asym_on else None,
                                   self._axes, y0, y1, y2)

    def _bodies(self, used: np.ndarray) -> np.ndarray:
        """_body of each row (N, 3)."""
        w = np.matmul(self.g_inv, (used - self.applied.bias_now_rad_s)[:, :, None])[:, :, 0]
        if self.asym_on:
            u = np.abs(np.matmul(self.axes_applied, w[:, :, None])[:, :, 0])
            w = w - np.matmul(self.g_inv, (self.asym * u)[:, :, None])[:, :, 0]
        return w

    def on_fault(self, fault: Fault, t: int) -> None:
        """A fault found at t: stop using the channel, say so on /diagnostics."""
        if fault.channel is not None:
            self.guard.exclude(fault.channel, fault.onset_ns)
            self.excluded[fault.channel] = fault
            self._set_output_covariance()
        if t != self.checkpoint_ns:  # the checkpoint's own message stays the last at t
            self.publish_diagnostics(t)

    # --- inputs -----------------------------------------------------------------------
    def on_imu(self, data: bytes) -> None:
        t, w = self._read_imu(data)
        self.received += 1
        if self.gyro_blocks:
            self.inputs.add_gyro(t, w)  # made an array with its block
            self.deferred = True
            return
        self.inputs.add_gyro(t, np.array(w))
        self.process()

    def on_star(self, data: bytes) -> None:
        t, q = self._read_star(data)
        self.inputs.add_star(t, np.array(q))
        self.received += 1
        if self.gyro_blocks:
            self.deferred = True
            return
        self.process()

    def on_phase(self, msg: ManeuverPhase) -> None:
        a = msg.axis_body
        self.inputs.add_marker(from_msg(msg.header.stamp), (msg.phase_index, msg.segment_index),
                               int(round(msg.t_start * 1e9)), msg.segment,
                               np.array((a.x, a.y, a.z)), msg.t_end)
        self.received += 1
        if self.gyro_blocks:
            self.deferred = True
            return
        self.process()

    def on_status(self, msg: SimStatus) -> None:
        if msg.node != 'player':
            return
        self.work()  # what has arrived first
        if msg.state == 'done':
            self.input_total = int(msg.steps)
            self.fire_checkpoints()
        elif msg.state == 'held':
            self.player_held = max(self.player_held, int(msg.steps))
            self._answer_held()

    def has_work(self) -> bool:
        return self.deferred

    def work(self) -> None:
        """After each spin (replay): the samples taken in it, handled together, so that the
        gyro samples that may go at once form one block whatever the order in which the
        two topics' queues were taken; at most SPIN_BUDGET gyro samples before the next
        spin."""
        if self.deferred:
            self.deferred = False
            self.process()

    def on_command(self, cmd: SimCommand) -> None:
        self.work()
        if cmd.command in ('apply_calibration', 'sync', 'finish', 'plan_turn'):
            t = int(round(cmd.t_end * 1e9))
            self.checkpoints.append((t, cmd.seq, cmd.command))
            self.checkpoints.sort()
            self.fire_checkpoints()

    # --- ordering (calibrator_inputs) ---------------------------------------------------
    def process(self) -> None:
        """Handle every queued sample that may go now, then any command waiting on it."""
        if not self._drain_ready():
            self.deferred = True  # the spin budget is spent: more after the next spin
            return
        if self.checkpoints:
            self.fire_checkpoints()
        if self.replay and self.player_held > self.answered_held:
            self._answer_held()

    def _answer_held(self) -> None:
        """Replay: the player's window has stopped it (it said 'held' with the count it
        sent). Once that many messages have arrived and been handled as far as they can
        be, say so with the exact progress: the player goes on from there, or, if its next
        message still lies beyond the window (a sample here waits for one past a gap longer
        than the window), sends one more window. One answer per count received: a 'held'
        overtaken by messages sent after it needs none."""
        if self.inputs.drain_ns is not None:
            return  # finishing: the player has sent everything
        if self.received >= self.player_held > self.answered_held:
            self.answered_held = self.player_held
            if self.received != self.reported:
                self.reported = self.received
                self.send_status('waiting', 0, self.done_gyro_ns, self.received)

    def _report_waiting(self) -> None:
        """Replay, a fallback to _answer_held: no progress for STALL_TICKS ticks of this
        timer while samples wait and more have arrived since the last report; say that
        everything received is held, so that the player sends more."""
        if self.inputs.drain_ns is not None:
            return
        if self.done_gyro_ns != self._tick_done:
            self._tick_done = self.done_gyro_ns
            self._still_ticks = 0
            return
        self._still_ticks += 1
        if (self._still_ticks >= STALL_TICKS and self.received != self.reported
                and self.inputs.pending()):
            self.reported = self.received
            self.send_status('waiting', 0, self.done_gyro_ns, self.received)

    def _drain_ready(self) -> bool:
        """Handle queued samples in stamp order while they may go; False when the spin
        budget (replay blocks) ran out first."""
        inputs = self.inputs
        budget = SPIN_BUDGET if self.gyro_blocks else -1
        while True:
            head = inputs.next_ready()
            if head is None:
                return True
            kind = head[1]
            if kind == GYRO:
                n = min(inputs.ready_gyro_run(), budget) if self.gyro_blocks else 0
                if budget == 0:
                    return False
                budget -= max(n, 1) if budget > 0 else 0
                if n >= MIN_BLOCK:
                    self._gyro_block(n)
                else:
                    t, w = inputs.gyro.popleft()
                    self.handle_gyro(t, w if n == 0 else np.array(w))
            elif kind == SEGMENT:
                self.handle_segment(*inputs.segments.popleft())
            else:
                self.handle_star(*inputs.star.popleft())

    def _gyro_block(self, n: int) -> None:
        """The first n queued gyro samples (ready, before any other event), as handle_gyro
        on each in turn would take them, with the same outputs.

        Rows between two events go to every estimator as one block; a row on which
        something happens goes alone through handle_gyro: a diagnostics, result or status
        time (_due), a checkpoint, the first measured noise level, a segment opening or
        closing, and (after the fast fault checks, which run ahead) a fault or a noise
        warning. A channel excluded meanwhile needs the reference rate after the update
        at the run's first row, which that row then takes alone.
        """
        gyro = self.inputs.gyro
        items = list(islice(gyro, n))
        ts = np.fromiter((it[0] for it in items), np.int64, n)
        ys = np.array([it[1] for it in items], dtype=float)
        i = 0
        while i < n:
            k = self._plain_rows(ts, i)
            if k > i and self.detector is not None:
                k = i + self.detector.quiet_rows(ts[i:k], self._used_rows(ys[i:k]))
            if k == i:
                gyro.popleft()
                self.handle_gyro(int(ts[i]), ys[i])
                i += 1
            else:
                n_warnings = len(self.faults.warnings)
                taken, found = self.faults.add_gyros(ts[i:k], ys[i:k])
                event = bool(found) or len(self.faults.warnings) > n_warnings
                end = i + taken - int(event)
                if end > i:
                    self._rest_block(ts[i:end], ys[i:end])
                    for _ in range(end - i):
                        gyro.popleft()
                    i = end
                if not event:
                    continue
                gyro.popleft()
                t = int(ts[i])
                self.now_ns = t
                self._after_faults(t, found, n_warnings)
                self._gyro_rest(t, ys[i])
                i += 1
            if i < n and (not gyro or gyro[0][0] != ts[i]):
                return  # a checkpoint ('finish') has taken the rest in order

    def _plain_rows(self, ts: np.ndarray, i: int) -> int:
        """From row i, the first row on which something other than the estimators' work
        is due (see _gyro_block)."""
        if not self.noise_known or (self.excluded and self._star_since_gyro):
            return i
        due = [self.next_out.get(w) for w in ('diagnostics', 'result', 'status')]
        if None in due:
            return i
        limit = min(due)
        if self.checkpoints:
            t, _, command = self.checkpoints[0]
            if command != 'finish':
                limit = min(limit, t)
            elif self._input_complete(t):
                return i
        return max(i, int(np.searchsorted(ts, limit)))

    def _used_rows(self, ys: np.ndarray) -> np.ndarray:
        """_used_reading of each row."""
        if not self.excluded:
            return ys
        out = ys.copy()
        w = self.lsq.reference_rate
        for j in self.excluded:
            out[:, j] = (self.applied.measurement_matrix[j] @ w + self.applied.bias_now_rad_s[j]
                         + self.asym[j] * abs(self.axes_applied[j] @ w))
        return out

    def _rest_block(self, ts: np.ndarray, ys: np.ndarray) -> None:
        """_gyro_rest on rows on which nothing else is due, as one block."""
        t_last = int(ts[-1])
        self.now_ns = t_last
        self.noise_meter.add_many(ys)
        self.guard.call(int(ts[0]), 'add_gyros', ts, ys, self.dt)
        used = self._used_rows(ys)
        body = self._bodies(used)
        self.monitor.add_gyros(ts, body, self.dt)
        self.done_gyro_ns = t_last
        self._star_since_gyro = False
        if self.detector is not None:  # quiet rows (see _gyro_block)
            self.detector.take_quiet(ts, used, self.dt)

    def handle_gyro(self, t: int, reading: np.ndarray) -> None:
        self.now_ns = t
        n_warnings = len(self.faults.warnings)
        self._after_faults(t, self.faults.add_gyro(t, reading), n_warnings)
        self._gyro_rest(t, reading)

    def _after_faults(self, t: int, found: list[Fault], n_warnings: int) -> None:
        """What the fast fault checks found at the gyro sample t."""
        for fault in found:
            self.on_fault(fault, t)
        if len(self.faults.warnings) > n_warnings:
            self.on_noise_mismatch(self.faults.warnings[n_warnings:], t)

    def _gyro_rest(self, t: int, reading: np.ndarray) -> None:
        """handle_gyro after the fast fault checks."""
        self._star_since_gyro = False
        self.noise_meter.add(reading)
        if not self.noise_known and self.noise_meter.sigma() is not None:
            self.noise_known = True  # the first measured level, at once
            self.follow_noise_levels(t)
        self.guard.call(t, 'add_gyro', t, reading, self.dt)
        used = self._used_reading(reading)
        body = self._body(used)
        self.monitor.add_gyro(t, body, self.dt)
        if self.publish_calibrated:
            self.publish_calibrated_rate(t, body)
        self.done_gyro_ns = t
        if self.detector is not None:
            self.detector.add_gyro(t, used, self.dt)
        if self._due('diagnostics', t, self.diag_ns):
            self.follow_noise_levels(t)
            self.publish_diagnostics(t)
        if self._due('result', t, self.result_ns):
            if self.is_applied and self.tracking:
                self.apply(self.lsq.estimate())
            self.publish_results(t)
        if self._due('status', t, self.status_ns):  # replay: with the messages received
            self.send_status('running', 0, t, self.received if self.replay else 0)
        self.fire_checkpoints()

    def publish_calibrated_rate(self, t: int, body: tuple[float, float, float]) -> None:
        """/fog/imu_calibrated: the body rate with the estimator's attitude, as the CDR
        bytes wire.to_bytes makes of the Imu message (packed at once)."""
        q, cov = self.lsq.attitude_and_covariance()
        if q is None:
            q, cov = (0.0, 0.0, 0.0, 1.0), _NO_ORIENTATION
        self.pub_imu(_IMU_PACK.pack(_ENCAP, t // 1_000_000_000, t % 1_000_000_000,
                                    _IMU_FID_LEN, _IMU_FID, *q, *cov, *body,
                                    *self._out_cov, *_NO_ACCELERATION))

    def _due(self, what: str, t: int, period: int) -> bool:
        """True once per period: at its multiples (live grid) or first sample past them."""
        nxt = self.next_out.get(what)
        if nxt is None:
            nxt = (t // period) * period if t % period == 0 else (t // period + 1) * period
        if t < nxt:
            self.next_out[what] = nxt
            return False
        self.next_out[what] = (t // period + 1) * period
        return True

    def handle_segment(self, t0: int, kind: str, axis: np.ndarray, t_end: float) -> None:
        self.now_ns = t0
        self.guard.call(t0, 'add_segment', kind, t0 * 1e-9, t_end, axis)
        self.monitor.begin_segment(kind, t0)

    def handle_star(self, t: int, q: np.ndarray) -> None:
        self.now_ns = t
        self._star_since_gyro = True
        for fault in self.faults.add_star_tracker(t, q):
            self.on_fault(fault, t)
        self.guard.call(t, 'add_star_tracker', t, q)
        if self.detector is not None:
            self.detector.add_star_tracker(t, q)
        qn, _ = check_quaternion(q)
        if qn is not None:
            self.monitor.add_star_tracker(t, np.array(qn))

    def _input_complete(self, t: int) -> bool:
        """Every sample up to t has arrived (replay: all the player sent)."""
        if self.replay:
            return self.input_total is not None and self.received >= self.input_total
        return self.inputs.arrived_to(t)

    def fire_checkpoints(self) -> None:
        while self.checkpoints:
            t, seq, command = self.checkpoints[0]
            if command == 'finish':
                if not self._input_complete(t):
                    return
                self.checkpoints.pop(0)
                self.inputs.drain_to(t)
                while not self._drain_ready():
                    pass  # everything, whatever the spin budget
                if self.detector is not None:
                    self.detector.finish()
                self.monitor.finish()
                t = max(t, self.done_gyro_ns)
                self.checkpoint_ns = t
                self.publish_results(t)
                self.publish_diagnostics(t)
                self.send_status('finished', seq, t)
                continue
            if t > self.done_gyro_ns:
                return
            self.checkpoints.pop(0)
            self.checkpoint_ns = t
            if command == 'apply_calibration':
                self.is_applied = True
                self.apply(self.lsq.estimate())
                self.publish_results(t)
                self.monitor.reset()
                self.publish_diagnostics(t)
                self.send_status('applied', seq, t)
            elif command == 'plan_turn':
                self.publish_turn(t)
                self.send_status('synced', seq, t)
            else:
                self.monitor.finish()
                self.publish_results(t)
                self.publish_diagnostics(t)
                self.send_status('synced', seq, t)

    def follow_noise_levels(self, t: int) -> None:
        """Both estimators use the noise levels measured so far (formula (11) on the gyros'
        second differences and on the star-tracker innovations), not the datasheet's."""
        arw = self.noise_meter.arw()
        st = self.lsq.measured_star_tracker_sigma()
        if arw is None and st is None:
            return
        cross, about = (None, None) if st is None else st
        self.guard.call(t, 'set_noise', arw, cross, about)

    def on_noise_mismatch(self, warnings: list, t: int) -> None:
        """A channel noisier than configured from its first window: say so once, judge it
        against its measured level from now on."""
        self.monitor.sigma_ref = self.faults.reference.copy()
        for w in warnings:
            measured = w.measured_sigma_rad_s * math.sqrt(self.dt) / DEG_RT_H
            configured = w.configured_sigma_rad_s * math.sqrt(self.dt) / DEG_RT_H
            self.get_logger().warning(
                f'FOG {w.channel + 1} is {w.ratio:.1f}x noisier than configured from its '
                f'first window: measured ARW {measured:.4g} deg/sqrt(h), configured '
                f'{configured:.4g} (set fog.arw_deg_rt_h); the estimators use the measured level')
        if t != self.checkpoint_ns:
            self.publish_diagnostics(t)

    def apply(self, estimate: CalibrationEstimate) -> None:
        """Correct the following samples with this estimate."""
        self.applied = estimate
        self._set_output_covariance()

    # --- outputs ------------------------------------------------------------------------
    def publish_turn(self, t: int) -> None:
        """The next turn of the adaptive phase holding t, on /calibration/turn stamped t."""
        name, phase = next(((n, ph) for t0, t1, n, ph in self.adaptive if t0 <= t <= t1),
                           ('', None))
        if phase is None:
            self.get_logger().error(f'plan_turn at {stamp_text(t)} s: no adaptive phase then')
            return
        d = phase.next(self.lsq, t * 1e-9)
        turn = d.turn
        self.pub_turn(wire.make(
            'aist_selfdiag_msgs/msg/TurnDecision',
            header=wire.Header(stamp=wire.stamp(t), frame_id='body'), phase=name,
            turn_index=sum(1 for x in phase.decisions[:-1] if x.turn is not None),
            reason=d.reason, turn='' if turn is None else turn.name,
            axis_body=wire.vector3(turn.axis_body if turn else (0.0, 0.0, 0.0)),
            angle_rad=turn.angle_rad if turn else 0.0,
            rate_rad_s=turn.rate_rad_s if turn else 0.0,
            dwell_s=turn.dwell_s if turn else 0.0,
            duration_s=turn.duration_s(self.planner.settings.accel_rad_s2) if turn else 0.0,
            largest_name=d.largest_now[0], largest_ratio=float(d.largest_now[1]),
            candidates=list(d.predicted),
            predicted_name=[v[0] for v in d.predicted.values()],
            predicted_ratio=np.array([v[1] for v in d.predicted.values()], dtype=float),
            cpu_s=float(d.cpu_s)))

    def publish_results(self, t: int) -> None:
        for est, applied in ((self.paper.estimate(), False),
                             (self.lsq.estimate(), self.is_applied)):
            self.pub_result(result_message(est.reported(), t, 'live', applied))

    def publish_diagnostics(self, t: int) -> None:
        scale_factor, bias, misalignment = self.lsq.parameters()
        statuses = []
        for i, ch in enumerate(self.monitor.status()):
            fault = self.excluded.get(i)
            level, message = ch.level, f'{LEVEL_NAMES[ch.level]}: {ch.message}'
            if fault is not None:
                level = ERROR
                message = (f'ERROR: {DESCRIPTION[fault.kind]} found at '
                           f'{stamp_text(fault.detected_ns)} s; its data from '
                           f'{stamp_text(fault.onset_ns)} s on are not used')
            values = {
                'mismatch_deg_s': ch.mismatch_rad_s * RAD2DEG,
                'last_mismatch_deg_s': ch.last_mismatch_rad_s * RAD2DEG,
                'noise_sigma_deg_s': ch.noise_sigma_rad_s * RAD2DEG,
                'datasheet_sigma_deg_s': self.sigma_datasheet[i] * RAD2DEG,
                'segments': ch.segments,
                'scale_factor_error_ppm': scale_factor[i] * 1e6,
                'bias_deg_h': bias[i] * RAD2DEG * 3600.0,
                'alpha_arcsec': misalignment[i, 0] * RAD2DEG * 3600.0,
                'beta_arcsec': misalignment[i, 1] * RAD2DEG * 3600.0,
                'calibration_applied': self.is_applied,
                'fault': 'none' if fault is None else fault.kind,
                'fault_onset_s': '' if fault is None else stamp_text(fault.onset_ns),
                'fault_detected_s': '' if fault is None else stamp_text(fault.detected_ns),
                'fault_statistic': '' if fault is None else fault.statistic,
                'configured_arw_deg_rt_h': self.arw_datasheet[i] / DEG_RT_H,
                'arw_in_use_deg_rt_h': float(self.lsq.arw[i]) / DEG_RT_H,
            }
            warning = next((w for w in self.faults.warnings if w.channel == i), None)
            if warning is not None:
                values.update({
                    'warning': warning.kind, 'warning_s': stamp_text(warning.t_ns),
                    'warning_ratio': warning.ratio,
                    'measured_arw_deg_rt_h':
                        warning.measured_sigma_rad_s * math.sqrt(self.dt) / DEG_RT_H})
            statuses.append(diagnostic_status(level, f'fog/channel_{i + 1}', message, f'FOG{i + 1}',
                                    values))
        statuses.append(star_tracker_status(self.faults, self.lsq.star_tracker_sigma))
        msg = wire.make('diagnostic_msgs/msg/DiagnosticArray',
                        header=wire.Header(stamp=wire.stamp(t), frame_id='fog'),
                        status=statuses)
        self.pub_diag(msg)


def adaptive_phases(p: dict, planner: TurnPlanner) -> list[tuple[int, int, str, AdaptivePhase]]:
    """The run's adaptive phases, (budget start ns, budget end ns, name, phase) each:
    calibrator.adaptive_phases holds seven numbers per phase (budget start s, budget s, max
    turns, angle deg (0: the planner chooses among calibration.adaptive.angles_deg), rate
    deg/s, dwell s, diagonals 0/1), calibrator.adaptive_phase_names the names."""
    flat = [float(v) for v in p.get('calibrator.adaptive_phases', []) or []]
    names = list(p.get('calibrator.adaptive_phase_names', []) or [])
    out = []
    for k in range(len(flat) // 7):
        t0, budget, turns, angle, rate, dwell, diag = flat[7 * k:7 * k + 7]
        angles = adaptive_angles_rad(p) if angle == 0.0 else angle * DEG
        cands = candidate_turns(angles, rate * DEG, dwell, bool(diag))
        out.append((int(round(t0 * 1e9)), int(round((t0 + budget) * 1e9)),
                    names[k] if k < len(names) else f'adaptive{k + 1}',
                    AdaptivePhase(planner, cands, int(turns), budget, t0)))
    return out


def main() -> None:
    run_node(CalibratorNode)


if __name__ == '__main__':
    main()
