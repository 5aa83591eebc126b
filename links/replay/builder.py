"""Batches of messages into CSV segments per topic (:class:`_CsvBuilder`): rows that share
columns, with their CSV bytes, made in this process or in a forked worker."""

from __future__ import annotations

import csv
import io
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from links.errors import LogFormatError
from links.logread import LogFile, LogMessage, MessageBatch
from links.pbdict import Shape, long_text_function, row_function
from links.replay.pbfixed import FixedRows, Reference, fixed_type
from links.replay.rows import (
    _columns,
    _csv_bytes,
    _flatten,
    _JsonRows,
    _message_class,
    _protobuf_decoder,
    _Shape,
    compile_row,
    time_cells,
)


@dataclass(slots=True)
class _Part:
    """What one batch of messages gives the CSV files (made in this process or a worker)."""

    segments: dict[str, list[tuple[tuple[str, ...], bytes, int]]] = field(default_factory=dict)
    seen: dict[str, str] = field(default_factory=dict)  # topic -> encoding, first seen order
    dropped: Counter[str] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)
    bad_schema: set[str] = field(default_factory=set)


class _Rows:
    """Rows of one topic in one batch, cut into segments where the columns change."""

    __slots__ = ("cols", "out", "rows")

    def __init__(self, out: list[tuple[tuple[str, ...], bytes, int]]) -> None:
        self.out = out
        self.cols: tuple[str, ...] | None = None
        self.rows: list[list[Any]] = []

    def add(self, cols: tuple[str, ...], row: list[Any]) -> None:
        if cols is not self.cols and cols != self.cols:
            self.flush()
            self.cols = cols
        self.rows.append(row)

    def extend(self, cols: tuple[str, ...], rows: list[list[Any]]) -> None:
        if cols is not self.cols and cols != self.cols:
            self.flush()
            self.cols = cols
        self.rows.extend(rows)

    def text(self, cols: tuple[str, ...], data: bytes, n: int) -> None:
        self.flush()
        self.out.append((cols, data, n))

    def flush(self) -> None:
        if self.rows and self.cols is not None:
            self.out.append((self.cols, _csv_bytes(self.rows), len(self.rows)))
        self.rows = []


@dataclass(slots=True)
class _Channel:
    """How one topic's rows are made in this process (compiled from its first message here)."""

    kind: str  # "json", "protobuf", "long", "other"
    cls: Any = None  # protobuf message class
    pb_cols: tuple[str, ...] = ()
    pb_row: Any = None  # links.pbdict.row_function of the first message's shape
    long_text: Any = None  # links.pbdict.long_text_function
    d_cols: tuple[str, ...] = ()
    d_row: Any = None  # compile_row of the first decoded dict
    fast: _JsonRows | None = None
    fixed: FixedRows | None = None  # protobuf messages of fixed wire layouts, many at once


class _Group:
    """One topic's messages in a batch: their time cells and bytes, one encoding for all
    (``enc``; None when they differ) and the message objects made only when a message
    takes the general path (or given: a tlog's carry their decoded fields). The bytes of a
    chunk's messages are ``buf[starts[j]:ends[j]]``, sliced out only when asked for."""

    __slots__ = (
        "_datas",
        "_times",
        "buf",
        "enc",
        "ends",
        "msgs",
        "schema",
        "starts",
        "t_ns",
        "times_b",
        "topic",
    )

    def __init__(
        self,
        topic: str,
        enc: str | None,
        datas: list[bytes] | None,
        times: list[str] | None,
        t_ns: list[int],
        schema: str = "",
        msgs: list[LogMessage] | None = None,
        spans: tuple[bytes, Any, Any] | None = None,
        times_b: list[bytes] | None = None,
    ) -> None:
        self.topic = topic
        self.enc = enc
        self._datas = datas
        self._times = times
        self.times_b = times_b  # the time cells as bytes (one of the two is given)
        self.t_ns = t_ns
        self.schema = schema
        self.msgs = msgs
        self.buf: bytes = b""
        self.starts: Any = None
        self.ends: Any = None
        if spans is not None:
            self.buf, self.starts, self.ends = spans

    @property
    def times(self) -> list[str]:
        """The ``log_time_s`` cells."""
        if self._times is None:
            assert self.times_b is not None
            self._times = b"\n".join(self.times_b).decode("ascii").split("\n")
        return self._times

    def time_bytes(self) -> list[bytes]:
        if self.times_b is None:
            self.times_b = [t.encode() for t in self.times]
        return self.times_b

    @property
    def datas(self) -> list[bytes]:
        if self._datas is None:
            buf = self.buf
            self._datas = [
                buf[a:b] for a, b in zip(self.starts.tolist(), self.ends.tolist(), strict=True)
            ]
        return self._datas

    @staticmethod
    def of(topic: str, msgs: list[LogMessage], times: list[str]) -> _Group:
        encs = {m.encoding for m in msgs}
        enc = encs.pop() if len(encs) == 1 else None
        return _Group(
            topic, enc, [m.data for m in msgs], times, [m.log_time_ns for m in msgs], msgs=msgs
        )

    def message(self, j: int) -> LogMessage:
        if self.msgs is not None:
            return self.msgs[j]
        return LogMessage(self.t_ns[j], self.topic, self.schema, self.enc or "", self.datas[j])

    def encoding(self, j: int) -> str:
        return self.enc if self.enc is not None else self.message(j).encoding


