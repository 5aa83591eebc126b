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

Every MCAP record is parsed by the ``mcap`` library: ``Chunk.read``, ``Message.read``,
``MessageIndex.read`` and, for the recovery scan, ``breakup_chunk`` and ``StreamReader``. Inside
a decompressed chunk the library's parsers read from :class:`_MemoryStream`, which serves
``ReadDataStream``'s interface from memory (no MCAP layout of its own). A chunk is read whole
(every Message record parsed) when a caller takes every message (``--csv``, ``read``); when it
filters topics or takes few messages' bytes (``lazy``: ``--summary`` counts every message and
decodes the state channel), the chunk's message index records give the log times, channels and
record offsets, and only the records asked for are parsed, each checked against its index
entry. Chunk CRCs are checked on every chunk read (``zlib.crc32`` of the decompressed records,
as the spec defines). ``tests/mission/review`` checks the messages against the official
reader's ``iter_messages``.

Messages come out in ``log_time`` order, ties in file order: a chunk's messages are sorted
(stable), and chunks whose time ranges overlap are read as one batch and sorted the same way.
The summary of a whole log takes its counts and first/last times from the Statistics record and
the message indexes (:meth:`LogFile.channel_extents`) and reads only the channels it decodes.
Memory is
bounded by the largest group of mutually overlapping chunks (one or two with the project's
logger, whose chunks are cut by time).
"""

from __future__ import annotations

import base64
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
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from links.errors import LogFormatError
from links.tlog import TlogStream

__all__ = ["MCAP_MAGIC", "BatchPlan", "LogFile", "LogMessage", "MessageBatch", "open_log"]

MCAP_MAGIC = b"\x89MCAP0\r\n"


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
    index_offsets: tuple[tuple[int, int], ...] = ()  # (channel id, its message index's offset)


@dataclass(frozen=True, slots=True)
class BatchPlan:
    """One batch of :meth:`LogFile.iter_batches`: a group of chunks that overlap in time (or
    the unchunked messages), and the filters. ``by_index``: read through the message indexes."""

    chunks: tuple[_ChunkRef, ...]
    ids: frozenset[int] | None
    windowed: bool
    lo_s: float
    hi_s: float
    by_index: bool
    loose: bool = False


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
    _channel_counts: dict[int, int] | None = None  # from the summary's statistics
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

    def channel_extents(self) -> dict[int, tuple[int, int, int]] | None:
        """(count, first, last log time) of every channel with messages, for the whole log:
        the counts from the summary's Statistics record, the times from the message indexes of
        only the chunks that can hold a channel's first or last message. None when the file
        does not give that (no statistics, a chunk without message index, unchunked messages,
        messages on a channel id the file never defines): count the messages instead."""
        counts = self._channel_counts
        if (
            self.kind != "mcap"
            or counts is None
            or self._loose
            or not all(r.index_length for r in self._chunks)
            or any(n and c not in self._channels for c, n in counts.items())
        ):
            return None
        out = {}
        with open(self.path, "rb") as f:
            for cid, n in counts.items():
                if not n:
                    continue
                refs = [r for r in self._chunks if r.channel_ids and cid in r.channel_ids]
                first = self._extreme(f, cid, sorted(refs, key=lambda r: r.start_ns), True)
                last = self._extreme(f, cid, sorted(refs, key=lambda r: -r.end_ns), False)
                if first is None or last is None:
                    return None
                out[cid] = (n, first, last)
        return out

    def _extreme(self, f: BinaryIO, cid: int, refs: list[_ChunkRef], first: bool) -> int | None:
        """The earliest (``first``) or latest log time of channel ``cid`` over ``refs``, sorted
        by start (or by end, latest first): chunks that cannot beat the best so far are left."""
        best: int | None = None
        for r in refs:
            if best is not None and (r.start_ns > best if first else r.end_ns < best):
                break
            t, _c, _o = _index_entries(f, r, frozenset((cid,)), self.path)
            if t.size:
                v = int(t.min()) if first else int(t.max())
                best = v if best is None else (min(best, v) if first else max(best, v))
        return best

    def channel_ids(self, topics: Iterable[str]) -> frozenset[int]:
        """Channel ids of the given topics (MCAP)."""
        want = frozenset(topics)
        return frozenset(cid for cid, (t, _s, _e) in self._channels.items() if t in want)

    def topic_of(self, channel_id: int) -> str | None:
        """The topic of a channel id, or None for an id the file never defines."""
        ch = self._channels.get(channel_id)
        return None if ch is None else ch[0]

    def plan_batches(
        self,
        topics: Iterable[str] | None = None,
        start_s: float | None = None,
        end_s: float | None = None,
        *,
        lazy: bool = False,
    ) -> list[BatchPlan]:
        """What :meth:`iter_batches` reads, one :class:`BatchPlan` per batch (picklable: worker
        processes read their share of a log with :meth:`read_batch`). MCAP only."""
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
        plans: list[BatchPlan] = []

        def add(group: list[_ChunkRef]) -> None:
            # Through the message indexes (only the wanted records parsed, on demand) when a
            # caller takes few messages' bytes or filters topics; else every record of the chunk.
            by_index = (lazy or ids is not None) and all(r.index_length for r in group)
            plans.append(BatchPlan(tuple(group), ids, windowed, lo_s, hi_s, by_index))

        group: list[_ChunkRef] = []
        group_end = group_offset = -1
        for r in refs:
            # A chunk that starts before the group ends overlaps it: merge. One that only
            # touches it (starts at its end time, later in the file) follows as it is.
            if group and (
                r.start_ns > group_end or (r.start_ns == group_end and r.offset > group_offset)
            ):
                add(group)
                group = []
            if not group:
                group_end, group_offset = r.end_ns, r.offset
            else:
                group_end, group_offset = max(group_end, r.end_ns), max(group_offset, r.offset)
            group.append(r)
        if group:
            add(group)
        if self._loose:
            plans.append(BatchPlan((), ids, windowed, lo_s, hi_s, False, loose=True))
        return plans

    def read_batch(self, plan: BatchPlan, f: BinaryIO | None = None) -> MessageBatch:
        """The messages of one planned batch, filtered and sorted (``f``: this log, open)."""
        if plan.loose:
            batch = _loose_batch(self._loose)
        elif f is None:
            with open(self.path, "rb") as fh:
                return self.read_batch(plan, fh)
        else:
            parts = [
                _chunk_batch(f, r, self.path, plan.by_index, plan.ids)
                for r in sorted(plan.chunks, key=lambda r: r.offset)
            ]
            batch = parts[0] if len(parts) == 1 else MessageBatch.concat(parts)
        return batch.select(plan.ids, self.t0_ns, plan.windowed, plan.lo_s, plan.hi_s)

    def iter_batches(
        self,
        topics: Iterable[str] | None = None,
        start_s: float | None = None,
        end_s: float | None = None,
        *,
        lazy: bool = False,
    ) -> Iterator[MessageBatch]:
        """The messages of :meth:`iter_messages` (MCAP only) as batches, one per chunk (or per
        group of chunks overlapping in time): arrays of log times and channel ids in log-time
        order, the bytes fetched only for the messages a caller asks for. ``lazy``: read the
        chunks through their message indexes and parse a message record only when its bytes
        are asked for (a caller that counts every message but decodes a few)."""
        plans = self.plan_batches(topics, start_s, end_s, lazy=lazy)
        with open(self.path, "rb") as f:
            for plan in plans:
                yield self.read_batch(plan, f)

    def iter_file_order(self) -> Iterator[tuple[int, int, int, int, bytes]]:
        """(channel_id, sequence, log_time, publish_time, data) of every message in file order
        (what a faithful copy needs: ``links.log.recover_log``). MCAP only."""
        with open(self.path, "rb") as f:
            for ref in sorted(self._chunks, key=lambda r: r.offset):
                for rec in _chunk_records(f, ref.offset, self.path):
                    if type(rec) is Message:
                        yield rec.channel_id, rec.sequence, rec.log_time, rec.publish_time, rec.data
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


class _Corrupt:
    """Turns what the mcap library and the decompressors raise on a bad chunk into one line."""

    def __init__(self, where: Path) -> None:
        self.where = where

    def __enter__(self) -> None:
        return None

    def __exit__(self, typ: Any, err: Any, tb: Any) -> Literal[False]:
        if err is None or isinstance(err, LogFormatError):
            return False
        if isinstance(err, CRCValidationError):
            raise LogFormatError(f"{self.where}: CRC check failed ({err}): the file is corrupt")
        if isinstance(err, McapError | EndOfFile | struct.error | ValueError | RuntimeError):
            # lz4/zstd raise RuntimeError / ValueError subclasses on corrupt compressed data.
            raise LogFormatError(
                f"{self.where}: unreadable MCAP chunk ({err or type(err).__name__}): the file "
                "is corrupt"
            ) from None
        return False


def _chunk_record(f: BinaryIO, offset: int) -> Chunk:
    f.seek(offset + 1 + 8)  # the record's opcode and length
    return Chunk.read(ReadDataStream(f))


def _chunk_records(f: BinaryIO, offset: int, where: Path) -> list[Any]:
    """Every record of the chunk at ``offset``: the mcap library's ``breakup_chunk`` (CRC
    checked)."""
    with _Corrupt(where):
        return breakup_chunk(_chunk_record(f, offset), validate_crc=True)


class _MemoryStream:
    """The reading interface of the mcap library's ``ReadDataStream`` (``read``, ``read1`` ..
    ``read8``, ``count``) over bytes in memory, for the library's record parsers
    (``Message.read``, ``MessageIndex.read``): the records are parsed by the library, this only
    hands it the bytes (``ReadDataStream`` over a ``BytesIO`` costs about 1.4x more a message:
    a CRC test, a length test and a file-like call per field). A read past the end raises
    ``EndOfFile``, as the library's stream does."""

    __slots__ = ("_b", "_n", "count")

    _u16 = struct.Struct("<H").unpack_from
    _u32 = struct.Struct("<I").unpack_from
    _u64 = struct.Struct("<Q").unpack_from

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self._b = data
        self._n = len(data)
        self.count = pos

    def seek(self, pos: int) -> None:
        self.count = pos

    def read(self, n: int) -> bytes:
        i = self.count
        j = i + n
        if j > self._n:
            raise EndOfFile()
        self.count = j
        return self._b[i:j]

    def read1(self) -> int:
        i = self.count
        if i >= self._n:
            raise EndOfFile()
        self.count = i + 1
        return self._b[i]

    def read2(self) -> int:
        i = self.count
        self.count = i + 2
        return int(self._u16(self._b, i)[0])

    def read4(self) -> int:
        i = self.count
        self.count = i + 4
        return int(self._u32(self._b, i)[0])

    def read8(self) -> int:
        i = self.count
        self.count = i + 8
        return int(self._u64(self._b, i)[0])


