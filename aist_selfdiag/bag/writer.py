"""Writing a bag in a canonical order: the same messages give the same bytes.

The recorder gets each topic in publication order, but how the topics interleave depends
on how the graph's processes deliver them (seven processes over DDS, or one with in-process
delivery). ``OrderedBagWriter`` holds the messages for a window of stamp time and writes
them sorted by (stamp, connection, arrival on the connection), so the MCAP file is a
function of the messages alone. A message that arrives after its window has been written
is written at once (nothing is dropped) and counted in ``late``; the bag is then still
complete and readable, only no longer in the canonical order.

The records are those of rosbags' MCAP writer (rosbag2 version 9, no compression), byte for
byte: ``test/test_bag_writer.py`` checks the file against rosbags' own ``Writer.write`` of
the same messages. Only the per-message step is done here, with one struct per record
instead of rosbags' BytesIO and four ``int.to_bytes`` (about a third of the time); the
header, chunks, indexes, summary and metadata.yaml are rosbags'.
"""

from __future__ import annotations

import struct
from bisect import bisect_left
from operator import itemgetter
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode

# op 0x05 (Message), record length, channel id u16, sequence u32, log and publish time u64
_MESSAGE = struct.Struct('<BQHIQQ')
_MESSAGE_FIELDS = 22  # the record's bytes before the data
CHUNK_BYTES = 2**20  # rosbags closes a chunk once its records pass this size
_CID_BITS = 16  # connection ids below 2**16 (MCAP's channel ids are u16)
_KEY = itemgetter(0)


class OrderedBagWriter:
    """A rosbag2 MCAP bag written in (stamp, connection, arrival) order.

    window_ns: how far behind the latest stamp seen a message may still arrive and take
    its place in the order (ns of stamp time); messages older than the latest stamp minus
    the window are written, in order, every flush_ns of stamp progress.
    """

    def __init__(self, path: Path, window_ns: int, flush_ns: int = 10_000_000_000):
        if window_ns < 0 or flush_ns <= 0:
            raise ValueError('window_ns must be >= 0 and flush_ns > 0')
        self.window_ns = int(window_ns)
        self.flush_ns = int(flush_ns)
        self._bag = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        self._bag.open()
        if self._bag.compression_mode != CompressionMode.NONE:  # the records written here
            raise ValueError('OrderedBagWriter writes uncompressed bags only')
        # (t_ns << 16 | conn id, data), sorted stably: arrival order within a key
        self._pending: list[tuple[int, bytes]] = []
        self._latest = -1
        self._next_flush = 0
        self._written_to = -1  # every message with a stamp below this has been written
        self.late = 0

    def add_connection(self, topic: str, msgtype: str, **kwargs):
        """A topic of the bag (rosbags ``Writer.add_connection``'s arguments)."""
        conn = self._bag.add_connection(topic, msgtype, **kwargs)
        if conn.id >= 1 << _CID_BITS:
            raise ValueError('at most 65535 connections')
        return conn

    def add(self, conn, t_ns: int, data: bytes) -> None:
        """Take one message (CDR bytes, log time t_ns); it is written when its window ends.
        data must not change afterwards (bytes)."""
        if t_ns < self._written_to:
            self.late += 1
            self._write([((t_ns << _CID_BITS) | conn.id, data)])
            return
        self._pending.append(((t_ns << _CID_BITS) | conn.id, data))
        if t_ns > self._latest:
            self._latest = t_ns
            if t_ns >= self._next_flush:
                self._next_flush = t_ns + self.flush_ns
                self.flush(t_ns - self.window_ns)

    def flush(self, before_ns: int | None = None) -> None:
        """Write every held message stamped before before_ns (all when None), in order."""
        pending = self._pending
        pending.sort(key=_KEY)
        cut = (len(pending) if before_ns is None
               else bisect_left(pending, before_ns << _CID_BITS, key=_KEY))
        if cut:
            self._write(pending[:cut])
            del pending[:cut]
        # a message stamped below this arriving from now on is late
        done = self._latest + 1 if before_ns is None else before_ns
        self._written_to = max(self._written_to, done)

    def close(self) -> None:
        """Write what is held, then rosbags' chunk, indexes, summary and metadata.yaml."""
        self.flush()
        self._bag.close()

    def _write(self, items: list[tuple[int, bytes]]) -> None:
        """The effect of rosbags' Writer.write (and its McapWriter.write) for each item."""
        bag = self._bag
        storage = bag.storage
        counts, stats = bag.counts, storage.channel_stats
        pack = _MESSAGE.pack
        chunk = storage.chunk
        bio, msgs = chunk.bio, chunk.msgs
        lo, hi = chunk.message_start_time, chunk.message_end_time
        mask = (1 << _CID_BITS) - 1
        for key, data in items:
            t, cid = key >> _CID_BITS, key & mask
            counts[cid] += 1
            stats[cid] += 1
            if t < lo:
                lo = t
            if t > hi:
                hi = t
            msgs[cid].append((t, bio.tell()))
            bio.write(pack(0x05, _MESSAGE_FIELDS + len(data), cid, 0, t, t))
            bio.write(data)
            if bio.tell() > CHUNK_BYTES:
                chunk.message_start_time, chunk.message_end_time = lo, hi
                storage.close_chunk()
                chunk = storage.chunk
                bio, msgs = chunk.bio, chunk.msgs
                lo, hi = chunk.message_start_time, chunk.message_end_time
        chunk.message_start_time, chunk.message_end_time = lo, hi
        t_min = min(items, key=_KEY)[0] >> _CID_BITS
        t_max = max(items, key=_KEY)[0] >> _CID_BITS
        bag.min_timestamp = min(bag.min_timestamp, t_min)
        bag.max_timestamp = max(bag.max_timestamp, t_max)
        storage.message_start_time = min(storage.message_start_time, t_min)
        storage.message_end_time = max(storage.message_end_time, t_max)
