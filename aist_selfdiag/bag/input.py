"""Recorded bags for replay: the gyro, star-tracker and maneuver-phase streams, validated.

Reads, without ROS, a rosbag2 directory (metadata.yaml with MCAP or SQLite storage, or a
directory of .mcap files whose metadata.yaml was never written) or a bare .mcap file.

Decisions:
- Time: every sample's time is its header stamp (ns). Only if every header stamp of a
  topic is zero (a tool that leaves them unset) is the log time used for that topic
  (``stamp_source``). Events come out in stamp order, ties broken gyro, then phase, then
  attitude; for bags whose log time is the stamp (ours) that is the log order.
- Order within a topic is its log order (stable); there a stamp below the latest kept one
  is skipped as ``<stream>_backwards``, one equal to it as ``<stream>_duplicate``, and a
  non-finite value first as ``<stream>_nonfinite`` (``skipped``). Kept stamps therefore
  increase strictly.
- Zero quaternions (no solution) and non-unit ones are passed through and counted in
  ``flagged`` (``attitude_zero``, ``attitude_non_unit``); so are star-tracker gaps, runs of
  more than GAP_PERIODS nominal periods without a kept attitude message (``attitude_gaps``,
  intervals in ``gaps``).
- A truncated MCAP file (no footer at its end: a recording cut off) is read up to the cut:
  every complete record before it is used, a compressed chunk cut in two is dropped. It
  sets ``truncated``, ``flagged['truncated'] = 1`` and, when metadata.yaml lists the counts,
  ``lost`` (messages per replayed topic the file no longer holds). A file with its footer
  that cannot be parsed, or holds other message counts than its index or metadata.yaml
  lists, is corrupt: BagError. Payload bytes damaged without breaking the structure cannot
  be detected when the writer stored no chunk CRC (rosbags writes none).
- Rates are the medians of the kept stamp intervals, from the one reading pass that loads
  the topics; gyro 5-200 Hz and star tracker 1-20 Hz (RATE_TOL relative margin) or BagError.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path, PurePath

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Channel, Schema, Statistics
from rosbags.rosbag2 import Reader
from ruamel.yaml import YAML

from aist_selfdiag.bag.types import typestore
from aist_selfdiag.common.quaternion import QUAT_NORM_TOL

IMU = 'sensor_msgs/msg/Imu'
QUATERNION = 'geometry_msgs/msg/QuaternionStamped'
PHASE = 'aist_selfdiag_msgs/msg/ManeuverPhase'
DEFAULT_IMU_TOPIC = '/fog/imu'
DEFAULT_ATTITUDE_TOPIC = '/star_tracker/attitude'
DEFAULT_PHASE_TOPIC = '/maneuver/phase'
GYRO_HZ = (5.0, 200.0)  # accepted gyro sample rates, Hz
ATTITUDE_HZ = (1.0, 20.0)  # accepted star-tracker rates, Hz
RATE_TOL = 0.01  # relative margin on those limits (stamp jitter)
GAP_PERIODS = 3.0  # a star-tracker gap is longer than this many nominal periods
MAGIC = b'\x89MCAP0\r\n'
SKIP_KEYS = ('gyro_nonfinite', 'gyro_backwards', 'gyro_duplicate',
             'attitude_nonfinite', 'attitude_backwards', 'attitude_duplicate')
FLAG_KEYS = ('attitude_zero', 'attitude_non_unit', 'attitude_gaps', 'truncated')

_REC = struct.Struct('<BQ').unpack_from  # opcode, record length
_MSG = struct.Struct('<H4xQ').unpack_from  # channel id, (sequence), log time ns
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_STATISTICS = 0x0B
_MAX_NS = 2**63 - 1  # log times are stored as uint64 ns; real ones fit int64
# Fixed layouts after the header, offsets in bytes from the 8-aligned end of frame_id:
# (first float64 wanted, how many, bytes to the message end).
_LAYOUT = {IMU: (104, 3, 296), QUATERNION: (0, 4, 32)}


class BagError(Exception):
    """A bag that cannot be replayed; str(err) is one line for the user."""


class _Corrupt(Exception):
    """A structural error inside an MCAP file (becomes BagError or marks the cut)."""


def _msgtype(name: str) -> str:
    """'pkg/msg/Name' also for 'pkg/Name' (older tools' schema names)."""
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else name


def _one_line(err: BaseException) -> str:
    text = ' '.join(str(err).split())
    return text or type(err).__name__


# --- storage -------------------------------------------------------------------------------
@dataclass
class _Streams:
    """Raw messages of the wanted topics as read: log times (ns) and CDR bytes, file order."""

    log_ns: dict[str, list[int]]
    raw: dict[str, list[bytes]]
    truncated: bool = False
    lost: dict[str, int] | None = None


@dataclass
class _McapFile:
    """Schemas, channels and selected messages of one MCAP file while it is scanned."""

    path: Path
    wanted: dict[str, str]
    streams: _Streams
    schemas: dict[int, str] = field(default_factory=dict)
    channels: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # topic, type, enc
    selected: dict[int, tuple[list[int], list[bytes]]] = field(default_factory=dict)
    read: dict[int, int] = field(default_factory=dict)  # channel id -> messages read

    def schema(self, sid: int, name: str) -> None:
        self.schemas[sid] = _msgtype(name)

    def channel(self, cid: int, sid: int, topic: str, encoding: str) -> None:
        msgtype = self.schemas.get(sid, '') if sid else ''
        self.channels[cid] = (topic, msgtype, encoding)
        if self.wanted.get(topic) == msgtype and cid not in self.selected:
            if encoding != 'cdr':
                raise BagError(f'topic {topic} in {self.path} is encoded as {encoding!r}, '
                               'expected cdr')
            self.selected[cid] = (self.streams.log_ns[topic], self.streams.raw[topic])
            self.read[cid] = 0

    def message(self, cid: int, log_ns: int, data: bytes) -> None:
        sel = self.selected.get(cid)
        if sel is not None:
            if log_ns > _MAX_NS:
                raise _Corrupt(f'log time {log_ns} ns out of range')
            sel[0].append(log_ns)
            sel[1].append(data)
            self.read[cid] += 1
        elif cid not in self.channels:
            raise _Corrupt(f'message on undeclared channel {cid}')

    def chunk_records(self, data: bytes, complete: bool) -> bool:
        """Parses a chunk's records; False when an incomplete one ends an incomplete chunk."""
        pos, end = 0, len(data)
        selected, channels = self.selected, self.channels
        while pos < end:
            if pos + 9 > end:
                if complete:
                    raise _Corrupt('chunk ends inside a record header')
                return False
            op, length = _REC(data, pos)
            body = pos + 9
            nxt = body + length
            if nxt > end:
                if complete:
                    raise _Corrupt(f'record of {length} bytes overruns its chunk')
                return False
            if op == _OP_MESSAGE:
                if length < 22:
                    raise _Corrupt(f'message record of {length} bytes')
                cid, log_ns = _MSG(data, body)
                sel = selected.get(cid)
                if sel is not None:
                    if log_ns > _MAX_NS:
                        raise _Corrupt(f'log time {log_ns} ns out of range')
                    sel[0].append(log_ns)
                    sel[1].append(data[body + 22:nxt])
                    self.read[cid] += 1
                elif cid not in channels:
                    raise _Corrupt(f'message on undeclared channel {cid}')
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                stream = ReadDataStream(BytesIO(data[body:nxt]))
                if op == _OP_SCHEMA:
                    rec = Schema.read(stream)
                    self.schema(rec.id, rec.name)
                else:
                    rec = Channel.read(stream)
                    self.channel(rec.id, rec.schema_id, rec.topic, rec.message_encoding)
            pos = nxt
        return True


_CHUNK_HEAD = struct.Struct('<QQQII').unpack_from  # start, end, size, crc, name length


def _chunk_data(body: bytes) -> tuple[bytes, bool]:
    """A chunk record's uncompressed records and whether they are complete.

    A chunk cut by the end of a truncated file gives the records it holds (uncompressed)
    or nothing (compressed, it cannot be decoded in part).
    """
    if len(body) < 32:
        return b'', False
    _, _, size, crc, name_len = _CHUNK_HEAD(body, 0)
    compression = body[32:32 + name_len].decode('utf-8', 'replace')
    at = 32 + name_len + 8
    if len(body) < at:
        return b'', False
    (length,) = struct.unpack_from('<Q', body, at - 8)
    data = body[at:at + length]
    if len(data) < length:
        return (data, False) if compression == '' else (b'', False)
    if compression == 'zstd':
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == 'lz4':
        import lz4.frame

        data = lz4.frame.decompress(data)
    elif compression != '':
        raise _Corrupt(f'unsupported chunk compression {compression!r}')
    if len(data) != size:
        raise _Corrupt(f'chunk holds {len(data)} bytes, its header says {size}')
    if crc and zlib.crc32(data) != crc:
        raise _Corrupt('chunk CRC mismatch')
    return data, True


def _has_footer(path: Path) -> bool:
    """True if the file ends with an MCAP footer record and the closing magic."""
    size = path.stat().st_size
    if size < 8 + 37:
        return False
    with path.open('rb') as f:
        f.seek(size - 37)
        tail = f.read(37)
    return tail[-8:] == MAGIC and tail[0] == 0x02


def _is_mcap(path: Path) -> bool:
    with path.open('rb') as f:
        return f.read(8) == MAGIC


def _scan_mcap(path: Path, wanted: dict[str, str], streams: _Streams) -> dict[str, str]:
    """Reads one MCAP file's records in file order into streams; returns its topics.

    A file without its footer is read up to the cut (streams.truncated set); with its
    footer, any structural error or a count other than its statistics raises BagError.
    """
    intact = _has_footer(path)
    size = path.stat().st_size
    scan = _McapFile(path, wanted, streams)
    stats: Statistics | None = None
    with path.open('rb') as f:
        if f.read(8) != MAGIC:
            raise BagError(f'not an MCAP file: {path} (no MCAP magic at its start)')
        try:
            while True:
                head = f.read(9)
                if len(head) < 9:
                    raise _Corrupt('a record header runs past the end of the file')
                op, length = _REC(head, 0)
                if op == _OP_FOOTER:
                    if f.tell() - 9 != size - 37:
                        raise _Corrupt('a footer record before the end of the file')
                    break
                body = f.read(min(length, size))  # a garbage length is not allocated
                if op == _OP_CHUNK:
                    data, complete = _chunk_data(body)
                    if not scan.chunk_records(data, complete) or not complete:
                        raise _Corrupt('a chunk runs past the end of the file')
                    continue
                if len(body) < length:
                    raise _Corrupt('a record runs past the end of the file')
                if op == _OP_MESSAGE:
                    if length < 22:
                        raise _Corrupt(f'message record of {length} bytes')
                    cid, log_ns = _MSG(body, 0)
                    scan.message(cid, log_ns, body[22:])
                elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_STATISTICS):
                    stream = ReadDataStream(BytesIO(body))
                    if op == _OP_SCHEMA:
                        rec = Schema.read(stream)
                        scan.schema(rec.id, rec.name)
                    elif op == _OP_CHANNEL:
                        rec = Channel.read(stream)
                        scan.channel(rec.id, rec.schema_id, rec.topic, rec.message_encoding)
                    else:
                        stats = Statistics.read(stream)
        except BagError:
            raise
        except Exception as err:  # noqa: BLE001 - any parse failure of the file's bytes
            if intact:
                raise BagError(f'corrupt MCAP file {path}: {_one_line(err)}') from None
            streams.truncated = True
    if intact and stats is not None:
        for cid, n in scan.read.items():
            listed = stats.channel_message_counts.get(cid)
            if listed is not None and listed != n:
                raise BagError(f'corrupt MCAP file {path}: {scan.channels[cid][0]} holds {n} '
                               f'messages, its index lists {listed}')
    return {topic: msgtype for topic, msgtype, _ in scan.channels.values()}


