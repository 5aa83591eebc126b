"""Read flight logs (MCAP or MAVLink `.tlog`) and replay them: summary, CSV, plots, re-streaming.

Reading an MCAP (``notes/mcap.md`` conventions) uses the official ``mcap`` package with CRC
checks on:

* **Intact file** (footer + summary): ``mcap.reader.make_reader(f, validate_crcs=True)`` -- the
  seeking reader walks the chunk index, checks every chunk's CRC and yields messages in
  ``log_time`` order; attachments and metadata come through their indexes.
* **Truncated file** (a logger killed with SIGKILL: no summary, no footer, maybe half a chunk at
  the end): the recovery path is ``mcap.stream_reader.StreamReader(f, validate_crcs=True)``,
  the official linear reader. It reads records from the start, decompresses each complete chunk
  and checks its CRC; at the cut it raises ``EndOfFile`` (or a CRC error on a torn record),
  where reading stops. Everything before is kept -- schemas, channels, messages, the
  ``plan.json`` attachment and the metadata written at the start -- and messages are sorted by
  ``log_time`` (stable). ``ReplayLog.recovered`` and ``notes`` say what was dropped.

A tlog (``links.tlog``) becomes channels ``/mavlink/<NAME>`` with ``log_time`` = its Unix µs
timestamp, the same shape as an MCAP's MAVLink channels, so every function below takes both.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
import socket
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from numpy.typing import NDArray

from links import dense
from links.errors import AddressError, LogFormatError
from links.messages import FlightMode
from links.tlog import read_tlog
from links.url import parse_destination

__all__ = [
    "LogMessage",
    "ReplayLog",
    "RestreamStats",
    "Summary",
    "align_to_plan",
    "open_log",
    "planned_path_from_plan_json",
    "planned_trajectory_from_plan_json",
    "restream",
    "summarize",
    "write_csv",
    "write_plots",
]

FloatArray = NDArray[np.float64]
MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True, slots=True)
class LogMessage:
    """One logged message: log time (ns), topic, schema name, encoding and its bytes.

    ``payload`` is set for tlog messages (pymavlink's fields + ``_raw``); MCAP json messages are
    decoded on demand by :meth:`decoded`.
    """

    log_time_ns: int
    topic: str
    schema_name: str
    encoding: str
    data: bytes
    payload: dict[str, Any] | None = None

    def decoded(self) -> dict[str, Any] | None:
        """The message as a dict (json channels and tlog), or None for binary encodings."""
        if self.payload is not None:
            return self.payload
        if self.encoding == "json":
            try:
                obj = json.loads(self.data)
            except ValueError:
                return None
            return obj if isinstance(obj, dict) else {"value": obj}
        return None

    def raw_mavlink(self) -> bytes | None:
        """The raw MAVLink frame of a ``/mavlink/*`` message, or None."""
        if not self.topic.startswith("/mavlink/"):
            return None
        d = self.decoded()
        raw = None if d is None else d.get("_raw")
        if isinstance(raw, bytes):
            return raw
        if isinstance(raw, str):
            try:
                return base64.b64decode(raw, validate=True)
            except ValueError:
                return None
        return None


@dataclass(slots=True)
class ReplayLog:
    """A log in memory, messages in ``log_time`` order."""

    path: Path
    kind: Literal["mcap", "tlog"]
    messages: list[LogMessage]
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, tuple[str, bytes]] = field(default_factory=dict)  # topic -> (enc, data)
    recovered: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def t0_ns(self) -> int:
        return self.messages[0].log_time_ns

    @property
    def duration_s(self) -> float:
        return (self.messages[-1].log_time_ns - self.messages[0].log_time_ns) * 1e-9

    def window(self, start_s: float | None, end_s: float | None) -> list[LogMessage]:
        """Messages with start_s <= t - t0 <= end_s (seconds from the first message)."""
        lo = -math.inf if start_s is None else start_s
        hi = math.inf if end_s is None else end_s
        t0 = self.t0_ns
        return [m for m in self.messages if lo <= (m.log_time_ns - t0) * 1e-9 <= hi]

    def topics(self) -> list[str]:
        seen: dict[str, None] = {}
        for m in self.messages:
            seen.setdefault(m.topic, None)
        return list(seen)


# --- reading -----------------------------------------------------------------------------------


def open_log(path: str | Path) -> ReplayLog:
    """Open an MCAP or tlog file; ``LogFormatError`` (one line, exit 2) when it is not usable."""
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: no such file")
    if p.is_dir():
        raise LogFormatError(f"{p}: is a directory, expected an .mcap or .tlog file")
    size = p.stat().st_size
    if size == 0:
        raise LogFormatError(f"{p}: empty file")
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head == MCAP_MAGIC:
        log = _open_mcap(p)
    elif p.suffix.lower() == ".tlog":
        log = _open_tlog(p)
    else:
        raise LogFormatError(
            f"{p}: not an MCAP file (bad magic) and not named .tlog; expected a log written by "
            "`uavmission fly --log` or a MAVLink .tlog"
        )
    if not log.messages:
        raise LogFormatError(f"{p}: the log contains no messages")
    return log


def _open_mcap(p: Path) -> ReplayLog:
    log = ReplayLog(path=p, kind="mcap", messages=[])
    with open(p, "rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
        except (McapError, struct.error, ValueError, EOFError, OSError):
            summary = None  # no footer: a killed writer; take the recovery path below
        if summary is not None and summary.chunk_indexes:
            try:
                for schema, channel, msg in reader.iter_messages(log_time_order=True):
                    log.messages.append(_mcap_message(schema, channel, msg, log))
                log.attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
                log.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            except CRCValidationError as err:
                raise LogFormatError(
                    f"{p}: CRC check failed ({err}): the file is corrupt"
                ) from None
            except Exception as err:  # lz4/zstd raise their own types on corrupt chunk data
                raise LogFormatError(f"{p}: unreadable MCAP ({err}): the file is corrupt") from None
            return log
    _recover_mcap(p, log)
    return log


def _mcap_message(
    schema: Schema | None, channel: Channel, msg: Message, log: ReplayLog
) -> LogMessage:
    name = schema.name if schema is not None else ""
    if channel.topic not in log.schemas and schema is not None:
        log.schemas[channel.topic] = (schema.encoding, bytes(schema.data))
    return LogMessage(
        int(msg.log_time), channel.topic, name, channel.message_encoding, bytes(msg.data)
    )


def _recover_mcap(p: Path, log: ReplayLog) -> None:
    """Linear read with the official StreamReader (CRCs on) up to the first unreadable byte."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    stop_reason = "the file ends before the footer"
    complete = False
    with open(p, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        continue
                    log.messages.append(_mcap_message(schemas.get(ch.schema_id), ch, record, log))
                elif isinstance(record, Attachment):
                    log.attachments[record.name] = bytes(record.data)
                elif isinstance(record, Metadata):
                    log.metadata[record.name] = dict(record.metadata)
            complete = True
        except EndOfFile:
            pass
        except CRCValidationError as err:
            stop_reason = f"CRC mismatch ({err})"
        except Exception as err:  # struct/lz4/zstd errors on a torn or corrupt record
            stop_reason = f"unreadable record ({type(err).__name__}: {err})"
        read_to = f.tell()
    log.messages.sort(key=lambda m: m.log_time_ns)  # stable: file order among equal times
    if not complete:
        log.recovered = True
        log.notes.append(
            f"recovered a truncated log: {stop_reason}; kept {len(log.messages)} messages from "
            f"complete chunks read linearly with mcap's StreamReader (CRCs checked), dropped the "
            f"incomplete tail after byte ~{read_to}"
        )
    else:
        log.notes.append("log has no summary section: read linearly (CRCs checked)")


def _open_tlog(p: Path) -> ReplayLog:
    scan = read_tlog(p)
    log = ReplayLog(path=p, kind="tlog", messages=[])
    for r in scan.records:
        payload: dict[str, Any] = {}
        if r.msg is not None and not r.msg_name.startswith("UNKNOWN"):
            payload = {k: v for k, v in r.msg.to_dict().items() if k != "mavpackettype"}
            payload["_src_system"] = r.msg.get_srcSystem()
            payload["_src_component"] = r.msg.get_srcComponent()
        payload["_raw"] = r.raw
        log.messages.append(
            LogMessage(
                r.time_unix_us * 1000,
                f"/mavlink/{r.msg_name}",
                f"mavlink.{r.msg_name}",
                "mavlink",
                r.raw,
                payload,
            )
        )
    log.messages.sort(key=lambda m: m.log_time_ns)
    if scan.bad_frames:
        log.notes.append(f"{scan.bad_frames} frames failed pymavlink's CRC/length check: skipped")
    if scan.truncated_bytes:
        log.recovered = True
        log.notes.append(
            "the tlog ends inside a record (killed writer?): the partial record was dropped"
        )
    return log


# --- summary -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Track:
    """Time series extracted from a log (seconds from the log's first message)."""

    t_s: FloatArray
    position_ned_m: FloatArray  # (K, 3)
    source: str
    thrust_t_s: FloatArray
    thrust_newton: FloatArray
    error_t_s: FloatArray
    tracking_error_m: FloatArray  # logged error against the setpoint of the moment
    battery_t_s: FloatArray
    battery_pct: FloatArray
    modes: tuple[tuple[float, str], ...]  # (t_s, mode) at each change
    power_t_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    power_w: FloatArray = field(default_factory=lambda: np.zeros(0))  # battery V * I


@dataclass(frozen=True, slots=True)
class Summary:
    """What ``replay --summary`` prints."""

    path: str
    kind: str
    recovered: bool
    notes: tuple[str, ...]
    duration_s: float
    window_s: tuple[float, float]
    distance_m: float | None
    position_source: str
    modes: tuple[tuple[float, str], ...]
    tracking_rms_m: float | None
    tracking_max_m: float | None
    path_deviation_rms_m: float | None
    path_deviation_max_m: float | None
    plan_time_offset_s: float | None  # when the plan's t = 0 was, in log seconds
    plan_error_rms_m: float | None  # |p(t) - plan(t - offset)|
    plan_error_max_m: float | None
    thrust_mean_newton: float | None
    thrust_max_newton: float | None
    thrust_rms_newton: float | None
    thrust_impulse_newton_s: float | None
    thrust_squared_integral_n2_s: float | None
    battery_used_pct: float | None
    electrical_energy_j: float | None  # integral of battery V * I (SYS_STATUS)
    plan_compare_s: tuple[float, float] | None  # first/last sample compared with the plan
    messages_per_channel: tuple[tuple[str, int, float], ...]  # topic, count, rate Hz
    has_plan: bool
    metadata: dict[str, dict[str, str]]

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


def _arr(x: Iterable[Any], dim: int = 0) -> FloatArray:
    a = np.array(list(x), dtype=np.float64)
    if dim and a.size == 0:
        return np.zeros((0, dim))
    return a


def _num(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def _battery_power(messages: Sequence[LogMessage], t0_ns: int) -> tuple[FloatArray, FloatArray]:
    """Electrical power V * I from SYS_STATUS (voltage_battery mV, current_battery cA)."""
    t, w = [], []
    for m in messages:
        if m.topic != "/mavlink/SYS_STATUS":
            continue
        d = m.decoded() or {}
        mv, ca = _num(d.get("voltage_battery")), _num(d.get("current_battery"))
        if 0 < mv < 65535 and ca >= 0:  # UINT16_MAX / -1 mean "not measured"
            t.append((m.log_time_ns - t0_ns) * 1e-9)
            w.append(mv * 1e-3 * ca * 1e-2)
    return _arr(t), _arr(w)


def extract_track(messages: Sequence[LogMessage], t0_ns: int) -> Track:
    """Positions, thrust, error, battery, power and modes (``/uav/state``, else MAVLink)."""
    track = _extract_track(messages, t0_ns)
    pt, pw = _battery_power(messages, t0_ns)
    return replace(track, power_t_s=pt, power_w=pw)


#: Modes in which the vehicle follows the plan: the samples the plan comparison uses.
TRACKING_MODES = frozenset({"OFFBOARD", "MISSION", "AUTO", "GUIDED"})


def tracking_mask(track: Track) -> FloatArray:
    """True for position samples flown in a tracking mode (all samples if there is none)."""
    if not track.modes or track.t_s.size == 0:
        return np.ones(track.t_s.size, dtype=bool)
    times = np.array([t for t, _ in track.modes])
    names = ["" if m.endswith("(disarmed)") else m for _, m in track.modes]
    idx = np.searchsorted(times, track.t_s, side="right") - 1
    ok = np.array([n in TRACKING_MODES for n in names])
    mask = np.where(idx >= 0, ok[np.maximum(idx, 0)], False)
    return mask if mask.any() else np.ones(track.t_s.size, dtype=bool)


def _extract_track(messages: Sequence[LogMessage], t0_ns: int) -> Track:
    state = [m for m in messages if m.topic == "/uav/state"]
    modes: list[tuple[float, str]] = []

    def add_mode(t: float, mode: str) -> None:
        if not modes or modes[-1][1] != mode:
            modes.append((t, mode))

    if state:
        ts, pos, th_t, th, er_t, er, b_t, b = [], [], [], [], [], [], [], []
        for m in state:
            d = m.decoded() or {}
            t = (m.log_time_ns - t0_ns) * 1e-9
            p = d.get("position_ned_m")
            if isinstance(p, list) and len(p) == 3 and all(_num(v) == _num(v) for v in p):
                ts.append(t)
                pos.append([_num(v) for v in p])
            if math.isfinite(_num(d.get("thrust_newton"))):
                th_t.append(t)
                th.append(_num(d["thrust_newton"]))
            if math.isfinite(_num(d.get("tracking_error_m"))):
                er_t.append(t)
                er.append(_num(d["tracking_error_m"]))
            if math.isfinite(_num(d.get("battery_remaining_pct"))):
                b_t.append(t)
                b.append(_num(d["battery_remaining_pct"]))
            mode = d.get("mode")
            if isinstance(mode, str):
                add_mode(t, mode + ("" if d.get("armed", True) else " (disarmed)"))
        return Track(
            _arr(ts),
            _arr(pos, 3),
            "/uav/state",
            _arr(th_t),
            _arr(th),
            _arr(er_t),
            _arr(er),
            _arr(b_t),
            _arr(b),
            tuple(modes),
        )

    # MAVLink only (a tlog, or an MCAP without /uav/state).
    ts, pos, b_t, b = [], [], [], []
    tgt_t, tgt = [], []
    for m in messages:
        if not m.topic.startswith("/mavlink/"):
            continue
        name = m.topic[len("/mavlink/") :]
        if name not in (
            "LOCAL_POSITION_NED",
            "HEARTBEAT",
            "SYS_STATUS",
            "POSITION_TARGET_LOCAL_NED",
        ):
            continue
        d = m.decoded() or {}
        t = (m.log_time_ns - t0_ns) * 1e-9
        if name == "LOCAL_POSITION_NED":
            ts.append(t)
            pos.append([_num(d.get("x")), _num(d.get("y")), _num(d.get("z"))])
        elif name == "POSITION_TARGET_LOCAL_NED":
            tgt_t.append(t)
            tgt.append([_num(d.get("x")), _num(d.get("y")), _num(d.get("z"))])
        elif name == "SYS_STATUS" and _num(d.get("battery_remaining")) >= 0:
            b_t.append(t)
            b.append(_num(d.get("battery_remaining")))
        elif name == "HEARTBEAT" and d.get("type") != 6 and d.get("autopilot") != 8:
            mode = _heartbeat_mode(d)
            armed = int(_num(d.get("base_mode")) or 0) & 128
            add_mode(t, mode + ("" if armed else " (disarmed)"))
    t_arr, p_arr = _arr(ts), _arr(pos, 3)
    er_t, er = np.zeros(0), np.zeros(0)
    if tgt and ts:
        # Error against the setpoint echoed by the vehicle, at the latest target before each fix.
        tt, pt = _arr(tgt_t), _arr(tgt, 3)
        idx = np.searchsorted(tt, t_arr, side="right") - 1
        ok = idx >= 0
        er_t = t_arr[ok]
        er = np.linalg.norm(p_arr[ok] - pt[idx[ok]], axis=1)
        good = np.isfinite(er)
        er_t, er = er_t[good], er[good]
    return Track(
        t_arr,
        p_arr,
        "/mavlink/LOCAL_POSITION_NED",
        np.zeros(0),
        np.zeros(0),
        er_t,
        er,
        _arr(b_t),
        _arr(b),
        tuple(modes),
    )


def _heartbeat_mode(d: dict[str, Any]) -> str:
    """Mode name of a HEARTBEAT: PX4 via ``FlightMode``, other autopilots via pymavlink's
    ``mavutil.mode_string_v10`` tables (ArduPilot copter/plane/rover, ...)."""
    custom = int(_num(d.get("custom_mode")) or 0)
    if d.get("autopilot") == 12:
        return FlightMode.from_custom_mode(custom).name
    from types import SimpleNamespace

    from pymavlink import mavutil

    msg = SimpleNamespace(
        autopilot=d.get("autopilot"),
        type=d.get("type"),
        base_mode=int(_num(d.get("base_mode")) or 0),
        custom_mode=custom,
        get_type=lambda: "HEARTBEAT",
    )
    return str(mavutil.mode_string_v10(msg))


def planned_trajectory_from_plan_json(
    data: bytes,
) -> tuple[FloatArray | None, FloatArray] | None:
    """(t_s or None, positions (K, 3) NED) of plan.json's trajectory (its waypoints if none)."""
    try:
        doc = json.loads(data)
    except ValueError:
        return None
    if not isinstance(doc, dict):
        return None
    traj = doc.get("trajectory")
    pts = traj.get("position") if isinstance(traj, dict) else None
    t = traj.get("t") if isinstance(traj, dict) else None
    if not pts:
        pts, t = doc.get("waypoints"), None
    try:  # JSON lists (plan.json v1) or encoded arrays (v2, links.dense)
        a = dense.as_array(pts)
        ta = None if t is None else dense.as_array(t)
    except (TypeError, ValueError):
        return None
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
        return None
    if ta is not None and (ta.shape != (a.shape[0],) or np.any(np.diff(ta) <= 0)):
        ta = None
    return ta, a


def planned_path_from_plan_json(data: bytes) -> FloatArray | None:
    """The planned trajectory's positions (K, 3) NED from plan.json bytes (waypoints if none)."""
    got = planned_trajectory_from_plan_json(data)
    return None if got is None else got[1]


def align_to_plan(
    t_s: FloatArray, position_ned_m: FloatArray, plan_t_s: FloatArray, plan_ned_m: FloatArray
) -> tuple[float, FloatArray]:
    """Time offset tau of the plan's clock in the log, and the error |p(t) - plan(t - tau)|.

    The log does not say when the plan's t = 0 was (setpoints may stream before the mode
    switch), so tau is the offset that minimises the RMS error: a grid (0.05 s, or coarser for
    very long logs) over every offset that overlaps the plan with the flight, refined by factors
    of 10 down to 1 ms around the best. The plan is held at its ends outside [0, T] (the vehicle
    waits at the start, hovers at the end).
    """

    def rms(tau: float, t: FloatArray, p: FloatArray) -> float:
        q = np.column_stack([np.interp(t - tau, plan_t_s, plan_ned_m[:, i]) for i in range(3)])
        return float(np.sqrt(np.mean(np.sum((p - q) ** 2, axis=1))))

    # Coarse search on at most 2000 evenly spaced samples and 2000 offsets (long logs stay
    # fast), then refine by factors of 10 on all samples down to 1 ms.
    sub = np.unique(np.linspace(0, t_s.size - 1, min(t_s.size, 2000)).astype(int))
    ts, ps = t_s[sub], position_ned_m[sub]
    lo, hi = float(t_s[0] - plan_t_s[-1]), float(t_s[-1] - plan_t_s[0])
    step = max(0.05, (hi - lo) / 2000)
    grid = np.arange(lo, hi + step, step)
    tau = float(grid[int(np.argmin([rms(x, ts, ps) for x in grid]))])
    while step > 0.001 + 1e-12:
        fine_step = max(step / 10, 0.001)
        fine = np.arange(tau - step, tau + step + fine_step / 2, fine_step)
        tau = float(fine[int(np.argmin([rms(x, t_s, position_ned_m) for x in fine]))])
        step = fine_step
    q = np.column_stack([np.interp(t_s - tau, plan_t_s, plan_ned_m[:, i]) for i in range(3)])
    return tau, np.linalg.norm(position_ned_m - q, axis=1)


def _point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance of points p (..., 3) to segments [a, b] (..., 3), elementwise."""
    ab = b - a
    ab2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    u = np.clip(np.sum((p - a) * ab, axis=-1) / ab2, 0.0, 1.0)
    return np.linalg.norm(p - (a + u[..., None] * ab), axis=-1)


def distance_to_polyline(
    points: FloatArray, polyline: FloatArray, max_exact_vertices: int = 5000
) -> FloatArray:
    """Euclidean distance of each point (K, 3) to the polyline (M, 3) (nearest segment).

    Up to ``max_exact_vertices`` every segment is checked (chunked, exact). Longer polylines
    (long, finely sampled plans) check the segments around the 16 nearest vertices found with
    a KD-tree (scipy), which is exact whenever the vertex spacing is small against the distance
    to the path -- true for a sampled trajectory.
    """
    if polyline.shape[0] == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    if polyline.shape[0] <= max_exact_vertices:
        a, b = polyline[:-1], polyline[1:]
        out = np.empty(points.shape[0])
        for s in range(0, points.shape[0], 256):  # chunks keep memory at 256 x M x 3
            p = points[s : s + 256, None, :]
            out[s : s + 256] = np.min(_point_segment_distance(p, a[None], b[None]), axis=1)
        return out
    from scipy.spatial import cKDTree

    k = min(16, polyline.shape[0])
    _, idx = cKDTree(polyline).query(points, k=k)
    seg = np.clip(np.concatenate([idx - 1, idx], axis=1), 0, polyline.shape[0] - 2)
    d = _point_segment_distance(points[:, None, :], polyline[seg], polyline[seg + 1])
    return np.min(d, axis=1)


def _trapz(y: FloatArray, t: FloatArray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if y.size > 1 else 0.0


def summarize(
    log: ReplayLog,
    start_s: float | None = None,
    end_s: float | None = None,
    planned_path_ned_m: FloatArray | None = None,
    planned_t_s: FloatArray | None = None,
) -> Summary:
    """Summary of the log (or of [start_s, end_s] seconds from its first message).

    The plan defaults to the ``plan.json`` attachment. Two error measures: the logged tracking
    error (distance to the setpoint of the moment, as the flight computed it) and the deviation
    from the planned path (distance to the nearest point of the planned trajectory, which needs
    no clock alignment between plan and log).
    """
    msgs = log.window(start_s, end_s)
    if not msgs:
        raise LogFormatError(
            f"{log.path}: no messages between --start {start_s} and --end {end_s} (the log spans "
            f"0..{log.duration_s:.3f} s)"
        )
    track = extract_track(msgs, log.t0_ns)
    if planned_path_ned_m is None and "plan.json" in log.attachments:
        got = planned_trajectory_from_plan_json(log.attachments["plan.json"])
        if got is not None:
            planned_t_s, planned_path_ned_m = got
    p = track.position_ned_m
    mask = tracking_mask(track)
    pm, tm = p[mask], track.t_s[mask]
    offset = plan_rms = plan_max = None
    if planned_path_ned_m is not None and planned_t_s is not None and len(pm) > 1:
        offset, plan_err = align_to_plan(tm, pm, planned_t_s, planned_path_ned_m)
        plan_rms, plan_max = float(np.sqrt(np.mean(plan_err**2))), float(np.max(plan_err))
    distance = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else None
    dev_rms = dev_max = None
    if planned_path_ned_m is not None and len(pm):
        dev = distance_to_polyline(pm, planned_path_ned_m)
        dev_rms, dev_max = float(np.sqrt(np.mean(dev**2))), float(np.max(dev))
    er = track.tracking_error_m
    th, th_t = track.thrust_newton, track.thrust_t_s
    counts: dict[str, int] = {}
    first_last: dict[str, tuple[int, int]] = {}
    for m in msgs:
        counts[m.topic] = counts.get(m.topic, 0) + 1
        a, _ = first_last.get(m.topic, (m.log_time_ns, m.log_time_ns))
        first_last[m.topic] = (a, m.log_time_ns)

    def rate_hz(topic: str) -> float:
        # (count - 1) intervals over the channel's own span: exact for a periodic channel.
        a, b = first_last[topic]
        return (counts[topic] - 1) / ((b - a) * 1e-9) if b > a else 0.0

    span = max((msgs[-1].log_time_ns - msgs[0].log_time_ns) * 1e-9, 1e-9)
    t_lo = (msgs[0].log_time_ns - log.t0_ns) * 1e-9
    t_hi = (msgs[-1].log_time_ns - log.t0_ns) * 1e-9
    return Summary(
        path=str(log.path),
        kind=log.kind,
        recovered=log.recovered,
        notes=tuple(log.notes),
        duration_s=span,
        window_s=(t_lo, t_hi),
        distance_m=distance,
        position_source=track.source if len(p) else "none",
        modes=track.modes,
        tracking_rms_m=float(np.sqrt(np.mean(er**2))) if er.size else None,
        tracking_max_m=float(np.max(er)) if er.size else None,
        path_deviation_rms_m=dev_rms,
        path_deviation_max_m=dev_max,
        plan_time_offset_s=offset,
        plan_error_rms_m=plan_rms,
        plan_error_max_m=plan_max,
        thrust_mean_newton=float(np.mean(th)) if th.size else None,
        thrust_max_newton=float(np.max(th)) if th.size else None,
        thrust_rms_newton=float(np.sqrt(np.mean(th**2))) if th.size else None,
        thrust_impulse_newton_s=_trapz(th, th_t) if th.size > 1 else None,
        thrust_squared_integral_n2_s=_trapz(th**2, th_t) if th.size > 1 else None,
        battery_used_pct=float(track.battery_pct[0] - track.battery_pct[-1])
        if track.battery_pct.size
        else None,
        electrical_energy_j=_trapz(track.power_w, track.power_t_s)
        if track.power_w.size > 1
        else None,
        plan_compare_s=(float(tm[0]), float(tm[-1]))
        if planned_path_ned_m is not None and len(tm)
        else None,
        messages_per_channel=tuple(
            (t, c, rate_hz(t)) for t, c in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
        ),
        has_plan=planned_path_ned_m is not None,
        metadata=dict(log.metadata),
    )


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


def _protobuf_decoder() -> Callable[[str, bytes, bytes], dict[str, Any] | None] | None:
    """A protobuf -> dict decoder from the schema's FileDescriptorSet, if protobuf is installed."""
    try:
        from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
    except ImportError:
        return None
    cache: dict[str, Any] = {}

    def decode(schema_name: str, schema_data: bytes, data: bytes) -> dict[str, Any] | None:
        cls = cache.get(schema_name)
        if cls is None:
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
            cache[schema_name] = cls
        msg = cls.FromString(data)
        try:  # protobuf >= 5.26: keep zero-valued fields so every row has every column
            return json_format.MessageToDict(
                msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
            )
        except TypeError:
            return json_format.MessageToDict(
                msg, preserving_proto_field_name=True, including_default_value_fields=True
            )

    return decode


def _safe_name(topic: str) -> str:
    s = topic.strip("/").replace("/", "_")
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in s) or "root"


def write_csv(
    log: ReplayLog, out_dir: str | Path, start_s: float | None = None, end_s: float | None = None
) -> list[Path]:
    """One CSV per channel: ``log_time_s`` (from the first message), then the flattened fields.

    Nested fields become ``a.b`` and ``arr[i]`` columns; the ``_raw`` MAVLink frame is left out
    (it is binary; re-stream it with ``--udp``). Protobuf channels are decoded with their
    embedded FileDescriptorSet.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    by_topic: dict[str, list[LogMessage]] = {}
    for m in log.window(start_s, end_s):
        by_topic.setdefault(m.topic, []).append(m)
    pb = _protobuf_decoder()
    written = []
    for topic, msgs in by_topic.items():
        rows: list[dict[str, Any]] = []
        columns: dict[str, None] = {"log_time_s": None}
        for m in msgs:
            d = m.decoded()
            if d is None and m.encoding == "protobuf" and pb is not None and topic in log.schemas:
                try:
                    d = pb(m.schema_name, log.schemas[topic][1], m.data)
                except Exception:  # a schema this protobuf runtime cannot load: skip the channel
                    d = None
            if d is None:
                continue
            flat: dict[str, Any] = {"log_time_s": f"{(m.log_time_ns - log.t0_ns) * 1e-9:.9f}"}
            _flatten("", {k: v for k, v in d.items() if k != "_raw"}, flat)
            for k in flat:
                columns.setdefault(k, None)
            rows.append(flat)
        if not rows:
            log.notes.append(f"{topic}: {msgs[0].encoding} messages could not be decoded: no CSV")
            continue
        path = out / f"{_safe_name(topic)}.csv"
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        written.append(path)
    return written


# --- plots -------------------------------------------------------------------------------------


def write_plots(
    log: ReplayLog,
    out_dir: str | Path,
    start_s: float | None = None,
    end_s: float | None = None,
    planned_path_ned_m: FloatArray | None = None,
    planned_t_s: FloatArray | None = None,
) -> list[Path]:
    """PNG plots: 3D path vs plan, error over time, thrust over time (those the log allows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    msgs = log.window(start_s, end_s)
    track = extract_track(msgs, log.t0_ns)
    if planned_path_ned_m is None and "plan.json" in log.attachments:
        got = planned_trajectory_from_plan_json(log.attachments["plan.json"])
        if got is not None:
            planned_t_s, planned_path_ned_m = got
    written: list[Path] = []
    p = track.position_ned_m

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    if planned_path_ned_m is not None:
        q = planned_path_ned_m
        ax.plot(q[:, 1], q[:, 0], -q[:, 2], "--", color="tab:orange", label="plan")
    if len(p):
        ax.plot(p[:, 1], p[:, 0], -p[:, 2], color="tab:blue", label=f"flown ({track.source})")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_zlabel("up [m]")
    ax.set_title("path: flown vs planned")
    ax.legend(loc="upper left")
    written.append(out / "path3d.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    if track.tracking_error_m.size:
        ax.plot(track.error_t_s, track.tracking_error_m, label="error to setpoint (logged)")
    if planned_path_ned_m is not None and len(p):
        ax.plot(
            track.t_s,
            distance_to_polyline(p, planned_path_ned_m),
            label="deviation from planned path",
        )
    ax.set_xlabel("time since log start [s]")
    ax.set_ylabel("error [m]")
    ax.set_title("tracking error")
    ax.grid(True, alpha=0.3)
    mask = tracking_mask(track)
    if planned_path_ned_m is not None and planned_t_s is not None and mask.sum() > 1:
        tau, e = align_to_plan(track.t_s[mask], p[mask], planned_t_s, planned_path_ned_m)
        ax.plot(track.t_s[mask], e, label=f"error vs plan (plan t=0 at {tau:.2f} s)")
    if ax.lines:
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no error data in this log", ha="center", transform=ax.transAxes)
    written.append(out / "error.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    if track.thrust_newton.size:
        ax.plot(track.thrust_t_s, track.thrust_newton, color="tab:red")
    else:
        ax.text(0.5, 0.5, "no thrust in this log", ha="center", transform=ax.transAxes)
    ax.set_xlabel("time since log start [s]")
    ax.set_ylabel("thrust [N]")
    ax.set_title("thrust")
    ax.grid(True, alpha=0.3)
    written.append(out / "thrust.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


# --- re-streaming ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RestreamStats:
    """What a re-stream sent: frames, bytes, the log time span covered and the wall time."""

    frames: int
    bytes_sent: int
    log_span_s: float
    wall_s: float


def mavlink_frames(
    log: ReplayLog, start_s: float | None = None, end_s: float | None = None
) -> list[tuple[int, bytes]]:
    """(log_time_ns, raw frame) of every ``/mavlink/*`` message in the window, in log time order."""
    frames = []
    for m in log.window(start_s, end_s):
        raw = m.raw_mavlink()
        if raw is not None:
            frames.append((m.log_time_ns, raw))
    return frames


def restream(
    log: ReplayLog,
    address: str,
    speed: float | None = 1.0,
    start_s: float | None = None,
    end_s: float | None = None,
    progress: Callable[[int, int, float], None] | None = None,
) -> RestreamStats:
    """Send the logged MAVLink frames to a UDP address, paced by log time / ``speed``.

    ``speed=None`` sends as fast as possible (``--speed max``). Frame i leaves at
    ``wall0 + (t_i - t_0) / speed``; a late frame leaves at once (no catch-up bursts beyond the
    backlog). ``progress(sent, total, log_t_s)`` is called about 10 times a second.
    """
    if speed is not None and not (speed > 0 and math.isfinite(speed)):
        raise AddressError(f"--speed must be a positive number or 'max', got {speed}")
    host, port = parse_destination(address)
    frames = mavlink_frames(log, start_s, end_s)
    if not frames:
        raise LogFormatError(
            f"{log.path}: no MAVLink frames to re-stream (no /mavlink/* channel with _raw in the "
            "selected window)"
        )
    t_first = frames[0][0]
    sent = nbytes = 0
    last_report = 0.0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        wall0 = time.perf_counter()
        for i, (t_ns, raw) in enumerate(frames):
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
            if progress is not None:
                now = time.perf_counter()
                if now - last_report >= 0.1 or i == len(frames) - 1:
                    last_report = now
                    progress(sent, len(frames), (t_ns - log.t0_ns) * 1e-9)
        wall = time.perf_counter() - wall0
    return RestreamStats(sent, nbytes, (frames[-1][0] - t_first) * 1e-9, wall)


def summary_text(s: Summary) -> str:
    """A plain-text rendering of a summary (the CLI prints a rich version of the same)."""
    buf = io.StringIO()

    def f(v: float | None, unit: str, digits: int = 3) -> str:
        return "n/a" if v is None else f"{v:.{digits}f} {unit}"

    print(f"log: {s.path} ({s.kind}{', recovered' if s.recovered else ''})", file=buf)
    for n in s.notes:
        print(f"note: {n}", file=buf)
    print(
        f"duration: {s.duration_s:.3f} s (window {s.window_s[0]:.3f}..{s.window_s[1]:.3f} s)",
        file=buf,
    )
    print(f"distance flown: {f(s.distance_m, 'm')} (from {s.position_source})", file=buf)
    print("modes: " + (", ".join(f"{t:.2f}s {m}" for t, m in s.modes) or "n/a"), file=buf)
    print(
        f"tracking error (logged, vs setpoint): rms {f(s.tracking_rms_m, 'm')}, "
        f"max {f(s.tracking_max_m, 'm')}",
        file=buf,
    )
    plan = "" if s.has_plan else " (no plan.json in the log)"
    if s.plan_compare_s is not None:
        print(
            f"plan comparison over {s.plan_compare_s[0]:.2f}..{s.plan_compare_s[1]:.2f} s "
            f"(samples in {'/'.join(sorted(TRACKING_MODES))}, or all if none)",
            file=buf,
        )
    print(
        f"deviation from planned path: rms {f(s.path_deviation_rms_m, 'm')}, "
        f"max {f(s.path_deviation_max_m, 'm')}{plan}",
        file=buf,
    )
    print(
        f"tracking error vs the plan (time-aligned, plan t=0 at "
        f"{f(s.plan_time_offset_s, 's')}): rms {f(s.plan_error_rms_m, 'm')}, "
        f"max {f(s.plan_error_max_m, 'm')}",
        file=buf,
    )
    print(
        f"thrust: mean {f(s.thrust_mean_newton, 'N')}, max {f(s.thrust_max_newton, 'N')}, "
        f"rms {f(s.thrust_rms_newton, 'N')}",
        file=buf,
    )
    print(
        f"energy: thrust impulse {f(s.thrust_impulse_newton_s, 'N s')}, integral of thrust^2 "
        f"{f(s.thrust_squared_integral_n2_s, 'N^2 s', 1)}, electrical "
        f"{f(s.electrical_energy_j, 'J', 1)}, battery used "
        f"{f(s.battery_used_pct, '%', 1)}",
        file=buf,
    )
    print("messages per channel:", file=buf)
    for topic, count, rate in s.messages_per_channel:
        print(f"  {topic:<40} {count:>8}  {rate:8.2f} Hz", file=buf)
    return buf.getvalue()
