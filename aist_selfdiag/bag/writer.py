"""Writing a bag in a canonical order: the same messages give the same bytes.

The recorder gets each topic in publication order, but how the topics interleave depends
on how the graph's processes deliver them (seven processes over DDS, or one with in-process
delivery). ``OrderedBagWriter`` holds the messages for a window of stamp time and writes
them sorted by (stamp, connection, arrival on the connection), so the MCAP file is a
function of the messages alone. It holds them per connection, their stamps in one array
and their data in one list (no tuple or key per message), and sorts only what it writes.
A message that arrives after its window has been written is written at once (nothing is
dropped) and counted in ``late``; the bag is then still complete and readable, only no
longer in the canonical order.

The records are those of rosbags' MCAP writer (rosbag2 version 9, no compression), byte for
byte: ``test/test_bag_writer.py`` checks the file against rosbags' own ``Writer.write`` of
the same messages. Two steps are done here:
- each message, with one struct per record instead of rosbags' BytesIO and four
  ``int.to_bytes`` (about a third of the time);
- closing a chunk, written straight from the chunk's buffer with its message index kept
  as arrays of 8-byte numbers: rosbags copies the 1 MiB chunk twice on its way to the file
  and keeps a tuple per message, which the recorder's peak memory would add to the
  messages it holds for the order.
The header, the schema and channel records, the summary and metadata.yaml are rosbags'.
"""

from __future__ import annotations

import struct
import sys
from array import array
from bisect import bisect_left
from collections import defaultdict
from io import BytesIO
from operator import itemgetter
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import PendingChunk

