"""Gyro and star-tracker telemetry in CSV, converted to a rosbag2 MCAP bag for --replay.

    python scripts/import_telemetry.py --gyro gyro.csv --attitude st.csv --out BAG \\
        --gyro-unit deg/s --quat-order scalar-first [--time-format iso] ...

Input: two CSV files with a header row (lines before it starting with '#' are skipped),
one sample per row. Each has a time column (``--time-column``, default ``time``) holding
seconds (a decimal number, any origin) or ISO 8601 date-times (``2024-05-01T10:00:00.125Z``,
up to nanoseconds; a time without a zone is UTC); ``--time-format auto`` (default) takes
whichever the first data row holds. The gyro file has the three FOG readings, each along
its own sensitive axis (``--gyro-columns``, in FOG 1, 2, 3 order); the attitude file the
star tracker's quaternion (``--quat-columns``, in the order the file stores them, with
``--quat-order`` saying whether the scalar part comes first or last). Without the column
options the file's other columns, in file order, must be exactly three or four.

Output: a rosbag2 bag (MCAP, version 9) with sensor_msgs/Imu on /fog/imu (angular_velocity
in rad/s, frame_id ``fog``; orientation and acceleration marked unreported, rate covariance
zero: unknown) and geometry_msgs/QuaternionStamped on /star_tracker/attitude (x y z w,
frame_id ``eci``), header stamp and log time both the row's time in ns. The rows are written
in file order per file; a time that goes back or repeats is kept and left to the replay's
reader, which skips and counts it.

Bad rows (a wrong number of fields, a field that is not a number or not finite, a time
that cannot be read) are counted and left out. A file that cannot be parsed (not found,
not text, a CSV syntax error, no header, a named column missing, no good row, or more bad
rows than good: wrong columns or delimiter) is exit 2 with one line naming the file and
the row. The written bag is then read back as --replay reads it (open_bag: topics, types,
rates); a bag it refuses is removed, exit 2.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import math
import re
import shutil
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from heapq import merge
from pathlib import Path
from typing import NoReturn

import numpy as np

from aist_selfdiag.common.units import DEG, DEG_H

IMU_TOPIC = '/fog/imu'
ATTITUDE_TOPIC = '/star_tracker/attitude'
IMU_FRAME = 'fog'
ATTITUDE_FRAME = 'eci'
RATE_UNITS = {'rad/s': 1.0, 'deg/s': DEG, 'deg/h': DEG_H}  # rad/s per unit
QUAT_ORDERS = ('scalar-first', 'scalar-last')
TIME_FORMATS = ('auto', 'seconds', 'iso')
EXAMPLES = 3  # bad rows named in the summary
_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
_ISO_FRACTION = re.compile(r'^(.*T\d\d:\d\d:\d\d|.* \d\d:\d\d:\d\d)[.,](\d{1,9})(.*)$')
_SECONDS = re.compile(r'^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$')


class TelemetryError(Exception):
    """A file that cannot be converted; str(err) is one line for the user."""


# --- fields --------------------------------------------------------------------------------
def seconds_ns(text: str) -> int:
    """A decimal number of seconds as integer ns, exactly (no float rounding); ValueError."""
    s = text.strip()
    if not _SECONDS.match(s):
        raise ValueError(f'time {text!r} is not a number of seconds')
    try:
        return int((Decimal(s) * 1_000_000_000).to_integral_value())
    except InvalidOperation:
        raise ValueError(f'time {text!r} is not a number of seconds') from None


def iso_ns(text: str) -> int:
    """An ISO 8601 date-time as integer ns since the Unix epoch, up to ns; no zone: UTC."""
    s = text.strip()
    m = _ISO_FRACTION.match(s)
    frac_ns = 0
    if m:
        s = m.group(1) + m.group(3)
        frac_ns = int(m.group(2).ljust(9, '0'))
    try:
        t = dt.datetime.fromisoformat(s)
    except ValueError:
        raise ValueError(f'time {text!r} is not an ISO 8601 date-time') from None
    if 'T' not in s and ' ' not in s:
        raise ValueError(f'time {text!r} has no time of day')
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    d = t - _EPOCH
    return (d.days * 86_400 + d.seconds) * 1_000_000_000 + d.microseconds * 1000 + frac_ns


def number(text: str) -> float:
    """A finite float; ValueError."""
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f'{text.strip()!r} is not finite')
    return x


# --- one file ------------------------------------------------------------------------------
@dataclass
class Spec:
    """How to read one file: its time column and format, its value columns (file order)."""

    kind: str                   # 'gyro' or 'attitude' (for messages)
    width: int                  # value columns wanted: 3 or 4
    time_column: str = 'time'
    time_format: str = 'auto'
    columns: Sequence[str] | None = None
    delimiter: str = ','


@dataclass
class Table:
    """The good rows of one file: times (ns, file order), values, and what was left out."""

    path: Path
    columns: list[str]
    time_format: str
    t_ns: list[int] = field(default_factory=list)
    values: list[list[float]] = field(default_factory=list)
    rows: int = 0               # data rows seen
    bad: int = 0
    examples: list[str] = field(default_factory=list)  # 'row N: why', the first few

    def reject(self, row: int, why: str) -> None:
        self.bad += 1
        if len(self.examples) < EXAMPLES:
            self.examples.append(f'row {row}: {why}')


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    """(1-based line number, text) with decoding errors named by line."""
    try:
        f = path.open('rb')
    except OSError as exc:
        raise TelemetryError(f'{path}: cannot read: {exc.strerror or exc}') from None
    with f:
        for n, raw in enumerate(f, 1):
            if b'\0' in raw:
                raise TelemetryError(f'{path} row {n}: a NUL byte (not a text file)')
            try:
                yield n, raw.decode('utf-8-sig' if n == 1 else 'utf-8')
            except UnicodeDecodeError:
                raise TelemetryError(f'{path} row {n}: not UTF-8 text') from None


def _header(path: Path, lines: Iterator[tuple[int, str]], delimiter: str) -> tuple[int,
                                                                                    list[str]]:
    for n, text in lines:
        if not text.strip() or text.lstrip().startswith('#'):
            continue
        try:
            names = next(csv.reader([text.rstrip('\r\n')], delimiter=delimiter,
                                    strict=True))
        except csv.Error as exc:
            raise TelemetryError(f'{path} row {n}: {exc}') from None
        return n, [c.strip() for c in names]
    raise TelemetryError(f'{path}: no header row')


def read_table(path: Path, spec: Spec) -> Table:
    """The good rows of one CSV file (TelemetryError for a file that cannot be parsed)."""
    path = Path(path)
    lines = _lines(path)
    head_row, names = _header(path, lines, spec.delimiter)
    if spec.time_column not in names:
        raise TelemetryError(f'{path} row {head_row}: no time column {spec.time_column!r} '
                           f'(columns: {", ".join(names)}; --time-column)')
    if spec.columns is None:
        wanted = [c for c in names if c != spec.time_column]
        if len(wanted) != spec.width:
            raise TelemetryError(f'{path} row {head_row}: {len(wanted)} columns besides '
                               f'{spec.time_column!r}, expected {spec.width} (name them '
                               f'with --{"gyro" if spec.kind == "gyro" else "quat"}-columns)')
    else:
        wanted = list(spec.columns)
        if len(wanted) != spec.width:
            raise TelemetryError(f'{spec.kind} columns: {len(wanted)} named, '
                               f'{spec.width} needed')
        missing = [c for c in wanted if c not in names]
        if missing:
            raise TelemetryError(f'{path} row {head_row}: no column {missing[0]!r} '
                               f'(columns: {", ".join(names)})')
    if len(set(names)) != len(names):
        twice = next(c for c in names if names.count(c) > 1)
        if twice in (*wanted, spec.time_column):
            raise TelemetryError(f'{path} row {head_row}: column {twice!r} appears twice')
    i_time = names.index(spec.time_column)
    idx = [names.index(c) for c in wanted]
    table = Table(path, wanted, spec.time_format)
    parse_time: Callable[[str], int] | None = (
        None if spec.time_format == 'auto' else
        seconds_ns if spec.time_format == 'seconds' else iso_ns)
    for n, text in lines:  # one row per line (no quoted line breaks in telemetry)
        if not text.strip():
            continue
        table.rows += 1
        try:
            fields = next(csv.reader([text.rstrip('\r\n')], delimiter=spec.delimiter,
                                     strict=True))
        except csv.Error as exc:
            table.reject(n, str(exc))
            continue
        if len(fields) != len(names):
            table.reject(n, f'{len(fields)} fields, the header has {len(names)}')
            continue
        if parse_time is None:  # auto: whatever the first data row holds
            parse_time = seconds_ns if _SECONDS.match(fields[i_time].strip()) else iso_ns
            table.time_format = 'seconds' if parse_time is seconds_ns else 'iso'
        try:
            t = parse_time(fields[i_time])
            v = [number(fields[i]) for i in idx]
        except ValueError as exc:
            table.reject(n, str(exc))
            continue
        table.t_ns.append(t)
        table.values.append(v)
    good = len(table.t_ns)
    if good == 0:
        if not table.rows:
            raise TelemetryError(f'{path} row {head_row}: a header and no data rows')
        raise TelemetryError(f'{path} {table.examples[0]}: no data row could be read')
    if table.bad > good:
        raise TelemetryError(f'{path} {table.examples[0]}: {table.bad} of {table.rows} rows '
                           'bad (wrong columns, delimiter or time format?)')
    return table


# --- conversion ----------------------------------------------------------------------------
def gyro_rad_s(values: Sequence[Sequence[float]], unit: str) -> np.ndarray:
    """(N, 3) readings in rad/s from the file's unit (RATE_UNITS)."""
    return np.asarray(values, dtype=float).reshape(-1, 3) * RATE_UNITS[unit]


