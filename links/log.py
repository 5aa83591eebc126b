"""MCAP telemetry logs that Foxglove opens without setup, and their crash-recovery path.

One module writes both the ground station's log (``uavmission fly``) and the vehicle's
ground-truth log (``uavmission sim --log``); the conventions are those of ``docs/logs.md`` (and
``shared/FORMATS.md`` section 4):

* ``/mavlink/<NAME>`` -- every MAVLink message received, decoded by pymavlink to a ``json``
  message with a ``jsonschema`` schema named ``mavlink.<NAME>`` that is generated from
  pymavlink's message definition (field names, C types, array lengths, units). The payload also
  carries ``_src_system`` / ``_src_component`` and ``_raw``: the base64 of the complete raw
  frame, so the stream can be re-sent byte for byte. NaN/inf floats (legal in MAVLink, illegal in
  JSON) are written as ``null``; ``_raw`` keeps the exact bits. Messages the ground *sent* go to
  ``/mavlink_tx/<NAME>`` with the same schema, so a replay of ``/mavlink`` re-emits only what the
  vehicle said.
* Foxglove channels, protobuf-encoded by the official ``foxglove-sdk`` message classes with the
  SDK's embedded FileDescriptorSet as schema (schema encoding ``protobuf``, names
  ``foxglove.<Type>``): ``/tf`` (FrameTransform ``map`` -> ``base_link``), ``/uav/pose``
  (PoseInFrame), ``/uav/gps`` (LocationFix), ``/plan/path`` and ``/uav/trail`` (PosesInFrame),
  ``/world/scene`` (SceneUpdate), ``/log`` (Log). What the scene and the paths show comes from
  the caller as ``links.scene`` primitives (``mission.review.scene`` draws the plan's waypoints
  and path and the map's bounds and obstacles): this module does not read plans or maps.
  Foxglove's 3D panel is ENU/FLU; the vehicle is NED/FRD, so positions map as
  (x, y, z)_ENU = (E, N, -D) and attitudes as q_ENU<-FLU = q_P * q_NED<-FRD * q_S, where
  P (NED -> ENU, a 180 deg turn about (1, 1, 0)/sqrt 2) and S = diag(1, -1, -1) (FLU -> FRD,
  180 deg about x) are both proper rotations.
* ``/uav/state`` -- json, schema ``uav.State``: the numeric channel for Foxglove's Plot panel.
* The plan is attached verbatim (``plan.json``, ``application/json``); a metadata record
  ``uavmission`` holds {"version", "role", "vehicle", "start_time_utc"}.

``log_time`` (= ``publish_time``) is the vehicle's clock in nanoseconds: ``time_boot_ms * 1e6``
for MAVLink messages that carry it, and for those that do not, the receive instant mapped onto the
vehicle clock through the offset seen on the last timed message (messages that arrive before any
timed one wait in a short queue until the offset is known).

Crash safety: the file is written by foxglove-sdk's MCAP writer (the Rust ``mcap`` crate; about
15x faster than the pure-Python writer) chunked (lz4), fully indexed, with chunk, data-section,
summary and attachment CRCs. A background thread closes the open chunk and flushes the file every
``flush_period_s`` (0.5 s by default) whenever something new was logged, so a SIGKILLed process
loses at most that much. Such a file has no summary section; ``recover_log`` reads it through
``links.logread`` (the official stream reader, CRCs checked), keeps every complete chunk and
record, and writes a complete, indexed copy (``python -m links.log recover IN.mcap OUT.mcap``).
"""

from __future__ import annotations

import base64
import contextlib
import datetime as _dt
import json
import math
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from importlib import metadata as _metadata
from pathlib import Path
from typing import Any, Literal

from mcap.writer import CompressionType, Writer

from links.errors import LogFormatError
from links.scene import Color, Scene

__all__ = [
    "STATE_SCHEMA",
    "McapLogger",
    "RecoveryReport",
    "enu_from_ned",
    "mavlink_json_schema",
    "mavlink_payload",
    "q_enu_flu_from_ned_frd",
    "recover_log",
]