def _mcap_summary_topics(path: Path) -> dict[str, str] | None:
    """Topics and their types from an intact file's summary section, None without one."""
    if not _has_footer(path):
        return None
    try:
        with path.open('rb') as f:
            summary = make_reader(f).get_summary()
    except Exception as err:  # noqa: BLE001 - any parse failure of the file's bytes
        raise BagError(f'corrupt MCAP file {path}: {_one_line(err)}') from None
    if summary is None or not summary.channels:
        return None
    schemas = {sid: _msgtype(s.name) for sid, s in summary.schemas.items()}
    topics: dict[str, str] = {}
    for ch in summary.channels.values():
        topics.setdefault(ch.topic, schemas.get(ch.schema_id, ''))
    return topics


def mcap_raw_messages(path: Path) -> dict[str, tuple[list[int], list[bytes]]]:
    """Every topic of one MCAP file (CDR): its messages' log times (ns) and bytes, in file
    order. BagError if the file is corrupt."""
    topics = _mcap_summary_topics(path)
    if topics is None:
        topics = _scan_mcap(path, {}, _Streams({}, {}))
    streams = _Streams({t: [] for t in topics}, {t: [] for t in topics})
    _scan_mcap(path, topics, streams)
    return {t: (streams.log_ns[t], streams.raw[t]) for t in topics}


