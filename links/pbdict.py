"""Protobuf message -> dict, the same dict as ``json_format.MessageToDict`` gives with
``preserving_proto_field_name=True, always_print_fields_with_no_presence=True``, generated once
per message type from its descriptor (``replay --csv`` of the Foxglove channels, where the
generic ``MessageToDict`` walk costs tens of microseconds a message).

Only what the Foxglove schemas use is generated: scalars, enums, strings, bytes, nested and
repeated messages, ``google.protobuf.Timestamp`` and ``Duration``. A type with anything else
(maps, other well-known types, extensions) gets None, and the caller uses ``MessageToDict``.
``tests/mission/review`` checks the two give the same dicts on every Foxglove channel of a log.
"""

from __future__ import annotations

import base64
import csv
import io
import itertools
import math
from collections.abc import Callable, Iterator
from typing import Any

from google.protobuf import descriptor as _d
from google.protobuf.internal import type_checkers
from google.protobuf.timestamp_pb2 import Timestamp

__all__ = [
    "Shape",
    "dict_converter",
    "long_field",
    "long_rows_function",
    "long_text_function",
    "row_function",
]

_WKT_STRING = frozenset({"google.protobuf.Timestamp", "google.protobuf.Duration"})
_WKT_TEXT: dict[str, dict[tuple[int, int], str]] = {}  # full name -> (seconds, nanos) -> text
_INT64 = frozenset({_d.FieldDescriptor.CPPTYPE_INT64, _d.FieldDescriptor.CPPTYPE_UINT64})


def _double(v: float) -> Any:
    if v - v == 0.0:
        return v
    if math.isnan(v):
        return "NaN"
    return "-Infinity" if v < 0 else "Infinity"


def _float(v: float) -> Any:
    if v - v == 0.0:
        return type_checkers.ToShortestFloat(v)
    return _double(v)


def _b64(v: bytes) -> str:
    return base64.b64encode(v).decode("utf-8")


class _Unsupported(Exception):
    pass


def dict_converter(desc: Any) -> Callable[[Any], dict[str, Any]] | None:
    """A function message -> dict (as MessageToDict, see the module docstring), or None.

    ``desc`` is a message type's descriptor (``cls.DESCRIPTOR``; the upb runtime's own type)."""
    env: dict[str, Any] = {"_double": _double, "_float": _float, "_b64": _b64}
    src: list[str] = []
    done: dict[str, str] = {}
    try:
        name = _gen(desc, src, env, done)
    except _Unsupported:
        return None
    exec(compile("\n".join(src), f"<pbdict {desc.full_name}>", "exec"), env)
    fn: Callable[[Any], dict[str, Any]] = env[name]
    return fn


def _gen(desc: _d.Descriptor, src: list[str], env: dict[str, Any], done: dict[str, str]) -> str:
    if desc.full_name in done:
        return done[desc.full_name]
    fn = "c_" + desc.full_name.replace(".", "_")
    done[desc.full_name] = fn
    if desc.full_name in _WKT_STRING:
        # ToJsonString is the costliest step of a Foxglove message; the channels of one tick
        # share its stamp, so the text is kept for a while (exact: keyed by the two fields).
        cache = "k_" + fn
        env[cache] = _WKT_TEXT.setdefault(desc.full_name, {})
        src.append(
            f"def {fn}(m):\n"
            f"    k = (m.seconds, m.nanos)\n"
            f"    s = {cache}.get(k)\n"
            f"    if s is None:\n"
            f"        if len({cache}) >= 4096:\n"
            f"            {cache}.clear()\n"
            f"        s = {cache}[k] = m.ToJsonString()\n"
            f"    return s\n"
        )
        return fn
    if desc.full_name.startswith("google.protobuf.") or desc.GetOptions().map_entry:
        raise _Unsupported(desc.full_name)
    body = [f"def {fn}(m):", "    d = {}"]
    for f in desc.fields:
        if f.message_type is not None and f.message_type.GetOptions().map_entry:
            raise _Unsupported("map")
        conv = _value(f, src, env, done)
        key = repr(f.name)
        get = f"m.{f.name}" if f.name.isidentifier() else f"getattr(m, {f.name!r})"
        if f.is_repeated:
            body.append(f"    d[{key}] = [{conv.format('x')} for x in {get}]")
        elif f.has_presence:
            body.append(f"    if m.HasField({f.name!r}):")
            body.append(f"        d[{key}] = {conv.format(get)}")
        else:
            body.append(f"    d[{key}] = {conv.format(get)}")
    body.append("    return d\n")
    src.append("\n".join(body))
    return fn