class _CsvBuilder:
    """Turns batches of messages into CSV segments per topic. One per process: the compiled
    row functions are kept across batches."""

    def __init__(self, log: LogFile) -> None:
        from google.protobuf.message import DecodeError

        self.log = log
        self.t0 = log.t0_ns
        self.pb = _protobuf_decoder()
        self.decode_error = DecodeError
        self.chans: dict[str, _Channel] = {}
        self.bad_schema: set[str] = set()
        self._classes: dict[str, Any] = {}

    # ---- per batch ---------------------------------------------------------------------
    def batch(self, batch: MessageBatch) -> _Part:
        """The segments of one batch: its messages grouped by topic (topics in the order
        they first occur), each group's bytes sliced out of the chunk at once."""
        part = _Part()
        chans = self.log._channels
        cid = batch.channel_id
        if not len(batch):
            part.bad_schema = set(self.bad_schema)
            return part
        cells = time_cells(batch.log_time_ns.astype(np.int64) - np.int64(self.t0))
        ids, first = np.unique(cid, return_index=True)
        by_topic: dict[str, list[int]] = {}
        for c, _f in sorted(zip(ids.tolist(), first.tolist(), strict=True), key=lambda x: x[1]):
            ch = chans.get(c)
            if ch is None:
                part.dropped["messages on a channel the file never defines"] += int(
                    np.count_nonzero(cid == c)
                )
                continue
            by_topic.setdefault(ch[0], []).append(c)
        tns = batch.log_time_ns
        buf = batch.buffer
        for topic, cs in by_topic.items():
            idx = np.flatnonzero(cid == cs[0] if len(cs) == 1 else np.isin(cid, cs))
            tb = cells[idx].tolist()
            t_ns = tns[idx].tolist()
            if len(cs) == 1:
                _t, schema, enc = chans[cs[0]]
                if batch.chunked:
                    starts, ends = batch.spans(idx)
                    spans = (buf, starts, ends)
                    group = _Group(topic, enc, None, None, t_ns, schema, spans=spans, times_b=tb)
                else:
                    group = _Group(topic, enc, batch.datas(idx), None, t_ns, schema, times_b=tb)
            else:  # one topic on several channels: each message keeps its own encoding
                datas = batch.datas(idx)
                c_l = cid[idx].tolist()
                msgs = [
                    LogMessage(t, topic, chans[c][1], chans[c][2], d)
                    for t, c, d in zip(t_ns, c_l, datas, strict=True)
                ]
                group = _Group.of(topic, msgs, b"\n".join(tb).decode("ascii").split("\n"))
            self._group(group, part)
        part.bad_schema = set(self.bad_schema)
        return part

    def messages(self, msgs: list[LogMessage]) -> _Part:
        """The segments of messages read one by one (a tlog)."""
        t0 = self.t0
        part = _Part()
        times = [f"{(m.log_time_ns - t0) * 1e-9:.9f}" for m in msgs]
        by_topic: dict[str, list[int]] = {}
        for i, m in enumerate(msgs):
            by_topic.setdefault(m.topic, []).append(i)
        for topic, idx in by_topic.items():
            self._group(_Group.of(topic, [msgs[i] for i in idx], [times[i] for i in idx]), part)
        part.bad_schema = set(self.bad_schema)
        return part

    def _group(self, g: _Group, part: _Part) -> None:
        part.seen.setdefault(g.topic, g.message(0).encoding)
        rows = _Rows(part.segments.setdefault(g.topic, []))
        self._topic(g, rows, part)
        rows.flush()

    def _topic(self, g: _Group, rows: _Rows, part: _Part) -> None:
        ts = g.times
        ch = self.chans.get(g.topic)
        if ch is None:
            ch = self._channel(g.message(0), part)
            if ch is None:
                for j, t in enumerate(ts):
                    self._general(g.message(j), t, None, rows, part)
                return
            self.chans[g.topic] = ch
        if ch.kind == "json" and ch.fast is not None and len(g.t_ns) > 1:
            text = ch.fast.rows_b(g.time_bytes(), g.datas)
            if text is not None and _same_as_slow(ch, g.message(0), ts[0], text):
                rows.text(ch.d_cols, text, len(ts))
                return
        if ch.kind in ("long", "protobuf"):
            self._protobuf(ch, g, rows, part)
            return
        for j, t in enumerate(ts):
            self._general(g.message(j), t, ch, rows, part)

    def _protobuf(self, ch: _Channel, g: _Group, rows: _Rows, part: _Part) -> None:
        if ch.kind == "protobuf" and g.enc == "protobuf" and ch.fixed is not None:
            if g.starts is not None:
                self._fixed(ch, ch.fixed, g, rows, part)
                return
        parse = ch.cls.FromString
        err = self.decode_error
        ts, datas = g.times, g.datas
        dropped = f"{g.topic}: messages that could not be decoded for CSV"
        if ch.kind == "long":
            text, cols = ch.long_text, ch.pb_cols
            texts: list[str] = []
            n = 0
            for j, (t, d) in enumerate(zip(ts, datas, strict=True)):
                if g.encoding(j) != "protobuf":
                    if texts:
                        rows.text(cols, "".join(texts).encode("utf-8"), n)
                        texts, n = [], 0
                    self._general(g.message(j), t, ch, rows, part)
                    continue
                try:
                    s, k = text(parse(d), t)
                except err:
                    part.dropped[dropped] += 1
                    continue
                texts.append(s)
                n += k
            if texts:
                rows.text(cols, "".join(texts).encode("utf-8"), n)
            return
        fn, cols = ch.pb_row, ch.pb_cols
        if g.enc == "protobuf":
            # Every message of the shape: one comprehension. Any other (a shape the row
            # function refuses, a message that does not decode): message by message below.
            try:
                block = [[t, *fn(parse(d))] for t, d in zip(ts, datas, strict=True)]
            except (Shape, KeyError, IndexError, TypeError, err):
                pass
            else:
                rows.extend(cols, block)
                return
        for j in range(len(ts)):
            self._pb_one(ch, g, j, rows, part)

    def _pb_one(self, ch: _Channel, g: _Group, j: int, rows: _Rows, part: _Part) -> None:
        """Message ``j`` of a protobuf channel's group, by the per-message path."""
        t = g.times[j]
        if g.encoding(j) == "protobuf":
            try:
                values = ch.pb_row(ch.cls.FromString(g.datas[j]))
            except (Shape, KeyError, IndexError, TypeError, self.decode_error):
                pass
            else:
                values.insert(0, t)
                rows.add(ch.pb_cols, values)
                return
        self._general(g.message(j), t, ch, rows, part)

    def _fixed(self, ch: _Channel, fx: FixedRows, g: _Group, rows: _Rows, part: _Part) -> None:
        """Rows of fixed-layout messages as text, many at once (:mod:`.pbfixed`); any other
        message by the per-message path, in its place."""
        texts, which = fx.rows(g.buf, g.starts, g.ends, g.times)
        first = int(which[0]) if len(which) else -1
        if first >= 0 and (which == first).all():
            rows.text(fx.kept[first].cols, "".join(texts.tolist()).encode("utf-8"), len(texts))
            return
        # Runs of rows of one layout's columns, in order; the others message by message.
        cols = [None if w < 0 else fx.kept[w].cols for w in which.tolist()]
        cut = np.flatnonzero(np.diff(which) != 0) + 1
        for a, b in zip([0, *cut.tolist()], [*cut.tolist(), len(which)], strict=True):
            c = cols[a]
            if c is None:
                for j in range(a, b):
                    self._pb_one(ch, g, j, rows, part)
            else:
                rows.text(c, "".join(texts[a:b].tolist()).encode("utf-8"), b - a)

    def _reference(self, ch: _Channel, topic: str, schema: str) -> Reference:
        """The per-message path's (columns, CSV text) of one message of this channel (for
        :class:`.pbfixed.FixedRows` to check a layout against), or None if not one row."""

        def ref(data: bytes, t: str) -> tuple[tuple[str, ...], str] | None:
            out: list[tuple[tuple[str, ...], bytes, int]] = []
            rows = _Rows(out)
            part = _Part()
            # A copy: the general path compiles its row function from the first dict it sees.
            self._pb_one(
                replace(ch), _Group(topic, "protobuf", [data], [t], [0], schema), 0, rows, part
            )
            rows.flush()
            if len(out) != 1 or out[0][2] != 1 or part.dropped or part.notes:
                return None
            return out[0][0], out[0][1].decode("utf-8")

        return ref

    # ---- the general path: a decoded dict, flattened ----------------------------------------
    def _decoded(self, m: LogMessage, part: _Part) -> dict[str, Any] | None:
        d = m.decoded()
        topic = m.topic
        if d is None and m.encoding == "protobuf" and topic in self.log.schemas:
            if topic in self.bad_schema:
                return None
            try:
                d = self.pb(m.schema_name, self.log.schemas[topic][1], m.data)
            except LogFormatError as err:
                self.bad_schema.add(topic)
                part.notes.append(f"{topic}: {err}: no CSV")
            except self.decode_error:
                d = None
        if d is None:
            part.dropped[f"{topic}: messages that could not be decoded for CSV"] += 1
        return d

    def _general(
        self, m: LogMessage, t: str, ch: _Channel | None, rows: _Rows, part: _Part
    ) -> None:
        d = self._decoded(m, part)
        if d is None:
            return
        if ch is not None and ch.d_row is None and not ch.d_cols:
            ch.d_row = compile_row(d)
            ch.d_cols = _columns(d)
        fn = None if ch is None else ch.d_row
        if fn is not None and ch is not None:
            try:
                values = fn(d)
            except (_Shape, KeyError, IndexError, TypeError):
                values = None
            if values is not None:
                values.insert(0, t)
                rows.add(ch.d_cols, values)
                return
        flat: dict[str, Any] = {"log_time_s": t}
        _flatten("", {k: v for k, v in d.items() if k != "_raw"}, flat)
        rows.add(tuple(flat), list(flat.values()))

    def _channel(self, m: LogMessage, part: _Part) -> _Channel | None:
        """The row machinery of a topic, from its first message (None: not decodable)."""
        if m.encoding == "protobuf":
            cls = self._class(m, part)
            if cls is None:
                return None
            long = long_text_function(cls.DESCRIPTOR)
            if long is not None:
                return _Channel("long", cls, ("log_time_s", *long[0]), long_text=long[1])
            try:
                sample = cls.FromString(m.data)
            except self.decode_error:
                return _Channel("other")
            got = row_function(cls.DESCRIPTOR, sample)
            if got is None:
                return _Channel("other")
            ch = _Channel("protobuf", cls, ("log_time_s", *got[0]), got[1])
            if fixed_type(cls.DESCRIPTOR):
                ch.fixed = FixedRows(cls, self._reference(ch, m.topic, m.schema_name))
            return ch
        d = m.decoded()
        if d is None:
            return _Channel("other")
        ch = _Channel("json" if m.encoding == "json" else "other")
        ch.d_row, ch.d_cols = compile_row(d), _columns(d)
        if m.encoding == "json":
            ch.fast = _JsonRows.compile(d)
        return ch

    def _class(self, m: LogMessage, part: _Part) -> Any:
        topic = m.topic
        if topic in self._classes:
            return self._classes[topic]
        cls = None
        if topic in self.log.schemas and topic not in self.bad_schema:
            try:
                cls = _message_class(m.schema_name, self.log.schemas[topic][1])
            except LogFormatError as err:
                self.bad_schema.add(topic)
                part.notes.append(f"{topic}: {err}: no CSV")
        self._classes[topic] = cls
        return cls


def _same_as_slow(ch: _Channel, m: LogMessage, t: str, text: bytes) -> bool:
    """Whether the bulk row of a block's first message is what the per-message path writes
    (a guard against number forms other than Python's repr, checked once per block)."""
    d = m.decoded()
    fn = ch.d_row
    if d is None or fn is None:
        return False
    try:
        values = fn(d)
    except (_Shape, KeyError, IndexError, TypeError):
        return False
    buf = io.StringIO()
    csv.writer(buf).writerow([t, *values])
    return text.startswith(buf.getvalue().encode())
