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
import math
from collections.abc import Callable
from typing import Any

from google.protobuf import descriptor as _d
from google.protobuf.internal import type_checkers

__all__ = ["dict_converter"]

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