def _value(f: _d.FieldDescriptor, src: list[str], env: dict[str, Any], done: dict[str, str]) -> str:
    """An expression template ({0} = the value) converting one field value."""
    ct = f.cpp_type
    if ct == _d.FieldDescriptor.CPPTYPE_MESSAGE:
        assert f.message_type is not None  # a message field has its type
        return _gen(f.message_type, src, env, done) + "({0})"
    if ct == _d.FieldDescriptor.CPPTYPE_ENUM:
        et = f.enum_type
        assert et is not None  # an enum field has its type
        if et.full_name == "google.protobuf.NullValue":
            return "None"
        var = "e_" + et.full_name.replace(".", "_")
        env[var] = {v.number: v.name for v in et.values}
        # An unknown number prints as the number (open enums); MessageToDict raises for closed
        # ones, and so does this (KeyError), sending the caller to MessageToDict.
        return f"{var}[{{0}}]" if et.is_closed else f"{var}.get({{0}}, {{0}})"
    if ct == _d.FieldDescriptor.CPPTYPE_STRING:
        return "_b64({0})" if f.type == _d.FieldDescriptor.TYPE_BYTES else "str({0})"
    if ct == _d.FieldDescriptor.CPPTYPE_BOOL:
        return "bool({0})"
    if ct in _INT64:
        return "str({0})"
    if ct == _d.FieldDescriptor.CPPTYPE_DOUBLE:
        return "_double({0})"
    if ct == _d.FieldDescriptor.CPPTYPE_FLOAT:
        return "_float({0})"
    return "{0}"


# --- CSV rows straight from the message (no dict) ----------------------------------------------


class Shape(Exception):
    """A message whose shape (set sub-messages, repeated lengths) differs from the sample's, or
    with a value the row function leaves to the dict path (a non-finite float)."""


def _leaf(f: _d.FieldDescriptor, env: dict[str, Any]) -> tuple[str, bool]:
    """(expression template, is a double) of a scalar field's CSV value: the value
    ``MessageToDict`` gives, as ``csv.writer`` writes it."""
    ct = f.cpp_type
    if ct == _d.FieldDescriptor.CPPTYPE_ENUM:
        et = f.enum_type
        assert et is not None  # an enum field has its type
        if et.full_name == "google.protobuf.NullValue":
            return "None", False
        var = "e_" + et.full_name.replace(".", "_")
        env[var] = {v.number: v.name for v in et.values}
        return (f"{var}[{{0}}]" if et.is_closed else f"{var}.get({{0}}, {{0}})"), False
    if ct == _d.FieldDescriptor.CPPTYPE_STRING:
        return ("_b64({0})" if f.type == _d.FieldDescriptor.TYPE_BYTES else "{0}"), False
    if ct == _d.FieldDescriptor.CPPTYPE_DOUBLE:
        return "{0}", True  # finite: the float itself (csv writes its repr, as of the dict's)
    if ct == _d.FieldDescriptor.CPPTYPE_FLOAT:
        return "_float({0})", False  # ToShortestFloat; non-finite gives MessageToDict's text
    # Integers (int64 is text in the dict: the same characters in a cell) and bools.
    return "{0}", False


