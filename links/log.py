"""MCAP telemetry logs that Foxglove opens without setup: the writer, ``McapLogger``.

One writer makes both the ground station's log (``uavmission fly``) and the vehicle's
ground-truth log (``uavmission sim --log``); the conventions are those of ``docs/logs.md`` (and
``shared/FORMATS.md`` section 4). The parts live next to it:

* ``links.logjson`` -- the json channels: ``/mavlink/<NAME>`` (every MAVLink message received,
  decoded by pymavlink, schema ``mavlink.<NAME>`` generated from pymavlink's definition, the raw
  frame kept as ``_raw``), ``/mavlink_tx/<NAME>`` (what the ground *sent*, so a replay of
  ``/mavlink`` re-emits only what the vehicle said) and ``/uav/state`` (schema ``uav.State``,
  the numeric channel for Foxglove's Plot panel);
* ``links.logscene`` -- the Foxglove channels, protobuf-encoded by the official ``foxglove-sdk``
  message classes with the SDK's embedded FileDescriptorSet as schema (names
  ``foxglove.<Type>``): ``/tf``, ``/uav/pose``, ``/uav/gps``, ``/plan/path`` and ``/uav/trail``,
  ``/world/scene``, ``/log``; and the NED/FRD -> ENU/FLU frames they are drawn in. What the
  scene and the paths show comes from the caller as ``links.scene`` primitives
  (``mission.review.scene`` draws the plan and the map): this module does not read plans or maps;
* ``links.loglive`` -- the live view (``live_port=``): foxglove-sdk's WebSocket server;
* ``links.logrecover`` -- recovery of a killed writer's file.

The plan is attached verbatim (``plan.json``, ``application/json``); a metadata record
``uavmission`` holds {"version", "role", "vehicle", "start_time_utc"}.

``log_time`` (= ``publish_time``) is the vehicle's clock in nanoseconds: ``time_boot_ms * 1e6``
for MAVLink messages that carry it, and for those that do not, the receive instant mapped onto the
vehicle clock through the offset seen on the last timed message (messages that arrive before any
timed one wait in a short queue until the offset is known).

Crash safety: the file is written by foxglove-sdk's MCAP writer (the Rust ``mcap`` crate; about
15x faster than the pure-Python writer) chunked (lz4), fully indexed, with chunk, data-section,
summary and attachment CRCs. A background thread closes the open chunk and flushes the file every
``flush_period_s`` (0.5 s by default) whenever something new was logged, so a SIGKILLed process
loses at most that much (and what is still queued, below). Such a file has no summary section;
``recover_log`` (``links.logrecover``) keeps every complete chunk and record and writes a
complete, indexed copy (``python -m links.log recover IN.mcap OUT.mcap``).

Off the caller's thread: every call into the writer (a message, a flush, an attachment) is made
by that one background thread, from a queue; the ``log_*`` methods only build the record and
queue it (the trail and the scene, a 200 KB message each, are even built there). A flush waits
for the disk, and foxglove-sdk's writer serialises every message behind it: in issue 12's
one-hour flight at 10x a flush of the vehicle's ground-truth log took 3.2 and 3.5 wall s, the
vehicle's io thread, logging a state sample, waited behind it, the physics waited for the io
thread, and the whole simulator stood still while ``fly`` streamed on. PX4's logger does the
same (a writer thread behind a buffer, "dropouts" when it is full): here at most
``QUEUE_MAX_BYTES`` wait; past that a record is dropped and counted (``dropped``), and the
count is written to ``/log`` at the close.
"""

from __future__ import annotations

import collections
import contextlib
import datetime as _dt
import json
import math
import queue
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from links.errors import LogFormatError
from links.logjson import (
    STATE_SCHEMA,
    json_bytes,
    json_float,
    mavlink_json_schema,
    mavlink_payload,
)
from links.loglive import LiveView
from links.logrecover import VERSION, RecoveryReport, main, recover_log
from links.logscene import (
    enu_from_ned,
    fg_messages,
    log_level,
    pose_messages,
    q_enu_flu_from_ned_frd,
    scene_messages,
    stamp,
    trail_message,
)
from links.scene import Scene

# The schema, frame and recovery names are re-exported: ``links.log`` stays the one entry point
# of the logs for code written before the split.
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

#: Poses ``/uav/trail`` shows: the latest, at ``trail_period_s`` apart.
TRAIL_POSES = 5000

_SEVERITY_TO_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}