class _McapSource:
    """MCAP files (one bag), read by their records."""

    storage = 'mcap'

    def __init__(self, files: list[Path], topics: dict[str, str] | None = None,
                 counts: dict[tuple[str, str], int] | None = None) -> None:
        """Topics and counts from metadata.yaml, else from each file (summary or a scan)."""
        self.files = files
        self.listed_counts = counts  # without metadata.yaml, each file's statistics count
        if topics is None:
            topics = {}
            for path in files:
                found = _mcap_summary_topics(path)
                if found is None:
                    found = _scan_mcap(path, {}, _Streams({}, {}))
                for k, v in found.items():
                    topics.setdefault(k, v)
        self.topics = topics

    def read(self, wanted: dict[str, str]) -> _Streams:
        streams = _Streams({t: [] for t in wanted}, {t: [] for t in wanted})
        for path in self.files:
            _scan_mcap(path, wanted, streams)
        if self.listed_counts:
            got = {t: len(streams.raw[t]) for t in wanted}
            listed = {t: self.listed_counts.get((t, m), 0) for t, m in wanted.items()}
            if streams.truncated:
                streams.lost = {t: max(0, listed[t] - got[t]) for t in wanted}
            else:
                for t in wanted:
                    if got[t] != listed[t]:
                        raise BagError(f'corrupt bag {self.files[0].parent}: {t} holds {got[t]} '
                                       f'messages, metadata.yaml lists {listed[t]}')
        return streams


