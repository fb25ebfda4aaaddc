"""Same seed, same bag: stamps and payload bytes per topic; another seed, other noise."""

from __future__ import annotations

from pathlib import Path

from rosbags.highlevel import AnyReader

from aist_selfdiag.bag.types import typestore


def bag_messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out


def test_same_seed_same_bag_other_seed_other_noise(quick_seed7, quick_seed7_again, quick_seed8):
    assert quick_seed7.proc.returncode == 0, quick_seed7.proc.stderr
    assert quick_seed7_again.proc.returncode == 0, quick_seed7_again.proc.stderr
    assert quick_seed8.proc.returncode == 0, quick_seed8.proc.stderr
    a = bag_messages(quick_seed7.bag)
    b = bag_messages(quick_seed7_again.bag)  # run again (across two hosts where possible)
    c = bag_messages(quick_seed8.bag)
    assert set(a) == set(b)
    for topic in a:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]], topic
        assert a[topic] == b[topic], topic
    assert [t for t, _ in a['/fog/imu']] == [t for t, _ in c['/fog/imu']]
    assert a['/fog/imu'] != c['/fog/imu']
    assert a['/star_tracker/attitude'] != c['/star_tracker/attitude']
