"""Same seed, same bag: stamps and payload bytes per topic, and the bag's files byte for
byte; another seed, other noise."""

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


def assert_same_files(bag_a: Path, bag_b: Path) -> None:
    """The two bags' files (the MCAP file and metadata.yaml) are the same, byte for byte."""
    names = sorted(p.name for p in bag_a.iterdir())
    assert names == sorted(p.name for p in bag_b.iterdir())
    for name in names:
        a, b = (bag_a / name).read_bytes(), (bag_b / name).read_bytes()
        if a != b:  # said in one line, not as a diff of megabytes
            first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
            raise AssertionError(f'{name}: {len(a)} and {len(b)} bytes, first difference at '
                                 f'byte {first}')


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
    assert_same_files(quick_seed7.bag, quick_seed7_again.bag)
    assert [t for t, _ in a['/fog/imu']] == [t for t, _ in c['/fog/imu']]
    assert a['/fog/imu'] != c['/fog/imu']
    assert a['/star_tracker/attitude'] != c['/star_tracker/attitude']
