"""An MCAP file checked as an indexed reader reads it: every chunk's message index.

Readers that seek through the summary (Foxglove's @mcap/core McapIndexedReader, for one)
trust the chunk indexes, each chunk's message indexes and the statistics; streaming
readers (Python's mcap, rosbags) read the records in file order and never look at them.
A writer closed in the middle of a write can leave a message-index entry for a message
that was never written (its offset at the end of the chunk's records) and statistics
counting one message too many: streaming readers read such a file, indexed readers
reject it. This check reads a file the indexed way and names every inconsistency:

- the file starts with the MCAP magic and ends with a footer and the magic; the footer
  points at a summary section with a Statistics record and one ChunkIndex per chunk;
- each ChunkIndex points at a Chunk record of its length whose times, sizes and
  compression match it; the chunk decompresses to its uncompressed size (its CRC checked
  when one is stored);
- each of its message indexes is a MessageIndex record of that channel inside the
  chunk's message-index area; every entry's offset lies inside the chunk's uncompressed
  records and points at a Message record that fits in them, of that channel and with
  that log time; every message record of the chunk is listed exactly once;
- per channel, the entries of all chunks add up to the statistics' channel message
  count, and all of them to its message count; the chunks to its chunk count.

    python -m aist_selfdiag.bag.index_check BAG [BAG ...]   (exit 0: all good, 1: not)
"""

from __future__ import annotations

import struct
import sys
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import ChunkIndex, Statistics

MAGIC = b'\x89MCAP0\r\n'
OP_FOOTER, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 0x02, 0x05, 0x06, 0x07
FOOTER_LEN = 9 + 20  # opcode, length, summary start, summary offset start, summary CRC
MAX_PROBLEMS = 20  # problems listed per file (the count of all of them is kept)

_REC = struct.Struct('<BQ')  # opcode, record length
_CHUNK_HEAD = struct.Struct('<QQQII')  # start, end, uncompressed size, crc, name length
_MSG_HEAD = struct.Struct('<HIQQ')  # channel id, sequence, log time, publish time
_INDEX_HEAD = struct.Struct('<HI')  # channel id, entries length in bytes
_ENTRY = struct.Struct('<QQ')  # log time, offset


@dataclass
class IndexReport:
    """What the indexed reading of one MCAP file found.

    summary_messages: the statistics' message count (None without statistics); indexed:
    message-index entries; readable: message records in the chunks (file order); resolved:
    index entries that point at their message; problems: the first MAX_PROBLEMS found
    (n_problems counts all).
    """

    path: Path
    chunks: int = 0
    summary_messages: int | None = None
    indexed: int = 0
    readable: int = 0
    resolved: int = 0
    problems: list[str] = field(default_factory=list)
    n_problems: int = 0

    @property
    def ok(self) -> bool:
        return self.n_problems == 0

    def problem(self, text: str) -> None:
        self.n_problems += 1
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append(text)

    def line(self) -> str:
        """One line: the verdict, the counts and the first problem."""
        head = (f'{self.path}: {self.chunks} chunks, summary {self.summary_messages} '
                f'messages, {self.indexed} indexed, {self.readable} readable')
        if self.ok:
            return f'{head}: ok'
        return f'{head}: {self.n_problems} problem(s), first: {self.problems[0]}'


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == 'lz4':
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f'unsupported chunk compression {compression!r}')


def _summary(f, report: IndexReport) -> tuple[list[ChunkIndex], Statistics | None] | None:
    """The chunk indexes and statistics from the summary section; None if unreadable."""
    f.seek(0, 2)
    size = f.tell()
    f.seek(0)
    if f.read(8) != MAGIC:
        report.problem('no MCAP magic at the start')
        return None
    if size < 8 + FOOTER_LEN + 8:
        report.problem('no footer (file too short)')
        return None
    f.seek(size - 8 - FOOTER_LEN)
    tail = f.read(FOOTER_LEN + 8)
    op, length = _REC.unpack_from(tail, 0)
    if tail[-8:] != MAGIC or op != OP_FOOTER or length != FOOTER_LEN - 9:
        report.problem('no footer and closing magic at the end (not closed)')
        return None
    summary_start = struct.unpack_from('<Q', tail, 9)[0]
    if summary_start == 0:
        report.problem('the footer points at no summary section')
        return None
    f.seek(0)
    try:
        summary = make_reader(f).get_summary()
    except (McapError, ValueError, struct.error, EOFError) as err:
        report.problem(f'unreadable summary section: {err}')
        return None
    if summary is None:
        report.problem('no summary section')
        return None
    if summary.statistics is None:
        report.problem('no Statistics record in the summary')
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset), \
        summary.statistics