Role = Literal["ground", "vehicle"]

try:
    _VERSION = _metadata.version("uavmission")
except _metadata.PackageNotFoundError:  # running from a bare checkout
    _VERSION = "0+unknown"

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


def _json_float(v: float) -> float | None:
    return v if math.isfinite(v) else None


_JSON = json.JSONEncoder(separators=(",", ":")).encode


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

# --------------------------------------------------------------------------------------------
# Frames: NED/FRD -> ENU/FLU
# --------------------------------------------------------------------------------------------

_H = math.sqrt(0.5)
_Q_P = (0.0, _H, _H, 0.0)  # wxyz: NED -> ENU, 180 deg about (1, 1, 0)/sqrt(2)
_Q_S = (0.0, 1.0, 0.0, 0.0)  # wxyz: FLU -> FRD, 180 deg about x


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def q_enu_flu_from_ned_frd(q_wxyz: Sequence[float]) -> tuple[float, float, float, float]:
    """Attitude of the FLU body in ENU from the attitude of the FRD body in NED (wxyz)."""
    return _qmul(_qmul(_Q_P, [float(x) for x in q_wxyz]), _Q_S)


def enu_from_ned(p_ned: Sequence[float]) -> tuple[float, float, float]:
    """(x, y, z)_ENU = (E, N, -D)."""
    return (float(p_ned[1]), float(p_ned[0]), -float(p_ned[2]))


# --------------------------------------------------------------------------------------------
# The logger
# --------------------------------------------------------------------------------------------


def _fg() -> Any:
    """foxglove.messages, imported on first use (it loads a compiled extension)."""
    import foxglove.messages as fg

    return fg


_LEVEL_NAMES = ("Unknown", "Debug", "Info", "Warning", "Error", "Fatal")


class _Levels:
    """foxglove LogLevel members by number (the pyo3 enum cannot be built from an int)."""

    def __getitem__(self, level: int) -> Any:
        return getattr(_fg().LogLevel, _LEVEL_NAMES[level if 0 <= level <= 5 else 0])


_LEVELS = _Levels()


