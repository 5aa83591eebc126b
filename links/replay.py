"""Replay of flight logs (MCAP or MAVLink ``.tlog``): CSV per channel and UDP re-streaming.

Reading is :mod:`links.logread` (the one reading path: streamed, through the MCAP index and
chunks, with the stream reader for truncated logs); this module only writes what it reads, one
message at a time: CSV files per channel, and the raw MAVLink frames re-sent over UDP. What a log
*means* (summaries, the plan comparison, plots) lives in ``mission.review``. Conventions:
``docs/logs.md``.
"""

from __future__ import annotations

import base64
import csv
import io
import itertools
import json
import math
import os
import re
import socket
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from links.errors import AddressError, LogFormatError
from links.logread import BatchPlan, LogFile, LogMessage, MessageBatch, open_log
from links.pbdict import Shape, dict_converter, long_rows_function, row_function
from links.url import parse_destination

__all__ = [
    "LogFile",
    "LogMessage",
    "ReplayLog",
    "RestreamStats",
    "iter_mavlink_frames",
    "mavlink_frames",
    "open_log",
    "restream",
    "write_csv",
]

#: The name this module used for an open log before reading was streamed.
ReplayLog = LogFile


# --- CSV ---------------------------------------------------------------------------------------


def _flatten(prefix: str, v: Any, out: dict[str, Any]) -> None:
    if isinstance(v, dict):
        for k, x in v.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), x, out)
    elif isinstance(v, list | tuple):
        for i, x in enumerate(v):
            _flatten(f"{prefix}[{i}]", x, out)
    elif isinstance(v, bytes | bytearray):
        out[prefix] = base64.b64encode(bytes(v)).decode()
    else:
        out[prefix] = v


class _Shape(Exception):
    """A message whose structure differs from the one a row function was compiled for."""


_NOT_LEAF = frozenset({dict, list, tuple, bytes, bytearray})


def compile_row(sample: dict[str, Any], skip: frozenset[str] = frozenset({"_raw"})) -> Any:
    """A function d -> [values] that flattens dicts of ``sample``'s exact shape (same keys,
    same list lengths, scalars where it has scalars) in the column order of :func:`_flatten`,
    and raises ``_Shape`` for any other (the caller then takes the general path). Generated
    once per channel: the CSV writer's hot path, where a recursive walk costs most. None when
    the sample has bytes (the general path base64-encodes them)."""
    checks: list[str] = []
    leaves: list[str] = []
    n = [0]

    def walk(expr: str, v: Any, top: bool = False) -> bool:
        if isinstance(v, dict | list | tuple):
            n[0] += 1
            x = f"v{n[0]}"
            kind = "dict" if isinstance(v, dict) else type(v).__name__
            checks.append(f"    {x} = {expr}")
            checks.append(f"    if type({x}) is not {kind} or len({x}) != {len(v)}: raise _Shape")
            items = v.items() if isinstance(v, dict) else enumerate(v)
            return all(walk(f"{x}[{k!r}]", item) for k, item in items if not (top and k in skip))
        if isinstance(v, bytes | bytearray):
            return False
        leaves.append(expr)
        return True

    if not walk("d", sample, top=True):
        return None
    src = "\n".join(
        [
            "def row(d):",
            *checks,
            f"    out = [{', '.join(leaves)}]",
            "    if not _NOT_LEAF.isdisjoint(map(type, out)): raise _Shape",
            "    return out",
        ]
    )
    env: dict[str, Any] = {"_Shape": _Shape, "_NOT_LEAF": _NOT_LEAF}
    try:
        exec(compile(src, "<csv row>", "exec"), env)
    except (SyntaxError, RecursionError, MemoryError):  # absurdly deep or wide: general path
        return None
    return env["row"]