def _messages_in(records: bytes, report: IndexReport, where: str) -> dict[int, tuple[int, int]]:
    """Message records of a chunk's uncompressed records: offset -> (channel, log time)."""
    found: dict[int, tuple[int, int]] = {}
    pos, end = 0, len(records)
    while pos < end:
        if pos + 9 > end:
            report.problem(f'{where}: a record header runs past the chunk\'s records at '
                           f'offset {pos}')
            break
        op, length = _REC.unpack_from(records, pos)
        if pos + 9 + length > end:
            report.problem(f'{where}: a record of {length} bytes at offset {pos} runs past '
                           f'the chunk\'s records (length {end})')
            break
        if op == OP_MESSAGE:
            if length < _MSG_HEAD.size:
                report.problem(f'{where}: message record of {length} bytes at offset {pos}')
            else:
                cid, _, log_ns, _ = _MSG_HEAD.unpack_from(records, pos + 9)
                found[pos] = (cid, log_ns)
        pos += 9 + length
    return found


def _check_chunk(f, ci: ChunkIndex, report: IndexReport, per_channel: Counter) -> None:
    where = f'chunk at {ci.chunk_start_offset}'
    f.seek(ci.chunk_start_offset)
    head = f.read(9)
    if len(head) < 9:
        report.problem(f'{where}: beyond the end of the file')
        return
    op, length = _REC.unpack_from(head, 0)
    if op != OP_CHUNK or 9 + length != ci.chunk_length:
        report.problem(f'{where}: not a chunk record of length {ci.chunk_length} '
                       f'(opcode {op:#04x}, length {9 + length})')
        return
    body = f.read(length)
    if len(body) < length:
        report.problem(f'{where}: cut by the end of the file')
        return
    start, end, size, crc, name_len = _CHUNK_HEAD.unpack_from(body, 0)
    compression = body[32:32 + name_len].decode('utf-8', 'replace')
    (data_len,) = struct.unpack_from('<Q', body, 32 + name_len)
    data = body[40 + name_len:40 + name_len + data_len]
    if (start, end, size, compression, data_len) != (
            ci.message_start_time, ci.message_end_time, ci.uncompressed_size,
            ci.compression, ci.compressed_size):
        report.problem(f'{where}: its header does not match its chunk index')
    try:
        records = _decompress(data, compression, size)
    except Exception as err:  # noqa: BLE001 - any decoder failure is a broken chunk
        report.problem(f'{where}: does not decompress: {err}')
        return
    if len(records) != size:
        report.problem(f'{where}: {len(records)} bytes of records, its header says {size}')
    if crc and zlib.crc32(records) != crc:
        report.problem(f'{where}: CRC mismatch')
    messages = _messages_in(records, report, where)
    report.readable += len(messages)
    listed: set[int] = set()
    area = (ci.chunk_start_offset + ci.chunk_length,
            ci.chunk_start_offset + ci.chunk_length + ci.message_index_length)
    for cid, offset in sorted(ci.message_index_offsets.items()):
        if not area[0] <= offset < area[1]:
            report.problem(f'{where}: message index of channel {cid} at {offset} outside '
                           f'the chunk\'s message-index area {area[0]}-{area[1]}')
            continue
        f.seek(offset)
        rec = f.read(9 + _INDEX_HEAD.size)
        op, length = _REC.unpack_from(rec, 0) if len(rec) >= 9 else (None, 0)
        if op != OP_MESSAGE_INDEX or len(rec) < 9 + _INDEX_HEAD.size:
            report.problem(f'{where}: no message index record at {offset} (channel {cid})')
            continue
        index_cid, entries_len = _INDEX_HEAD.unpack_from(rec, 9)
        entries = f.read(entries_len)
        if index_cid != cid or offset + 9 + length > area[1] or len(entries) < entries_len \
                or entries_len % _ENTRY.size or length != _INDEX_HEAD.size + entries_len:
            report.problem(f'{where}: message index at {offset} is not a whole record of '
                           f'channel {cid}')
            continue
        for log_ns, at in _ENTRY.iter_unpack(entries):
            report.indexed += 1
            per_channel[cid] += 1
            if at >= len(records):
                report.problem(f'{where}: message offset beyond chunk bounds (channel {cid}, '
                               f'log time {log_ns}, offset {at}, chunk data length '
                               f'{len(records)})')
                continue
            msg = messages.get(at)
            if msg is None:
                report.problem(f'{where}: index entry at offset {at} (channel {cid}, log '
                               f'time {log_ns}) points at no whole message record')
            elif msg != (cid, log_ns):
                report.problem(f'{where}: index entry at offset {at} says channel {cid}, '
                               f'log time {log_ns}; the record holds channel {msg[0]}, '
                               f'log time {msg[1]}')
            elif at in listed:
                report.problem(f'{where}: message at offset {at} indexed twice')
            else:
                listed.add(at)
                report.resolved += 1
                if not ci.message_start_time <= log_ns <= ci.message_end_time:
                    report.problem(f'{where}: message at offset {at} (log time {log_ns}) '
                                   'outside the chunk\'s time range')
    unlisted = len(messages) - len(listed)
    if unlisted:
        report.problem(f'{where}: {unlisted} message record(s) in no message index')


