"""OrderedBagWriter: the bytes of rosbags' own writer for the messages in canonical order,
whatever order they arrive in (within the window), and nothing lost when one is late."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from aist_selfdiag.bag.index_check import check_bag
from aist_selfdiag.bag.types import typestore
from aist_selfdiag.bag.writer import OrderedBagWriter

TOPICS = [('/a', 'sensor_msgs/msg/Imu'), ('/b', 'geometry_msgs/msg/QuaternionStamped'),
          ('/c', 'diagnostic_msgs/msg/DiagnosticArray')]
S = 1_000_000_000


def streams(seed: int = 0) -> list[list[tuple[int, bytes]]]:
    """Three topics' messages in publication order: 10 Hz, 5 Hz and every 7 s, 600 s, with
    payloads of random bytes and lengths (over 2 MiB in all, so several chunks), and two
    messages of /c sharing one stamp."""
    rng = np.random.default_rng(seed)
    out = []
    for period_ns, size in ((S // 10, 600), (S // 5, 80), (7 * S, 2000)):
        stamps = list(range(0, 600 * S, period_ns))
        out.append([(t, rng.bytes(int(rng.integers(size // 2, size)))) for t in stamps])
    out[2].insert(3, (out[2][3][0], b'second at the same stamp'))
    return out


def arrival(topics: list[list[tuple[int, bytes]]], lag_s: list[float], seed: int):
    """An interleaving: each topic in its own order, topic k's messages arriving once the
    others have got up to lag_s[k] s past their stamp, ties broken at random."""
    rng = np.random.default_rng(seed)
    events = [(t + lag_s[k] * S + float(rng.uniform(0, 0.5 * S)), k, i)
              for k, msgs in enumerate(topics) for i, (t, _) in enumerate(msgs)]
    events.sort()
    # keep each topic's own order (its arrival times may cross)
    order: dict[int, list[int]] = {}
    for _, k, i in events:
        order.setdefault(k, []).append(i)
    for k in order:
        order[k].sort()
    taken = {k: 0 for k in order}
    for _, k, _ in events:
        i = order[k][taken[k]]
        taken[k] += 1
        yield k, topics[k][i]


def write_ordered(path, topics, lag_s, seed, window_s=30.0):
    store = typestore()
    w = OrderedBagWriter(path, window_ns=int(window_s * S))
    conns = [w.add_connection(name, t, typestore=store) for name, t in TOPICS]
    for k, (t, data) in arrival(topics, lag_s, seed):
        w.add(conns[k], t, data)
    w.close()
    return w


def write_reference(path, topics):
    """rosbags' Writer.write of the messages sorted by (stamp, connection, publication)."""
    store = typestore()
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = [w.add_connection(name, t, typestore=store) for name, t in TOPICS]
    rows = sorted((t, k, i, data) for k, msgs in enumerate(topics)
                  for i, (t, data) in enumerate(msgs))
    for t, k, _, data in rows:
        w.write(conns[k], t, data)
    w.close()


def files(bag) -> tuple[bytes, str]:
    """The MCAP file and metadata.yaml (which names the file: same folder names)."""
    return (bag / f'{bag.name}.mcap').read_bytes(), (bag / 'metadata.yaml').read_text()


def test_the_bytes_of_rosbags_writer_in_canonical_order(tmp_path):
    topics = streams()
    write_reference(tmp_path / 'ref' / 'bag', topics)
    w = write_ordered(tmp_path / 'ours' / 'bag', topics, lag_s=[0.0, 12.0, 25.0], seed=1)
    assert w.late == 0
    ref, ours = files(tmp_path / 'ref' / 'bag'), files(tmp_path / 'ours' / 'bag')
    assert len(ref[0]) > 2 * 2**20  # several chunks
    assert ours == ref


def test_other_arrival_orders_give_the_same_bytes(tmp_path):
    topics = streams(seed=4)
    write_ordered(tmp_path / 'one' / 'bag', topics, lag_s=[25.0, 0.0, 3.0], seed=2)
    write_ordered(tmp_path / 'two' / 'bag', topics, lag_s=[0.0, 20.0, 9.0], seed=3)
    assert files(tmp_path / 'one' / 'bag') == files(tmp_path / 'two' / 'bag')