class _RowGen:
    """The source of a row function: statements, value expressions, columns, double locals."""

    def __init__(self, env: dict[str, Any], counter: Iterator[int]) -> None:
        self.env = env
        self.count = counter
        self.lines: list[str] = []
        self.values: list[str] = []
        self.floats: list[str] = []
        self.columns: list[str] = []

    def var(self, kind: str = "v") -> str:
        return f"{kind}{next(self.count)}"

    def message(
        self, expr: str, desc: Any, prefix: str, sample: Any, ind: str, fields: Any = None
    ) -> None:
        """Columns of a (sub)message of ``sample``'s shape. ``sample`` None: the fixed layout,
        every singular sub-message expanded and its cells empty when it is unset."""
        if desc.full_name in _WKT_STRING and fields is None:
            if prefix == "":
                raise _Unsupported(desc.full_name)
            self._scalar(f"_wkt_{desc.full_name.replace('.', '_')}({expr})", prefix, False, ind)
            return
        if desc.full_name.startswith("google.protobuf.") or desc.GetOptions().map_entry:
            raise _Unsupported(desc.full_name)
        for f in desc.fields if fields is None else fields:
            name = f.name
            if not name.isidentifier():
                raise _Unsupported(name)
            col = f"{prefix}.{name}" if prefix else name
            get = f"{expr}.{name}"
            if f.message_type is not None and f.message_type.GetOptions().map_entry:
                raise _Unsupported("map")
            if f.is_repeated:
                if sample is None:
                    raise _Unsupported("a repeated field in the fixed layout")
                items = getattr(sample, name)
                v = self.var()
                self.lines.append(f"{ind}{v} = {get}")
                self.lines.append(f"{ind}if len({v}) != {len(items)}: raise Shape")
                for i in range(len(items)):
                    if f.message_type is not None:
                        self._sub(f"{v}[{i}]", f.message_type, f"{col}[{i}]", items[i], ind)
                    else:
                        self._value(f, f"{v}[{i}]", f"{col}[{i}]", ind)
            elif f.message_type is not None:
                if sample is None:
                    self._optional_sub(get, expr, f, col, ind)
                    continue
                present = sample.HasField(name)
                self.lines.append(
                    f"{ind}if {'not ' if present else ''}{expr}.HasField({name!r}): raise Shape"
                )
                if present:
                    self._sub(get, f.message_type, col, getattr(sample, name), ind)
            elif f.has_presence:
                if sample is None:
                    raise _Unsupported("an optional scalar in the fixed layout")
                present = sample.HasField(name)
                self.lines.append(
                    f"{ind}if {'not ' if present else ''}{expr}.HasField({name!r}): raise Shape"
                )
                if present:
                    self._value(f, get, col, ind)
            else:
                self._value(f, get, col, ind)

    def _sub(self, get: str, desc: Any, col: str, sample: Any, ind: str) -> None:
        v = self.var()
        self.lines.append(f"{ind}{v} = {get}")
        self.message(v, desc, col, sample, ind)

    def _optional_sub(self, get: str, expr: str, f: Any, col: str, ind: str) -> None:
        """Fixed layout: the sub-message's cells, empty (None: csv writes '') when unset;
        non-finite doubles written as ``MessageToDict`` writes them."""
        inner = _RowGen(self.env, self.count)
        v = inner.var()
        inner.message(v, f.message_type, col, None, ind + "    ")
        names = [self.var("c") for _ in inner.values]
        self.lines.append(f"{ind}if {expr}.HasField({f.name!r}):")
        self.lines.append(f"{ind}    {v} = {get}")
        self.lines.extend(inner.lines)
        self.lines.extend(_nonfinite_to_text(inner.floats, ind + "    "))
        for nm, val in zip(names, inner.values, strict=True):
            self.lines.append(f"{ind}    {nm} = {val}")
        self.lines.append(f"{ind}else:")
        self.lines.append(f"{ind}    {' = '.join(names) or '_'} = None")
        self.values.extend(names)
        self.columns.extend(inner.columns)

    def _value(self, f: Any, get: str, col: str, ind: str) -> None:
        tmpl, is_float = _leaf(f, self.env)
        self._scalar(tmpl.format(get), col, is_float, ind)

    def _scalar(self, value: str, col: str, is_float: bool, ind: str) -> None:
        if is_float:
            x = self.var("x")
            self.lines.append(f"{ind}{x} = {value}")
            self.floats.append(x)
            value = x
        self.values.append(value)
        self.columns.append(col)


def _any_nonfinite(floats: list[str]) -> str:
    # x - x is 0.0 for a finite float and NaN otherwise: one sum tests them all.
    return " + ".join(f"({x} - {x})" for x in floats) + " != 0.0"


def _nonfinite_to_text(floats: list[str], ind: str) -> list[str]:
    if not floats:
        return []
    return [f"{ind}if {_any_nonfinite(floats)}:", *(f"{ind}    {x} = _double({x})" for x in floats)]


def _env() -> dict[str, Any]:
    env: dict[str, Any] = {"Shape": Shape, "_float": _float, "_double": _double, "_b64": _b64}
    for name in _WKT_STRING:
        cache = _WKT_TEXT.setdefault(name, {})

        def text(m: Any, cache: dict[tuple[int, int], str] = cache) -> str:
            # The channels of one tick share a stamp: its text is kept (exact: keyed by both
            # fields), ToJsonString being the costliest step of a row.
            k = (m.seconds, m.nanos)
            s = cache.get(k)
            if s is None:
                if len(cache) >= 4096:
                    cache.clear()
                s = cache[k] = (
                    timestamp_text(k[0], k[1])
                    if m.DESCRIPTOR.full_name == "google.protobuf.Timestamp"
                    else m.ToJsonString()
                )
            return s

        env["_wkt_" + name.replace(".", "_")] = text
    return env


