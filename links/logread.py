"""The one reading path for flight logs: MCAP (indexed or truncated) and MAVLink ``.tlog``.

Every consumer (``replay`` summaries, CSV, plots, re-streaming, crash recovery, the ground-truth
line of ``fly``) reads through :func:`open_log` and :meth:`LogFile.iter_messages`, which streams:
at most the chunks that overlap in time are held in memory, never the whole log. The conventions
of the files are those of ``docs/logs.md``.

* **Indexed MCAP** (footer + summary): the official ``mcap`` ``SeekingReader`` reads the summary
  (schemas, channels, statistics, chunk indexes) and the attachments and metadata through their
  indexes. Messages are read chunk by chunk through the chunk index: chunks outside the time
  window, or (by their message index) without a wanted topic, are never read.
* **Truncated or unindexed MCAP** (a logger killed with SIGKILL: no summary, no footer, maybe
  half a chunk at the end): the official ``StreamReader`` walks the file once at open, with
  ``emit_chunks=True``; every complete chunk is decompressed once to check its CRC and to pick up
  the schemas and channels it carries, and its offset and time range are kept (a few dozen bytes
  per chunk). Reading stops at the first incomplete or corrupt record; everything before it is
  kept, and ``recovered`` / ``notes`` say what was dropped. From then on the chunks are read
  exactly as for an indexed file.
* **tlog** (``links.tlog``): streamed record by record; channels ``/mavlink/<NAME>`` with
  ``log_time`` = the record's Unix µs timestamp, the same shape as an MCAP's MAVLink channels.

Inside a chunk, message records are parsed with one ``struct`` unpack of the MCAP spec's Message
layout (opcode u8, length u64, channel_id u16, sequence u32, log_time u64, publish_time u64,
data) instead of the official reader's per-field stream reads: the official path runs at about
70k messages/s on this machine, this one several times faster (``bench/replay.py``), and
``tests/mission/review`` checks it message for message against the official reader. Chunk CRCs are
checked on every chunk read (``zlib.crc32`` of the decompressed records, as the spec defines).

Messages come out in ``log_time`` order, ties in file order: a chunk's messages are sorted
(stable), and chunks whose time ranges overlap are merged (``heapq.merge``, stable). Memory is
bounded by the largest group of mutually overlapping chunks (one or two with the project's
logger, whose chunks are cut by time).
"""

from __future__ import annotations

import base64
import io
import json
import math
import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Literal, NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from links.errors import LogFormatError
from links.tlog import TlogStream

__all__ = ["MCAP_MAGIC", "LogFile", "LogMessage", "MessageBatch", "open_log"]

MCAP_MAGIC = b"\x89MCAP0\r\n"

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_MSG_HEAD = _MSG.size


class LogMessage(NamedTuple):
    """One logged message: log time (ns), topic, schema name, encoding and its bytes.

    ``payload`` is set for tlog messages (pymavlink's fields + ``_raw``); MCAP json messages are
    decoded on demand by :meth:`decoded`. A tuple (not a dataclass): millions are made per log.
    """

    log_time_ns: int
    topic: str
    schema_name: str
    encoding: str
    data: bytes
    payload: dict[str, Any] | None = None

    def decoded(self) -> dict[str, Any] | None:
        """The message as a dict (json channels and tlog), or None for binary encodings."""
        if self.payload is not None:
            return self.payload
        if self.encoding == "json":
            try:
                obj = json.loads(self.data)
            except ValueError:
                return None
            return obj if isinstance(obj, dict) else {"value": obj}
        return None

    def raw_mavlink(self) -> bytes | None:
        """The raw MAVLink frame of a ``/mavlink/*`` message, or None."""
        if not self.topic.startswith("/mavlink/"):
            return None
        if self.encoding == "mavlink":
            return self.data
        if self.encoding == "json":
            # The logger writes ``_raw`` last: take it without decoding the whole payload. Any
            # other layout (a quote inside the tail) takes the JSON path below.
            data = self.data
            i = data.rfind(b'"_raw":"')
            if i >= 0 and data.endswith(b'"}'):
                tail = data[i + 8 : -2]
                if b'"' not in tail:
                    try:
                        return base64.b64decode(tail, validate=True)
                    except ValueError:
                        pass
        d = self.decoded()
        raw = None if d is None else d.get("_raw")
        if isinstance(raw, bytes):
            return raw
        if isinstance(raw, str):
            try:
                return base64.b64decode(raw, validate=True)
            except ValueError:
                return None
        return None