def _chunk_messages(f: BinaryIO, offset: int, where: Path) -> list[Message]:
    """The Message records of the chunk at ``offset``, parsed by the mcap library's
    ``Message.read`` (``breakup_chunk`` without its Schema/Channel records, which the summary
    already gave: about 20 % less work per message)."""
    with _Corrupt(where):
        chunk = _chunk_record(f, offset)
        data = _decompress(chunk, where)
        stream = _MemoryStream(data)
        read1, read8, skip, read = stream.read1, stream.read8, stream.read, Message.read
        end = len(data)
        out = []
        while stream.count < end:
            op = read1()
            length = read8()
            stop = stream.count + length
            if op == Opcode.MESSAGE:
                out.append(read(stream, length))  # type: ignore[arg-type]
                if stream.count != stop:  # a length shorter than the record's own fields
                    raise LogFormatError(f"{where}: a message record is cut: the file is corrupt")
            else:
                skip(length)
        if stream.count != end:
            raise LogFormatError(f"{where}: a chunk's records are cut: the file is corrupt")
        return out


class MessageBatch:
    """Messages of one chunk (or a group of overlapping chunks), sorted by log time (stable).

    ``log_time_ns`` (uint64) and ``channel_id`` (uint16) are arrays. The bytes are either the
    mcap library's parsed ``Message`` data (a chunk read whole: ``_datas``, ``_ref`` indexes
    it) or still in the decompressed chunk (read through its message indexes: ``_ref`` is the
    record's offset in ``_buf``, parsed by the library's ``Message.read`` when asked for). In
    both cases ``_ref`` grows with the position in the file, which sorts ties.
    """

    __slots__ = ("_bio", "_buf", "_datas", "_ref", "_where", "channel_id", "log_time_ns")

    def __init__(
        self,
        log_time_ns: Any,
        channel_id: Any,
        ref: Any,
        datas: list[bytes] | None,
        buf: bytes = b"",
        where: Path | None = None,
    ) -> None:
        self.log_time_ns = log_time_ns
        self.channel_id = channel_id
        self._ref = ref
        self._datas = datas
        self._buf = buf
        self._bio: _MemoryStream | None = None
        self._where = where

    def __len__(self) -> int:
        return int(self.log_time_ns.size)

    @staticmethod
    def concat(parts: list[MessageBatch]) -> MessageBatch:
        if any(p._datas is None for p in parts) and any(p._datas is not None for p in parts):
            parts = [p._parsed() for p in parts]
        lazy = parts[0]._datas is None
        sizes = [len(p._buf) if lazy else len(p._datas or ()) for p in parts[:-1]]
        shift = np.cumsum([0, *sizes])
        return MessageBatch(
            np.concatenate([p.log_time_ns for p in parts]),
            np.concatenate([p.channel_id for p in parts]),
            np.concatenate([p._ref + k for p, k in zip(parts, shift, strict=True)]),
            None if lazy else [d for p in parts for d in (p._datas or ())],
            b"".join(p._buf for p in parts) if lazy else b"",
            parts[0]._where,
        )

    def _parsed(self) -> MessageBatch:
        """The same messages with their bytes parsed (index-read -> whole-read form)."""
        if self._datas is not None:
            return self
        datas = [self.data(i) for i in range(len(self))]
        return MessageBatch(
            self.log_time_ns, self.channel_id, np.arange(len(datas), dtype=np.int64), datas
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
        t, c, r = self.log_time_ns, self.channel_id, self._ref
        if keep is not None:
            t, c, r = t[keep], c[keep], r[keep]
        order = np.lexsort((r, t))
        return MessageBatch(t[order], c[order], r[order], self._datas, self._buf, self._where)

    def data(self, i: int) -> bytes:
        """The bytes of message i."""
        ref = int(self._ref[i])
        if self._datas is not None:
            return self._datas[ref]
        stream = self._bio
        if stream is None:
            stream = self._bio = _MemoryStream(self._buf)
        stream.seek(ref)
        msg = _message_at(stream, self._where)
        if msg.channel_id != self.channel_id[i] or msg.log_time != self.log_time_ns[i]:
            raise LogFormatError(
                f"{self._where}: a message index does not match its chunk: the file is corrupt"
            )
        return msg.data

    def datas(self, idx: list[int]) -> list[bytes]:
        """The bytes of messages ``idx`` (one pass: what :meth:`data` does for each)."""
        refs = self._ref[idx].tolist()
        if self._datas is not None:
            datas = self._datas
            return [datas[r] for r in refs]
        stream = self._bio
        if stream is None:
            stream = self._bio = _MemoryStream(self._buf)
        seek, where = stream.seek, self._where
        out = []
        for r, c, t in zip(
            refs, self.channel_id[idx].tolist(), self.log_time_ns[idx].tolist(), strict=True
        ):
            seek(r)
            msg = _message_at(stream, where)
            if msg.channel_id != c or msg.log_time != t:
                raise LogFormatError(
                    f"{where}: a message index does not match its chunk: the file is corrupt"
                )
            out.append(msg.data)
        return out

    def messages(
        self, channels: dict[int, tuple[str, str, str]], dropped: Counter[str] | None = None
    ) -> list[LogMessage]:
        """All messages of the batch as :class:`LogMessage` (unknown channels are dropped and
        counted in ``dropped``)."""
        new = tuple.__new__
        cls = LogMessage
        if self._datas is not None:
            datas = self._datas
            rows = zip(
                self.log_time_ns.tolist(),
                self.channel_id.tolist(),
                [datas[r] for r in self._ref.tolist()],
                strict=True,
            )
        else:
            rows = zip(
                self.log_time_ns.tolist(),
                self.channel_id.tolist(),
                self.datas(list(range(len(self)))),
                strict=True,
            )
        rows_l = list(rows)
        try:
            # One comprehension per chunk: far cheaper than a generator step per message.
            return [new(cls, (t, *channels[c], d, None)) for t, c, d in rows_l]
        except KeyError:
            pass
        out = []
        for t, c, d in rows_l:
            ch = channels.get(c)
            if ch is None:
                if dropped is not None:
                    dropped["messages on a channel the file never defines"] += 1
                continue
            out.append(new(cls, (t, *ch, d, None)))
        return out


def _message_at(stream: _MemoryStream, where: Path | None) -> Message:
    """The Message record at the stream's position (the mcap library's parser)."""
    try:
        op = stream.read1()
        length = stream.read8()
        end = stream.count + length
        if op != Opcode.MESSAGE:
            raise ValueError("not a message record")
        msg = Message.read(stream, length)  # type: ignore[arg-type]
    except (EndOfFile, struct.error, ValueError):
        raise LogFormatError(
            f"{where}: a message index does not match its chunk: the file is corrupt"
        ) from None
    if stream.count != end:  # the record's length and its fields disagree
        raise LogFormatError(f"{where}: a message record is cut: the file is corrupt")
    return msg


def _loose_batch(loose: list[tuple[int, int, bytes]]) -> MessageBatch:
    return MessageBatch(
        np.array([t for t, _c, _d in loose], dtype=np.uint64),
        np.array([c for _t, c, _d in loose], dtype=np.uint16),
        np.arange(len(loose), dtype=np.int64),
        [d for _t, _c, d in loose],
    )


def _index_entries(
    f: BinaryIO, ref: _ChunkRef, ids: frozenset[int] | None, where: Path
) -> tuple[Any, Any, Any]:
    """(log times, channel ids, record offsets) of the chunk's wanted channels, from its
    message index records (the mcap library's ``MessageIndex.read``), reached through the
    chunk index's per-channel offsets."""
    f.seek(ref.index_offset)
    stream = _MemoryStream(f.read(ref.index_length))
    times, cids, offs = [], [], []
    try:
        for cid, off in ref.index_offsets:
            if ids is not None and cid not in ids:
                continue
            stream.seek(off - ref.index_offset)
            if stream.read1() != Opcode.MESSAGE_INDEX:
                raise ValueError("not a message index record")
            stream.read8()
            mi = MessageIndex.read(stream)  # type: ignore[arg-type]
            if mi.channel_id != cid:
                raise ValueError("message index of another channel")
            if mi.records:
                a = np.array(mi.records, dtype=np.uint64)
                times.append(a[:, 0])
                offs.append(a[:, 1].astype(np.int64))
                cids.append(np.full(len(a), cid, dtype=np.uint16))
    except (EndOfFile, struct.error, ValueError, OverflowError):
        raise LogFormatError(f"{where}: a message index is cut or corrupt") from None
    if not times:
        return np.zeros(0, np.uint64), np.zeros(0, np.uint16), np.zeros(0, np.int64)
    return np.concatenate(times), np.concatenate(cids), np.concatenate(offs)


def _chunk_batch(
    f: BinaryIO, ref: _ChunkRef, where: Path, by_index: bool, ids: frozenset[int] | None
) -> MessageBatch:
    """One chunk's messages: through its message indexes (records parsed on demand), or every
    record parsed by the mcap library's ``breakup_chunk``. CRC-checked either way."""
    if not by_index:
        msgs = _chunk_messages(f, ref.offset, where)
        n = len(msgs)
        return MessageBatch(
            np.fromiter((m.log_time for m in msgs), dtype=np.uint64, count=n),
            np.fromiter((m.channel_id for m in msgs), dtype=np.uint16, count=n),
            np.arange(n, dtype=np.int64),
            [m.data for m in msgs],
            where=where,
        )
    with _Corrupt(where):
        buf = _decompress(_chunk_record(f, ref.offset), where)
    t, c, off = _index_entries(f, ref, ids, where)
    return MessageBatch(t, c, off, None, buf, where)


def _chunk_contents(
    records: list[Any],
) -> tuple[list[Schema], list[Channel], int, int, set[int], int]:
    """Schemas, channels, time range, channel ids and message count of a chunk's records."""
    schemas: list[Schema] = []
    channels: list[Channel] = []
    lo, hi = 2**64, -1
    cids: set[int] = set()
    n = 0
    for r in records:
        if type(r) is Message:
            t = r.log_time
            lo, hi = min(lo, t), max(hi, t)
            cids.add(r.channel_id)
            n += 1
        elif type(r) is Schema:
            schemas.append(r)
        elif type(r) is Channel:
            channels.append(r)
    return schemas, channels, lo, hi, cids, n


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
            log._channel_counts = dict(stats.channel_message_counts)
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
                    tuple(sorted(ci.message_index_offsets.items())),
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
                    records = breakup_chunk(record, validate_crc=True)
                    s_list, c_list, c_lo, c_hi, cids, n_chunk = _chunk_contents(records)
                    for s in s_list:
                        schemas[s.id] = s
                    pending.extend(c_list)
                    if cids:
                        log._chunks.append(_ChunkRef(offset, c_lo, c_hi, frozenset(cids)))
                        n_msgs += n_chunk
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
