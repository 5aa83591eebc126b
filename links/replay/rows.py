"""CSV rows of logged messages: the general flatten of a decoded dict, the row function compiled
from a channel's first message, the protobuf decoder from the embedded FileDescriptorSet, and
the bulk rows of a json channel's block (:class:`_JsonRows`). Conventions: ``docs/logs.md``."""

from __future__ import annotations

import base64
import csv
import io
import json
import re
from collections.abc import Callable
from typing import Any

import numpy as np

from links.errors import LogFormatError
from links.pbdict import dict_converter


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


def _csv_bytes(rows: list[list[Any]]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue().encode("utf-8")


# The JSON value forms whose text is what ``str()`` of the decoded value writes in a CSV cell,
# given numbers in Python's repr form (the logger writes them with json.dumps): ints without
# leading zeros (no "-0"), floats, the three non-finite words, booleans, null and strings of
# printable ASCII without quotes, backslashes, commas or brackets (csv.writer writes those
# unquoted, as they are).
_V_FORMS = {
    "float": rb"-?(?:0|[1-9][0-9]*+)\.[0-9]++(?:e[+-][0-9]++)?",
    "zero": rb"0",
    "int": rb"-?[1-9][0-9]*+(?![.e])",
    "exp": rb"-?[1-9](?:\.[0-9]++)?e[+-][0-9]++",
    "nan": rb"NaN",
    "inf": rb"-?Infinity",
    "true": rb"true",
    "false": rb"false",
    "null": rb"null",
    "str": rb'"[ !#-+\--Z^-z|~]*+"',
}
_V = b"(?:" + b"|".join(_V_FORMS.values()) + b")"
# The same forms, the sample value's kind tried first: the same language (alternatives are
# tried until one fits), fewer failed tries for values of the sample's kind.
_FIRST = {bool: ("true", "false"), int: ("int", "zero"), float: ("float",), str: ("str",)}


def _value_pattern(sample: Any) -> bytes:
    first = _FIRST.get(type(sample), ("null",))
    rest = [k for k in _V_FORMS if k not in first]
    return b"(?:" + b"|".join(_V_FORMS[k] for k in (*first, *rest)) + b")"


# What csv.writer writes for json's words, where a word is a whole cell: after a comma, before a
# comma or the line's end. (Strings are still quoted at that step and hold no comma, and
# ",Infinity" is not in ",-Infinity", so only values match.)
_WORDS = (
    (b"true", b"True"),
    (b"false", b"False"),
    (b"null", b""),
    (b"NaN", b"nan"),
    (b"-Infinity", b"-inf"),
    (b"Infinity", b"inf"),
)
_SIMPLE_KEY = re.compile(r"[A-Za-z0-9_ .\-]+")


class _JsonRows:
    """CSV rows of a json channel's messages, many at once. A regular expression compiled from
    the channel's first message matches a ``time<TAB>{"k":v,"a":[v,v]...}`` line of that exact
    shape (keys in order, list lengths, compact separators as the logger writes them, value
    forms whose text is the CSV cell's) and captures the time and each value. ``findall``
    over a block of lines (one line per message, none holding a line break; ``^...$``: a
    match is a whole line) gives every line's cells when it finds as many matches as there
    are lines; the cells joined by commas, json's words made Python's and the string
    values' quotes removed (whole-block replacements) are the rows, all in C. The
    per-message path (json.loads, the compiled row, csv.writer) costs ~10x more. A block
    with any line of another shape is refused (``rows`` returns None) and the caller writes
    it message by message."""

    def __init__(self, line: bytes) -> None:
        self.line = re.compile(b"^" + line + b"$", re.MULTILINE)
        if self.line.groups < 2:
            raise re.error("a time and at least one value")

    @staticmethod
    def compile(sample: dict[str, Any]) -> _JsonRows | None:
        parts: list[bytes] = [rb"([0-9.\-]+)\t"]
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
                if all(isinstance(x, str | int | float) or x is None for x in v):
                    # A list of values is one capture: its text is the cells and commas.
                    n[0] += len(v)
                    vs = b",".join(_value_pattern(x) for x in v)
                    parts.append(rb"\[(" + vs + rb")\]")
                    return True
                parts.append(rb"\[")
                for i, x in enumerate(v):
                    if i:
                        parts.append(b",")
                    if not walk(x):
                        return False
                parts.append(rb"\]")
                return True
            if isinstance(v, str | int | float) or v is None:
                parts.append(b"(" + _value_pattern(v) + b")")
                n[0] += 1
                return True
            return False

        if not walk(sample, top=True) or n[0] == 0:
            return None
        try:
            return _JsonRows(b"".join(parts))
        except (re.error, RecursionError, OverflowError):  # huge shapes: per-message path
            return None

    def rows(self, times: list[str], datas: list[bytes]) -> bytes | None:
        """The CSV text of these messages, or None if any is not of this shape."""
        return self.rows_b([t.encode() for t in times], datas)

    def rows_b(self, times: list[bytes], datas: list[bytes]) -> bytes | None:
        """:meth:`rows` with the time cells as bytes."""
        block = b"\n".join(map(b"\t".join, zip(times, datas, strict=True)))
        if block.count(b"\n") != len(datas) - 1:
            return None  # a line break inside a message (not json.dumps text): one line each
        cells = self.line.findall(block)
        if len(cells) != len(datas):
            return None
        out = b"\n".join(map(b",".join, cells)) + b"\n"
        for word, repl in _WORDS:
            if word in out:
                out = _replace_cells(out, word, repl)
        return out.translate(None, b'"').replace(b"\n", b"\r\n")


def _replace_cells(text: bytes, word: bytes, repl: bytes) -> bytes:
    """``text`` with every cell that is ``word`` (``,word`` then ``,`` or a line end) made
    ``repl``. A scan resumes after the comma that ends a match, so in a run of such cells it
    takes every other one: the second pass takes the rest (each of them is then between two
    cells already replaced). Plain ``bytes.replace``: ~10x cheaper than a regular expression
    with look-behind over the block."""
    mid, rep = b"," + word + b",", b"," + repl + b","
    text = text.replace(mid, rep).replace(mid, rep)
    return text.replace(b"," + word + b"\n", b"," + repl + b"\n")


#: Below this many nanoseconds, ``f"{ns * 1e-9:.9f}"`` (a float64 product) is the decimal of
#: ``ns`` itself. The product is within 2**-52 (relative) of ns / 1e9, i.e. within
#: 2e15 * 2.3e-16 * 1e-9 < 0.5e-9 of it: nearer to it than to any other 9-decimal value, so
#: correct rounding to 9 decimals gives it back (tested in test_replay_pbfixed.py).
_EXACT_NS = 2 * 10**15
_POW10 = 10 ** np.arange(8, dtype=np.int64)
# The ASCII digits of 0..9999, zero-padded to 4, one uint32 each (little-endian byte order):
# numpy's int64 division and row gathers are the slow part, a uint32 gather is not.
_DIGITS4 = np.array([list(f"{i:04d}".encode()) for i in range(10000)], dtype=np.uint8)
_DIGITS4 = _DIGITS4.view("<u4").ravel()


def time_cells(rel_ns: Any) -> Any:
    """The ``log_time_s`` cells ``f"{x:.9f}"`` of ``x = rel_ns * 1e-9`` (int64 nanoseconds
    after the first message; float64, as the per-message path computes it), as an array of
    bytes (numpy ``S``). Made from the integer digits for the usual 0 <= ns < 23 days, all
    at once; any other through the float."""
    ns = np.asarray(rel_ns, dtype=np.int64)
    n = len(ns)
    ok = (ns >= 0) & (ns < _EXACT_NS)
    sel = np.flatnonzero(ok) if not ok.all() else slice(None)
    q, r = np.divmod(ns[sel], 10**9)
    k = len(q)
    # Bytes 0-7: the seconds, zero-padded (q < 2e6), 8: ".", 9-16: the nanoseconds' last 8
    # digits, their first at 8 with the point before it: "SSSSSSSS" ".D" "DDDD" "DDDD".
    text = np.empty((k, 20), dtype=np.uint8)
    text[:, 0:4].view("<u4")[:, 0] = _DIGITS4[q // 10000]
    text[:, 4:8].view("<u4")[:, 0] = _DIGITS4[q % 10000]
    text[:, 8] = 46
    text[:, 9] = (r // 10**8).astype(np.uint8) + 48
    text[:, 10:14].view("<u4")[:, 0] = _DIGITS4[r // 10000 % 10000]
    text[:, 14:18].view("<u4")[:, 0] = _DIGITS4[r % 10000]
    width = np.searchsorted(_POW10, q, side="right").clip(1)  # digits of the seconds
    widths = np.unique(width).tolist()
    if len(widths) == 1 and ok.all():
        w = widths[0]
        return np.ascontiguousarray(text[:, 8 - w : 18]).view(f"S{w + 10}").ravel()
    out = np.empty(n, dtype="S32")
    at_all = np.flatnonzero(ok)
    for w in widths:
        at = np.flatnonzero(width == w)
        out[at_all[at]] = np.ascontiguousarray(text[at, 8 - w : 18]).view(f"S{w + 10}").ravel()
    if not ok.all():
        bad = np.flatnonzero(~ok)
        out[bad] = [f"{x:.9f}".encode() for x in (ns[bad] * 1e-9).tolist()]
    return out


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