#: Bytes of records that may wait for the writer thread (a disk that stalls for seconds); past
#: this a record is dropped and counted rather than blocking the caller.
QUEUE_MAX_BYTES = 256 * 1024 * 1024
#: Longest wait at the close for the writer thread to write what is queued [wall s].
CLOSE_WAIT_S = 20.0
#: The size a record built on the writer thread (trail, scene) is counted as [bytes].
_DEFERRED_BYTES = 256 * 1024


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
        # (channel, bytes or a callable building them, log time), or (None, request, 0): what
        # the writer thread does next, in the order the callers asked (under self._lock).
        self._queue: queue.SimpleQueue[tuple[Any, Any, int]] = queue.SimpleQueue()
        self._queued_bytes = 0
        #: Records dropped because QUEUE_MAX_BYTES were waiting for the disk.
        self.dropped = 0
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
        # /uav/trail shows the last TRAIL_POSES poses: only those are kept (a list of every
        # pose grew with the flight, 18 000 an hour at the default period).
        self._trail: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=TRAIL_POSES
        )
        self._trail_last_ns: int | None = None
        self._trail_published_ns: int | None = None
        self._trail_period_ns = int(trail_period_s * 1e9)
        self._scene: Scene | None = None
        self._scene_published_ns: int | None = None
        self._mission_seq: int | None = None

        meta = {
            "version": VERSION,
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
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-writer", daemon=True)
        self._flusher.start()
        self._server: LiveView | None = None
        if live_port is not None:
            try:
                self._server = LiveView(self._ctx, f"uavmission {role}", live_port)
            except LogFormatError:
                self.close()
                raise

    @property
    def live_url(self) -> str | None:
        """``ws://127.0.0.1:PORT`` of the live view (Foxglove: Open connection), or None."""
        return None if self._server is None else self._server.url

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

    def _write(self, cid: Any, topic: str, t_ns: int, data: Any) -> None:
        """Queue one message for the writer thread (lock held); ``data`` is its bytes or a
        callable that builds them there."""
        size = len(data) if isinstance(data, bytes) else _DEFERRED_BYTES
        if self._queued_bytes + size > QUEUE_MAX_BYTES:
            self.dropped += 1
            return
        self._queued_bytes += size
        self._queue.put((cid, data, t_ns))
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

    def _write_fg_later(self, topic: str, kind: Any, build: Any, t_ns: int) -> None:
        """Queue a foxglove message of class ``kind`` that ``build()`` makes on the writer
        thread (a trail or scene message is 200 KB: not built on a caller's thread)."""
        cid = self._channels.get(topic)
        if cid is None:
            schema = kind.get_schema()
            cid = self._channel_id(topic, schema.name, schema.encoding, schema.data, "protobuf")
        self._write(cid, topic, t_ns, lambda: build().encode())

    def _write_json(self, topic: str, schema: dict[str, Any], payload: Any, t_ns: int) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            data = json.dumps(schema).encode()
            cid = self._channel_id(topic, schema["title"], "jsonschema", data, "json")
        self._write(cid, topic, t_ns, json_bytes(payload))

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
        self._write(cid, topic, t_ns, json_bytes(payload))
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
        fg = fg_messages()
        msg = fg.Log(
            timestamp=stamp(fg, t_ns), level=log_level(level), message=str(text), name=name
        )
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
        fg = fg_messages()
        msg = fg.LocationFix(
            timestamp=stamp(fg, t_ns),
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
            "position_ned_m": [json_float(x) for x in p],
            "velocity_ned_m_s": [json_float(x) for x in v],
            "attitude_q_wxyz": [json_float(x) for x in q],
            "mode": str(mode),
            "armed": bool(armed),
            "thrust_newton": None if thrust_newton is None else json_float(float(thrust_newton)),
            "battery_remaining_pct": None
            if battery_remaining_pct is None
            else json_float(float(battery_remaining_pct)),
            "setpoint_position_ned_m": None
            if setpoint_position_ned_m is None
            else [json_float(float(x)) for x in setpoint_position_ned_m],
            "tracking_error_m": None
            if tracking_error_m is None
            else json_float(float(tracking_error_m)),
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
        tf, pose, enu = pose_messages(fg_messages(), p, q, t)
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
                self._trail.append(enu)
                self._trail_last_ns = t
            if self._trail_published_ns is None or t - self._trail_published_ns >= 1_000_000_000:
                self._publish_trail(t)
            if self._scene is not None and (
                self._scene_published_ns is None or t - self._scene_published_ns >= 10_000_000_000
            ):
                self._publish_scene(t)

    def _publish_trail(self, t_ns: int) -> None:
        poses = tuple(self._trail)  # the deque goes on changing; this copy is built later
        fg = fg_messages()
        self._write_fg_later(
            "/uav/trail", fg.PosesInFrame, lambda: trail_message(fg, poses, t_ns), t_ns
        )
        self._trail_published_ns = t_ns

    def _publish_scene(self, t_ns: int) -> None:
        """``/world/scene`` and the scene's paths (re-sent every 10 s so a seek in Foxglove
        finds them)."""
        scene = self._scene
        assert scene is not None
        self._scene_published_ns = t_ns
        for topic, msg in scene_messages(fg_messages(), scene, t_ns):
            self._write_fg(topic, msg, t_ns)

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
            writer, blob, t = self._writer, bytes(data), int(log_time_ns)

            def attach_now() -> None:
                writer.attach(
                    create_time=time.time_ns(), log_time=t, name=name, media_type=media_type,
                    data=blob,
                )  # fmt: skip
                self._dirty = True

            self._request(attach_now, wait=False)

    # ---- flushing and closing -----------------------------------------------------------
    def _flush_loop(self) -> None:
        """The writer thread: every call into the MCAP writer, in queue order; a flush every
        ``flush_period_s`` when something new was written."""
        period = self._flush_period_s
        next_flush = time.monotonic() + period
        while True:
            if time.monotonic() >= next_flush:
                # On time even while records keep coming (a busy queue never times out).
                self._stale_pending()
                if self._dirty:
                    self._dirty = False
                    self._writer.flush()
                next_flush = time.monotonic() + period
            try:
                cid, data, t_ns = self._queue.get(timeout=max(next_flush - time.monotonic(), 0))
            except queue.Empty:
                continue
            if cid is None:
                if data is None:
                    return  # closing: everything queued before is written
                data()  # a request (flush, attachment) in its place in the queue
                continue
            raw = data if isinstance(data, bytes) else data()
            with self._lock:
                self._queued_bytes -= len(data) if isinstance(data, bytes) else _DEFERRED_BYTES
            # foxglove-sdk writes publish_time = log_time, as the log conventions want.
            cid.log(raw, log_time=t_ns)
            self._dirty = True

    def _stale_pending(self) -> None:
        with self._lock:
            if (
                not self._closed
                and self._pending
                and self._pending_since_ns is not None
                and time.monotonic_ns() - self._pending_since_ns > 5_000_000_000
            ):
                # No timed message in 5 s: stamp the queue with the logger's own clock.
                self._clock_offset_ns = self._clock_offset_ns or -self._pending[0][0]
                self._drain_pending()

    def _request(self, fn: Any, wait: bool) -> None:
        """Run ``fn`` on the writer thread after everything queued so far (lock held)."""
        done = threading.Event()

        def run() -> None:
            try:
                fn()
            finally:
                done.set()

        self._queue.put((None, run, 0))
        if wait and self._flusher.is_alive():
            self._lock.release()
            try:
                done.wait()
            finally:
                self._lock.acquire()

    def flush(self, only_if_dirty: bool = False) -> None:
        """Write everything queued, close the open chunk and push it to the OS (survives a
        SIGKILL); returns once done (the caller waits for the disk: not for a real-time
        thread, which never needs to, the writer thread flushes by itself)."""
        self._stale_pending()

        def flush_now() -> None:
            if only_if_dirty and not self._dirty:
                return
            self._dirty = False
            self._writer.flush()

        with self._lock:
            if self._closed:
                return
            self._request(flush_now, wait=True)

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        with self._lock:
            return dict(self._counts)

    def close(self) -> None:
        """Write the final trail, everything queued, the summary section and indexes; close the
        file. Idempotent."""
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            if self._pending:
                if self._clock_offset_ns is None:
                    self._clock_offset_ns = -self._pending[0][0]
                self._drain_pending()
            if self._trail and self._trail_published_ns != self._last_log_time_ns:
                self._publish_trail(self._last_log_time_ns)
            if self.dropped:
                # Said once, at the end: while the disk stalled, a warning would have waited too.
                lost = self.dropped
                self.dropped = 0  # this warning itself must be written
                self._log_text_at(
                    self._last_log_time_ns,
                    f"log writer: {lost} records dropped (more than "
                    f"{QUEUE_MAX_BYTES >> 20} MB waited for the disk)",
                    3,
                    "uavmission",
                )
                self.dropped = lost
            self._closed = True  # no more records: the writer thread drains the queue and ends
            self._queue.put((None, None, 0))
        if self._flusher.is_alive() and threading.current_thread() is not self._flusher:
            self._flusher.join(timeout=CLOSE_WAIT_S)
            if self._flusher.is_alive():
                # The disk has not taken a record for CLOSE_WAIT_S: give up rather than hang the
                # process at its exit; the file, without its summary, is what recover_log reads.
                print(f"log writer: {self.path} not closed: the disk did not take its last "
                      f"records in {CLOSE_WAIT_S:.0f} s (recover it: python -m links.log "
                      "recover)", file=sys.stderr)  # fmt: skip
                return
        else:  # the writer thread never ran (or this is it): write the queue here
            while True:
                cid, data, t_ns = self._queue.get()
                if cid is None:
                    if data is None:
                        break
                    data()
                    continue
                cid.log(data if isinstance(data, bytes) else data(), log_time=t_ns)
        with self._lock:
            for ch in self._channels.values():
                ch.close()
            self._writer.close()
            if self._server is not None:
                self._server.stop()
                self._server = None


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        sys.exit(main(sys.argv[1:]))