class _RosbagsSource:
    """Anything else rosbags reads (SQLite storage, compressed bags)."""

    def __init__(self, path: Path, storage: str) -> None:
        self.path = path
        self.storage = storage
        self.topics: dict[str, str] = {}
        self.read({})

    def read(self, wanted: dict[str, str]) -> _Streams:
        streams = _Streams({t: [] for t in wanted}, {t: [] for t in wanted})
        try:
            with Reader(self.path) as reader:
                for c in reader.connections:
                    self.topics.setdefault(c.topic, _msgtype(c.msgtype))
                conns = [c for c in reader.connections
                         if wanted.get(c.topic) == _msgtype(c.msgtype)]
                if conns:
                    for conn, log_ns, raw in reader.messages(connections=conns):
                        streams.log_ns[conn.topic].append(log_ns)
                        streams.raw[conn.topic].append(bytes(raw))
        except Exception as err:  # noqa: BLE001 - rosbags and its storages raise many kinds
            raise BagError(f'cannot read bag {self.path}: {_one_line(err)}') from None
        return streams


@dataclass
class _Metadata:
    """What replay needs of a metadata.yaml."""

    storage: str
    files: list[str]
    compression: str
    topics: dict[str, str]
    counts: dict[tuple[str, str], int]  # (topic, type) -> messages


def _read_metadata(path: Path) -> _Metadata:
    try:
        info = YAML(typ='safe').load(path.read_text())['rosbag2_bagfile_information']
        topics: dict[str, str] = {}
        counts: dict[tuple[str, str], int] = {}
        for x in info['topics_with_message_count']:
            key = (str(x['topic_metadata']['name']), _msgtype(str(x['topic_metadata']['type'])))
            topics.setdefault(*key)
            counts[key] = counts.get(key, 0) + int(x.get('message_count', 0))
        return _Metadata(storage=str(info['storage_identifier']),
                         files=[str(f) for f in info['relative_file_paths']],
                         compression=str(info.get('compression_mode') or '').lower(),
                         topics=topics, counts=counts)
    except OSError as err:
        raise BagError(f'cannot read {path}: {err.strerror or err}') from None
    except Exception as err:  # noqa: BLE001 - YAML or structure errors
        raise BagError(f'unreadable metadata.yaml {path}: {_one_line(err)}') from None