def test_a_late_message_is_written_and_counted(tmp_path):
    topics = streams(seed=5)
    bag = tmp_path / 'late'
    # /c arrives 60 s behind the others with a 30 s window: its messages are late
    w = write_ordered(bag, topics, lag_s=[0.0, 0.0, 60.0], seed=6, window_s=30.0)
    assert w.late > 0
    for report in check_bag(bag):
        assert report.ok, report.line()
    with AnyReader([bag], default_typestore=typestore()) as reader:
        got: dict[str, list[tuple[int, bytes]]] = {}
        for conn, t, raw in reader.messages():
            got.setdefault(conn.topic, []).append((t, bytes(raw)))
    for (name, _), msgs in zip(TOPICS, topics):
        assert sorted(got[name]) == sorted(msgs), name


@pytest.mark.parametrize('window_ns,flush_ns', [(-1, 10), (0, 0)])
def test_bad_window(tmp_path, window_ns, flush_ns):
    with pytest.raises(ValueError):
        OrderedBagWriter(tmp_path / 'bad', window_ns=window_ns, flush_ns=flush_ns)


def test_a_topic_arriving_out_of_stamp_order_is_sorted(tmp_path):
    """A topic whose stamps go back on arrival (within the window) takes its place by
    stamp; messages of one topic sharing a stamp keep their arrival order."""
    topics = streams(seed=7)
    rng = np.random.default_rng(8)
    shuffled = [list(msgs) for msgs in topics]
    b = shuffled[1]
    for i in rng.choice(len(b) - 1, size=200, replace=False):
        b[i], b[i + 1] = b[i + 1], b[i]  # neighbours swapped: stamps go back 0.2 s
    b.insert(50, (b[50][0], b'same stamp, arrived first'))
    w = write_ordered(tmp_path / 'ours' / 'bag', shuffled, lag_s=[0.0, 5.0, 10.0], seed=9)
    assert w.late == 0
    # the reference: rosbags' writer of every message by (stamp, topic, arrival on the topic)
    write_reference(tmp_path / 'ref' / 'bag', shuffled)
    assert files(tmp_path / 'ours' / 'bag') == files(tmp_path / 'ref' / 'bag')


def test_campaign_bag_digest_is_that_of_the_mcap_library(tmp_path):
    """The campaign records' per-topic digest, read by the project's scanner, against the
    same definition computed over the mcap library's messages (an independent reader)."""
    import hashlib

    from mcap.reader import make_reader

    from aist_selfdiag.runtime.campaign.records import bag_digest

    bag = tmp_path / 'bag'
    write_ordered(bag, streams(seed=12), lag_s=[0.0, 3.0, 9.0], seed=13)
    want: dict[str, hashlib._Hash] = {}
    with open(bag / 'bag.mcap', 'rb') as fh:
        for _schema, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            d = want.setdefault(channel.topic, hashlib.sha256())
            d.update(msg.log_time.to_bytes(8, 'little') + len(msg.data).to_bytes(8, 'little'))
            d.update(msg.data)
    assert bag_digest(bag) == {t: d.hexdigest() for t, d in sorted(want.items())}
    assert len(want) == len(TOPICS)


def test_close_steps_over_gaps_in_the_held_stamps(tmp_path):
    """On close the held messages go a flush period at a time, skipping the periods that
    hold none: a long window with sparse stamps closes in a few steps, in stamp order."""
    store = typestore()
    w = OrderedBagWriter(tmp_path / 'bag', window_ns=10**6 * S)
    conns = [w.add_connection(name, t, typestore=store) for name, t in TOPICS]
    sent = [(2, 900_000 * S, b'c'), (0, 0, b'a'), (1, 100_000 * S, b'b'), (0, 5 * S, b'a2')]
    for k, t, data in sent:
        w.add(conns[k], t, data)
    steps = []
    flush = w.flush
    w.flush = lambda before=None: (steps.append(before), flush(before))
    w.close()
    assert len(steps) <= 5, steps  # 90,000 periods of 10 s would have been stepped through
    with AnyReader([tmp_path / 'bag'], default_typestore=store) as reader:
        got = [(t, bytes(raw)) for _, t, raw in reader.messages()]
    assert got == sorted((t, data) for _, t, data in sent)
