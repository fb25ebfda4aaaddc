"""Bags for replay tests, written with rosbags as another tool would write them.

write_foreign_bag makes a long good bag with known FOG errors (plant.synthetic); the case
writers (CASES, write_case) each make one defect on an otherwise good small bag and say
what reading it must give. Log times are the stamps plus a small receive latency (gyro
1.5-2.5 ms, star tracker 20-40 ms), so log order and stamp order differ across topics.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from aist_selfdiag.bag.types import typestore
from aist_selfdiag.common.units import DEG_H, DEG_RT_H
from aist_selfdiag.plant.fog import FogParams
from aist_selfdiag.plant.star_tracker import StarTrackerParams
from aist_selfdiag.plant.synthetic import (
    PlanItem,
    build_profiles,
    out_and_back_plan,
    synthetic_run,
)

IMU = 'sensor_msgs/msg/Imu'
QUATERNION = 'geometry_msgs/msg/QuaternionStamped'
VECTOR3 = 'geometry_msgs/msg/Vector3Stamped'
PHASE = 'aist_selfdiag_msgs/msg/ManeuverPhase'
IMU_TOPIC = '/imu/data'
ATTITUDE_TOPIC = '/st/attitude'
IMU_FRAME = 'imu_link'
ATTITUDE_FRAME = 'star_tracker'

STORE = typestore()
T = STORE.types


def foreign_fog(gyro_hz: float = 50.0) -> FogParams:
    """A FOG triad with errors unlike datasheet_defaults (worst scale factor on X)."""
    return FogParams(
        nominal_axes=np.eye(3),
        scale_factor_error=np.array([-2.2e-3, 1.3e-3, 0.7e-3]),
        misalignment_rad=np.array([[-2.0e-3, 1.2e-3], [1.5e-3, -2.5e-3], [0.8e-3, 1.8e-3]]),
        bias_rad_s=np.array([-3.5, 2.5, 5.0]) * DEG_H,
        bias_instability_rad_s=np.full(3, 0.02 * DEG_H),
        bias_correlation_time_s=3600.0,
        arw_rad_rt_s=np.full(3, 0.003 * DEG_RT_H),  # the datasheet noise: weights match
        rate_hz=gyro_hz,
    )


def foreign_plan() -> list[PlanItem]:
    """75 deg out and back about X, Y and Z at 1 deg/s, 45 s dwell after each turn."""
    return out_and_back_plan(angle_deg=75.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=45.0)


def small_plan() -> list[PlanItem]:
    """20 deg out and back about X at 1 deg/s, 10 s dwells (about 64 s of turning)."""
    return out_and_back_plan(angle_deg=20.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=10.0,
                             axes=(np.eye(3)[0],))


def make_run(seed: int, fog: FogParams, gyro_hz: float, st_hz: float,
             plan: Sequence[PlanItem], hold0_s: float,
             st: StarTrackerParams | None = None) -> dict:
    """plant.synthetic.synthetic_run, by default with the default star tracker (no latency,
    a noise that does not grow with the rate)."""
    return synthetic_run(seed, fog, StarTrackerParams() if st is None else st,
                         gyro_hz=gyro_hz, st_hz=st_hz, plan=plan, hold0_s=hold0_s)


# --- streams and writing -------------------------------------------------------------------
@dataclass
class Stream:
    """One topic to write: header stamps (ns), values per message, log times (ns)."""

    topic: str
    msgtype: str
    frame_id: str
    stamps: np.ndarray
    values: np.ndarray
    log_ns: np.ndarray
    frame_ids: list[str] | None = None  # per message, overriding frame_id

    def insert_after(self, index: int, stamp: int, value: np.ndarray) -> None:
        """An extra message right after message index in log order (log time + 1 ns)."""
        k = index + 1
        self.stamps = np.insert(self.stamps, k, stamp)
        self.values = np.insert(self.values, k, value, axis=0)
        self.log_ns = np.insert(self.log_ns, k, self.log_ns[index] + 1)

    def drop(self, mask: np.ndarray) -> None:
        """Removes the messages where mask is true."""
        keep = ~mask
        self.stamps, self.values, self.log_ns = (self.stamps[keep], self.values[keep],
                                                 self.log_ns[keep])


def run_streams(run: dict, seed: int, imu_topic: str = IMU_TOPIC,
                attitude_topic: str = ATTITUDE_TOPIC) -> tuple[Stream, Stream]:
    """(gyro, attitude) streams of a synthetic run, log time = stamp + receive latency."""
    rng = np.random.default_rng([seed, 7])
    tg = run['t_gyro_ns'].astype(np.int64)
    ta = run['t_st_ns'].astype(np.int64)
    gyro = Stream(imu_topic, IMU, IMU_FRAME, tg.copy(), run['readings'].copy(),
                  tg + rng.integers(1_500_000, 2_500_000, tg.size))
    att = Stream(attitude_topic, QUATERNION, ATTITUDE_FRAME, ta.copy(), run['q_st'].copy(),
                 ta + rng.integers(20_000_000, 40_000_000, ta.size))
    return gyro, att


def _header(t_ns: int, frame_id: str):
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=int(t_ns) // 1_000_000_000,
                                               nanosec=int(t_ns) % 1_000_000_000),
        frame_id=frame_id)


def _vector3(v):
    return T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def serialize(msgtype: str, t_ns: int, value, frame_id: str, var: float = 0.0) -> bytes:
    """CDR bytes of one message: Imu (angular_velocity = value, rad/s, variance var
    rad^2/s^2), QuaternionStamped (value x y z w), Vector3Stamped (value) or
    ManeuverPhase (value = segment index, t_start s, t_end s)."""
    h = _header(t_ns, frame_id)
    if msgtype == IMU:
        unreported = np.zeros(9)
        unreported[0] = -1.0
        msg = T[IMU](header=h, orientation=T['geometry_msgs/msg/Quaternion'](
                         x=0.0, y=0.0, z=0.0, w=1.0),
                     orientation_covariance=unreported, angular_velocity=_vector3(value),
                     angular_velocity_covariance=np.diag([var, var, var]).ravel(),
                     linear_acceleration=_vector3((0.0, 0.0, 0.0)),
                     linear_acceleration_covariance=unreported.copy())
    elif msgtype == QUATERNION:
        msg = T[QUATERNION](header=h, quaternion=T['geometry_msgs/msg/Quaternion'](
            x=float(value[0]), y=float(value[1]), z=float(value[2]), w=float(value[3])))
    elif msgtype == VECTOR3:
        msg = T[VECTOR3](header=h, vector=_vector3(value))
    elif msgtype == PHASE:
        index, t0, t1 = value  # segment index, start s, end s; even: hold, odd: slew
        msg = T[PHASE](header=h, phase='run', phase_index=0,
                       segment='slew' if int(index) % 2 else 'hold',
                       segment_index=int(index), t_start=float(t0), t_end=float(t1),
                       axis_body=_vector3((0.0, 0.0, 0.0)), angle_rad=0.0, rate_rad_s=0.0)
    else:
        raise ValueError(f'no writer for {msgtype}')
    return bytes(STORE.serialize_cdr(msg, msgtype))


def write_streams(path: Path, streams: Sequence[Stream], var: float = 0.0,
                  storage: StoragePlugin = StoragePlugin.MCAP,
                  compression: CompressionMode | None = None) -> Path:
    """A rosbag2 bag (version 9) with the streams, messages in log-time order.

    compression: None, or a rosbags mode (STORAGE: zstd MCAP chunks; FILE, MESSAGE).
    """
    path = Path(path)
    writer = Writer(path, version=9, storage_plugin=storage)
    if compression is not None:
        writer.set_compression(compression, CompressionFormat.ZSTD)
    with writer:
        conns = [writer.add_connection(s.topic, s.msgtype, typestore=STORE) for s in streams]
        logs = np.concatenate([s.log_ns for s in streams])
        which = np.concatenate([np.full(s.log_ns.size, i) for i, s in enumerate(streams)])
        index = np.concatenate([np.arange(s.log_ns.size) for s in streams])
        for j in np.argsort(logs, kind='stable').tolist():
            s, k = streams[which[j]], int(index[j])
            frame = s.frame_ids[k] if s.frame_ids is not None else s.frame_id
            data = serialize(s.msgtype, int(s.stamps[k]), s.values[k], frame, var)
            writer.write(conns[which[j]], int(logs[j]), data)
    return path


def sample_variance(fog: FogParams, gyro_hz: float) -> float:
    """Datasheet white-noise variance of one sample, (rad/s)^2: (ARW sqrt(f_s))^2."""
    return float(np.max(fog.arw_rad_rt_s)) ** 2 * gyro_hz


def write_foreign_bag(path: str | Path, seed: int, fog: FogParams, gyro_hz: float = 50.0,
                      st_hz: float = 8.0, imu_topic: str = IMU_TOPIC,
                      attitude_topic: str = ATTITUDE_TOPIC,
                      plan: Sequence[PlanItem] | None = None, hold0_s: float = 90.0,
                      st: StarTrackerParams | None = None) -> dict:
    """A bag like another tool's: turns about X, Y, Z (foreign_plan), no phase topic; st:
    the star tracker (default: make_run's).

    Returns the truth of the synthetic run (scale_factor_error, bias_rad_s,
    misalignment_rad, axes_body, measurement_matrix, asymmetric_scale_factor,
    time_offset_s).
    """
    run = make_run(seed, fog, gyro_hz, st_hz, foreign_plan() if plan is None else plan,
                   hold0_s, st)
    write_streams(Path(path), run_streams(run, seed, imu_topic, attitude_topic),
                  var=sample_variance(fog, gyro_hz))
    return run['truth']


# --- long high-rate bags ----------------------------------------------------------------
def high_rate_plan(duration_s: float, hold0_s: float = 100.0) -> list[PlanItem]:
    """30 deg out and back about X, Y, Z at 1 deg/s (30 s dwells, about 370 s), repeated to
    fill duration_s after a rest of hold0_s; the last dwell stretched to fill the rest."""
    one = out_and_back_plan(angle_deg=30.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=30.0)
    plan: list[PlanItem] = []
    t = hold0_s
    while True:
        _, _, t_next = build_profiles(plan + one, hold0_s)
        if t_next > duration_s:
            break
        plan += one
        t = t_next
    if plan:
        axis, angle, rate, accel, dwell = plan[-1]
        plan[-1] = (axis, angle, rate, accel, dwell + max(0.0, duration_s - t))
    return plan


@dataclass
class HighRateBag:
    """A written high-rate bag: where, its run (the good data), and what it holds.

    gaps_s: star-tracker silences [t0, t1) in s; nan_gyro / nan_attitude: samples written
    with a NaN value (the reader skips them); sent: the samples the player should send.
    """

    path: Path
    run: dict
    gaps_s: tuple[tuple[float, float], ...]
    nan_gyro: int
    nan_attitude: int
    gyro_samples: int
    attitude_samples: int

    @property
    def sent(self) -> int:
        return self.gyro_samples + self.attitude_samples


def write_high_rate_bag(path: str | Path, seed: int = 21, duration_s: float = 3200.0,
                        gyro_hz: float = 100.0, st_hz: float = 2.0,
                        gaps_s: Sequence[tuple[float, float]] = ((800.0, 840.0),
                                                                 (1700.0, 1740.0),
                                                                 (2600.0, 2640.0)),
                        nan_gyro: int = 4, nan_attitude: int = 1,
                        hold0_s: float = 100.0) -> HighRateBag:
    """A long bag as another tool would write it (/imu/data, /st/attitude, no phases):
    a fast gyro and a slow star tracker with gaps longer than replay.window_s, and a few
    NaN samples in place of good ones (spread over the bag, none inside a gap)."""
    fog = foreign_fog(gyro_hz)
    run = make_run(seed, fog, gyro_hz, st_hz, high_rate_plan(duration_s, hold0_s), hold0_s)
    gyro, att = run_streams(run, seed)
    in_gap = np.zeros(att.stamps.size, bool)
    for t0, t1 in gaps_s:
        in_gap |= (att.stamps >= int(t0 * 1e9)) & (att.stamps < int(t1 * 1e9))
    att.drop(in_gap)
    rng = np.random.default_rng([seed, 13])
    for k, i in enumerate(sorted(rng.choice(np.arange(10, gyro.stamps.size - 10), nan_gyro,
                                            replace=False).tolist())):
        gyro.values[i, k % 3] = math.nan
    for i in rng.choice(np.arange(10, att.stamps.size - 10), nan_attitude,
                        replace=False).tolist():
        att.values[i, 3] = math.nan
    write_streams(Path(path), [gyro, att], var=sample_variance(fog, gyro_hz))
    return HighRateBag(Path(path), run, tuple(gaps_s), nan_gyro, nan_attitude,
                       gyro.stamps.size - nan_gyro, att.stamps.size - nan_attitude)


# --- cases ---------------------------------------------------------------------------------
@dataclass
class BagCase:
    """A written bag and what reading it must give.

    error: words the one-line BagError names (None: the bag replays); skipped / flagged:
    the non-zero counts expected (every other count zero); run: the good data written.
    """

    path: Path
    error: tuple[str, ...] | None = None
    skipped: dict[str, int] = field(default_factory=dict)
    flagged: dict[str, int] = field(default_factory=dict)
    run: dict | None = None
    gyro_hz: float = 50.0
    st_hz: float = 8.0


def small_run(seed: int = 3, gyro_hz: float = 50.0, st_hz: float = 8.0,
              hold0_s: float = 20.0, plan: Sequence[PlanItem] | None = None) -> dict:
    """A short good run (about 84 s with small_plan)."""
    return make_run(seed, foreign_fog(gyro_hz), gyro_hz, st_hz,
                    small_plan() if plan is None else plan, hold0_s)


def _good(path: Path, seed: int = 3, **kw) -> BagCase:
    run = small_run(seed, **kw)
    write_streams(path, run_streams(run, seed))
    return BagCase(path, run=run, gyro_hz=kw.get('gyro_hz', 50.0), st_hz=kw.get('st_hz', 8.0))


def good_bag(path: Path) -> BagCase:
    """No defect."""
    return _good(path)


def missing_topic(path: Path) -> BagCase:
    """The gyro topic only: no attitude topic."""
    run = small_run()
    gyro, _ = run_streams(run, 3)
    write_streams(path, [gyro])
    return BagCase(path, error=('attitude topic', ATTITUDE_TOPIC, 'not in bag', IMU_TOPIC))


def wrong_type(path: Path) -> BagCase:
    """geometry_msgs/Vector3Stamped on the gyro topic."""
    run = small_run()
    gyro, att = run_streams(run, 3)
    gyro.msgtype = VECTOR3
    write_streams(path, [gyro, att])
    return BagCase(path, error=(IMU_TOPIC, VECTOR3, IMU))


def nonfinite(path: Path) -> BagCase:
    """3 NaN and 2 infinite gyro samples, 2 NaN quaternions (in place of good ones)."""
    run = small_run()
    gyro, att = run_streams(run, 3)
    for k, (i, v) in enumerate([(100, math.nan), (900, math.nan), (2000, math.nan),
                                (1500, math.inf), (3000, -math.inf)]):
        gyro.values[i, k % 3] = v
    att.values[50, 3] = math.nan
    att.values[400] = math.nan
    write_streams(path, [gyro, att])
    return BagCase(path, skipped={'gyro_nonfinite': 5, 'attitude_nonfinite': 2}, run=run)


def bad_quaternions(path: Path) -> BagCase:
    """4 all-zero quaternions (no solution) and 3 of norm 1.01 or 0.98 (in place)."""
    run = small_run()
    gyro, att = run_streams(run, 3)
    for i in (10, 11, 300, 500):
        att.values[i] = 0.0
    for i, s in ((20, 1.01), (250, 0.98), (600, 1.01)):
        att.values[i] *= s
    write_streams(path, [gyro, att])
    return BagCase(path, flagged={'attitude_zero': 4, 'attitude_non_unit': 3}, run=run)


def backwards(path: Path) -> BagCase:
    """Extra messages whose stamps jump back: 3 gyro (2.5 periods), 2 attitude (1.5)."""
    run = small_run()
    gyro, att = run_streams(run, 3)
    for i in (2500, 1200, 400):  # from the end, so earlier indices stay valid
        gyro.insert_after(i, int(gyro.stamps[i]) - 50_000_000, gyro.values[i])
    for i in (500, 100):
        att.insert_after(i, int(att.stamps[i]) - 187_500_000, att.values[i])
    write_streams(path, [gyro, att])
    return BagCase(path, skipped={'gyro_backwards': 3, 'attitude_backwards': 2}, run=run)


def duplicates(path: Path) -> BagCase:
    """Messages recorded twice (same stamp and payload): 3 gyro, 2 attitude."""
    run = small_run()
    gyro, att = run_streams(run, 3)
    for i in (3000, 1700, 5):
        gyro.insert_after(i, int(gyro.stamps[i]), gyro.values[i])
    for i in (600, 7):
        att.insert_after(i, int(att.stamps[i]), att.values[i])
    write_streams(path, [gyro, att])
    return BagCase(path, skipped={'gyro_duplicate': 3, 'attitude_duplicate': 2}, run=run)


GAP_S = (30.0, 60.0)  # the star tracker's silence in st_gap, s


def st_gap(path: Path) -> BagCase:
    """No attitude message from 30 s to 60 s."""
    run = small_run()
    gyro, att = run_streams(run, 3)
    t0, t1 = (int(t * 1e9) for t in GAP_S)
    att.drop((att.stamps >= t0) & (att.stamps < t1))
    write_streams(path, [gyro, att])
    return BagCase(path, flagged={'attitude_gaps': 1}, run=run)


def mcap_file(path: Path) -> Path:
    """The .mcap file of a bag directory written by write_streams."""
    return path / f'{path.name}.mcap'


def truncated(path: Path) -> BagCase:
    """A good bag whose .mcap is cut to half its bytes (metadata.yaml kept)."""
    case = _good(path)
    f = mcap_file(path)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    case.flagged = {'truncated': 1}
    return case


def cut_recording(path: Path) -> BagCase:
    """A recording cut off before metadata.yaml: the directory holds a half .mcap only."""
    case = truncated(path)
    (path / 'metadata.yaml').unlink()
    return case


def corrupt(path: Path) -> BagCase:
    """A good bag with 4 KiB of random bytes written over the middle of its .mcap."""
    _good(path)
    f = mcap_file(path)
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = np.random.default_rng(11).bytes(4096)
    f.write_bytes(bytes(data))
    return BagCase(path, error=('corrupt',))


def bare_mcap(path: Path) -> BagCase:
    """A good bag as a bare .mcap file (path gets the suffix .mcap, no metadata.yaml)."""
    case = _good(path.with_name(path.name + '_dir'))
    target = path.with_suffix('.mcap')
    shutil.move(mcap_file(case.path), target)
    shutil.rmtree(case.path)
    return replace(case, path=target)


def garbage_mcap(path: Path) -> BagCase:
    """A file named .mcap that holds no MCAP data."""
    target = path.with_suffix('.mcap')
    target.write_bytes(np.random.default_rng(5).bytes(10_000))
    return BagCase(target, error=('not an MCAP file',))


def missing_path(path: Path) -> BagCase:
    """A path that does not exist."""
    return BagCase(path / 'nothing_here', error=('not found',))


def not_a_bag(path: Path) -> BagCase:
    """A directory with no bag in it."""
    path.mkdir(parents=True)
    (path / 'notes.txt').write_text('not a bag\n')
    return BagCase(path, error=('not a bag',))


def gyro_rate_too_high(path: Path) -> BagCase:
    """A 400 Hz gyro (10 s at rest)."""
    case = _good(path, gyro_hz=400.0, hold0_s=10.0, plan=())
    return replace(case, error=('gyro rate', '400 Hz', '5 to 200 Hz'))


def st_rate_too_low(path: Path) -> BagCase:
    """A 0.5 Hz star tracker (40 s at rest)."""
    case = _good(path, st_hz=0.5, hold0_s=40.0, plan=())
    return replace(case, error=('star-tracker rate', '0.5 Hz', '1 to 20 Hz'))


CASES: dict[str, Callable[[Path], BagCase]] = {
    'good': good_bag,
    'missing_path': missing_path,
    'not_a_bag': not_a_bag,
    'garbage_mcap': garbage_mcap,
    'truncated': truncated,
    'cut_recording': cut_recording,
    'corrupt': corrupt,
    'bare_mcap': bare_mcap,
    'missing_topic': missing_topic,
    'wrong_type': wrong_type,
    'nonfinite': nonfinite,
    'bad_quaternions': bad_quaternions,
    'backwards': backwards,
    'duplicates': duplicates,
    'st_gap': st_gap,
    'gyro_rate_too_high': gyro_rate_too_high,
    'st_rate_too_low': st_rate_too_low,
}


def write_case(name: str, directory: str | Path) -> BagCase:
    """Writes case name under directory (as directory/name, plus a suffix for files)."""
    return CASES[name](Path(directory) / name)