def check_mcap(path: str | Path) -> IndexReport:
    """Reads one MCAP file the indexed way; the report lists what does not agree."""
    path = Path(path)
    report = IndexReport(path)
    try:
        with path.open('rb') as f:
            found = _summary(f, report)
            if found is None:
                return report
            chunk_indexes, stats = found
            report.chunks = len(chunk_indexes)
            per_channel: Counter = Counter()
            for ci in chunk_indexes:
                _check_chunk(f, ci, report, per_channel)
    except OSError as err:
        report.problem(f'cannot read: {err.strerror or err}')
        return report
    if stats is not None:
        report.summary_messages = stats.message_count
        if stats.chunk_count != len(chunk_indexes):
            report.problem(f'statistics count {stats.chunk_count} chunks, the summary '
                           f'indexes {len(chunk_indexes)}')
        for cid in sorted(set(stats.channel_message_counts) | set(per_channel)):
            counted = stats.channel_message_counts.get(cid, 0)
            if counted != per_channel.get(cid, 0):
                report.problem(f'statistics count {counted} messages on channel {cid}, its '
                               f'message indexes list {per_channel.get(cid, 0)}')
        if stats.message_count != report.indexed:
            report.problem(f'statistics count {stats.message_count} messages, the message '
                           f'indexes list {report.indexed}')
        if stats.message_count != report.readable:
            report.problem(f'statistics count {stats.message_count} messages, '
                           f'{report.readable} can be read')
    return report


def mcap_files(bag: str | Path) -> list[Path]:
    """The MCAP files of a bag: a bare .mcap file, or those in a bag directory."""
    p = Path(bag)
    return [p] if p.is_file() else sorted(p.glob('*.mcap'))


def check_bag(bag: str | Path) -> list[IndexReport]:
    """check_mcap for every MCAP file of a bag (a directory with none gives one problem)."""
    files = mcap_files(bag)
    if not files:
        report = IndexReport(Path(bag))
        report.problem('no .mcap file')
        return [report]
    return [check_mcap(f) for f in files]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print('usage: python -m aist_selfdiag.bag.index_check BAG [BAG ...]', file=sys.stderr)
        return 2
    good = True
    for bag in args:
        for report in check_bag(bag):
            print(report.line())
            good &= report.ok
    return 0 if good else 1


if __name__ == '__main__':
    sys.exit(main())
