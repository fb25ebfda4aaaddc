"""Telemetry in CSV to a replayable bag: exact times, units, quaternion order, bad rows and
unparsable files; a bag exported to CSV by the test converts back to the same calibration."""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
import subprocess
import sys
from pathlib import Path

import bag_factory as bf
import numpy as np
import pytest
from conftest import ROOT, run_all
from rosbags.highlevel import AnyReader

from aist_selfdiag.bag import telemetry_csv
from aist_selfdiag.bag.input import open_bag
from aist_selfdiag.bag.telemetry_csv import ATTITUDE_TOPIC, IMU_TOPIC, iso_ns, seconds_ns
from aist_selfdiag.bag.types import typestore
from aist_selfdiag.plant.synthetic import out_and_back_plan

IMPORT = ROOT / 'scripts' / 'import_telemetry.py'
NUMERIC = ('scale_factor_error', 'scale_factor_K', 'bias_rad_s', 'misalignment_rad',
           'axes_body', 'measurement_matrix')


def import_telemetry(*args: str) -> subprocess.CompletedProcess:
    """scripts/import_telemetry.py in a subprocess."""
    return subprocess.run([sys.executable, str(IMPORT), *args], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)


def import_here(capsys, *args: str) -> subprocess.CompletedProcess:
    """The same command's main() in this process (no interpreter start), output captured."""
    capsys.readouterr()
    code = telemetry_csv.main(list(args))
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out.out, out.err)