def quaternion_xyzw(values: Sequence[Sequence[float]], order: str) -> np.ndarray:
    """(N, 4) quaternions x y z w (ROS order) from scalar-first or scalar-last rows."""
    q = np.asarray(values, dtype=float).reshape(-1, 4)
    if order == 'scalar-first':
        return q[:, [1, 2, 3, 0]]
    if order == 'scalar-last':
        return q.copy()
    raise ValueError(f'quaternion order {order!r} (one of {", ".join(QUAT_ORDERS)})')


def write_bag(out: Path, gyro_t: Sequence[int], gyro: np.ndarray, att_t: Sequence[int],
              quat: np.ndarray) -> None:
    """The rosbag2 MCAP bag (see the module doc); messages in time order across topics,
    file order within each."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from aist_selfdiag.bag.types import typestore

    store = typestore()
    T = store.types
    imu_t = 'sensor_msgs/msg/Imu'
    q_t = 'geometry_msgs/msg/QuaternionStamped'

    def header(t_ns: int, frame: str):
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=t_ns // 1_000_000_000,
                                                   nanosec=t_ns % 1_000_000_000),
            frame_id=frame)

    def vec(v) -> object:
        return T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    unreported = np.zeros(9)
    unreported[0] = -1.0
    ident = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)
    zero3 = vec((0.0, 0.0, 0.0))
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        c_imu = writer.add_connection(IMU_TOPIC, imu_t, typestore=store)
        c_att = writer.add_connection(ATTITUDE_TOPIC, q_t, typestore=store)
        stream = merge(((int(t), 0, i) for i, t in enumerate(gyro_t)),
                       ((int(t), 1, i) for i, t in enumerate(att_t)))
        for t, which, i in stream:
            if t < 0:
                raise TelemetryError(f'time {t} ns before 1970 cannot be a ROS stamp')
            if which == 0:
                msg = T[imu_t](header=header(t, IMU_FRAME), orientation=ident,
                               orientation_covariance=unreported,
                               angular_velocity=vec(gyro[i]),
                               angular_velocity_covariance=np.zeros(9),
                               linear_acceleration=zero3,
                               linear_acceleration_covariance=unreported)
                writer.write(c_imu, t, bytes(store.serialize_cdr(msg, imu_t)))
            else:
                q = quat[i]
                msg = T[q_t](header=header(t, ATTITUDE_FRAME),
                             quaternion=T['geometry_msgs/msg/Quaternion'](
                                 x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                 w=float(q[3])))
                writer.write(c_att, t, bytes(store.serialize_cdr(msg, q_t)))


@dataclass
class Imported:
    """What an import did: the bag, the two tables, the rates the replay reader found."""

    bag: Path
    gyro: Table
    attitude: Table
    gyro_hz: float
    attitude_hz: float


def import_csv(gyro_csv: Path, attitude_csv: Path, out: Path, gyro: Spec, attitude: Spec,
               gyro_unit: str, quat_order: str) -> Imported:
    """Reads both files, writes the bag at out and reads it back as --replay does."""
    from aist_selfdiag.bag.input import BagError, open_bag

    if gyro_unit not in RATE_UNITS:
        raise TelemetryError(f'gyro unit {gyro_unit!r} (one of {", ".join(RATE_UNITS)})')
    if quat_order not in QUAT_ORDERS:
        raise TelemetryError(f'quaternion order {quat_order!r} (one of '
                           f'{", ".join(QUAT_ORDERS)})')
    out = Path(out)
    if out.exists():
        raise TelemetryError(f'output {out} exists; choose another --out')
    g = read_table(gyro_csv, gyro)
    a = read_table(attitude_csv, attitude)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        write_bag(out, g.t_ns, gyro_rad_s(g.values, gyro_unit), a.t_ns,
                  quaternion_xyzw(a.values, quat_order))
        bag = open_bag(out)
        bag.check(IMU_TOPIC, ATTITUDE_TOPIC)
        g_hz, a_hz = bag.rates()
    except (TelemetryError, BagError) as exc:
        shutil.rmtree(out, ignore_errors=True)
        raise TelemetryError(f'{out}: {exc}') from None
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    return Imported(out, g, a, g_hz, a_hz)


# --- command -------------------------------------------------------------------------------
def _names(text: str | None) -> list[str] | None:
    return None if text is None else [c.strip() for c in text.split(',')]


class _OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line on stderr and exit 2 (as run_all.py's)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f'{self.prog}: {" ".join(message.split())}\n')


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = _OneLineParser(prog='import_telemetry.py',
                       description='Gyro and star-tracker telemetry in CSV to a rosbag2 MCAP '
                                   'bag that run_all.py --replay takes.')
    ap.add_argument('--gyro', type=Path, required=True, help='gyro CSV file')
    ap.add_argument('--attitude', type=Path, required=True, help='star-tracker CSV file')
    ap.add_argument('--out', type=Path, required=True, help='the bag to write (a directory)')
    ap.add_argument('--gyro-unit', required=True, choices=tuple(RATE_UNITS),
                    help='unit of the gyro readings')
    ap.add_argument('--quat-order', required=True, choices=QUAT_ORDERS,
                    help='where the quaternion\'s scalar part is in --quat-columns')
    ap.add_argument('--gyro-columns', default=None, metavar='A,B,C',
                    help='FOG 1, 2, 3 readings (default: the columns besides the time)')
    ap.add_argument('--quat-columns', default=None, metavar='A,B,C,D',
                    help='the quaternion as the file orders it (default: the columns '
                         'besides the time)')
    ap.add_argument('--time-column', default='time', help='time column of both files')
    ap.add_argument('--gyro-time-column', default=None, help='time column of the gyro file')
    ap.add_argument('--attitude-time-column', default=None,
                    help='time column of the star-tracker file')
    ap.add_argument('--time-format', default='auto', choices=TIME_FORMATS,
                    help='seconds (a decimal number) or iso (ISO 8601); auto: from the '
                         'first data row')
    ap.add_argument('--delimiter', default=',', help='field delimiter (default ,)')
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """The command: 0 (bag written, summary on stdout), 2 (one line on stderr)."""
    args = parse_args(argv)
    if len(args.delimiter) != 1:
        print('import_telemetry.py: --delimiter must be one character', file=sys.stderr)
        return 2
    gyro = Spec('gyro', 3, args.gyro_time_column or args.time_column, args.time_format,
                _names(args.gyro_columns), args.delimiter)
    att = Spec('attitude', 4, args.attitude_time_column or args.time_column,
               args.time_format, _names(args.quat_columns), args.delimiter)
    try:
        done = import_csv(args.gyro, args.attitude, args.out, gyro, att, args.gyro_unit,
                          args.quat_order)
    except TelemetryError as exc:
        print(f'import_telemetry.py: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    for table, hz in ((done.gyro, done.gyro_hz), (done.attitude, done.attitude_hz)):
        bad = f', {table.bad} bad ({"; ".join(table.examples)})' if table.bad else ''
        print(f'{table.path}: {table.rows} rows, {len(table.t_ns)} written '
              f'({", ".join(table.columns)}; time {table.time_format}; {hz:.4g} Hz){bad}')
    print(f'{done.bag}: {IMU_TOPIC} and {ATTITUDE_TOPIC}; replay with run_all.py '
          f'--replay {done.bag}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