def _protobuf_decoder() -> Callable[[str, bytes, bytes], dict[str, Any]]:
    """A protobuf -> dict decoder built from the schema's own FileDescriptorSet (the file is
    self-describing: no generated classes needed). Raises ``LogFormatError`` on a schema the
    protobuf runtime cannot load, ``google.protobuf.message.DecodeError`` on a bad message."""
    from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

    cache: dict[str, Any] = {}

    def decode(schema_name: str, schema_data: bytes, data: bytes) -> dict[str, Any]:
        cls = cache.get(schema_name)
        if cls is None:
            try:
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                msg_cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
            except (KeyError, TypeError, ValueError) as err:
                raise LogFormatError(f"protobuf schema {schema_name}: {err}") from None
            cls = cache[schema_name] = (msg_cls, dict_converter(msg_cls.DESCRIPTOR))
        msg = cls[0].FromString(data)
        if cls[1] is not None:
            try:
                return cls[1](msg)
            except KeyError:  # a closed enum with an unknown number: MessageToDict says so
                pass
        # Keep zero-valued fields so that every row has every column.
        return json_format.MessageToDict(
            msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
        )

    return decode


def _safe_name(topic: str) -> str:
    s = topic.strip("/").replace("/", "_")
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in s) or "root"


def _csv_bytes(rows: list[list[Any]]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue().encode("utf-8")


class _TopicCsv:
    """One channel's CSV file, written as segments come (rows that share columns, in log-time
    order). The header is the first segment's columns. A segment with other columns has its
    cells placed by column name; new columns make the file be rewritten once at the end with
    the union header (streamed, row by row), which is what a header over all rows means. The
    long layout (``links.pbdict.long_rows_function``) has fixed columns and never grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: dict[str, None] = {}
        self.key: tuple[str, ...] = ()
        self.fh: IO[bytes] | None = None
        self.grew = False
        self.rows = 0

    def add(self, cols: tuple[str, ...], data: bytes, n: int) -> None:
        if self.fh is None:
            self.fh = open(self.path, "wb")
            self.columns = dict.fromkeys(cols)
            self.key = cols
            self.fh.write(_csv_bytes([list(cols)]))
        if cols == self.key or (self.grew and self.key[: len(cols)] == cols):
            # Short rows (written before the header grew) are padded by finish().
            self.fh.write(data)
        else:
            self._place(cols, data)
        self.rows += n

    def _place(self, cols: tuple[str, ...], data: bytes) -> None:
        for k in cols:
            if k not in self.columns:
                self.columns[k] = None
                self.grew = True  # the final header will name them
        self.key = tuple(self.columns)
        where = {k: i for i, k in enumerate(self.key)}
        idx = [where[k] for k in cols]
        width = len(self.key)
        out = []
        for r in csv.reader(io.StringIO(data.decode("utf-8"), newline="")):
            row = [""] * width  # as csv.DictWriter(restval="") writes a missing key
            for j, v in zip(idx, r, strict=True):
                row[j] = v
            out.append(row)
        assert self.fh is not None
        self.fh.write(_csv_bytes(out))

    def finish(self) -> None:
        if self.fh is None:
            return
        self.fh.close()
        if not self.grew:
            return
        tmp = self.path.with_suffix(".csv.tmp")
        os.replace(self.path, tmp)
        with (
            open(tmp, newline="", encoding="utf-8") as src,
            open(self.path, "w", newline="", encoding="utf-8") as dst,
        ):
            rd = csv.reader(src)
            w = csv.writer(dst)
            next(rd)  # the first segment's header
            w.writerow(list(self.columns))
            n = len(self.columns)
            w.writerows(r + [""] * (n - len(r)) for r in rd)  # as DictWriter pads them
        tmp.unlink()


# The JSON value forms whose text is what ``str()`` of the decoded value writes in a CSV cell,
# given numbers in Python's repr form (the logger writes them with json.dumps): ints without
# leading zeros (no "-0"), floats, the three non-finite words, booleans, null and strings of
# printable ASCII without quotes, backslashes, commas or brackets (csv.writer writes those
# unquoted, as they are).
_V = (
    rb"(?:-?(?:0|[1-9][0-9]*+)\.[0-9]++(?:e[+-][0-9]++)?|0|-?[1-9][0-9]*+(?![.e])"
    rb"|-?[1-9](?:\.[0-9]++)?e[+-][0-9]++|NaN|-?Infinity|true|false|null"
    rb'|"[ !#-+\--Z^-z|~]*+")'
)
# What csv.writer writes for json's words (in this order: "-Infinity" before "Infinity").
_WORDS = tuple(
    (w, re.compile(rb"(?<=,)" + re.escape(w) + rb"(?=[,\n])"), r)
    for w, r in (
        (b"true", b"True"),
        (b"false", b"False"),
        (b"null", b""),
        (b"NaN", b"nan"),
        (b"-Infinity", b"-inf"),
        (b"Infinity", b"inf"),
    )
)
_TOP_RAW = re.compile(rb',"_raw":"[A-Za-z0-9+/=]*"\}\n')
_SIMPLE_KEY = re.compile(r"[A-Za-z0-9_ .\-]+")


class _JsonRows:
    """CSV rows of a json channel's messages, many at once. A regular expression compiled from
    the channel's first message checks that a block of ``time<TAB>{"k":v,"a":[v,v]...}`` lines
    has that exact shape (keys in order, list lengths, compact separators as the logger writes
    them, value forms whose text is the CSV cell's); then a few whole-block substitutions with
    constant replacements (keys, brackets, quotes out; json words to Python's) make the rows,
    all in C. The per-message path (json.loads, the compiled row, csv.writer) costs ~10x more.
    A block that does not match is refused (``rows`` returns None) and the caller writes it
    message by message."""

    def __init__(self, line: bytes, keys: list[bytes]) -> None:
        self.block = re.compile(b"(?:" + line + rb"\n)*")
        # '"k":' occurs nowhere else in a matched block (values have no quotes; a quote opens
        # each key), so each key goes with a plain replace.
        self.keys = list(dict.fromkeys(keys))

    @staticmethod
    def compile(sample: dict[str, Any]) -> _JsonRows | None:
        parts: list[bytes] = [rb"[0-9.\-]+\t"]
        key_text: list[bytes] = []
        n = [0]
        keys = list(sample)
        if "_raw" in sample and (keys[-1] != "_raw" or not isinstance(sample["_raw"], str)):
            return None  # the logger writes _raw last; other layouts take the per-message path

        def walk(v: Any, top: bool = False) -> bool:
            if isinstance(v, dict):
                if not v:
                    return False
                parts.append(rb"\{")
                for i, (k, x) in enumerate(v.items()):
                    if not isinstance(k, str) or not _SIMPLE_KEY.fullmatch(k):
                        return False
                    if i:
                        parts.append(b",")
                    kt = json.dumps(k).encode() + b":"
                    key_text.append(kt)
                    parts.append(re.escape(kt))
                    if top and k == "_raw":
                        parts.append(rb'"[A-Za-z0-9+/=]*"')
                    elif not walk(x):
                        return False
                parts.append(rb"\}")
                return True
            if isinstance(v, list):
                if not v:
                    return False
                parts.append(rb"\[")
                for i, x in enumerate(v):
                    if i:
                        parts.append(b",")
                    if not walk(x):
                        return False
                parts.append(rb"\]")
                return True
            if isinstance(v, str | int | float) or v is None:
                parts.append(_V)
                n[0] += 1
                return True
            return False

        if not walk(sample, top=True) or n[0] == 0:
            return None
        try:
            return _JsonRows(b"".join(parts), key_text)
        except (re.error, RecursionError, OverflowError):  # huge shapes: per-message path
            return None

    def rows(self, times: list[str], datas: list[bytes]) -> bytes | None:
        """The CSV text of these messages, or None if any is not of this shape."""
        block = b"".join(
            [t.encode() + b"\t" + d + b"\n" for t, d in zip(times, datas, strict=True)]
        )
        if self.block.fullmatch(block) is None:
            return None
        out = _TOP_RAW.sub(b"}\n", block)
        for kt in self.keys:
            out = out.replace(kt, b"")
        out = out.replace(b"\t", b",").translate(None, b"{}[]")
        for word, rx, repl in _WORDS:
            if word in out:
                out = rx.sub(repl, out)
        return out.translate(None, b'"').replace(b"\n", b"\r\n")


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


def _columns(d: dict[str, Any]) -> tuple[str, ...]:
    flat: dict[str, Any] = {"log_time_s": None}
    _flatten("", {k: v for k, v in d.items() if k != "_raw"}, flat)
    return tuple(flat)


def _message_class(schema_name: str, schema_data: bytes) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from google.protobuf.message import DecodeError

    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
    except (KeyError, TypeError, ValueError, DecodeError) as err:
        raise LogFormatError(f"protobuf schema {schema_name}: {err}") from None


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


# Worker processes (``jobs`` > 1): the log is inherited through fork, one builder per process.
_WORKER: dict[str, Any] = {}


def _worker_part(plan: BatchPlan) -> _Part:
    log = _WORKER["log"]
    builder = _WORKER.get("builder")
    if builder is None:
        builder = _WORKER["builder"] = _CsvBuilder(log)
        _WORKER["file"] = open(log.path, "rb")  # kept open for the worker's life
    return builder.batch(log.read_batch(plan, _WORKER["file"]))


def _parallel_parts(log: LogFile, plans: list[BatchPlan], jobs: int) -> Iterator[_Part]:
    """The parts of ``plans`` in order, made by ``jobs`` forked workers; at most 2 * jobs
    batches are in flight, so memory stays bounded whatever the log's size."""
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    _WORKER.clear()
    _WORKER["log"] = log
    try:
        with ctx.Pool(jobs) as pool:
            pending: deque[Any] = deque()
            it = iter(plans)
            for plan in itertools.islice(it, 2 * jobs):
                pending.append(pool.apply_async(_worker_part, (plan,)))
            while pending:
                part = pending.popleft().get()
                nxt = next(it, None)
                if nxt is not None:
                    pending.append(pool.apply_async(_worker_part, (nxt,)))
                yield part
    finally:
        _WORKER.clear()


def default_jobs() -> int:
    """Worker processes for ``write_csv``: the CPUs this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    return max(1, min(4, n))


def write_csv(
    log: LogFile,
    out_dir: str | Path,
    start_s: float | None = None,
    end_s: float | None = None,
    *,
    jobs: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """One CSV per channel: ``log_time_s`` (from the first message), then the flattened fields.

    Nested fields become ``a.b`` and ``arr[i]`` columns; the ``_raw`` MAVLink frame is left out
    (it is binary; re-stream it with ``--udp``). Protobuf channels are decoded with their
    embedded FileDescriptorSet; a type with one repeated list of messages
    (``foxglove.PosesInFrame``: ``/uav/trail``, ``/plan/path``) is written long, one row per
    element with its index (``docs/logs.md``). Streamed: one open file per channel, a chunk at
    a time. ``jobs`` > 1: chunks are turned into rows by that many forked processes (MCAP
    only), written here in order. Messages that cannot be decoded are counted in
    ``log.dropped`` (and a channel with none decoded gets no file and a note).
    ``progress(done, total)`` is called per batch.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, _TopicCsv] = {}
    seen: dict[str, str] = {}
    bad_schema: set[str] = set()
    notes: list[str] = []

    def take(part: _Part) -> None:
        for topic, enc in part.seen.items():
            seen.setdefault(topic, enc)
        log.dropped.update(part.dropped)
        bad_schema.update(part.bad_schema)
        for note in part.notes:
            if note not in notes:
                notes.append(note)
        for topic, segs in part.segments.items():
            if not segs:
                continue
            tc = files.get(topic)
            if tc is None:
                tc = files[topic] = _TopicCsv(out / f"{_safe_name(topic)}.csv")
            for cols, data, n in segs:
                tc.add(cols, data, n)

    builder = _CsvBuilder(log)
    if log.kind != "mcap":
        batch: list[LogMessage] = []
        for m in log.iter_messages(start_s=start_s, end_s=end_s):
            batch.append(m)
            if len(batch) >= 4096:
                take(builder.messages(batch))
                batch = []
        take(builder.messages(batch))
    else:
        plans = log.plan_batches(start_s=start_s, end_s=end_s)
        use = max(1, min(int(jobs), len(plans)))
        parts = (
            _parallel_parts(log, plans, use)
            if use > 1 and hasattr(os, "fork")
            else (builder.batch(log.read_batch(p)) for p in plans)
        )
        for i, part in enumerate(parts):
            take(part)
            if progress is not None:
                progress(i + 1, len(plans))
    log.notes.extend(n for n in notes if n not in log.notes)
    written = []
    for topic, enc in seen.items():
        tc = files.get(topic)
        if tc is None:
            if topic not in bad_schema:
                log.notes.append(f"{topic}: {enc} messages could not be decoded: no CSV")
            continue
        tc.finish()
        written.append(tc.path)
    return written


# --- re-streaming ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RestreamStats:
    """What a re-stream sent: frames, bytes, the log time span covered and the wall time."""

    frames: int
    bytes_sent: int
    log_span_s: float
    wall_s: float


def iter_mavlink_frames(
    log: LogFile, start_s: float | None = None, end_s: float | None = None
) -> Iterator[tuple[int, bytes]]:
    """(log_time_ns, raw frame) of every ``/mavlink/*`` message in the window, in log-time
    order, streamed (the ``/mavlink_tx`` channels of what the ground sent are not included)."""
    topics = [t for t in log.topics() if t.startswith("/mavlink/")] if log.kind == "mcap" else None
    for m in log.iter_messages(topics, start_s, end_s):
        raw = m.raw_mavlink()
        if raw is not None:
            yield m.log_time_ns, raw
        elif m.topic.startswith("/mavlink/"):
            log.dropped["/mavlink messages without a raw frame (not re-sent)"] += 1


def mavlink_frames(
    log: LogFile, start_s: float | None = None, end_s: float | None = None
) -> list[tuple[int, bytes]]:
    """:func:`iter_mavlink_frames` as a list (small logs and tests; ``restream`` streams)."""
    return list(iter_mavlink_frames(log, start_s, end_s))


def restream(
    log: LogFile,
    address: str,
    speed: float | None = 1.0,
    start_s: float | None = None,
    end_s: float | None = None,
    progress: Callable[[int, int | None, float], None] | None = None,
) -> RestreamStats:
    """Send the logged MAVLink frames to a UDP address, paced by log time / ``speed``.

    ``speed=None`` sends as fast as possible (``--speed max``). Frame i leaves at
    ``wall0 + (t_i - t_0) / speed``; a late frame leaves at once (no catch-up bursts beyond the
    backlog). Frames are read as they are sent, never all at once. ``progress(sent, total,
    log_t_s)`` is called about 10 times a second (``total`` is the log's MAVLink message count
    when the file says it, else None).
    """
    if speed is not None and not (speed > 0 and math.isfinite(speed)):
        raise AddressError(f"--speed must be a positive number or 'max', got {speed}")
    host, port = parse_destination(address)
    total = _mavlink_total(log) if start_s is None and end_s is None else None
    t_first = t_last = None
    sent = nbytes = 0
    last_report = 0.0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        wall0 = time.perf_counter()
        t_ns = 0
        for t_ns, raw in iter_mavlink_frames(log, start_s, end_s):
            if t_first is None:
                t_first = t_ns
                wall0 = time.perf_counter()
            if speed is not None:
                due = wall0 + (t_ns - t_first) * 1e-9 / speed
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            try:
                sock.sendto(raw, (host, port))
            except OSError as err:
                raise AddressError(f"cannot send to {host}:{port}: {err.strerror}") from None
            sent += 1
            nbytes += len(raw)
            t_last = t_ns
            if progress is not None:
                now = time.perf_counter()
                if now - last_report >= 0.1:
                    last_report = now
                    progress(sent, total, (t_ns - log.t0_ns) * 1e-9)
        wall = time.perf_counter() - wall0
    if t_first is None or t_last is None:
        raise LogFormatError(
            f"{log.path}: no MAVLink frames to re-stream (no /mavlink/* channel with _raw in the "
            "selected window)"
        )
    if progress is not None:
        progress(sent, sent, (t_last - log.t0_ns) * 1e-9)
    return RestreamStats(sent, nbytes, (t_last - t_first) * 1e-9, wall)


def _mavlink_total(log: LogFile) -> int | None:
    counts = log._topic_counts
    if counts is None:
        return None
    return sum(n for t, n in counts.items() if t.startswith("/mavlink/"))
