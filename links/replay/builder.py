"""Batches of messages into CSV segments per topic (:class:`_CsvBuilder`): rows that share
columns, with their CSV bytes, made in this process or in a forked worker."""

from __future__ import annotations

import csv
import io
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from links.errors import LogFormatError
from links.logread import LogFile, LogMessage, MessageBatch
from links.pbdict import Shape, long_rows_function, row_function
from links.replay.rows import (
    _columns,
    _csv_bytes,
    _flatten,
    _JsonRows,
    _message_class,
    _protobuf_decoder,
    _Shape,
    compile_row,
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
    long_rows: Any = None  # links.pbdict.long_rows_function
    d_cols: tuple[str, ...] = ()
    d_row: Any = None  # compile_row of the first decoded dict
    fast: _JsonRows | None = None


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
        part = _Part()
        msgs = batch.messages(self.log._channels, part.dropped)
        rel = (batch.log_time_ns.astype(np.int64) - np.int64(self.t0)) * 1e-9
        if len(msgs) != len(rel):  # messages on undefined channels were left out
            rel = np.array([(m.log_time_ns - self.t0) * 1e-9 for m in msgs])
        return self._rows(msgs, [f"{x:.9f}" for x in rel.tolist()], part)

    def messages(self, msgs: list[LogMessage]) -> _Part:
        t0 = self.t0
        return self._rows(msgs, [f"{(m.log_time_ns - t0) * 1e-9:.9f}" for m in msgs], _Part())

    def _rows(self, msgs: list[LogMessage], times: list[str], part: _Part) -> _Part:
        by_topic: dict[str, list[int]] = {}
        for i, m in enumerate(msgs):
            lst = by_topic.get(m.topic)
            if lst is None:
                lst = by_topic[m.topic] = []
                part.seen.setdefault(m.topic, m.encoding)
            lst.append(i)
        for topic, idx in by_topic.items():
            out = part.segments.setdefault(topic, [])
            rows = _Rows(out)
            self._topic(topic, [msgs[i] for i in idx], [times[i] for i in idx], rows, part)
            rows.flush()
        part.bad_schema = set(self.bad_schema)
        return part

    def _topic(
        self, topic: str, ms: list[LogMessage], ts: list[str], rows: _Rows, part: _Part
    ) -> None:
        ch = self.chans.get(topic)
        if ch is None:
            ch = self._channel(ms[0], part)
            if ch is None:
                for m, t in zip(ms, ts, strict=True):
                    self._general(m, t, None, rows, part)
                return
            self.chans[topic] = ch
        if ch.kind == "json" and ch.fast is not None and len(ms) > 1:
            text = ch.fast.rows(ts, [m.data for m in ms])
            if text is not None and _same_as_slow(ch, ms[0], ts[0], text):
                rows.text(ch.d_cols, text, len(ms))
                return
        if ch.kind in ("long", "protobuf"):
            self._protobuf(ch, ms, ts, rows, part)
            return
        for m, t in zip(ms, ts, strict=True):
            self._general(m, t, ch, rows, part)

    def _protobuf(
        self, ch: _Channel, ms: list[LogMessage], ts: list[str], rows: _Rows, part: _Part
    ) -> None:
        parse = ch.cls.FromString
        err = self.decode_error
        if ch.kind == "long":
            fn, cols = ch.long_rows, ch.pb_cols
            for m, t in zip(ms, ts, strict=True):
                if m.encoding != "protobuf":
                    self._general(m, t, ch, rows, part)
                    continue
                try:
                    rows.extend(cols, fn(parse(m.data), t))
                except err:
                    part.dropped[f"{m.topic}: messages that could not be decoded for CSV"] += 1
            return
        fn, cols = ch.pb_row, ch.pb_cols
        for m, t in zip(ms, ts, strict=True):
            if m.encoding == "protobuf":
                try:
                    values = fn(parse(m.data))
                except (Shape, KeyError, IndexError, TypeError, err):
                    pass
                else:
                    values.insert(0, t)
                    rows.add(cols, values)
                    continue
            self._general(m, t, ch, rows, part)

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
            long = long_rows_function(cls.DESCRIPTOR)
            if long is not None:
                return _Channel("long", cls, ("log_time_s", *long[0]), long_rows=long[1])
            try:
                sample = cls.FromString(m.data)
            except self.decode_error:
                return _Channel("other")
            got = row_function(cls.DESCRIPTOR, sample)
            if got is None:
                return _Channel("other")
            return _Channel("protobuf", cls, ("log_time_s", *got[0]), got[1])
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
