"""An open log (:class:`LogFile`): what the file says about itself, the plans of the batches
that stream its messages (:class:`BatchPlan`), and the whole-log channel extents (counts from
the Statistics record, first/last times from the message indexes)."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Literal

from mcap.records import Channel, Message, Schema

from links.logread.batch import LogMessage, MessageBatch, _chunk_batch, _loose_batch
from links.logread.chunks import _chunk_records, _ChunkRef, _index_entries
from links.tlog import TlogStream

MCAP_MAGIC = b"\x89MCAP0\r\n"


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


def _set_channel(log: LogFile, ch: Channel, schemas: dict[int, Schema]) -> None:
    schema = schemas.get(ch.schema_id)
    log._channel_records[ch.id] = ch
    if schema is not None:
        log._schema_records[schema.id] = schema
    log._channels[ch.id] = (ch.topic, schema.name if schema else "", ch.message_encoding)
    if schema is not None and ch.topic not in log.schemas:
        log.schemas[ch.topic] = (schema.encoding, bytes(schema.data))