# op 0x05 (Message), record length, channel id u16, sequence u32, log and publish time u64
_MESSAGE = struct.Struct('<BQHIQQ')
_MESSAGE_FIELDS = 22  # the record's bytes before the data
CHUNK_BYTES = 2**20  # rosbags closes a chunk once its records pass this size
_CID_BITS = 16  # connection ids below 2**16 (MCAP's channel ids are u16)
_KEY = itemgetter(0)
_CHUNK_HEAD = struct.Struct('<BQQQQIIQ')  # op 0x06, length, start, end, size, crc, '', size
_INDEX_HEAD = struct.Struct('<BQHI')  # op 0x07, length, channel id, bytes of (stamp, offset)
_U16_U64 = struct.Struct('<HQ')
_U64 = struct.Struct('<Q')
_EMPTY_STRING = b'\x00\x00\x00\x00'  # MCAP string '' (no compression)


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
        # per connection id: the held stamps (8 bytes each) and data, in arrival order
        self._held: dict[int, tuple[array, list[bytes]]] = {}
        self._unsorted: set[int] = set()  # connections whose held stamps went back
        self._latest = -1
        self._next_flush = 0
        self._written_to = -1  # every message with a stamp below this has been written
        self.late = 0
        # the open chunk's message index: channel id -> stamp, offset, stamp, offset, ...
        # (in the order of each channel's first message in the chunk, as rosbags has it)
        self._index: dict[int, array] = {}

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
        held = self._held.get(conn.id)
        if held is None:
            held = self._held[conn.id] = (array('q'), [])
        stamps, datas = held
        if stamps and t_ns < stamps[-1]:
            self._unsorted.add(conn.id)
        stamps.append(t_ns)
        datas.append(data)
        if t_ns > self._latest:
            self._latest = t_ns
            if t_ns >= self._next_flush:
                self._next_flush = t_ns + self.flush_ns
                self.flush(t_ns - self.window_ns)

    def flush(self, before_ns: int | None = None) -> None:
        """Write every held message stamped before before_ns (all when None), in order."""
        items = []
        for cid, (stamps, datas) in self._held.items():
            if cid in self._unsorted:
                order = sorted(range(len(stamps)), key=stamps.__getitem__)  # stable
                stamps[:] = array('q', [stamps[i] for i in order])
                datas[:] = [datas[i] for i in order]
            cut = len(stamps) if before_ns is None else bisect_left(stamps, before_ns)
            if cut:
                items += zip([(t << _CID_BITS) | cid for t in stamps[:cut]], datas[:cut])
                del stamps[:cut]
                del datas[:cut]
        self._unsorted.clear()
        if items:
            items.sort(key=_KEY)  # stable: each connection's arrival order within a stamp
            self._write(items)
        # a message stamped below this arriving from now on is late
        done = self._latest + 1 if before_ns is None else before_ns
        self._written_to = max(self._written_to, done)

    def close(self) -> None:
        """Write what is held and the last chunk, then rosbags' summary and metadata.yaml.
        The held messages go a flush period at a time, as they would have had the stamps
        gone on, so that their keys are not all made at once."""
        held = [stamps for stamps, _ in self._held.values()]
        t = None
        while rest := [stamps for stamps in held if stamps]:
            step = min(min(stamps) for stamps in rest) + self.flush_ns  # over any gap
            t = step if t is None else max(t + self.flush_ns, step)
            self.flush(t)
        self.flush()
        if self._bag.storage.chunk.bio.tell():
            self._close_chunk()
        self._bag.close()

    def _write(self, items: list[tuple[int, bytes]]) -> None:
        """The effect of rosbags' Writer.write (and its McapWriter.write) for each item."""
        bag = self._bag
        storage = bag.storage
        counts, stats = bag.counts, storage.channel_stats
        pack = _MESSAGE.pack
        chunk = storage.chunk
        bio, index = chunk.bio, self._index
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
            at = index.get(cid)
            if at is None:
                at = index[cid] = array('Q')
            at.append(t)
            at.append(bio.tell())
            bio.write(pack(0x05, _MESSAGE_FIELDS + len(data), cid, 0, t, t))
            bio.write(data)
            if bio.tell() > CHUNK_BYTES:
                chunk.message_start_time, chunk.message_end_time = lo, hi
                self._close_chunk()
                chunk = storage.chunk
                bio, index = chunk.bio, self._index
                lo, hi = chunk.message_start_time, chunk.message_end_time
        chunk.message_start_time, chunk.message_end_time = lo, hi
        t_min = min(items, key=_KEY)[0] >> _CID_BITS
        t_max = max(items, key=_KEY)[0] >> _CID_BITS
        bag.min_timestamp = min(bag.min_timestamp, t_min)
        bag.max_timestamp = max(bag.max_timestamp, t_max)
        storage.message_start_time = min(storage.message_start_time, t_min)
        storage.message_end_time = max(storage.message_end_time, t_max)

    def _close_chunk(self) -> None:
        """rosbags' McapWriter.close_chunk, without copying the chunk: the chunk record
        (uncompressed), one message index record per channel, the chunk's index entry."""
        storage = self._bag.storage
        chunk, out = storage.chunk, storage.bio
        size = chunk.bio.tell()
        start, end = chunk.message_start_time, chunk.message_end_time
        chunk_start = out.tell()
        out.write(_CHUNK_HEAD.pack(0x06, 40 + size, start, end, size, 0, 0, size))
        out.write(chunk.bio.getbuffer())
        chunk_end = out.tell()
        offsets = []
        for cid, at in self._index.items():
            offsets.append((cid, out.tell()))
            if sys.byteorder != 'little':
                at.byteswap()
            out.write(_INDEX_HEAD.pack(0x07, 6 + 8 * len(at), cid, 8 * len(at)))
            out.write(at)
        entry = BytesIO()
        entry.write(_U64.pack(start) + _U64.pack(end) + _U64.pack(chunk_start)
                    + _U64.pack(chunk_end - chunk_start) + struct.pack('<I', 10 * len(offsets)))
        for cid, offset in offsets:
            entry.write(_U16_U64.pack(cid, offset))
        entry.write(_U64.pack(out.tell() - chunk_end) + _EMPTY_STRING + _U64.pack(size)
                    + _U64.pack(size))
        storage.chunks.append(entry)
        self._index = {}
        storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