_DATE_TEXT: dict[int, str] = {}  # seconds -> "YYYY-MM-DDTHH:MM:SS"
_FRACTION_TEXT: dict[int, str] = {}  # nanos -> "", ".123", ".123456" or ".123456789"
_EPOCH_TEXT = len("1970-01-01T00:00:00")


def timestamp_text(seconds: int, nanos: int) -> str:
    """``Timestamp(seconds=seconds, nanos=nanos).ToJsonString()``, from two kept parts that
    protobuf's own ``ToJsonString`` writes: the date and time of ``seconds`` (of
    ``Timestamp(seconds)``) and the fraction of ``nanos`` (of ``Timestamp(nanos=nanos)``).
    Its text is the one, then the other, then ``Z``; a 50 Hz log repeats 50 fractions, so
    both parts are nearly always kept and a new stamp costs two lookups, not a datetime.
    ``tests/mission/review`` checks it against ``ToJsonString`` (hypothesis, whole range and
    out of it: the same ValueError)."""
    date = _DATE_TEXT.get(seconds)
    if date is None:
        if len(_DATE_TEXT) >= 65536:
            _DATE_TEXT.clear()
        date = _DATE_TEXT[seconds] = Timestamp(seconds=seconds).ToJsonString()[:-1]
    frac = _FRACTION_TEXT.get(nanos)
    if frac is None:
        if len(_FRACTION_TEXT) >= 65536:
            _FRACTION_TEXT.clear()
        frac = _FRACTION_TEXT[nanos] = Timestamp(nanos=nanos).ToJsonString()[_EPOCH_TEXT:-1]
    return f"{date}{frac}Z"


def row_function(desc: Any, sample: Any) -> tuple[list[str], Callable[[Any], list[Any]]] | None:
    """(columns, fn): ``fn(message)`` is the CSV row (without the time) of a message of
    ``sample``'s shape, equal to the flattened ``MessageToDict`` (module docstring) as
    ``csv.writer`` writes it, read straight from the message's fields (no dict). ``fn`` raises
    :class:`Shape` for another shape or a non-finite double (the dict path writes those) and
    ``KeyError`` for a closed enum's unknown number. None for a type it does not generate."""
    env = _env()
    gen = _RowGen(env, itertools.count())
    try:
        gen.message("m", desc, "", sample, "    ")
    except _Unsupported:
        return None
    check = [f"    if {_any_nonfinite(gen.floats)}: raise Shape"] if gen.floats else []
    src = ["def row(m):", *gen.lines, *check, f"    return [{', '.join(gen.values)}]"]
    exec(compile("\n".join(src), f"<pb row {desc.full_name}>", "exec"), env)
    return gen.columns, env["row"]


def long_field(desc: Any) -> Any:
    """The repeated field a message type is written *long* by (one CSV row per element), or
    None: the type's only repeated field, of messages, where the element type and the other
    fields hold only scalars without presence and singular messages of the same kind
    (``foxglove.PosesInFrame.poses``)."""
    reps = [f for f in desc.fields if f.is_repeated]
    if len(reps) != 1 or reps[0].message_type is None:
        return None
    rep = reps[0]

    def fixed(fields: Any) -> bool:
        for g in fields:
            if g.is_repeated or not g.name.isidentifier():
                return False
            m = g.message_type
            if m is None:
                if g.has_presence:
                    return False
            elif m.full_name in _WKT_STRING:
                continue
            elif m.full_name.startswith("google.protobuf.") or m.GetOptions().map_entry:
                return False
            elif not fixed(m.fields):
                return False
        return True

    elem = rep.message_type
    if "index" in elem.fields_by_name or elem.full_name in _WKT_STRING:
        return None
    if not fixed(elem.fields) or not fixed([g for g in desc.fields if g is not rep]):
        return None
    return rep


def _long_parts(desc: Any, env: dict[str, Any], elem_indent: str) -> tuple[Any, ...] | None:
    """The shared front of the long layout's two generators: (F, head, tail, elem, empty), the
    row code of the fields before F, after F and of one element (at ``elem_indent``), and the
    empty index-and-element cells; None when the type has no long field or is unsupported."""
    rep = long_field(desc)
    if rep is None:
        return None
    count = itertools.count()
    head, tail, elem = _RowGen(env, count), _RowGen(env, count), _RowGen(env, count)
    try:
        i = [f.name for f in desc.fields].index(rep.name)
        head.message("m", desc, "", None, "    ", fields=list(desc.fields)[:i])
        tail.message("m", desc, "", None, "    ", fields=list(desc.fields)[i + 1 :])
        elem.message("p", rep.message_type, rep.name, None, elem_indent)
    except _Unsupported:
        return None
    empty = ", ".join(["''"] * (len(elem.values) + 1))
    return rep, head, tail, elem, empty