@dataclass(frozen=True, slots=True)
class _ChunkRef:
    """Where a chunk is and what it may hold (from the chunk index, or the recovery scan)."""

    offset: int  # of the chunk record's opcode byte
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None  # None: unknown (no message index)
    index_offset: int = 0  # file offset of the chunk's message index records (0: none)
    index_length: int = 0


@dataclass(slots=True)
class LogFile:
    """An open log: what the file says about itself, and a streaming message iterator.

    ``attachments`` (name -> bytes), ``metadata`` (name -> dict) and ``schemas`` (topic ->
    (schema encoding, schema bytes)) are read at open; messages only by :meth:`iter_messages`.
    ``dropped`` counts what was read but not delivered, by reason (shown by ``replay``).
    """

    path: Path
    kind: Literal["mcap", "tlog"]
    t0_ns: int
    t_end_ns: int | None  # None for a tlog until a full pass has been made
    message_count: int | None
    attachments: dict[str, bytes] = field(default_factory=dict)
    attachment_types: dict[str, str] = field(default_factory=dict)  # name -> media type
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    recovered: bool = False
    notes: list[str] = field(default_factory=list)
    dropped: Counter[str] = field(default_factory=Counter)
    _channels: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> topic, ...
    _chunks: list[_ChunkRef] = field(default_factory=list)
    _loose: list[tuple[int, int, bytes]] = field(default_factory=list)  # unchunked messages
    _topic_counts: dict[str, int] | None = None
    _channel_records: dict[int, Channel] = field(default_factory=dict)
    _schema_records: dict[int, Schema] = field(default_factory=dict)
    complete: bool = True  # False: the file ends (or breaks) before its footer
    valid_bytes: int = 0  # bytes of the file read as valid records

    # ---- what is in it --------------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        """Log time from the first to the last message (a tlog is scanned once for it)."""
        if self.t_end_ns is None:
            last = self.t0_ns
            for m in self.iter_messages():
                last = m.log_time_ns
            self.t_end_ns = last
        return (self.t_end_ns - self.t0_ns) * 1e-9

    def topics(self) -> list[str]:
        """Topics with at least one message (MCAP: from the channels; tlog: one pass)."""
        if self.kind == "mcap":
            if self._topic_counts is not None:
                return [t for t, n in self._topic_counts.items() if n]
            seen = dict.fromkeys(t for t, _s, _e in self._channels.values())
            return list(seen)
        return list(dict.fromkeys(m.topic for m in self.iter_messages()))

    def window_ns(self, start_s: float | None, end_s: float | None) -> tuple[int, int]:
        """Inclusive log-time bounds (ns) of [start_s, end_s] seconds after the first message."""
        lo = self.t0_ns if start_s is None else self.t0_ns + math.floor(start_s * 1e9) - 1
        hi = 2**64 if end_s is None else self.t0_ns + math.ceil(end_s * 1e9) + 1
        return lo, hi

    # ---- messages ------------------------------------------------------------------------
    def iter_messages(
        self,
        topics: Iterable[str] | None = None,
        start_s: float | None = None,
        end_s: float | None = None,
    ) -> Iterator[LogMessage]:
        """Messages with ``start_s <= t - t0 <= end_s`` (seconds from the first message), of
        ``topics`` (all if None), in ``log_time`` order, streamed."""
        lo_s = -math.inf if start_s is None else float(start_s)
        hi_s = math.inf if end_s is None else float(end_s)
        want = None if topics is None else frozenset(topics)
        if self.kind == "tlog":
            yield from self._iter_tlog(want, lo_s, hi_s)
            return
        chans = self._channels
        for batch in self.iter_batches(topics, start_s, end_s):
            yield from batch.messages(chans, self.dropped)

    def channel_ids(self, topics: Iterable[str]) -> frozenset[int]:
        """Channel ids of the given topics (MCAP)."""
        want = frozenset(topics)
        return frozenset(cid for cid, (t, _s, _e) in self._channels.items() if t in want)

    def topic_of(self, channel_id: int) -> str | None:
        """The topic of a channel id, or None for an id the file never defines."""
        ch = self._channels.get(channel_id)
        return None if ch is None else ch[0]

    def iter_batches(
        self,
        topics: Iterable[str] | None = None,
        start_s: float | None = None,
        end_s: float | None = None,
    ) -> Iterator[MessageBatch]:
        """The messages of :meth:`iter_messages` (MCAP only) as batches, one per chunk (or per
        group of chunks overlapping in time): arrays of log times and channel ids in log-time
        order, the bytes fetched only for the messages a caller asks for."""
        if self.kind != "mcap":
            raise TypeError("iter_batches reads MCAP files; iterate a tlog with iter_messages")
        lo_ns, hi_ns = self.window_ns(start_s, end_s)
        ids = None if topics is None else self.channel_ids(topics)
        windowed = start_s is not None or end_s is not None
        lo_s = -math.inf if start_s is None else float(start_s)
        hi_s = math.inf if end_s is None else float(end_s)
        refs = [
            r
            for r in self._chunks
            if r.end_ns >= lo_ns
            and r.start_ns <= hi_ns
            and (ids is None or r.channel_ids is None or not r.channel_ids.isdisjoint(ids))
        ]
        refs.sort(key=lambda r: (r.start_ns, r.offset))
        with open(self.path, "rb") as f:
            group: list[_ChunkRef] = []
            group_end = group_offset = -1
            for r in refs:
                # A chunk that starts before the group ends overlaps it: merge. One that only
                # touches it (starts at its end time, later in the file) follows as it is.
                if group and (
                    r.start_ns > group_end or (r.start_ns == group_end and r.offset > group_offset)
                ):
                    yield self._batch(f, group, ids, windowed, lo_s, hi_s)
                    group = []
                if not group:
                    group_end, group_offset = r.end_ns, r.offset
                else:
                    group_end, group_offset = max(group_end, r.end_ns), max(group_offset, r.offset)
                group.append(r)
            if group:
                yield self._batch(f, group, ids, windowed, lo_s, hi_s)
        if self._loose:
            batch = _loose_batch(self._loose)
            yield batch.select(ids, self.t0_ns, windowed, lo_s, hi_s)

    def _batch(
        self,
        f: BinaryIO,
        group: list[_ChunkRef],
        ids: frozenset[int] | None,
        windowed: bool,
        lo_s: float,
        hi_s: float,
    ) -> MessageBatch:
        parts = [_chunk_batch(f, r, self.path) for r in sorted(group, key=lambda r: r.offset)]
        batch = parts[0] if len(parts) == 1 else MessageBatch.concat(parts)
        return batch.select(ids, self.t0_ns, windowed, lo_s, hi_s)

    def iter_file_order(self) -> Iterator[tuple[int, int, int, int, bytes]]:
        """(channel_id, sequence, log_time, publish_time, data) of every message in file order
        (what a faithful copy needs: ``links.log.recover_log``). MCAP only."""
        with open(self.path, "rb") as f:
            for ref in sorted(self._chunks, key=lambda r: r.offset):
                buf = _read_chunk(f, ref.offset, self.path)
                i, n = 0, len(buf)
                while i < n:
                    op, length = _REC.unpack_from(buf, i)
                    body = i + 9
                    i = body + length
                    if op == _OP_MESSAGE:
                        cid, seq, t, pub = _MSG.unpack_from(buf, body)
                        yield cid, seq, t, pub, buf[body + _MSG_HEAD : i]
        for t, cid, data in self._loose:
            yield cid, 0, t, t, data

    def _iter_tlog(
        self, want: frozenset[str] | None, lo_s: float, hi_s: float
    ) -> Iterator[LogMessage]:
        stream = TlogStream(self.path)
        t0 = self.t0_ns
        last = None
        for r in stream:
            topic = f"/mavlink/{r.msg_name}"
            if want is not None and topic not in want:
                continue
            t = r.time_unix_us * 1000
            if not lo_s <= (t - t0) * 1e-9 <= hi_s:
                continue
            payload: dict[str, Any] = {}
            if r.msg is not None and not r.msg_name.startswith("UNKNOWN"):
                payload = {k: v for k, v in r.msg.to_dict().items() if k != "mavpackettype"}
                payload["_src_system"] = r.msg.get_srcSystem()
                payload["_src_component"] = r.msg.get_srcComponent()
            payload["_raw"] = r.raw
            last = t
            yield LogMessage(t, topic, f"mavlink.{r.msg_name}", "mavlink", r.raw, payload)
        if want is None and lo_s == -math.inf and hi_s == math.inf:
            self.t_end_ns = last if last is not None else t0
            self.dropped["tlog frames failing pymavlink's CRC/length check"] = stream.bad_frames