def _stamp(fg: Any, t_ns: int) -> Any:
    return fg.Timestamp(sec=int(t_ns // 1_000_000_000), nsec=int(t_ns % 1_000_000_000))


class McapLogger:
    """Thread-safe MCAP writer for one flight (ground) or one simulator run (vehicle).

    Parameters
    ----------
    path : output file (parent directories are created; an existing file is replaced).
    role : ``"ground"`` or ``"vehicle"`` (metadata ``uavmission.role``).
    plan_json_bytes : the plan.json the flight follows, attached as ``plan.json`` verbatim (the
        logger does not read it).
    scene : what to draw (``links.scene``): ``/world/scene`` and paths such as ``/plan/path``,
        built by whoever knows the plan and map (``mission.review.scene``); see
        :meth:`set_scene`.
    vehicle : free text stored in the metadata (autopilot, address, ...).
    metadata : extra key/value strings for the ``uavmission`` metadata record.
    flush_period_s : the most a SIGKILL can lose; also the chunk length in time.
    trail_period_s : decimation of ``/uav/trail`` (a pose every this many seconds).
    live_port : also serve every channel live to the Foxglove app over a WebSocket on
        127.0.0.1 (foxglove-sdk's server; 0 = an ephemeral port, see :attr:`live_url`), with
        the vehicle's clock broadcast as the server time.
    """

    def __init__(
        self,
        path: str | Path,
        role: Role,
        plan_json_bytes: bytes | None = None,
        *,
        vehicle: str = "",
        metadata: dict[str, str] | None = None,
        flush_period_s: float = 0.5,
        trail_period_s: float = 0.2,
        chunk_size: int = 4 * 1024 * 1024,
        live_port: int | None = None,
        scene: Scene | None = None,
    ) -> None:
        if role not in ("ground", "vehicle"):
            raise ValueError(f"role must be 'ground' or 'vehicle', got {role!r}")
        self.path = Path(path)
        self.role: Role = role
        self.path.parent.mkdir(parents=True, exist_ok=True)
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._foxglove = foxglove
        # A private context: this file is the only sink of this logger's channels.
        self._ctx = foxglove.Context()
        try:
            self._writer = foxglove.open_mcap(
                self.path,
                context=self._ctx,
                allow_overwrite=True,
                writer_options=MCAPWriteOptions(
                    compression=MCAPCompression.Lz4,
                    chunk_size=chunk_size,
                    calculate_chunk_crcs=True,
                    calculate_data_section_crc=True,
                    calculate_summary_section_crc=True,
                    calculate_attachment_crcs=True,
                    compression_threads=0,
                ),
            )
        except OSError as err:
            raise LogFormatError(f"cannot write log {self.path}: {err}") from None
        self._lock = threading.RLock()
        self._channels: dict[str, Any] = {}
        self._mav_channels: dict[tuple[str, type], Any] = {}
        self._counts: dict[str, int] = {}
        self._closed = False
        self._dirty = False
        self._first_log_time_ns: int | None = None
        self._last_log_time_ns = 0
        # Vehicle clock estimate: vehicle_ns = monotonic_ns + offset (from time_boot_ms).
        self._clock_offset_ns: int | None = None
        self._pending: list[tuple[int, Any, bytes | None, str]] = []
        self._pending_since_ns: int | None = None
        self._trail: list[tuple[float, float, float]] = []
        self._trail_last_ns: int | None = None
        self._trail_published_ns: int | None = None
        self._trail_period_ns = int(trail_period_s * 1e9)
        self._scene: Scene | None = None
        self._scene_published_ns: int | None = None
        self._mission_seq: int | None = None

        meta = {
            "version": _VERSION,
            "role": role,
            "vehicle": vehicle,
            "start_time_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
        }
        meta.update(metadata or {})
        self._writer.write_metadata("uavmission", {k: str(v) for k, v in meta.items()})
        if plan_json_bytes is not None:
            # Attached as it is: the logger never reads it (the plan is mission's business).
            now = time.time_ns()
            self._writer.attach(
                create_time=now,
                log_time=0,
                name="plan.json",
                media_type="application/json",
                data=bytes(plan_json_bytes),
            )
        self._writer.flush()
        if scene is not None:
            self.set_scene(scene)
        self._flush_period_s = float(flush_period_s)
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._flusher.start()
        self._server = None
        if live_port is not None:
            try:
                self._server = foxglove.start_server(
                    name=f"uavmission {role}",
                    host="127.0.0.1",
                    port=int(live_port),
                    context=self._ctx,
                    capabilities=[foxglove.Capability.Time],
                )
            except RuntimeError as err:  # FoxgloveError ("Failed to bind port ...") is one
                self.close()
                raise LogFormatError(
                    f"cannot serve the live view on 127.0.0.1:{live_port}: {err}; "
                    "choose another port (0 = any free one)"
                ) from None

    @property
    def live_url(self) -> str | None:
        """``ws://127.0.0.1:PORT`` of the live view (Foxglove: Open connection), or None."""
        return None if self._server is None else f"ws://127.0.0.1:{self._server.port}"

    # ---- context manager ----------------------------------------------------------------
    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- registration -------------------------------------------------------------------
    def _channel_id(
        self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes, enc: str
    ) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            fx = self._foxglove
            schema = fx.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
            ch = fx.Channel(topic, message_encoding=enc, schema=schema, context=self._ctx)
            self._channels[topic] = ch
        return ch

    def _write(self, cid: Any, topic: str, t_ns: int, data: bytes) -> None:
        # foxglove-sdk writes publish_time = log_time, as the log conventions want.
        cid.log(data, log_time=t_ns)
        self._counts[topic] = self._counts.get(topic, 0) + 1
        self._dirty = True
        if self._first_log_time_ns is None:
            self._first_log_time_ns = t_ns
        if t_ns > self._last_log_time_ns:
            self._last_log_time_ns = t_ns

    def _write_fg(self, topic: str, msg: Any, t_ns: int) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            schema = type(msg).get_schema()
            cid = self._channel_id(topic, schema.name, schema.encoding, schema.data, "protobuf")
        self._write(cid, topic, t_ns, msg.encode())

    def _write_json(self, topic: str, schema: dict[str, Any], payload: Any, t_ns: int) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            data = json.dumps(schema).encode()
            cid = self._channel_id(topic, schema["title"], "jsonschema", data, "json")
        self._write(cid, topic, t_ns, _JSON(payload).encode())

    # ---- MAVLink ------------------------------------------------------------------------
    def log_mavlink(
        self,
        msg: Any,
        log_time_ns: int | None = None,
        *,
        raw: bytes | None = None,
        received_monotonic_ns: int | None = None,
        direction: Literal["rx", "tx"] = "rx",
    ) -> None:
        """Log one pymavlink message on ``/mavlink/<NAME>`` (``/mavlink_tx/<NAME>`` if sent).

        ``log_time_ns`` defaults to the vehicle clock (see module docstring); ``raw`` defaults to
        ``msg.get_msgbuf()`` (the received frame); ``received_monotonic_ns`` is the
        ``time.monotonic_ns()`` of reception (default: now).
        """
        if msg.get_type() == "BAD_DATA":
            return
        mono = time.monotonic_ns() if received_monotonic_ns is None else received_monotonic_ns
        with self._lock:
            if self._closed:
                return
            boot_ms = getattr(msg, "time_boot_ms", None)
            if log_time_ns is None and boot_ms is not None and direction == "rx":
                log_time_ns = int(boot_ms) * 1_000_000
                self._clock_offset_ns = log_time_ns - mono
                if self._pending:
                    self._drain_pending()
            if log_time_ns is None:
                if self._clock_offset_ns is None:
                    self._pending.append((mono, msg, raw, direction))
                    if self._pending_since_ns is None:
                        self._pending_since_ns = mono
                    return
                log_time_ns = max(0, mono + self._clock_offset_ns)
            self._log_mavlink_at(msg, int(log_time_ns), raw, direction)

    def _drain_pending(self, offset_ns: int | None = None) -> None:
        off = self._clock_offset_ns if offset_ns is None else offset_ns
        assert off is not None
        pending, self._pending, self._pending_since_ns = self._pending, [], None
        for mono, msg, raw, direction in pending:
            self._log_mavlink_at(msg, max(0, mono + off), raw, direction)

    def _log_mavlink_at(self, msg: Any, t_ns: int, raw: bytes | None, direction: str) -> None:
        cls = type(msg)
        key = (direction, cls)
        cid = self._mav_channels.get(key)
        name = msg.get_type()
        topic = f"/mavlink/{name}" if direction == "rx" else f"/mavlink_tx/{name}"
        if cid is None:
            schema = mavlink_json_schema(cls)
            cid = self._channel_id(
                topic, schema["title"], "jsonschema", json.dumps(schema).encode(), "json"
            )
            self._mav_channels[key] = cid
        payload = mavlink_payload(msg, raw)
        self._write(cid, topic, t_ns, _JSON(payload).encode())
        if direction != "rx":
            return
        if name == "STATUSTEXT":
            self._log_text_at(t_ns, msg.text, _SEVERITY_TO_LEVEL.get(msg.severity, 2), "vehicle")
        elif name == "GLOBAL_POSITION_INT" and self.role == "ground":
            self._log_gps_at(t_ns, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        elif name == "MISSION_CURRENT":
            self._mission_seq = int(msg.seq)

    # ---- text and events ----------------------------------------------------------------
    def log_text(
        self, log_time_ns: int | None, text: str, level: str = "info", name: str = "uavmission"
    ) -> None:
        """An event on ``/log`` (foxglove.Log); ``level`` is debug/info/warning/error/fatal."""
        lv = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}.get(level, 0)
        with self._lock:
            if self._closed:
                return
            t = self._now_vehicle_ns() if log_time_ns is None else int(log_time_ns)
            self._log_text_at(t, text, lv, name)

    def _log_text_at(self, t_ns: int, text: str, level: int, name: str) -> None:
        fg = _fg()
        msg = fg.Log(timestamp=_stamp(fg, t_ns), level=_LEVELS[level], message=str(text), name=name)
        self._write_fg("/log", msg, t_ns)

    def _now_vehicle_ns(self) -> int:
        if self._clock_offset_ns is None:
            return self._last_log_time_ns
        return max(0, time.monotonic_ns() + self._clock_offset_ns)

    def vehicle_time_ns(self) -> int:
        """The current vehicle-clock estimate in ns (the last log time if none is known)."""
        with self._lock:
            return self._now_vehicle_ns()

    # ---- GPS ----------------------------------------------------------------------------
    def log_gps(self, log_time_ns: int, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """A LocationFix on ``/uav/gps`` (altitude in metres, as the source gives it)."""
        with self._lock:
            if not self._closed:
                self._log_gps_at(int(log_time_ns), lat_deg, lon_deg, alt_m)

    def _log_gps_at(self, t_ns: int, lat: float, lon: float, alt: float) -> None:
        fg = _fg()
        msg = fg.LocationFix(
            timestamp=_stamp(fg, t_ns),
            frame_id="gps",
            latitude=float(lat),
            longitude=float(lon),
            altitude=float(alt),
            position_covariance=[0.0] * 9,
            position_covariance_type=fg.LocationFixPositionCovarianceType.Unknown,
        )
        self._write_fg("/uav/gps", msg, t_ns)

    # ---- state --------------------------------------------------------------------------
    def log_state(
        self,
        log_time_ns: int,
        *,
        position_ned_m: Sequence[float],
        velocity_ned_m_s: Sequence[float],
        attitude_q_wxyz: Sequence[float],
        mode: str,
        armed: bool,
        thrust_newton: float | None = None,
        battery_remaining_pct: float | None = None,
        setpoint_position_ned_m: Sequence[float] | None = None,
        tracking_error_m: float | None = None,
        geodetic: tuple[float, float, float] | None = None,
    ) -> None:
        """Log one state sample: ``/uav/state``, ``/tf``, ``/uav/pose``, and the trail.

        ``geodetic`` = (lat_deg, lon_deg, alt_amsl_m) also logs ``/uav/gps`` (the vehicle's
        ground-truth log uses it; the ground logs GPS from GLOBAL_POSITION_INT instead).
        """
        t = int(log_time_ns)
        p = [float(x) for x in position_ned_m]
        v = [float(x) for x in velocity_ned_m_s]
        q = [float(x) for x in attitude_q_wxyz]
        state = {
            "t_s": t * 1e-9,
            "position_ned_m": [_json_float(x) for x in p],
            "velocity_ned_m_s": [_json_float(x) for x in v],
            "attitude_q_wxyz": [_json_float(x) for x in q],
            "mode": str(mode),
            "armed": bool(armed),
            "thrust_newton": None if thrust_newton is None else _json_float(float(thrust_newton)),
            "battery_remaining_pct": None
            if battery_remaining_pct is None
            else _json_float(float(battery_remaining_pct)),
            "setpoint_position_ned_m": None
            if setpoint_position_ned_m is None
            else [_json_float(float(x)) for x in setpoint_position_ned_m],
            "tracking_error_m": None
            if tracking_error_m is None
            else _json_float(float(tracking_error_m)),
            "altitude_m": -p[2],
            "speed_m_s": math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2),
            "mission_seq": self._mission_seq,
        }
        if not all(math.isfinite(x) for x in (*p, *q)):
            # A pose Foxglove cannot draw; the numeric channel still records it (as nulls).
            with self._lock:
                if not self._closed:
                    self._write_json("/uav/state", STATE_SCHEMA, state, t)
            return
        fg = _fg()
        stamp = _stamp(fg, t)
        x, y, z = enu_from_ned(p)
        qw, qx, qy, qz = q_enu_flu_from_ned_frd(q)
        pos = fg.Vector3(x=x, y=y, z=z)
        rot = fg.Quaternion(x=qx, y=qy, z=qz, w=qw)
        tf = fg.FrameTransform(
            timestamp=stamp,
            parent_frame_id="map",
            child_frame_id="base_link",
            translation=pos,
            rotation=rot,
        )
        pose = fg.PoseInFrame(
            timestamp=stamp, frame_id="map", pose=fg.Pose(position=pos, orientation=rot)
        )
        with self._lock:
            if self._closed:
                return
            self._write_json("/uav/state", STATE_SCHEMA, state, t)
            if self._server is not None:
                self._server.broadcast_time(t)
            self._write_fg("/tf", tf, t)
            self._write_fg("/uav/pose", pose, t)
            if geodetic is not None:
                self._log_gps_at(t, *geodetic)
            if self._trail_last_ns is None or t - self._trail_last_ns >= self._trail_period_ns:
                self._trail.append((x, y, z))
                self._trail_last_ns = t
            if self._trail_published_ns is None or t - self._trail_published_ns >= 1_000_000_000:
                self._publish_trail(t)
            if self._scene is not None and (
                self._scene_published_ns is None or t - self._scene_published_ns >= 10_000_000_000
            ):
                self._publish_scene(t)

    def _publish_trail(self, t_ns: int) -> None:
        fg = _fg()
        ident = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        poses = [
            fg.Pose(position=fg.Vector3(x=a, y=b, z=c), orientation=ident)
            for a, b, c in self._trail[-5000:]
        ]
        msg = fg.PosesInFrame(timestamp=_stamp(fg, t_ns), frame_id="map", poses=poses)
        self._write_fg("/uav/trail", msg, t_ns)
        self._trail_published_ns = t_ns

    def _publish_scene(self, t_ns: int) -> None:
        """``/world/scene`` and the scene's paths (re-sent every 10 s so a seek in Foxglove
        finds them)."""
        scene = self._scene
        assert scene is not None
        self._scene_published_ns = t_ns
        fg = _fg()
        stamp = _stamp(fg, t_ns)
        ident = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        to_map = enu_from_ned if scene.frame == "ned" else (lambda p: p)
        for path in scene.paths:
            poses = [
                fg.Pose(position=fg.Vector3(**_xyz(to_map(p))), orientation=ident)
                for p in path.points
            ]
            self._write_fg(
                path.topic, fg.PosesInFrame(timestamp=stamp, frame_id="map", poses=poses), t_ns
            )
        if scene.entities:
            self._write_fg(
                "/world/scene", fg.SceneUpdate(entities=_scene_entities(fg, scene, stamp)), t_ns
            )

    def set_scene(self, scene: Scene | None) -> None:
        """Draw ``scene`` from the next state sample on (and every 10 s); None stops drawing.

        Its ``notes`` (what the builder could not draw) go to ``/log`` as warnings."""
        with self._lock:
            if self._closed:
                return
            self._scene = None if scene is None or scene.empty else scene
            self._scene_published_ns = None
            for note in () if scene is None else scene.notes:
                self._log_text_at(self._now_vehicle_ns(), f"scene: {note}", 3, "uavmission")

    # ---- attachments --------------------------------------------------------------------
    def attach(self, name: str, media_type: str, data: bytes, log_time_ns: int = 0) -> None:
        """Add an attachment (e.g. an exported ``.plan``)."""
        with self._lock:
            if self._closed:
                return
            self._writer.attach(
                create_time=time.time_ns(),
                log_time=int(log_time_ns),
                name=name,
                media_type=media_type,
                data=bytes(data),
            )
            self._dirty = True

    # ---- flushing and closing -----------------------------------------------------------
    def _flush_loop(self) -> None:
        while not self._stop.wait(self._flush_period_s):
            self.flush(only_if_dirty=True)

    def flush(self, only_if_dirty: bool = False) -> None:
        """Close the open chunk and push everything to the OS (survives a SIGKILL)."""
        with self._lock:
            if self._closed:
                return
            if (
                self._pending
                and self._pending_since_ns is not None
                and time.monotonic_ns() - self._pending_since_ns > 5_000_000_000
            ):
                # No timed message in 5 s: stamp the queue with the logger's own clock.
                self._clock_offset_ns = self._clock_offset_ns or -self._pending[0][0]
                self._drain_pending()
            if only_if_dirty and not self._dirty:
                return
            self._writer.flush()
            self._dirty = False

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        with self._lock:
            return dict(self._counts)

    def close(self) -> None:
        """Write the final trail, the summary section and indexes; close the file. Idempotent."""
        self._stop.set()
        if self._flusher.is_alive() and threading.current_thread() is not self._flusher:
            self._flusher.join(timeout=5)
        with self._lock:
            if self._closed:
                return
            if self._pending:
                if self._clock_offset_ns is None:
                    self._clock_offset_ns = -self._pending[0][0]
                self._drain_pending()
            if self._trail and self._trail_published_ns != self._last_log_time_ns:
                self._publish_trail(self._last_log_time_ns)
            for ch in self._channels.values():
                ch.close()
            self._writer.close()
            self._closed = True
            if self._server is not None:
                self._server.stop()
                self._server = None


def _xyz(p: Sequence[float]) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


_SEVERITY_TO_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}


def _fg_color(fg: Any, c: Color) -> Any:
    return fg.Color(r=float(c.r), g=float(c.g), b=float(c.b), a=float(c.a))


def _scene_entities(fg: Any, scene: Scene, stamp: Any) -> list[Any]:
    """foxglove SceneEntities of a :class:`links.scene.Scene` (frame ``map``, ENU)."""
    to_map = enu_from_ned if scene.frame == "ned" else (lambda p: (p[0], p[1], p[2]))
    ident = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def pose(p: Sequence[float]) -> Any:
        return fg.Pose(position=fg.Vector3(**_xyz(to_map(p))), orientation=ident)

    def extent(size: Sequence[float]) -> Any:
        # A size is a set of extents, not a point: swap axes, never negate them.
        x, y, z = size if scene.frame == "enu" else (size[1], size[0], size[2])
        return fg.Vector3(x=float(x), y=float(y), z=float(z))

    out = []
    for ent in scene.entities:
        out.append(
            fg.SceneEntity(
                timestamp=stamp,
                frame_id="map",
                id=ent.id,
                cubes=[
                    fg.CubePrimitive(
                        pose=pose(b.center), size=extent(b.size), color=_fg_color(fg, b.color)
                    )
                    for b in ent.boxes
                ],
                cylinders=[
                    fg.CylinderPrimitive(
                        pose=pose(c.center),
                        size=fg.Vector3(x=2 * c.radius, y=2 * c.radius, z=float(c.height)),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_fg_color(fg, c.color),
                    )
                    for c in ent.cylinders
                ],
                spheres=[
                    fg.SpherePrimitive(
                        pose=pose(sp.center),
                        size=fg.Vector3(x=sp.diameter, y=sp.diameter, z=sp.diameter),
                        color=_fg_color(fg, sp.color),
                    )
                    for sp in ent.spheres
                ],
                texts=[
                    fg.TextPrimitive(
                        pose=pose(t.position),
                        billboard=True,
                        font_size=float(t.font_size),
                        scale_invariant=True,
                        color=_fg_color(fg, t.color),
                        text=t.text,
                    )
                    for t in ent.labels
                ],
                lines=[
                    fg.LinePrimitive(
                        type=fg.LinePrimitiveLineType.LineList
                        if ln.kind == "list"
                        else fg.LinePrimitiveLineType.LineStrip,
                        pose=fg.Pose(position=fg.Vector3(x=0.0, y=0.0, z=0.0), orientation=ident),
                        thickness=float(ln.thickness),
                        points=[fg.Point3(**_xyz(to_map(q))) for q in ln.points],
                        color=_fg_color(fg, ln.color),
                    )
                    for ln in ent.lines
                ],
            )
        )
    return out


# --------------------------------------------------------------------------------------------
# Recovery of a log whose writer was killed
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RecoveryReport:
    """What ``recover_log`` kept.

    ``complete`` is True when the source already had its footer (nothing was lost);
    ``lost_bytes`` is the size of the unreadable tail (a chunk cut by the kill).
    """

    messages: int
    channels: int
    attachments: int
    metadata: int
    complete: bool
    lost_bytes: int
    last_log_time_ns: int
    dropped_messages: int = 0  # complete messages whose channel definition was lost


def recover_log(src: str | Path, dst: str | Path) -> RecoveryReport:
    """Rewrite a (possibly truncated) MCAP log into a complete, indexed one.

    The source is read by the one reading path (``links.logread``: the official stream reader
    with CRC checks for a file without footer); every record up to the first incomplete or
    corrupt one is kept (a chunk is kept or dropped whole, so no message is half-kept), in file
    order, and the copy is written with the official writer.
    Raises ``LogFormatError`` if the source is not an MCAP file at all.
    """
    from links.logread import MCAP_MAGIC, open_log

    src = Path(src)
    dst = Path(dst)
    if src.resolve() == dst.resolve():
        raise LogFormatError("recover_log needs a different output path than its input")
    with open(src, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogFormatError(f"{src} is not an MCAP file (bad magic)")
    log = open_log(src, allow_empty=True)
    size = src.stat().st_size
    n_msgs = 0
    last_t = 0
    with open(dst, "wb") as out:
        w = Writer(out, compression=CompressionType.LZ4, enable_data_crcs=True)
        w.start(library=f"uavmission {_VERSION} recover_log")
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        for sid, s in log._schema_records.items():
            schema_map[sid] = w.register_schema(s.name, s.encoding, s.data)
        for cid, c in log._channel_records.items():
            channel_map[cid] = w.register_channel(
                c.topic, c.message_encoding, schema_map.get(c.schema_id, 0), c.metadata
            )
        dropped = 0
        for cid, seq, t, pub, data in log.iter_file_order():
            if cid not in channel_map:
                dropped += 1  # a message whose channel record was lost with the tail
                continue
            w.add_message(channel_map[cid], log_time=t, publish_time=pub, data=data, sequence=seq)
            n_msgs += 1
            last_t = max(last_t, t)
        for name, data in log.attachments.items():
            media = log.attachment_types.get(name, "application/octet-stream")
            w.add_attachment(time.time_ns(), 0, name, media, data)
        for name, meta in log.metadata.items():
            w.add_metadata(name, meta)
        w.finish()
    return RecoveryReport(
        messages=n_msgs,
        channels=len(channel_map),
        attachments=len(log.attachments),
        metadata=len(log.metadata),
        complete=log.complete,
        lost_bytes=0 if log.complete else max(0, size - log.valid_bytes),
        last_log_time_ns=last_t,
        dropped_messages=dropped,
    )


def _main(argv: list[str]) -> int:
    if len(argv) != 3 or argv[0] != "recover":
        print("usage: python -m links.log recover IN.mcap OUT.mcap", file=sys.stderr)
        return 2
    try:
        rep = recover_log(argv[1], argv[2])
    except (OSError, LogFormatError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    state = "complete (nothing lost)" if rep.complete else f"truncated, {rep.lost_bytes} B lost"
    if rep.dropped_messages:
        state += f"; {rep.dropped_messages} messages dropped (their channel was not in the file)"
    print(
        f"{argv[2]}: {rep.messages} messages on {rep.channels} channels, "
        f"{rep.attachments} attachments, {rep.metadata} metadata; source {state}"
    )
    return 0


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        sys.exit(_main(sys.argv[1:]))