def iso(t_ns: int, offset_h: int = 0) -> str:
    """ISO 8601 with ns, written independently of the importer (a zone offset if given)."""
    zone = dt.timezone(dt.timedelta(hours=offset_h))
    base = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc) + dt.timedelta(
        seconds=t_ns // 1_000_000_000)
    frac = f'{t_ns % 1_000_000_000:09d}'
    suffix = 'Z' if offset_h == 0 else base.astimezone(zone).strftime('%z')
    suffix = suffix if offset_h == 0 else f'{suffix[:3]}:{suffix[3:]}'
    return f'{base.astimezone(zone):%Y-%m-%dT%H:%M:%S}.{frac}{suffix}'


# --- fields (no ROS) -----------------------------------------------------------------------
def test_times_are_read_to_the_nanosecond():
    t = 1_714_557_600_123_456_789  # 2024-05-01T10:00:00.123456789Z
    assert iso_ns('2024-05-01T10:00:00.123456789Z') == t
    assert iso_ns('2024-05-01T12:00:00.123456789+02:00') == t
    assert iso_ns('2024-05-01 10:00:00.123456789') == t  # no zone: UTC
    assert iso_ns(iso(t, offset_h=-5)) == t
    assert iso_ns('2024-05-01T10:00:00Z') == t - 123_456_789
    assert iso_ns('2024-05-01T10:00:00.5Z') == t - 123_456_789 + 500_000_000
    # as a float, 1714557600.123456789 s is 1714557600.1234567165 s: 72 ns off
    assert seconds_ns('1714557600.123456789') == t
    assert seconds_ns('0.3') == 300_000_000 and seconds_ns('+12') == 12_000_000_000
    assert seconds_ns('2.5e-3') == 2_500_000
    for bad in ('2024-05-01', 'yesterday', '10:00:00'):
        with pytest.raises(ValueError):
            iso_ns(bad)
    for bad in ('nan', '1.2.3', '', '0x10'):
        with pytest.raises(ValueError):
            seconds_ns(bad)


def _write(path: Path, header: list[str], rows: list[list[str]], pre: str = '') -> Path:
    with path.open('w', newline='') as f:
        f.write(pre)
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def _good_pair(tmp_path: Path, n_gyro: int = 500, n_att: int = 50) -> tuple[list, list]:
    """10 s of 50 Hz gyro rows (deg/h) and 5 Hz attitude rows (scalar-last), seconds."""
    gyro = [[f'{k * 0.02:.2f}', f'{1.0 + k:.1f}', f'{-2.0 * k:.1f}', '36.0']
            for k in range(n_gyro)]
    c, s = math.cos(0.1), math.sin(0.1)
    att = [[f'{k * 0.2:.1f}', '0.0', '0.0', repr(s), repr(c)] for k in range(n_att)]
    return gyro, att


def test_units_order_and_bad_rows_counted(tmp_path, capsys):
    gyro, att = _good_pair(tmp_path)
    gyro.insert(10, ['0.205', 'x', '1', '2'])              # not a number
    gyro.insert(20, ['0.415', '1', '2'])                   # a field short
    gyro.insert(30, ['0.625', 'nan', '1', '2'])            # not finite
    att.insert(5, ['later', '0', '0', '0', '1'])           # a time that cannot be read
    g = _write(tmp_path / 'g.csv', ['t', 'wx', 'wy', 'wz'], gyro, pre='# FOG dump\n')
    a = _write(tmp_path / 'a.csv', ['t', 'qx', 'qy', 'qz', 'qw'], att)
    out = tmp_path / 'bag'
    proc = import_here(capsys, '--gyro', str(g), '--attitude', str(a), '--out', str(out),
                       '--time-column', 't', '--gyro-unit', 'deg/h',
                       '--quat-order', 'scalar-last')
    assert proc.returncode == 0, proc.stderr
    assert '503 rows, 500 written' in proc.stdout and '3 bad' in proc.stdout
    assert 'row 13:' in proc.stdout  # the comment, the header, then data row 11
    assert '51 rows, 50 written' in proc.stdout and '1 bad' in proc.stdout
    bag = open_bag(out)
    bag.check(IMU_TOPIC, ATTITUDE_TOPIC)
    events = list(bag.samples(IMU_TOPIC, ATTITUDE_TOPIC))
    gy = [e for e in events if e[0] == 'gyro']
    at = [e for e in events if e[0] == 'attitude']
    assert [e[1] for e in gy] == [20_000_000 * k for k in range(500)]
    assert [e[1] for e in at] == [200_000_000 * k for k in range(50)]
    deg_h = math.pi / 180.0 / 3600.0
    want = np.array([[1.0 + k, -2.0 * k, 36.0] for k in range(500)]) * deg_h
    np.testing.assert_allclose(np.array([e[2] for e in gy]), want, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(at[0][2], [0.0, 0.0, math.sin(0.1), math.cos(0.1)])
    assert bag.skipped == dict.fromkeys(bag.skipped, 0)


def test_scalar_first_named_columns_iso_times(tmp_path, capsys):
    rows = [[iso(k * 125_000_000), '0.9', 'spare', '0.5', '0.5', '0.5', '0.5']
            for k in range(40)]
    a = _write(tmp_path / 'a.csv', ['utc', 'temp', 'note', 'q0', 'q1', 'q2', 'q3'], rows)
    g = _write(tmp_path / 'g.csv', ['utc', 'r1', 'r2', 'r3'],
               [[iso(k * 10_000_000), '1', '2', '3'] for k in range(500)])
    out = tmp_path / 'bag'
    proc = import_here(capsys, '--gyro', str(g), '--attitude', str(a), '--out', str(out),
                       '--time-column', 'utc', '--time-format', 'iso',
                       '--quat-columns', 'q1,q2,q3,q0', '--quat-order', 'scalar-last',
                       '--gyro-unit', 'deg/s')
    assert proc.returncode == 0, proc.stderr
    bag = open_bag(out)
    assert bag.rates() == pytest.approx((100.0, 8.0), rel=1e-12)
    gy = next(e for e in bag.samples(IMU_TOPIC, ATTITUDE_TOPIC) if e[0] == 'gyro')
    np.testing.assert_allclose(gy[2], np.array([1.0, 2.0, 3.0]) * math.pi / 180, rtol=1e-15)


def _one_line_exit_2(proc: subprocess.CompletedProcess, *words: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _malformed(tmp_path: Path, case: str) -> tuple[Path, Path, tuple[str, ...]]:
    gyro, att = _good_pair(tmp_path)
    g = _write(tmp_path / 'g.csv', ['time', 'a', 'b', 'c'], gyro)
    a = _write(tmp_path / 'a.csv', ['time', 'w', 'x', 'y', 'z'], att)
    if case == 'no_time_column':
        g = _write(tmp_path / 'g2.csv', ['stamp', 'a', 'b', 'c'], gyro)
        return g, a, ('g2.csv row 1', "no time column 'time'")
    if case == 'binary':
        data = bytearray(g.read_bytes())
        at = data.index(b'\n', data.index(b'\n') + 1)  # in data row 2 (file row 3)
        data[at - 3:at - 1] = b'\0\0'
        g.write_bytes(bytes(data))
        return g, a, ('g.csv row 2', 'NUL')
    if case == 'not_utf8':
        lines = a.read_bytes().split(b'\n')
        lines[7] = b'1.2,\xff\xfe,0,0,1'
        a.write_bytes(b'\n'.join(lines))
        return g, a, ('a.csv row 8', 'not UTF-8')
    if case == 'semicolons':  # the header is one column
        g.write_text('time;a;b;c\n' + ''.join(f'{k * 0.02};1;2;3\n' for k in range(100)))
        return g, a, ('g.csv row 1', "no time column 'time'")
    if case == 'no_good_row':
        g.write_text('time,a,b,c\n' + ''.join(f'{k * 0.02};1;2;3\n' for k in range(100)))
        return g, a, ('g.csv row 2', '1 fields', 'no data row could be read')
    if case == 'mostly_bad':  # 40 good rows, then 60 with another delimiter
        g.write_text('time,a,b,c\n' + ''.join(
            f'{k * 0.02:.2f}{"," if k < 40 else ";"}1,2,3\n' for k in range(100)))
        return g, a, ('g.csv row 42', '60 of 100 rows bad')
    if case == 'header_only':
        _write(a, ['time', 'w', 'x', 'y', 'z'], [])
        return g, a, ('a.csv row 1', 'no data rows')
    if case == 'three_quaternion_columns':
        a = _write(tmp_path / 'a3.csv', ['time', 'x', 'y', 'z'], [r[:4] for r in att])
        return g, a, ('a3.csv row 1', '3 columns', 'expected 4')
    if case == 'missing_file':
        return g, tmp_path / 'none.csv', ('none.csv', 'cannot read')
    raise AssertionError(case)


@pytest.mark.parametrize('case', ['no_time_column', 'binary', 'not_utf8', 'semicolons',
                                  'no_good_row', 'mostly_bad', 'header_only',
                                  'three_quaternion_columns', 'missing_file'])
def test_unparsable_files_exit_2_with_one_line(case, tmp_path, capsys):
    g, a, words = _malformed(tmp_path, case)
    out = tmp_path / 'bag'
    proc = import_here(capsys, '--gyro', str(g), '--attitude', str(a), '--out', str(out),
                       '--gyro-unit', 'rad/s', '--quat-order', 'scalar-first')
    _one_line_exit_2(proc, *words)
    assert not out.exists()


def test_a_bag_the_replay_would_refuse_is_not_left(tmp_path, capsys):
    gyro, att = _good_pair(tmp_path)
    g = _write(tmp_path / 'g.csv', ['time', 'a', 'b', 'c'],
               [[f'{k * 0.001:.3f}', *r[1:]] for k, r in enumerate(gyro)])  # 1000 Hz
    a = _write(tmp_path / 'a.csv', ['time', 'w', 'x', 'y', 'z'], att)
    out = tmp_path / 'bag'
    proc = import_here(capsys, '--gyro', str(g), '--attitude', str(a), '--out', str(out),
                       '--gyro-unit', 'rad/s', '--quat-order', 'scalar-first')
    _one_line_exit_2(proc, 'gyro rate', '1000 Hz')
    assert not out.exists()


# --- a bag to CSV and back, both replayed (ROS) ----------------------------------------------
def export_csv(bag: Path, imu_topic: str, att_topic: str, gyro_csv: Path,
               att_csv: Path) -> tuple[int, int]:
    """The test's own export: gyro in deg/s, quaternions scalar-first, ISO times (ns), the
    columns in another order than the importer's defaults and a spare column; a few bad
    rows added. Returns the bad rows written to each file."""
    rad2deg = 180.0 / math.pi
    gyro_rows, att_rows = [], []
    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic in (imu_topic, att_topic)]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if conn.topic == imu_topic:
                w = msg.angular_velocity
                gyro_rows.append(['ok', repr(w.z * rad2deg), iso(t), repr(w.x * rad2deg),
                                  repr(w.y * rad2deg)])
            else:
                q = msg.quaternion
                att_rows.append([iso(t), repr(q.w), repr(q.x), repr(q.y), repr(q.z)])
    gyro_rows.insert(100, ['ok', '0.1', iso(0), '--', '0.3'])
    gyro_rows.insert(2000, ['ok', '0.1', 'T+12', '0.2', '0.3'])
    att_rows.insert(50, [iso(0), '1.0', '0.0'])
    _write(gyro_csv, ['status', 'fog3_deg_s', 'utc', 'fog1_deg_s', 'fog2_deg_s'], gyro_rows)
    _write(att_csv, ['utc', 'q0', 'q1', 'q2', 'q3'], att_rows)
    return 2, 1


def test_bag_exported_to_csv_converts_and_replays_to_the_same_calibration(tmp_path):
    """The source is another tool's bag (no phase topic): 45 deg out and back about X, Y, Z
    (about 440 s, 50 Hz gyro, 8 Hz star tracker; shorter holds leave the paper method's
    biases unestimated)."""
    src = tmp_path / 'source'
    plan = out_and_back_plan(angle_deg=45.0, rate_deg_s=1.0, accel_deg_s2=0.5, dwell_s=20.0)
    bf.write_foreign_bag(src, seed=17, fog=bf.foreign_fog(50.0), plan=plan, hold0_s=40.0)
    g, a = tmp_path / 'gyro.csv', tmp_path / 'st.csv'
    bad_g, bad_a = export_csv(src, bf.IMU_TOPIC, bf.ATTITUDE_TOPIC, g, a)
    converted = tmp_path / 'converted'
    proc = import_telemetry('--gyro', str(g), '--attitude', str(a), '--out', str(converted),
                            '--time-column', 'utc', '--time-format', 'iso',
                            '--gyro-columns', 'fog1_deg_s,fog2_deg_s,fog3_deg_s',
                            '--gyro-unit', 'deg/s', '--quat-order', 'scalar-first')
    assert proc.returncode == 0, proc.stderr
    assert f'{bad_g} bad' in proc.stdout and f'{bad_a} bad' in proc.stdout

    docs = []
    for bag, topics in ((src, ('--imu-topic', bf.IMU_TOPIC,
                               '--attitude-topic', bf.ATTITUDE_TOPIC)), (converted, ())):
        out = tmp_path / f'replay_{bag.name}'
        run = run_all('--replay', str(bag), '--out', str(out), *topics, timeout=600)
        assert run.returncode == 0, run.stderr
        docs.append(json.loads((out / 'calibration.json').read_text()))
    a_doc, b_doc = docs
    assert a_doc['segments_from'] == b_doc['segments_from'] == 'data'
    for method in ('lsq', 'paper'):
        x_m, y_m = a_doc['calibration'][method], b_doc['calibration'][method]
        assert x_m['samples'] == y_m['samples'] and x_m['intervals'] == y_m['intervals']
        for key in NUMERIC:
            x = np.asarray(x_m[key], dtype=float).reshape(-1)
            y = np.asarray(y_m[key], dtype=float).reshape(-1)
            assert np.all(np.isfinite(x)), (method, key)
            assert np.all(np.abs(x - y) <= 1e-9 * np.abs(x)), (method, key)