def _decompress(chunk: Chunk, where: Path) -> bytes:
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    else:
        raise LogFormatError(f"{where}: chunk compression {chunk.compression!r} is not supported")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(chunk.uncompressed_crc, zlib.crc32(data), chunk)
    return bytes(data)


def _read_chunk(f: BinaryIO, offset: int, where: Path) -> bytes:
    f.seek(offset + 1 + 8)
    try:
        chunk = Chunk.read(ReadDataStream(f))
        return _decompress(chunk, where)
    except CRCValidationError as err:
        raise LogFormatError(f"{where}: CRC check failed ({err}): the file is corrupt") from None
    except LogFormatError:
        raise
    except (McapError, EndOfFile, struct.error, ValueError, RuntimeError) as err:
        # lz4/zstd raise RuntimeError / ValueError subclasses on corrupt compressed data.
        raise LogFormatError(
            f"{where}: unreadable MCAP chunk ({err}): the file is corrupt"
        ) from None


_HDR = np.arange(9 + _MSG_HEAD)  # record header + message header, bytes


class MessageBatch:
    """Messages of one chunk (or a group of overlapping chunks), sorted by log time (stable).

    ``log_time_ns`` (uint64) and ``channel_id`` (uint16) are arrays; message bytes stay in the
    decompressed chunk until :meth:`data` or :meth:`messages` takes them.
    """

    __slots__ = ("_buf", "_start", "_stop", "channel_id", "log_time_ns")

    def __init__(
        self, buf: bytes, log_time_ns: Any, channel_id: Any, start: Any, stop: Any
    ) -> None:
        self._buf = buf
        self.log_time_ns = log_time_ns
        self.channel_id = channel_id
        self._start = start
        self._stop = stop

    def __len__(self) -> int:
        return int(self.log_time_ns.size)

    @staticmethod
    def concat(parts: list[MessageBatch]) -> MessageBatch:
        shift = np.cumsum([0] + [len(p._buf) for p in parts[:-1]])
        return MessageBatch(
            b"".join(p._buf for p in parts),
            np.concatenate([p.log_time_ns for p in parts]),
            np.concatenate([p.channel_id for p in parts]),
            np.concatenate([p._start + k for p, k in zip(parts, shift, strict=True)]),
            np.concatenate([p._stop + k for p, k in zip(parts, shift, strict=True)]),
        )

    def select(
        self, ids: frozenset[int] | None, t0_ns: int, windowed: bool, lo_s: float, hi_s: float
    ) -> MessageBatch:
        """Keep the wanted channels and the window, then sort by (log time, file position)."""
        keep = None
        if ids is not None:
            keep = np.isin(self.channel_id, np.fromiter(ids, dtype=np.uint16, count=len(ids)))
        if windowed:
            # The same float expression as a per-message check: (t - t0) * 1e-9 in [lo, hi].
            rel = (self.log_time_ns.astype(np.int64) - np.int64(t0_ns)) * 1e-9
            w = (rel >= lo_s) & (rel <= hi_s)
            keep = w if keep is None else keep & w
        t, c, a, b = self.log_time_ns, self.channel_id, self._start, self._stop
        if keep is not None:
            t, c, a, b = t[keep], c[keep], a[keep], b[keep]
        order = np.lexsort((a, t))
        return MessageBatch(self._buf, t[order], c[order], a[order], b[order])

    def data(self, i: int) -> bytes:
        """The bytes of message i."""
        return self._buf[int(self._start[i]) : int(self._stop[i])]

    def messages(
        self, channels: dict[int, tuple[str, str, str]], dropped: Counter[str] | None = None
    ) -> list[LogMessage]:
        """All messages of the batch as :class:`LogMessage` (unknown channels are dropped and
        counted in ``dropped``)."""
        buf = self._buf
        new = tuple.__new__
        cls = LogMessage
        rows = zip(
            self.log_time_ns.tolist(),
            self.channel_id.tolist(),
            self._start.tolist(),
            self._stop.tolist(),
            strict=True,
        )
        try:
            # One comprehension per chunk: far cheaper than a generator step per message.
            return [new(cls, (t, *channels[c], buf[a:b], None)) for t, c, a, b in rows]
        except KeyError:
            pass
        out = []
        for t, c, a, b in zip(
            self.log_time_ns.tolist(),
            self.channel_id.tolist(),
            self._start.tolist(),
            self._stop.tolist(),
            strict=True,
        ):
            ch = channels.get(c)
            if ch is None:
                if dropped is not None:
                    dropped["messages on a channel the file never defines"] += 1
                continue
            out.append(new(cls, (t, *ch, buf[a:b], None)))
        return out


