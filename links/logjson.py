"""The json channels of the MCAP logs: MAVLink messages as JSON, and ``uav.State``.

``/mavlink/<NAME>`` (and ``/mavlink_tx/<NAME>``) carry every MAVLink message decoded by pymavlink
as a ``json`` message whose ``jsonschema`` schema, named ``mavlink.<NAME>``, is generated here from
pymavlink's message definition (field names, C types, array lengths, units). The payload also
carries ``_src_system`` / ``_src_component`` and ``_raw``, the base64 of the complete raw frame.
NaN/inf floats (legal in MAVLink, illegal in JSON) are written as ``null``; ``_raw`` keeps the
exact bits. ``STATE_SCHEMA`` is the schema of ``/uav/state``, the numeric channel for
Foxglove's Plot panel. The conventions are those of ``docs/logs.md``; the writer is
``links.log.McapLogger``.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable
from typing import Any

__all__ = ["STATE_SCHEMA", "json_bytes", "json_float", "mavlink_json_schema", "mavlink_payload"]

# --------------------------------------------------------------------------------------------
# MAVLink -> JSON schema and payload
# --------------------------------------------------------------------------------------------

_INT_RANGES: dict[str, tuple[int, int]] = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}
_FLOAT_TYPES = frozenset({"float", "double"})


def _field_layout(msg_cls: Any) -> list[tuple[str, str, int]]:
    """(name, C type, array length) in wire-definition order.

    pymavlink aligns ``fieldtypes`` with ``fieldnames`` (definition order) but ``array_lengths``
    with ``ordered_fieldnames`` (wire order); joining by name keeps them straight.
    """
    types = dict(zip(msg_cls.fieldnames, msg_cls.fieldtypes, strict=True))
    lengths = dict(zip(msg_cls.ordered_fieldnames, msg_cls.array_lengths, strict=True))
    return [(name, types[name], int(lengths.get(name, 0))) for name in msg_cls.fieldnames]


def mavlink_json_schema(msg_cls: Any) -> dict[str, Any]:
    """JSON schema of ``/mavlink/<NAME>`` built from a pymavlink message class definition.

    Integers carry their C range, ``char[N]`` becomes a string of at most N characters, other
    arrays have exactly N items, and floats may be ``null`` (the JSON spelling of NaN/inf).
    """
    units = getattr(msg_cls, "fieldunits_by_name", {}) or {}
    enums = getattr(msg_cls, "fieldenums_by_name", {}) or {}
    props: dict[str, Any] = {}
    for name, ctype, length in _field_layout(msg_cls):
        if ctype in _FLOAT_TYPES:
            item: dict[str, Any] = {"type": ["number", "null"]}
        elif ctype == "char":
            item = {"type": "string"}
        else:
            lo, hi = _INT_RANGES[ctype]
            item = {"type": "integer", "minimum": lo, "maximum": hi}
        if ctype == "char":
            prop: dict[str, Any] = dict(item)
            if length:
                prop["maxLength"] = length
        elif length:
            prop = {"type": "array", "items": item, "minItems": length, "maxItems": length}
        else:
            prop = item
        desc = [f"{ctype}[{length}]" if length else ctype]
        if name in units:
            desc.append(f"unit {units[name]}")
        if name in enums:
            desc.append(f"enum {enums[name]}")
        prop["description"] = ", ".join(desc)
        props[name] = prop
    props["_src_system"] = {"type": "integer", "minimum": 0, "maximum": 255}
    props["_src_component"] = {"type": "integer", "minimum": 0, "maximum": 255}
    props["_raw"] = {
        "type": "string",
        "contentEncoding": "base64",
        "description": "the complete raw MAVLink frame as received",
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"mavlink.{msg_cls.msgname}",
        "description": f"MAVLink {msg_cls.msgname} (id {msg_cls.id}), decoded by pymavlink",
        "type": "object",
        "properties": props,
        "required": [*msg_cls.fieldnames, "_src_system", "_src_component", "_raw"],
        "additionalProperties": False,
    }


def json_float(v: float) -> float | None:
    return v if math.isfinite(v) else None


_JSON = json.JSONEncoder(separators=(",", ":")).encode


def json_bytes(payload: Any) -> bytes:
    """Compact UTF-8 JSON of a payload, as every json channel of the logs is written."""
    return _JSON(payload).encode()


def _fin(v: float) -> float | None:
    # NaN and +-inf are legal MAVLink floats but not JSON numbers.
    return v if v - v == 0.0 else None


def _fin_list(vs: Iterable[float]) -> list[float | None]:
    return [v if v - v == 0.0 else None for v in vs]


def _text(v: Any) -> Any:
    # pymavlink gives str for char[]; bytes only when the text is not valid UTF-8.
    return v.decode("latin-1") if isinstance(v, bytes | bytearray) else v


def _ints(v: Any) -> Any:
    return list(v) if isinstance(v, bytes | bytearray) else v


def _make_payload_fn(msg_cls: Any) -> Any:
    """A per-message-type function building the payload dict (generated once: one dict
    literal instead of a loop over fields, the logger's hot path)."""
    items = []
    for name, ctype, length in _field_layout(msg_cls):
        acc = f"m.{name}" if name.isidentifier() else f"getattr(m, {name!r})"
        if ctype in _FLOAT_TYPES:
            expr = f"_fin_list({acc})" if length else f"_fin({acc})"
        elif ctype == "char":
            expr = f"_text({acc})"
        elif length:
            expr = f"_ints({acc})"
        else:
            expr = acc
        items.append(f"{name!r}: {expr}")
    src = (
        "def payload(m, raw):\n"
        f"    return {{{', '.join(items)}{', ' if items else ''}"
        "'_src_system': m.get_srcSystem(), '_src_component': m.get_srcComponent(), "
        "'_raw': _b64(raw if raw is not None else bytes(m.get_msgbuf())).decode()}\n"
    )
    env: dict[str, Any] = {
        "_fin": _fin,
        "_fin_list": _fin_list,
        "_text": _text,
        "_ints": _ints,
        "_b64": base64.b64encode,
    }
    exec(compile(src, f"<mavlink payload {msg_cls.msgname}>", "exec"), env)
    return env["payload"]


_PAYLOAD_FNS: dict[type, Any] = {}


def mavlink_payload(msg: Any, raw: bytes | None = None) -> dict[str, Any]:
    """The JSON payload of a decoded pymavlink message (see module docstring)."""
    fn = _PAYLOAD_FNS.get(type(msg))
    if fn is None:
        fn = _PAYLOAD_FNS[type(msg)] = _make_payload_fn(type(msg))
    return fn(msg, raw)


# --------------------------------------------------------------------------------------------
# uav.State
# --------------------------------------------------------------------------------------------


def _vec(n: int, nullable: bool = False) -> dict[str, Any]:
    # A null component is a NaN: "not commanded" in a setpoint (PX4 semantics), unknown else.
    v: dict[str, Any] = {
        "type": "array",
        "items": {"type": ["number", "null"]},
        "minItems": n,
        "maxItems": n,
    }
    if nullable:
        return {"oneOf": [v, {"type": "null"}]}
    return v


_NUM_OR_NULL = {"type": ["number", "null"]}

#: JSON schema of ``/uav/state`` (schema name ``uav.State``), the channel for plots.
STATE_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "uav.State",
    "description": "Vehicle state in local NED (metres, seconds, SI), one sample per message",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "vehicle clock, s"},
        "position_ned_m": _vec(3),
        "velocity_ned_m_s": _vec(3),
        "attitude_q_wxyz": _vec(4),
        "mode": {"type": "string"},
        "armed": {"type": "boolean"},
        "thrust_newton": _NUM_OR_NULL,
        "battery_remaining_pct": _NUM_OR_NULL,
        "setpoint_position_ned_m": _vec(3, nullable=True),
        "tracking_error_m": _NUM_OR_NULL,
        "altitude_m": {"type": "number", "description": "-D, for plots"},
        "speed_m_s": {"type": "number"},
        "mission_seq": {"type": ["integer", "null"]},
    },
    "required": [
        "t_s",
        "position_ned_m",
        "velocity_ned_m_s",
        "attitude_q_wxyz",
        "mode",
        "armed",
        "thrust_newton",
        "battery_remaining_pct",
        "setpoint_position_ned_m",
        "tracking_error_m",
    ],
}