def _source(p: Path) -> _McapSource | _RosbagsSource:
    if p.is_dir():
        meta = p / 'metadata.yaml'
        if meta.is_file():
            info = _read_metadata(meta)
            files = [p / PurePath(x).name for x in info.files]
            if missing := [str(x) for x in files if not x.exists()]:
                raise BagError(f'bag {p} is missing its file(s) {", ".join(missing)}')
            if info.storage == 'mcap' and info.compression in ('', 'none'):
                return _McapSource(files, info.topics, info.counts)
            return _RosbagsSource(p, info.storage)
        mcaps = sorted(x for x in p.glob('*.mcap') if x.is_file())
        if mcaps:
            return _McapSource(mcaps)
        raise BagError(f'not a bag: {p} has no metadata.yaml and no .mcap file')
    if p.suffix == '.mcap' or _is_mcap(p):
        return _McapSource([p])
    if p.suffix == '.db3':
        return _RosbagsSource(p, 'sqlite3')
    raise BagError(f'not a bag: {p} is neither a rosbag2 directory nor an MCAP file')


# --- decoding ------------------------------------------------------------------------------
def _decode(raw: list[bytes], msgtype: str, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Header stamps (N,) int64 ns and the values (N, k) float64 of the messages.

    Imu: angular_velocity (rad/s); QuaternionStamped: quaternion (x, y, z, w); other types:
    no values (N, 0). Imu and QuaternionStamped in little-endian CDR of one size and one
    frame_id throughout are read as a fixed layout in one go (checked against the
    deserializer on the first message); anything else is deserialized message by message.
    """
    n = len(raw)
    fast = _decode_fixed(raw, msgtype) if n else None
    if fast is not None:
        ref = _decode_one(raw[0], msgtype, topic, 0)
        if fast[0][0] == ref[0] and np.array_equal(fast[1][0], ref[1], equal_nan=True):
            return fast
    width = _LAYOUT[msgtype][1] if msgtype in _LAYOUT else 0
    stamps = np.empty(n, dtype=np.int64)
    values = np.empty((n, width))
    for i, data in enumerate(raw):
        stamps[i], values[i] = _decode_one(data, msgtype, topic, i)
    return stamps, values


def _decode_fixed(raw: list[bytes], msgtype: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Vectorised decoding of same-size messages, in blocks so the copy stays small."""
    block = 8192
    parts = []
    for i in range(0, len(raw), block):
        part = _decode_fixed_block(raw[i:i + block], msgtype, len(raw[0]))
        if part is None:
            return None
        parts.append(part)
    if not parts:
        return None
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _decode_fixed_block(raw: list[bytes], msgtype: str,
                        size: int) -> tuple[np.ndarray, np.ndarray] | None:
    if size < 16 or any(len(r) != size for r in raw):
        return None
    buf = np.frombuffer(b''.join(raw), dtype=np.uint8).reshape(len(raw), size)
    if not (np.all(buf[:, 0] == 0) and np.all(buf[:, 1] == 1)):
        return None
    frame_len = buf[:, 12:16].copy().view('<u4')[:, 0]
    if np.any(frame_len != frame_len[0]) or 16 + int(frame_len[0]) > size:
        return None
    frame = buf[:, 16:16 + int(frame_len[0])]
    if np.any(frame != frame[0]):  # one frame_id throughout (its text checked once)
        return None
    base = 4 + ((12 + int(frame_len[0]) + 7) & ~7)
    sec = buf[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
    nsec = buf[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
    stamps = sec * 1_000_000_000 + nsec
    if msgtype not in _LAYOUT:
        return None
    first, count, total = _LAYOUT[msgtype]
    if base + total != size:
        return None
    start = base + first
    return stamps, buf[:, start:start + 8 * count].copy().view('<f8')


def _decode_one(data: bytes, msgtype: str, topic: str, index: int) -> tuple[int, np.ndarray]:
    try:
        msg = typestore().deserialize_cdr(data, msgtype)
    except Exception as err:  # noqa: BLE001 - malformed CDR of any kind
        raise BagError(f'message {index} on {topic} ({msgtype}) cannot be decoded: '
                       f'{_one_line(err)}') from None
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    if msgtype == IMU:
        w = msg.angular_velocity
        return stamp, np.array((w.x, w.y, w.z))
    if msgtype == QUATERNION:
        q = msg.quaternion
        return stamp, np.array((q.x, q.y, q.z, q.w))
    return stamp, np.empty(0)


# --- validation ----------------------------------------------------------------------------
def _in_log_order(log_ns: list[int], raw: list[bytes]) -> tuple[np.ndarray, list[bytes]]:
    t = np.asarray(log_ns, dtype=np.int64)
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind='stable')
        return t[order], [raw[i] for i in order.tolist()]
    return t, raw


def _keep(stamps: np.ndarray, values: np.ndarray, name: str,
          skipped: dict[str, int]) -> np.ndarray:
    """Indices kept: finite values, stamps strictly above every earlier kept stamp."""
    finite = np.all(np.isfinite(values), axis=1)
    idx = np.flatnonzero(finite)
    t = stamps[idx]
    prev = np.empty_like(t)
    if t.size:
        prev[0] = np.iinfo(np.int64).min
        prev[1:] = np.maximum.accumulate(t[:-1])
    back, dup = t < prev, t == prev
    skipped[f'{name}_nonfinite'] = int(np.count_nonzero(~finite))
    skipped[f'{name}_backwards'] = int(np.count_nonzero(back))
    skipped[f'{name}_duplicate'] = int(np.count_nonzero(dup))
    return idx[~(back | dup)]


def _period_ns(t: np.ndarray, topic: str) -> int:
    if t.size < 2:
        raise BagError(f'topic {topic} has {t.size} valid sample(s), too few to replay')
    return max(1, int(round(float(np.median(np.diff(t))))))


def _check_rate(hz: float, limits: tuple[float, float], what: str, topic: str) -> None:
    lo, hi = limits
    if not lo * (1.0 - RATE_TOL) <= hz <= hi * (1.0 + RATE_TOL):
        raise BagError(f'{what} rate on {topic} is {hz:.4g} Hz; replay accepts '
                       f'{lo:g} to {hi:g} Hz')


@dataclass
class _Loaded:
    """The replayed streams after validation (kept samples only)."""

    topics: tuple[str, str, str | None]
    gyro_t: np.ndarray
    gyro_w: np.ndarray
    gyro_raw: list[bytes]
    att_t: np.ndarray
    att_q: np.ndarray
    att_raw: list[bytes]
    phase_t: np.ndarray
    phase_raw: list[bytes]
    read: dict[str, int]
    gyro_period_ns: int
    att_period_ns: int
    skipped: dict[str, int]
    flagged: dict[str, int]
    gaps: list[tuple[float, float]]
    stamp_source: dict[str, str]
    truncated: bool
    truncated_at_s: float | None
    lost: dict[str, int] | None


class ReplayBag:
    """A bag opened for replay; see the module docstring for the decisions.

    ``topics`` maps each topic to its type. After rates() or samples(): ``skipped``
    (samples dropped, by reason), ``flagged`` (passed through but counted), ``gaps``
    (star-tracker gaps, (t0 s, t1 s) of the samples around each), ``truncated``, ``lost``.
    """

    def __init__(self, path: Path, source: _McapSource | _RosbagsSource) -> None:
        self.path = path
        self._source = source
        self.topics: dict[str, str] = dict(source.topics)
        self._checked = (DEFAULT_IMU_TOPIC, DEFAULT_ATTITUDE_TOPIC)
        self._loaded: _Loaded | None = None

    @property
    def storage(self) -> str:
        """'mcap' or the rosbag2 storage identifier (e.g. 'sqlite3')."""
        return self._source.storage

    def check(self, imu_topic: str, attitude_topic: str) -> None:
        """BagError unless both topics exist with the types replay needs."""
        if imu_topic == attitude_topic:
            raise BagError(f'gyro and attitude topics are the same: {imu_topic}')
        listing = ', '.join(f'{t} ({m})' for t, m in sorted(self.topics.items())) or 'none'
        for topic, want, what in ((imu_topic, IMU, 'gyro'),
                                  (attitude_topic, QUATERNION, 'attitude')):
            if topic not in self.topics:
                raise BagError(f'{what} topic {topic} not in bag {self.path}; its topics: '
                               f'{listing}')
            if self.topics[topic] != want:
                found = self.topics[topic] or 'no schema'
                raise BagError(f'{what} topic {topic} has type {found}, expected {want}')
        self._checked = (imu_topic, attitude_topic)

    def _load(self, imu_topic: str, attitude_topic: str, phase_topic: str | None) -> _Loaded:
        if phase_topic is not None and self.topics.get(phase_topic) != PHASE:
            phase_topic = None
        key = (imu_topic, attitude_topic, phase_topic)
        if self._loaded is not None and self._loaded.topics == key:
            return self._loaded
        self.check(imu_topic, attitude_topic)
        wanted = {imu_topic: IMU, attitude_topic: QUATERNION}
        if phase_topic is not None:
            wanted[phase_topic] = PHASE
        streams = self._source.read(wanted)
        skipped: dict[str, int] = {}
        stamp_source: dict[str, str] = {}
        decoded = {}
        last_log = None
        for topic, msgtype in wanted.items():
            log_t, raw = _in_log_order(streams.log_ns[topic], streams.raw[topic])
            if log_t.size:
                last_log = max(int(log_t[-1]), last_log or 0)
            stamps, values = _decode(raw, msgtype, topic)
            if stamps.size and not np.any(stamps):
                stamps = log_t
                stamp_source[topic] = 'log'
            else:
                stamp_source[topic] = 'header'
            decoded[topic] = (stamps, values, raw)
        tg, wg, rg = decoded[imu_topic]
        keep = _keep(tg, wg, 'gyro', skipped)
        tg, wg, rg = tg[keep], wg[keep], [rg[i] for i in keep.tolist()]
        ta, qa, ra = decoded[attitude_topic]
        keep = _keep(ta, qa, 'attitude', skipped)
        ta, qa, ra = ta[keep], qa[keep], [ra[i] for i in keep.tolist()]
        gyro_period = _period_ns(tg, imu_topic)
        att_period = _period_ns(ta, attitude_topic)
        _check_rate(1e9 / gyro_period, GYRO_HZ, 'gyro', imu_topic)
        _check_rate(1e9 / att_period, ATTITUDE_HZ, 'star-tracker', attitude_topic)
        with np.errstate(over='ignore', invalid='ignore'):  # damaged values: inf norms
            norm = np.linalg.norm(qa, axis=1)
        zero = np.all(qa == 0.0, axis=1)
        dt = np.diff(ta)
        at = np.flatnonzero(dt > GAP_PERIODS * att_period)
        gaps = [(int(ta[i]) / 1e9, int(ta[i + 1]) / 1e9) for i in at.tolist()]
        flagged = {
            'attitude_zero': int(np.count_nonzero(zero)),
            'attitude_non_unit': int(np.count_nonzero(~zero & (np.abs(norm - 1.0)
                                                                > QUAT_NORM_TOL))),
            'attitude_gaps': len(gaps),
            'truncated': int(streams.truncated),
        }
        if phase_topic is not None:
            tp, _, rp = decoded[phase_topic]
            order = np.argsort(tp, kind='stable')
            tp, rp = tp[order], [rp[i] for i in order.tolist()]
        else:
            tp, rp = np.zeros(0, dtype=np.int64), []
        self._loaded = _Loaded(
            topics=key, gyro_t=tg, gyro_w=wg, gyro_raw=rg, att_t=ta, att_q=qa, att_raw=ra,
            phase_t=tp, phase_raw=rp, read={t: len(streams.raw[t]) for t in wanted},
            gyro_period_ns=gyro_period, att_period_ns=att_period, skipped=skipped,
            flagged=flagged, gaps=gaps, stamp_source=stamp_source,
            truncated=streams.truncated,
            truncated_at_s=last_log / 1e9 if streams.truncated and last_log else None,
            lost=streams.lost)
        return self._loaded

    def _current(self) -> _Loaded:
        phase = self._loaded.topics[2] if self._loaded is not None else DEFAULT_PHASE_TOPIC
        return self._load(*self._checked, phase)

    def rates(self) -> tuple[float, float]:
        """(gyro Hz, star-tracker Hz): medians of the kept stamp intervals of the checked
        topics (those of the last check() or samples(), else the project's defaults)."""
        d = self._current()
        return 1e9 / d.gyro_period_ns, 1e9 / d.att_period_ns

    def periods_ns(self) -> tuple[int, int]:
        """(gyro, star-tracker) nominal sample periods, ns: the medians rates() inverts."""
        d = self._current()
        return d.gyro_period_ns, d.att_period_ns

    def samples(self, imu_topic: str, attitude_topic: str,
                phase_topic: str | None = DEFAULT_PHASE_TOPIC) -> Iterator[tuple]:
        """Kept samples in stamp order (ties: gyro, phase, attitude).

        Yields ('gyro', t_ns, angular_velocity (3,) rad/s, cdr bytes),
        ('attitude', t_ns, quaternion (4,) x y z w, cdr bytes) and, if phase_topic is in
        the bag as a ManeuverPhase topic, ('phase', t_ns, cdr bytes). The bag is read and
        checked here, so a BagError comes from this call, before anything is yielded.
        """
        self._checked = (imu_topic, attitude_topic)
        return _events(self._load(imu_topic, attitude_topic, phase_topic))

    @property
    def skipped(self) -> dict[str, int]:
        """Samples dropped by reason (SKIP_KEYS, all present)."""
        return dict(self._current().skipped)

    @property
    def flagged(self) -> dict[str, int]:
        """Passed-through samples and events counted for the report (FLAG_KEYS)."""
        return dict(self._current().flagged)

    @property
    def gaps(self) -> list[tuple[float, float]]:
        """Star-tracker gaps as (t0 s, t1 s), the stamps of the kept samples around each."""
        return list(self._current().gaps)

    @property
    def truncated(self) -> bool:
        """True if a file of the bag was cut off and read up to the cut."""
        return self._current().truncated

    @property
    def lost(self) -> dict[str, int] | None:
        """Per replayed topic, messages metadata.yaml lists that a cut file no longer holds."""
        return self._current().lost

    @property
    def stamp_source(self) -> dict[str, str]:
        """Per replayed topic: 'header' (stamps) or 'log' (every header stamp was zero)."""
        return dict(self._current().stamp_source)

    def summary(self) -> dict:
        """What the reading found, JSON-ready, for calibration.json."""
        d = self._current()
        imu, att, phase = d.topics
        return {
            'bag': str(self.path), 'storage': self.storage,
            'imu_topic': imu, 'attitude_topic': att, 'phase_topic': phase,
            'messages': dict(d.read),
            'samples': {'gyro': int(d.gyro_t.size), 'attitude': int(d.att_t.size),
                        'phase': int(d.phase_t.size)},
            'rates_hz': {'gyro': 1e9 / d.gyro_period_ns, 'attitude': 1e9 / d.att_period_ns},
            'stamp_source': dict(d.stamp_source),
            'skipped': dict(d.skipped), 'flagged': dict(d.flagged),
            'gaps_s': [list(g) for g in d.gaps],
            'truncated': d.truncated, 'truncated_at_s': d.truncated_at_s,
            'lost': dict(d.lost) if d.lost is not None else None,
        }


def _events(d: _Loaded) -> Iterator[tuple]:
    tg, tp, ta = d.gyro_t.tolist(), d.phase_t.tolist(), d.att_t.tolist()
    kinds = np.concatenate([np.zeros(len(tg), np.int8), np.ones(len(tp), np.int8),
                            np.full(len(ta), 2, np.int8)])
    order = np.lexsort((kinds, np.concatenate([d.gyro_t, d.phase_t, d.att_t])))
    w, q, rg, rp, ra = d.gyro_w, d.att_q, d.gyro_raw, d.phase_raw, d.att_raw
    gi = pi = ai = 0
    for k in kinds[order].tolist():
        if k == 0:
            yield 'gyro', tg[gi], w[gi], rg[gi]
            gi += 1
        elif k == 1:
            yield 'phase', tp[pi], rp[pi]
            pi += 1
        else:
            yield 'attitude', ta[ai], q[ai], ra[ai]
            ai += 1


def open_bag(path: str | Path) -> ReplayBag:
    """Opens a rosbag2 directory or a bare .mcap file for replay (BagError if unreadable)."""
    p = Path(path).expanduser()
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    try:
        return ReplayBag(p, _source(p))
    except OSError as err:
        raise BagError(f'cannot read bag {p}: {err.strerror or _one_line(err)}') from None
