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
import json
import math
import os
import re
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from links.errors import AddressError, LogFormatError
from links.logread import LogFile, LogMessage, MessageBatch, open_log
from links.pbdict import dict_converter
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


class _TopicCsv:
    """One channel's CSV, written as rows come. The header is the first row's columns; if a
    later row brings new ones, the file is rewritten once at the end with the union (streamed,
    row by row), which is what a header over all rows means."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: dict[str, None] = {}
        self.fh: IO[str] | None = None
        self.writer: Any = None
        self.row_fn: Any = None  # compiled for the first message's shape
        self.grew = False
        self.rows = 0
        self.fast: _JsonRows | None = None  # bulk rows for json messages of the first's shape

    def write_message(self, t: str, d: dict[str, Any]) -> None:
        """One row from a decoded message: the compiled fast path, else the general one."""
        fn = self.row_fn
        if fn is not None:
            try:
                values = fn(d)
            except (_Shape, KeyError, IndexError, TypeError):
                values = None
            if values is not None:
                values.insert(0, t)
                self.writer.writerow(values)  # the first row's columns, in order
                self.rows += 1
                return
        flat: dict[str, Any] = {"log_time_s": t}
        _flatten("", {k: v for k, v in d.items() if k != "_raw"}, flat)
        first = self.writer is None
        self.write(flat)
        if first:
            self.row_fn = compile_row(d)

    def write(self, row: dict[str, Any]) -> None:
        if self.writer is None:
            self.columns = dict.fromkeys(row)
            self.fh = open(self.path, "w", newline="")
            self.writer = csv.writer(self.fh)
            self.writer.writerow(list(self.columns))
        elif row.keys() - self.columns.keys():
            for k in row:
                if k not in self.columns:
                    self.columns[k] = None
                    self.grew = True  # the final header will name them
        # As csv.DictWriter(restval="") would write it, over the columns known so far.
        self.writer.writerow([row.get(k, "") for k in self.columns])
        self.rows += 1

    def finish(self) -> None:
        if self.fh is None:
            return
        self.fh.close()
        if not self.grew:
            return
        tmp = self.path.with_suffix(".csv.tmp")
        os.replace(self.path, tmp)
        with open(tmp, newline="") as src, open(self.path, "w", newline="") as dst:
            rd = csv.reader(src)
            w = csv.writer(dst)
            next(rd)  # the first row's header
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


def _same_as_slow(tc: _TopicCsv, m: LogMessage, t: str, text: bytes) -> bool:
    """Whether the bulk row of a block's first message is what the per-message path writes
    (a guard against number forms other than Python's repr, checked once per block)."""
    d = m.decoded()
    fn = tc.row_fn
    if d is None or fn is None:
        return False
    try:
        values = fn(d)
    except (_Shape, KeyError, IndexError, TypeError):
        return False
    buf = io.StringIO()
    csv.writer(buf).writerow([t, *values])
    return text.startswith(buf.getvalue().encode())


def _write_batch(
    batch: MessageBatch,
    chans: dict[int, tuple[str, str, str]],
    files: dict[str, _TopicCsv],
    one: Callable[[LogMessage], None],
    pb_block: Callable[[str, list[LogMessage], _TopicCsv], bool],
    t0: int,
    log: LogFile,
) -> None:
    """One chunk's messages: json channels with a bulk row builder in one block per channel,
    everything else (and any block it refuses) message by message."""
    msgs = batch.messages(chans, log.dropped)
    by_topic: dict[str, list[LogMessage]] = {}
    for m in msgs:
        lst = by_topic.get(m.topic)
        if lst is None:
            lst = by_topic[m.topic] = []
        lst.append(m)
    for topic, ms in by_topic.items():
        tc = files.get(topic)
        fast = None if tc is None else tc.fast
        if fast is not None and tc is not None and tc.fh is not None and len(ms) > 1:
            times = [f"{(m.log_time_ns - t0) * 1e-9:.9f}" for m in ms]
            text = fast.rows(times, [m.data for m in ms])
            if text is not None and _same_as_slow(tc, ms[0], times[0], text):
                tc.fh.flush()
                tc.fh.buffer.write(text)  # type: ignore[attr-defined]
                tc.rows += len(ms)
                continue
        if fast is None and tc is not None and len(ms) > 1 and pb_block(topic, ms, tc):
            continue
        for m in ms:
            one(m)


def write_csv(
    log: LogFile, out_dir: str | Path, start_s: float | None = None, end_s: float | None = None
) -> list[Path]:
    """One CSV per channel: ``log_time_s`` (from the first message), then the flattened fields.

    Nested fields become ``a.b`` and ``arr[i]`` columns; the ``_raw`` MAVLink frame is left out
    (it is binary; re-stream it with ``--udp``). Protobuf channels are decoded with their
    embedded FileDescriptorSet. Streamed: one open file per channel, no message held. Messages
    that cannot be decoded are counted in ``log.dropped`` (and a channel with none decoded gets
    no file and a note).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pb = _protobuf_decoder()
    files: dict[str, _TopicCsv] = {}
    seen: dict[str, str] = {}
    t0 = log.t0_ns
    from google.protobuf.message import DecodeError

    bad_schema: set[str] = set()

    def one(m: LogMessage) -> None:
        topic = m.topic
        seen.setdefault(topic, m.encoding)
        d = m.decoded()
        if d is None and m.encoding == "protobuf" and topic in log.schemas:
            if topic in bad_schema:
                d = None
            else:
                try:
                    d = pb(m.schema_name, log.schemas[topic][1], m.data)
                except LogFormatError as err:
                    bad_schema.add(topic)
                    log.notes.append(f"{topic}: {err}: no CSV")
                except DecodeError:
                    d = None
        if d is None:
            log.dropped[f"{topic}: messages that could not be decoded for CSV"] += 1
            return
        tc = files.get(topic)
        if tc is None:
            tc = files[topic] = _TopicCsv(out / f"{_safe_name(topic)}.csv")
            if m.encoding == "json":
                tc.fast = _JsonRows.compile(d)
        tc.write_message(f"{(m.log_time_ns - t0) * 1e-9:.9f}", d)

    def pb_block(topic: str, ms: list[LogMessage], tc: _TopicCsv) -> bool:
        """A protobuf channel's messages of one chunk as rows of the first row's shape, written
        at once; False (nothing written) if any message needs the per-message path."""
        fn, writer = tc.row_fn, tc.writer
        if fn is None or writer is None or topic in bad_schema or topic not in log.schemas:
            return False
        schema = log.schemas[topic][1]
        rows = []
        try:
            for m in ms:
                if m.encoding != "protobuf":
                    return False
                values = fn(pb(m.schema_name, schema, m.data))
                values.insert(0, f"{(m.log_time_ns - t0) * 1e-9:.9f}")
                rows.append(values)
        except (DecodeError, LogFormatError, _Shape, KeyError, IndexError, TypeError):
            return False
        writer.writerows(rows)
        tc.rows += len(rows)
        return True

    if log.kind != "mcap":
        for m in log.iter_messages(start_s=start_s, end_s=end_s):
            one(m)
    else:
        chans = log._channels
        for batch in log.iter_batches(start_s=start_s, end_s=end_s):
            _write_batch(batch, chans, files, one, pb_block, t0, log)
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