def _loose_batch(loose: list[tuple[int, int, bytes]]) -> MessageBatch:
    sizes = np.array([len(d) for _t, _c, d in loose], dtype=np.int64)
    stop = np.cumsum(sizes)
    return MessageBatch(
        b"".join(d for _t, _c, d in loose),
        np.array([t for t, _c, _d in loose], dtype=np.uint64),
        np.array([c for _t, c, _d in loose], dtype=np.uint16),
        stop - sizes,
        stop,
    )


def _index_offsets(f: BinaryIO, ref: _ChunkRef, where: Path) -> Any:
    """Offsets of the chunk's message records, from its message index records."""
    f.seek(ref.index_offset)
    raw = f.read(ref.index_length)
    out = []
    i, n = 0, len(raw)
    try:
        while i < n:
            op, length = _REC.unpack_from(raw, i)
            if op == 0x07:  # MessageIndex: channel_id u16, pairs byte length u32, pairs
                (nbytes,) = struct.unpack_from("<I", raw, i + 9 + 2)
                pairs = np.frombuffer(raw, dtype="<u8", count=nbytes // 8, offset=i + 9 + 6)
                out.append(pairs[1::2])
            i += 9 + length
    except (struct.error, ValueError):
        raise LogFormatError(f"{where}: a message index is cut or corrupt") from None
    return np.concatenate(out).astype(np.int64) if out else np.zeros(0, dtype=np.int64)


def _walk_offsets(buf: bytes) -> Any:
    """Offsets of the message records of a chunk without index: a walk over its records."""
    out = []
    rec = _REC.unpack_from
    i, n = 0, len(buf)
    while i < n:
        op, length = rec(buf, i)
        if op == _OP_MESSAGE:
            out.append(i)
        i += 9 + length
    if i != n:
        raise struct.error("chunk record overruns the chunk")
    return np.array(out, dtype=np.int64)


def _chunk_batch(f: BinaryIO, ref: _ChunkRef, where: Path) -> MessageBatch:
    """Read, decompress and CRC-check one chunk; its messages' times, channels and extents."""
    buf = _read_chunk(f, ref.offset, where)
    try:
        offsets = _index_offsets(f, ref, where) if ref.index_length else _walk_offsets(buf)
    except struct.error:
        raise LogFormatError(f"{where}: a chunk's records are cut: the file is corrupt") from None
    n = len(buf)
    if offsets.size and (offsets.min() < 0 or offsets.max() + _HDR.size > n):
        raise LogFormatError(f"{where}: a message index points outside its chunk: corrupt file")
    b = np.frombuffer(buf, dtype=np.uint8)
    hdr = b[offsets[:, None] + _HDR]  # (N, 31): opcode, length, channel, seq, times
    length = hdr[:, 1:9].copy().view("<u8").ravel().astype(np.int64)
    stop = offsets + 9 + length
    if offsets.size and (np.any(hdr[:, 0] != _OP_MESSAGE) or stop.max() > n):
        raise LogFormatError(f"{where}: a message index does not match its chunk: corrupt file")
    return MessageBatch(
        buf,
        hdr[:, 15:23].copy().view("<u8").ravel(),
        hdr[:, 9:11].copy().view("<u2").ravel(),
        offsets + 9 + _MSG_HEAD,
        stop,
    )


def _chunk_channels(buf: bytes) -> tuple[list[Schema], list[Channel], int, int, set[int]]:
    """Schemas, channels, time range and channel ids of a decompressed chunk (recovery scan)."""
    schemas: list[Schema] = []
    channels: list[Channel] = []
    lo, hi = 2**64, -1
    cids: set[int] = set()
    i, n = 0, len(buf)
    while i < n:
        op, length = _REC.unpack_from(buf, i)
        body = i + 9
        if op == _OP_MESSAGE:
            cid, _seq, t, _pub = _MSG.unpack_from(buf, body)
            lo, hi = min(lo, t), max(hi, t)
            cids.add(cid)
        elif op in (_OP_SCHEMA, _OP_CHANNEL):
            stream = ReadDataStream(io.BytesIO(buf[body : body + length]))
            if op == _OP_SCHEMA:
                schemas.append(Schema.read(stream))
            else:
                channels.append(Channel.read(stream))
        i = body + length
    if i != n:
        raise struct.error("chunk record overruns the chunk")
    return schemas, channels, lo, hi, cids


# --------------------------------------------------------------------------------------------
# Opening
# --------------------------------------------------------------------------------------------


def open_log(path: str | Path, *, allow_empty: bool = False) -> LogFile:
    """Open an MCAP or tlog file; ``LogFormatError`` (one line, exit 2) when it is not usable
    (``allow_empty``: an MCAP without messages is usable, for recovery)."""
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: no such file")
    if p.is_dir():
        raise LogFormatError(f"{p}: is a directory, expected an .mcap or .tlog file")
    if p.stat().st_size == 0:
        raise LogFormatError(f"{p}: empty file")
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head == MCAP_MAGIC:
        log = _open_mcap(p, allow_empty)
    elif p.suffix.lower() == ".tlog":
        log = _open_tlog(p)
    else:
        raise LogFormatError(
            f"{p}: not an MCAP file (bad magic) and not named .tlog; expected a log written by "
            "`uavmission fly --log` or a MAVLink .tlog"
        )
    return log


def _set_channel(log: LogFile, ch: Channel, schemas: dict[int, Schema]) -> None:
    schema = schemas.get(ch.schema_id)
    log._channel_records[ch.id] = ch
    if schema is not None:
        log._schema_records[schema.id] = schema
    log._channels[ch.id] = (ch.topic, schema.name if schema else "", ch.message_encoding)
    if schema is not None and ch.topic not in log.schemas:
        log.schemas[ch.topic] = (schema.encoding, bytes(schema.data))


def _open_mcap(p: Path, allow_empty: bool = False) -> LogFile:
    with open(p, "rb") as f:
        try:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
        except (McapError, EndOfFile, struct.error, ValueError, OSError):
            summary = None  # no footer: a killed writer; take the recovery path
        if summary is None or not summary.chunk_indexes:
            return _scan_mcap(p, allow_empty)
        stats = summary.statistics
        if stats is not None and stats.message_count == 0 and not allow_empty:
            raise LogFormatError(f"{p}: the log contains no messages")
        log = LogFile(
            path=p,
            kind="mcap",
            t0_ns=min(ci.message_start_time for ci in summary.chunk_indexes),
            t_end_ns=max(ci.message_end_time for ci in summary.chunk_indexes),
            message_count=None if stats is None else stats.message_count,
            valid_bytes=p.stat().st_size,
        )
        for ch in summary.channels.values():
            _set_channel(log, ch, summary.schemas)
        if stats is not None:
            log._topic_counts = {}
            for cid, n in stats.channel_message_counts.items():
                topic = log._channels[cid][0] if cid in log._channels else "?"
                log._topic_counts[topic] = log._topic_counts.get(topic, 0) + n
        for ci in summary.chunk_indexes:
            log._chunks.append(
                _ChunkRef(
                    ci.chunk_start_offset,
                    ci.message_start_time,
                    ci.message_end_time,
                    frozenset(ci.message_index_offsets) or None,
                    min(ci.message_index_offsets.values(), default=0),
                    ci.message_index_length if ci.message_index_offsets else 0,
                )
            )
        try:
            for a in reader.iter_attachments():
                log.attachments[a.name] = bytes(a.data)
                log.attachment_types[a.name] = a.media_type
            log.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, EndOfFile, struct.error, ValueError) as err:
            raise LogFormatError(f"{p}: unreadable attachment or metadata ({err})") from None
    return log


