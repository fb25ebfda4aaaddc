"""The indexed-reader check of MCAP files (aist_selfdiag.bag.index_check), without ROS.

The defect it exists for: rosbags' MCAP writer records a message's index entry and its
statistics count before it writes the message record, so a writer closed after an
exception inside write() (a KeyboardInterrupt from a signal) leaves an index entry at the
end of the chunk's records for a message that is not there. Streaming readers read such
a bag; indexed readers (@mcap/core) reject it. The tests make that bag the way it
happens, by interrupting a real write, and show that the check catches it.
"""

from __future__ import annotations

import struct
from pathlib import Path

import rosbags.rosbag2.storage_mcap as storage_mcap
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from aist_selfdiag.bag.index_check import check_bag, check_mcap
from aist_selfdiag.bag.types import typestore

STORE = typestore()
N = 3000  # about 3 chunks of rosbags' 1 MiB
PAYLOAD = 1000  # bytes per message


def _message(i: int) -> bytes:
    msg = STORE.types['std_msgs/msg/String'](data=f'{i:06d}' + 'x' * (PAYLOAD - 6))
    return bytes(STORE.serialize_cdr(msg, 'std_msgs/msg/String'))


def write_bag(path: Path, n: int = N, interrupt_at: int | None = None) -> Path:
    """n messages on two topics; with interrupt_at, a KeyboardInterrupt is raised inside
    the write of that message (after its index entry, before its record), and the writer
    is closed afterwards as an interrupted recorder used to close it."""
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = [writer.add_connection(t, 'std_msgs/msg/String', typestore=STORE)
             for t in ('/a', '/b')]
    real = storage_mcap.write_uint16
    try:
        for i in range(n):
            if i == interrupt_at:
                def interrupted(bio, value):
                    raise KeyboardInterrupt
                storage_mcap.write_uint16 = interrupted  # the first call after the index
            try:
                writer.write(conns[i % 2], 1_000_000_000 + i * 10_000_000, _message(i))
            except KeyboardInterrupt:
                break
            finally:
                storage_mcap.write_uint16 = real
    finally:
        storage_mcap.write_uint16 = real
        writer.close()
    return path


def _count_streaming(path: Path) -> int:
    with AnyReader([path], default_typestore=STORE) as reader:
        return sum(1 for _ in reader.messages())


def test_a_good_bag_passes(tmp_path):
    bag = write_bag(tmp_path / 'good')
    (report,) = check_bag(bag)
    assert report.ok, report.problems
    assert report.chunks >= 3
    assert report.summary_messages == report.indexed == report.readable == report.resolved == N


def test_a_write_interrupted_before_close_is_caught(tmp_path):
    # The last message of the file is the interrupted one, as when the recorder stopped.
    bag = write_bag(tmp_path / 'interrupted', interrupt_at=N - 1)
    # Streaming readers accept it and read one message fewer than the summary counts.
    assert _count_streaming(bag) == N - 1
    (report,) = check_bag(bag)
    assert not report.ok
    assert report.summary_messages == N and report.readable == N - 1
    assert report.indexed == N and report.resolved == N - 1
    beyond = [p for p in report.problems if 'beyond chunk bounds' in p]
    assert len(beyond) == 1, report.problems
    # The entry points exactly at the end of the chunk's records, as @mcap/core reported.
    offset, length = (int(x) for x in
                      beyond[0].split('offset ')[-1].rstrip(')').split(', chunk data length '))
    assert offset == length


def test_an_interrupted_write_in_an_earlier_chunk_is_caught(tmp_path):
    # Interrupted, then the writer goes on: the bad entry is inside a chunk, not at the end.
    bag = tmp_path / 'middle'
    write_bag(bag, interrupt_at=N // 2)
    (report,) = check_bag(bag)
    assert not report.ok
    assert report.summary_messages == N // 2 + 1 and report.readable == N // 2


def _mcap(bag: Path) -> Path:
    return next(bag.glob('*.mcap'))


def test_an_index_entry_with_another_log_time_is_caught(tmp_path):
    bag = write_bag(tmp_path / 'retimed')
    f = _mcap(bag)
    data = bytearray(f.read_bytes())
    # The first message-index record follows the first chunk: change the log time of its
    # first entry.
    at = _first_chunk_end(data)
    assert data[at] == 0x07
    entry = at + 9 + 6
    (log_ns,) = struct.unpack_from('<Q', data, entry)
    struct.pack_into('<Q', data, entry, log_ns + 1)
    f.write_bytes(bytes(data))
    report = check_mcap(f)
    assert not report.ok
    assert any(f'log time {log_ns + 1}' in p for p in report.problems), report.problems


def _first_chunk_end(data: bytearray) -> int:
    pos = 8
    while True:
        op, length = struct.unpack_from('<BQ', data, pos)
        pos += 9 + length
        if op == 0x06:
            return pos


def test_a_file_without_its_summary_is_caught(tmp_path):
    bag = write_bag(tmp_path / 'cut')
    f = _mcap(bag)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    report = check_mcap(f)
    assert not report.ok and 'not closed' in report.problems[0]


def test_a_directory_without_mcap_files_is_caught(tmp_path):
    (report,) = check_bag(tmp_path)
    assert not report.ok