def long_rows_function(
    desc: Any,
) -> tuple[list[str], Callable[[Any, str], list[list[Any]]]] | None:
    """(columns, fn) of the long layout of a type with a :func:`long_field` F: ``fn(message,
    time)`` gives one row per element of F, ``[time, *fields before F, index, *the element's
    fields, *fields after F]``, and one row with the index and element cells empty for a
    message with no element. The columns come from the type alone (every singular sub-message
    expanded, cells empty when it is unset), so they are the same for every message: the file
    never needs a wider header, whatever the list's length."""
    env = _env()
    parts = _long_parts(desc, env, "        ")
    if parts is None:
        return None
    rep, head, tail, elem, empty = parts
    src = [
        "def rows(m, t):",
        *head.lines,
        *tail.lines,
        *(f"    {x} = _double({x})" for x in head.floats + tail.floats),
        "    out = []",
        "    add = out.append",
        f"    for i, p in enumerate(m.{rep.name}):",
        *elem.lines,
        *_nonfinite_to_text(elem.floats, "        "),
        f"        add([{', '.join(['t', *head.values, 'i', *elem.values, *tail.values])}])",
        "    if not out:",
        f"        add([{', '.join(['t', *head.values, empty, *tail.values])}])",
        "    return out",
    ]
    exec(compile("\n".join(src), f"<pb long rows {desc.full_name}>", "exec"), env)
    return [*head.columns, f"{rep.name}.index", *elem.columns, *tail.columns], env["rows"]


#: Distinct elements whose CSV text a long-text function keeps (then it starts afresh).
_ELEMENT_TEXTS = 65536


def _cells(values: list[Any]) -> str:
    """The CSV text of ``values`` as cells in the middle of a row: ``csv.writer``'s row
    without its line end, written after a dummy first cell so that a lone empty value is
    written empty (a row of one empty cell alone is written ``""``)."""
    buf = io.StringIO()
    csv.writer(buf).writerow(["x", *values])
    return buf.getvalue()[1:-2]  # ",cell,cell" (the dummy cell and "\r\n" off)


def long_text_function(desc: Any) -> tuple[list[str], Callable[[Any, str], tuple[str, int]]] | None:
    """(columns, fn) of :func:`long_rows_function`'s layout, where ``fn(message, time)`` gives
    the CSV text of the rows (as ``csv.writer`` writes them) and their number. The cells of an
    element are written once per distinct element and kept, keyed by the element's own
    serialized bytes (``SerializePartialToString``: equal bytes are equal field values, bit
    for bit, -0.0 and NaN payloads included): the logger re-sends the whole trail each
    second, so each pose appears in thousands of messages. ``tests/mission/review`` checks
    the text against the csv of the oracle rows."""
    env = _env()
    env["_cells"] = _cells
    env["_texts"] = {}
    env["_LIMIT"] = _ELEMENT_TEXTS
    parts = _long_parts(desc, env, "            ")
    if parts is None:
        return None
    rep, head, tail, elem, empty = parts
    src = [
        "def text(m, t):",
        *head.lines,
        *tail.lines,
        *(f"    {x} = _double({x})" for x in head.floats + tail.floats),
        f"    pre = t + _cells([{', '.join(head.values)}])",
        f"    post = _cells([{', '.join(tail.values)}]) + '\\r\\n'",
        "    texts = _texts",
        "    out = []",
        "    add = out.append",
        f"    for i, p in enumerate(m.{rep.name}):",
        "        k = p.SerializePartialToString()",
        "        s = texts.get(k)",
        "        if s is None:",
        *elem.lines,
        *_nonfinite_to_text(elem.floats, "            "),
        f"            s = _cells([{', '.join(elem.values)}])",
        "            if len(texts) >= _LIMIT:",
        "                texts.clear()",
        "            texts[k] = s",
        "        add(f'{pre},{i}{s}{post}')",
        "    if not out:",
        f"        return pre + _cells([{empty}]) + post, 1",
        "    return ''.join(out), len(out)",
    ]
    exec(compile("\n".join(src), f"<pb long text {desc.full_name}>", "exec"), env)
    return [*head.columns, f"{rep.name}.index", *elem.columns, *tail.columns], env["text"]