def _scan_mcap(p: Path, allow_empty: bool = False) -> LogFile:
    """Recovery scan with the official StreamReader (chunks emitted whole, CRCs checked here)."""
    log = LogFile(path=p, kind="mcap", t0_ns=0, t_end_ns=0, message_count=0)
    schemas: dict[int, Schema] = {}
    pending: list[Channel] = []
    stop_reason = "the file ends before the footer"
    complete = False
    n_msgs = 0
    lo, hi = 2**64, -1
    with open(p, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        record_start = len(MCAP_MAGIC)
        try:
            for record in reader.records:
                # The generator yields right after a record: the file is at the next one.
                offset, record_start = record_start, f.tell()
                if isinstance(record, Chunk):
                    buf = _decompress(record, p)
                    s_list, c_list, c_lo, c_hi, cids = _chunk_channels(buf)
                    for s in s_list:
                        schemas[s.id] = s
                    pending.extend(c_list)
                    if cids:
                        log._chunks.append(_ChunkRef(offset, c_lo, c_hi, frozenset(cids)))
                        n_msgs += sum(1 for _ in _count_messages(buf))
                        lo, hi = min(lo, c_lo), max(hi, c_hi)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    pending.append(record)
                elif isinstance(record, Message):
                    log._loose.append((record.log_time, record.channel_id, bytes(record.data)))
                    n_msgs += 1
                    lo, hi = min(lo, record.log_time), max(hi, record.log_time)
                elif isinstance(record, Attachment):
                    log.attachments[record.name] = bytes(record.data)
                    log.attachment_types[record.name] = record.media_type
                elif isinstance(record, Metadata):
                    log.metadata[record.name] = dict(record.metadata)
            complete = True
        except EndOfFile:
            pass
        except CRCValidationError as err:
            stop_reason = f"CRC mismatch ({err})"
        except LogFormatError:
            raise
        except (McapError, struct.error, ValueError, RuntimeError) as err:
            # struct/lz4/zstd errors on a torn or corrupt record
            stop_reason = f"unreadable record ({type(err).__name__}: {err})"
        read_to = f.tell()
    for ch in pending:
        _set_channel(log, ch, schemas)
    if n_msgs == 0 and not allow_empty:
        raise LogFormatError(f"{p}: the log contains no messages")
    if n_msgs == 0:
        lo = hi = 0
    log.t0_ns, log.t_end_ns, log.message_count = lo, hi, n_msgs
    log.complete, log.valid_bytes = complete, record_start
    if not complete:
        log.recovered = True
        log.notes.append(
            f"recovered a truncated log: {stop_reason}; kept {n_msgs} messages from complete "
            f"chunks read linearly with mcap's StreamReader (CRCs checked), dropped the "
            f"incomplete tail after byte ~{read_to}"
        )
    else:
        log.notes.append("log has no summary section: read linearly (CRCs checked)")
    return log


def _count_messages(buf: bytes) -> Iterator[None]:
    i, n = 0, len(buf)
    while i < n:
        op, length = _REC.unpack_from(buf, i)
        if op == _OP_MESSAGE:
            yield None
        i += 9 + length


def _open_tlog(p: Path) -> LogFile:
    stream = TlogStream(p)
    first = stream.first_record()
    log = LogFile(
        path=p, kind="tlog", t0_ns=first.time_unix_us * 1000, t_end_ns=None, message_count=None
    )
    trunc = stream.trailing_garbage()
    if trunc:
        log.recovered = True
        log.notes.append(
            "the tlog ends inside a record (killed writer?): the partial record was dropped"
        )
    return log
