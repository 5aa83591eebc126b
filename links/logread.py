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
``tests/replay`` checks it message for message against the official reader. Chunk CRCs are
checked on every chunk read (``zlib.crc32`` of the decompressed records, as the spec defines).

Messages come out in ``log_time`` order, ties in file order: a chunk's messages are sorted
(stable), and chunks whose time ranges overlap are merged (``heapq.merge``, stable). Memory is
bounded by the largest group of mutually overlapping chunks (one or two with the project's
logger, whose chunks are cut by time).
"""

from __future__ import annotations

import base64
import heapq
import io
import json
import math
import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, BinaryIO, Literal, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from links.errors import LogFormatError
from links.tlog import TlogStream

__all__ = ["MCAP_MAGIC", "LogFile", "LogMessage", "open_log"]

MCAP_MAGIC = b"\x89MCAP0\r\n"

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_MSG_HEAD = _MSG.size
_T0 = itemgetter(0)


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
        lo_ns, hi_ns = self.window_ns(start_s, end_s)
        ids = None
        if want is not None:
            ids = frozenset(cid for cid, (t, _s, _e) in self._channels.items() if t in want)
        t0 = self.t0_ns
        chans = self._channels
        windowed = start_s is not None or end_s is not None
        for t, cid, data in self._iter_raw(ids, lo_ns, hi_ns):
            if windowed and not lo_s <= (t - t0) * 1e-9 <= hi_s:
                continue
            ch = chans.get(cid)
            if ch is None:
                self.dropped["messages on a channel the file never defines"] += 1
                continue
            yield LogMessage(t, ch[0], ch[1], ch[2], data)

    def _iter_raw(
        self, ids: frozenset[int] | None, lo_ns: int, hi_ns: int
    ) -> Iterator[tuple[int, int, bytes]]:
        """(log_time, channel_id, data) in log-time order: chunks grouped by time overlap."""
        refs = [
            r
            for r in self._chunks
            if r.end_ns >= lo_ns
            and r.start_ns <= hi_ns
            and (ids is None or r.channel_ids is None or not r.channel_ids.isdisjoint(ids))
        ]
        refs.sort(key=lambda r: (r.start_ns, r.offset))
        loose = [m for m in self._loose if lo_ns <= m[0] <= hi_ns and (ids is None or m[1] in ids)]
        with open(self.path, "rb") as f:
            group: list[_ChunkRef] = []
            group_end = -1
            for r in refs:
                if group and r.start_ns > group_end:
                    yield from self._merge(f, group, ids, lo_ns, hi_ns, None)
                    group = []
                group.append(r)
                group_end = max(group_end, r.end_ns) if len(group) > 1 else r.end_ns
            if group or loose:
                yield from self._merge(f, group, ids, lo_ns, hi_ns, loose or None)

    def _merge(
        self,
        f: BinaryIO,
        group: list[_ChunkRef],
        ids: frozenset[int] | None,
        lo_ns: int,
        hi_ns: int,
        loose: list[tuple[int, int, bytes]] | None,
    ) -> Iterator[tuple[int, int, bytes]]:
        lists = [_chunk_messages(f, r, ids, lo_ns, hi_ns, self) for r in group]
        if loose:
            lists.append(sorted(loose, key=_T0))
        if len(lists) == 1:
            yield from lists[0]
        else:
            yield from heapq.merge(*lists, key=_T0)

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


def _chunk_messages(
    f: BinaryIO, ref: _ChunkRef, ids: frozenset[int] | None, lo_ns: int, hi_ns: int, log: LogFile
) -> list[tuple[int, int, bytes]]:
    """The wanted messages of one chunk, sorted by log time (stable)."""
    buf = _read_chunk(f, ref.offset, log.path)
    out: list[tuple[int, int, bytes]] = []
    append = out.append
    rec, msg = _REC.unpack_from, _MSG.unpack_from
    i, n = 0, len(buf)
    try:
        while i < n:
            op, length = rec(buf, i)
            body = i + 9
            i = body + length
            if op == _OP_MESSAGE:
                cid, _seq, t, _pub = msg(buf, body)
                if lo_ns <= t <= hi_ns and (ids is None or cid in ids):
                    append((t, cid, buf[body + _MSG_HEAD : i]))
    except struct.error:
        raise LogFormatError(
            f"{log.path}: a chunk ends inside a record: the file is corrupt"
        ) from None
    if i != n:
        raise LogFormatError(f"{log.path}: a chunk's last record overruns it: the file is corrupt")
    out.sort(key=_T0)
    return out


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
