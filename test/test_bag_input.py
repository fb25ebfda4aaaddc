"""Reading recorded bags for replay: good bags, other tools' bags and every bad-bag case."""

from __future__ import annotations

import json
from pathlib import Path

import bag_factory as bf
import numpy as np
import pytest
from rosbags.rosbag2 import CompressionMode, StoragePlugin

from aist_selfdiag.bag.input import FLAG_KEYS, SKIP_KEYS, BagError, open_bag
from aist_selfdiag.bag.types import typestore
from aist_selfdiag.plant.synthetic import interleave

IMU_T, ATT_T = bf.IMU_TOPIC, bf.ATTITUDE_TOPIC


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    """write_case, each case written once per module."""
    root = tmp_path_factory.mktemp('bags')
    done: dict[str, bf.BagCase] = {}

    def get(name: str) -> bf.BagCase:
        if name not in done:
            done[name] = bf.write_case(name, root)
        return done[name]

    return get


def read_all(path: Path, imu: str = IMU_T, att: str = ATT_T, **kw):
    bag = open_bag(path)
    bag.check(imu, att)
    return bag, list(bag.samples(imu, att, **kw))


def by_kind(events, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, values) of one kind of event."""
    sel = [e for e in events if e[0] == kind]
    return (np.array([e[1] for e in sel], dtype=np.int64),
            np.array([e[2] for e in sel]).reshape(len(sel), -1))


def expected_events(run: dict) -> list[tuple[str, int, np.ndarray]]:
    return [('attitude' if e[0] == 'st' else 'gyro', e[1], e[2]) for e in interleave(run)]


def assert_same_events(events, expected) -> None:
    assert len(events) == len(expected)
    assert [e[0] for e in events] == [e[0] for e in expected]
    assert [e[1] for e in events] == [e[1] for e in expected]
    for kind in ('gyro', 'attitude'):
        _, got = by_kind(events, kind)
        _, want = by_kind(expected, kind)
        assert np.array_equal(got, want)


def assert_one_line(err: BagError, *words: str) -> None:
    text = str(err)
    assert text and '\n' not in text and 'Traceback' not in text
    for w in words:
        assert w in text, (w, text)


# --- good bags -----------------------------------------------------------------------------
def test_good_bag_gives_what_was_written_in_stamp_order(bags):
    case = bags('good')
    bag, events = read_all(case.path)
    assert bag.topics == {IMU_T: bf.IMU, ATT_T: bf.QUATERNION}
    assert_same_events(events, expected_events(case.run))
    # ties (gyro and star tracker at one stamp, every 0.5 s) put the gyro first
    ties = set(case.run['t_gyro_ns'].tolist()) & set(case.run['t_st_ns'].tolist())
    assert len(ties) > 100
    assert bag.skipped == dict.fromkeys(SKIP_KEYS, 0)
    assert bag.flagged == dict.fromkeys(FLAG_KEYS, 0)
    assert bag.gaps == [] and not bag.truncated and bag.lost is None
    assert bag.stamp_source == {IMU_T: 'header', ATT_T: 'header'}
    store = typestore()
    assert events[0][:2] == ('attitude', 0)  # the star tracker's t = 0 sample
    imu = store.deserialize_cdr(events[1][3], bf.IMU)
    assert imu.header.frame_id == bf.IMU_FRAME
    att = next(e for e in events if e[0] == 'attitude')
    assert store.deserialize_cdr(att[3], bf.QUATERNION).header.frame_id == bf.ATTITUDE_FRAME


def test_foreign_bag(tmp_path):
    fog = bf.foreign_fog()
    truth = bf.write_foreign_bag(tmp_path / 'foreign', seed=21, fog=fog)
    assert np.array_equal(truth['scale_factor_error'], fog.scale_factor_error)
    assert np.array_equal(truth['bias_rad_s'], fog.bias_rad_s)
    run = bf.make_run(21, fog, 50.0, 8.0, bf.foreign_plan(), 90.0)
    bag, events = read_all(tmp_path / 'foreign')
    assert bag.rates() == (50.0, 8.0)
    assert bag.periods_ns() == (20_000_000, 125_000_000)
    assert_same_events(events, expected_events(run))
    summary = json.loads(json.dumps(bag.summary()))
    assert summary['samples'] == {'gyro': run['t_gyro_ns'].size,
                                  'attitude': run['t_st_ns'].size, 'phase': 0}
    assert summary['phase_topic'] is None
    segs = {kind for kind, *_ in run['segments']}
    assert segs == {'hold', 'slew'} and run['duration_s'] > 800.0


def test_bare_mcap_reads_like_the_directory(bags):
    _, good = read_all(bags('good').path)
    bag, bare = read_all(bags('bare_mcap').path)
    assert bags('bare_mcap').path.suffix == '.mcap'
    assert_same_events(bare, good)
    assert [e[-1] for e in bare] == [e[-1] for e in good]  # same CDR bytes
    assert bag.storage == 'mcap'


@pytest.mark.parametrize('storage, compression', [
    (StoragePlugin.SQLITE3, None),
    (StoragePlugin.MCAP, CompressionMode.STORAGE),  # zstd chunks
    (StoragePlugin.MCAP, CompressionMode.MESSAGE),
    (StoragePlugin.MCAP, CompressionMode.FILE),
], ids=['sqlite3', 'zstd-chunks', 'message-compression', 'file-compression'])
def test_other_storage_and_compression(bags, tmp_path, storage, compression):
    case = bags('good')
    bf.write_streams(tmp_path / 'bag', bf.run_streams(case.run, 3), storage=storage,
                     compression=compression)
    _, events = read_all(tmp_path / 'bag')
    assert_same_events(events, expected_events(case.run))


def test_variable_frame_ids_decode_like_fixed_ones(bags, tmp_path):
    case = bags('good')
    gyro, att = bf.run_streams(case.run, 3)
    gyro.frame_ids = ['a' if k % 3 else 'imu_link_number_two' for k in range(gyro.stamps.size)]
    att.frame_ids = ['' if k % 2 else 'st' for k in range(att.stamps.size)]
    bf.write_streams(tmp_path / 'bag', [gyro, att])
    _, events = read_all(tmp_path / 'bag')
    assert_same_events(events, expected_events(case.run))


def test_zero_header_stamps_fall_back_to_log_time(bags, tmp_path):
    case = bags('good')
    gyro, att = bf.run_streams(case.run, 3)
    att.stamps[:] = 0
    bf.write_streams(tmp_path / 'bag', [gyro, att])
    bag, events = read_all(tmp_path / 'bag')
    assert bag.stamp_source == {IMU_T: 'header', ATT_T: 'log'}
    assert np.array_equal(by_kind(events, 'attitude')[0], att.log_ns)


def test_phase_events_and_tie_order(bags, tmp_path):
    case = bags('good')
    gyro, att = bf.run_streams(case.run, 3)
    tp = np.arange(1, 80, dtype=np.int64) * 1_000_000_000  # every 1 s: a gyro and ST stamp too
    values = np.column_stack([np.arange(tp.size), tp / 1e9, tp / 1e9 + 1.0])
    phase = bf.Stream('/maneuver/phase', bf.PHASE, 'body', tp, values, tp)
    bf.write_streams(tmp_path / 'bag', [gyro, att, phase])
    _, events = read_all(tmp_path / 'bag')
    at = [e[0] for e in events if e[1] == 5_000_000_000]
    assert at == ['gyro', 'phase', 'attitude']
    phases = [e for e in events if e[0] == 'phase']
    assert [e[1] for e in phases] == tp.tolist()
    msg = typestore().deserialize_cdr(phases[3][2], bf.PHASE)
    assert msg.segment_index == 3 and msg.segment == 'slew'
    _, without = read_all(tmp_path / 'bag', phase_topic=None)
    assert_same_events(without, expected_events(case.run))


def test_phase_topic_of_another_type_is_ignored(bags, tmp_path):
    case = bags('good')
    gyro, att = bf.run_streams(case.run, 3)
    other = bf.Stream('/maneuver/phase', bf.VECTOR3, 'body', gyro.stamps[:10],
                      gyro.values[:10], gyro.log_ns[:10])
    bf.write_streams(tmp_path / 'bag', [gyro, att, other])
    bag, events = read_all(tmp_path / 'bag')
    assert not [e for e in events if e[0] == 'phase']
    assert bag.summary()['phase_topic'] is None


@pytest.mark.parametrize('gyro_hz, st_hz', [(50.0, 8.0), (200.0, 1.0), (5.0, 20.0)])
def test_rates_detected(tmp_path, gyro_hz, st_hz):
    run = bf.small_run(gyro_hz=gyro_hz, st_hz=st_hz, hold0_s=12.0, plan=())
    bf.write_streams(tmp_path / 'bag', bf.run_streams(run, 3))
    bag, events = read_all(tmp_path / 'bag')
    assert bag.rates() == (gyro_hz, st_hz)
    assert len(events) == run['t_gyro_ns'].size + run['t_st_ns'].size


@pytest.mark.parametrize('gyro_hz, st_hz, words', [
    (4.0, 8.0, ('gyro rate', '4 Hz')), (250.0, 8.0, ('gyro rate', '250 Hz')),
    (50.0, 25.0, ('star-tracker rate', '25 Hz')),
])
def test_rates_out_of_range_rejected(tmp_path, gyro_hz, st_hz, words):
    run = bf.small_run(gyro_hz=gyro_hz, st_hz=st_hz, hold0_s=12.0, plan=())
    bf.write_streams(tmp_path / 'bag', bf.run_streams(run, 3))
    bag = open_bag(tmp_path / 'bag')
    bag.check(IMU_T, ATT_T)
    with pytest.raises(BagError) as err:
        bag.rates()
    assert_one_line(err.value, *words)
    with pytest.raises(BagError):
        bag.samples(IMU_T, ATT_T)


# --- bad bags ------------------------------------------------------------------------------
@pytest.mark.parametrize('name', ['missing_path', 'not_a_bag', 'garbage_mcap', 'corrupt',
                                  'missing_topic', 'wrong_type', 'gyro_rate_too_high',
                                  'st_rate_too_low'])
def test_bad_bag_is_one_clear_line(bags, name):
    case = bags(name)
    with pytest.raises(BagError) as err:
        read_all(case.path)
    assert_one_line(err.value, *case.error)


def test_check_names_the_problem(bags):
    bag = open_bag(bags('good').path)
    with pytest.raises(BagError) as err:
        bag.check('/fog/imu', ATT_T)
    assert_one_line(err.value, '/fog/imu', f'{IMU_T} ({bf.IMU})', f'{ATT_T} ({bf.QUATERNION})')
    with pytest.raises(BagError) as err:
        bag.check(ATT_T, IMU_T)
    assert_one_line(err.value, ATT_T, bf.QUATERNION, 'expected sensor_msgs/msg/Imu')
    with pytest.raises(BagError) as err:
        bag.check(IMU_T, IMU_T)
    assert_one_line(err.value, 'same')


@pytest.mark.parametrize('name', ['nonfinite', 'bad_quaternions', 'backwards', 'duplicates',
                                  'st_gap'])
def test_defects_counted(bags, name):
    case = bags(name)
    bag, events = read_all(case.path)
    assert bag.skipped == {k: case.skipped.get(k, 0) for k in SKIP_KEYS}
    assert bag.flagged == {k: case.flagged.get(k, 0) for k in FLAG_KEYS}
    run = case.run
    tg, _ = by_kind(events, 'gyro')
    ta, qa = by_kind(events, 'attitude')
    assert np.all(np.diff(tg) > 0) and np.all(np.diff(ta) > 0)
    assert np.all(np.isfinite(qa)) and np.all(np.isfinite(by_kind(events, 'gyro')[1]))
    assert tg.size == run['t_gyro_ns'].size - case.skipped.get('gyro_nonfinite', 0)
    if name in ('backwards', 'duplicates'):
        assert_same_events(events, expected_events(run))  # the extra messages are dropped
    if name == 'bad_quaternions':
        assert np.count_nonzero(np.all(qa == 0.0, axis=1)) == 4  # passed through
    if name == 'st_gap':
        assert bag.gaps == [(29.875, 60.0)]
        assert not np.any((ta >= 30e9) & (ta < 60e9))


def test_truncated_bag_gives_the_messages_before_the_cut(bags):
    _, good = read_all(bags('good').path)
    for name in ('truncated', 'cut_recording'):
        case = bags(name)
        bag, events = read_all(case.path)
        assert bag.truncated and bag.flagged['truncated'] == 1
        for kind in ('gyro', 'attitude'):
            t, v = by_kind(events, kind)
            t0, v0 = by_kind(good, kind)
            assert 0 < t.size < t0.size
            assert np.array_equal(t, t0[:t.size]) and np.array_equal(v, v0[:t.size])
        summary = bag.summary()
        assert 0.0 < summary['truncated_at_s'] < case.run['duration_s']
        if name == 'truncated':  # metadata.yaml says how many are missing
            n_g, n_a = case.run['t_gyro_ns'].size, case.run['t_st_ns'].size
            assert bag.lost == {IMU_T: n_g - summary['samples']['gyro'],
                                ATT_T: n_a - summary['samples']['attitude']}
        else:
            assert bag.lost is None


def test_any_cut_or_damage_is_read_or_a_bag_error(bags, tmp_path):
    good_file = bf.mcap_file(bags('good').path)
    data = good_file.read_bytes()
    _, good = read_all(good_file.parent)
    g0, a0 = by_kind(good, 'gyro')[0], by_kind(good, 'attitude')[0]
    rng = np.random.default_rng(2)
    cuts = [0, 4, 8, 9, 20, 60, 200, len(data) - 1, len(data) - 37]
    cuts += rng.integers(0, len(data), 25).tolist()
    for k, cut in enumerate(cuts):
        f = tmp_path / f'cut{k}.mcap'
        f.write_bytes(data[:cut])
        try:
            bag, events = read_all(f)
        except BagError as err:
            assert_one_line(err)
            continue
        tg, ta = by_kind(events, 'gyro')[0], by_kind(events, 'attitude')[0]
        assert np.array_equal(tg, g0[:tg.size]) and np.array_equal(ta, a0[:ta.size])
    for k, at in enumerate(rng.integers(0, len(data) - 64, 25).tolist()):
        damaged = bytearray(data)
        size = int(rng.integers(1, 5000))
        damaged[at:at + size] = rng.bytes(size)[: len(data) - at]
        f = tmp_path / f'damaged{k}.mcap'
        f.write_bytes(bytes(damaged))
        try:
            read_all(f)
        except BagError as err:
            assert_one_line(err)


def test_damaged_sqlite_and_metadata_are_bag_errors(bags, tmp_path):
    case = bags('good')
    db = tmp_path / 'db'
    bf.write_streams(db, bf.run_streams(case.run, 3), storage=StoragePlugin.SQLITE3)
    (db / 'db.db3').write_bytes(b'not sqlite' * 1000)
    with pytest.raises(BagError) as err:
        read_all(db)
    assert_one_line(err.value, 'cannot read bag')
    meta = tmp_path / 'meta'
    bf.write_streams(meta, bf.run_streams(case.run, 3))
    (meta / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    with pytest.raises(BagError) as err:
        read_all(meta)
    assert_one_line(err.value, 'unreadable metadata.yaml')
    gone = tmp_path / 'gone'
    bf.write_streams(gone, bf.run_streams(case.run, 3))
    bf.mcap_file(gone).unlink()
    with pytest.raises(BagError) as err:
        read_all(gone)
    assert_one_line(err.value, 'missing', 'gone.mcap')


def test_rates_follow_the_checked_topics(tmp_path):
    fast = bf.small_run(gyro_hz=100.0, st_hz=10.0, hold0_s=12.0, plan=())
    slow = bf.small_run(gyro_hz=20.0, st_hz=2.0, hold0_s=12.0, plan=())
    streams = [*bf.run_streams(fast, 3), *bf.run_streams(slow, 4, '/imu2', '/st2')]
    bf.write_streams(tmp_path / 'bag', streams)
    bag = open_bag(tmp_path / 'bag')
    bag.check(IMU_T, ATT_T)
    assert bag.rates() == (100.0, 10.0)
    bag.check('/imu2', '/st2')
    assert bag.rates() == (20.0, 2.0)
    assert bag.summary()['imu_topic'] == '/imu2'
