"""Time series of a flight log, extracted in one streamed pass (``replay --summary``/``--plot``).

The pass reads messages one at a time from ``links.logread`` and keeps only the numbers the
review needs, in flat ``array('d')`` buffers (8 bytes a number): a 5-million-message log costs
tens of MB here, not the gigabytes its decoded messages would. Positions, thrust, error and
battery come from ``/uav/state`` when the log has it, else from MAVLink (LOCAL_POSITION_NED,
POSITION_TARGET_LOCAL_NED, SYS_STATUS, HEARTBEAT) -- a tlog, or an MCAP without the state channel.
"""

from __future__ import annotations

import json
import math
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from links.logread import LogFile, LogMessage
from links.messages import FlightMode

__all__ = ["TRACKING_MODES", "ChannelStats", "Track", "extract_track", "tracking_mask"]

FloatArray = NDArray[np.float64]

#: Modes in which the vehicle follows the plan: the samples the plan comparison uses.
TRACKING_MODES = frozenset({"OFFBOARD", "MISSION", "AUTO", "GUIDED"})

_STATE = "/uav/state"
_MAV_TRACK = (
    "/mavlink/LOCAL_POSITION_NED",
    "/mavlink/HEARTBEAT",
    "/mavlink/POSITION_TARGET_LOCAL_NED",
)
_SYS = "/mavlink/SYS_STATUS"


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


@dataclass(slots=True)
class ChannelStats:
    """Per-topic message count and first/last log time (ns) seen in the pass."""

    counts: dict[str, int] = field(default_factory=dict)
    first_last: dict[str, tuple[int, int]] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None

    def rate_hz(self, topic: str) -> float:
        # (count - 1) intervals over the channel's own span: exact for a periodic channel.
        a, b = self.first_last[topic]
        return (self.counts[topic] - 1) / ((b - a) * 1e-9) if b > a else 0.0


def _num(v: Any) -> float:
    if type(v) is float:  # the common case first: this runs for every sample
        return v
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def _a(buf: array[float], dim: int = 0) -> FloatArray:
    # A view of the buffer, not a copy (the buffers are not appended to after the pass).
    a = np.frombuffer(buf, dtype=np.float64) if len(buf) else np.zeros(0)
    if not len(buf) and dim:
        return np.zeros((0, dim))
    return a.reshape(-1, dim) if dim else a


class _Modes:
    def __init__(self) -> None:
        self.changes: list[tuple[float, str]] = []
        self.last: str | None = None

    def add(self, t: float, mode: str) -> None:
        if mode != self.last:
            self.changes.append((t, mode))
            self.last = mode


def extract_track(
    log: LogFile,
    start_s: float | None = None,
    end_s: float | None = None,
    *,
    prefer_state: bool = True,
) -> tuple[Track, ChannelStats]:
    """One streamed pass over the window: the track and the per-channel statistics."""
    t0 = log.t0_ns
    use_state = prefer_state and log.kind == "mcap" and _STATE in log.topics()
    stats = ChannelStats()
    counts = stats.counts
    ts, pos, th_t, th, er_t, er, b_t, b = (array("d") for _ in range(8))
    tgt_t, tgt = array("d"), array("d")
    pw_t, pw = array("d"), array("d")
    modes = _Modes()
    loads = json.loads
    wanted = {_SYS, *((_STATE,) if use_state else _MAV_TRACK)}
    for m in _counted(log, start_s, end_s, stats, wanted):
        topic, tn = m.topic, m.log_time_ns
        if topic == _STATE:
            try:
                d = loads(m.data.decode())
            except ValueError:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
                log.dropped[f"{topic}: messages that are not JSON"] += 1
                continue
            t = (tn - t0) * 1e-9
            p = d.get("position_ned_m")
            if type(p) is list and len(p) == 3:
                q = [_num(v) for v in p]
                if q[0] == q[0] and q[1] == q[1] and q[2] == q[2]:
                    ts.append(t)
                    pos.extend(q)
            f = _num(d.get("thrust_newton"))
            if f - f == 0.0:  # finite (NaN and inf give NaN)
                th_t.append(t)
                th.append(f)
            e = _num(d.get("tracking_error_m"))
            if e - e == 0.0:
                er_t.append(t)
                er.append(e)
            bp = _num(d.get("battery_remaining_pct"))
            if bp - bp == 0.0:
                b_t.append(t)
                b.append(bp)
            mode = d.get("mode")
            if type(mode) is str:
                modes.add(t, mode if d.get("armed", True) else mode + " (disarmed)")
        elif topic == _SYS:
            d = m.decoded() or {}
            t = (tn - t0) * 1e-9
            mv, ca = _num(d.get("voltage_battery")), _num(d.get("current_battery"))
            if 0 < mv < 65535 and ca >= 0:  # UINT16_MAX / -1 mean "not measured"
                pw_t.append(t)
                pw.append(mv * 1e-3 * ca * 1e-2)
            if not use_state and _num(d.get("battery_remaining")) >= 0:
                b_t.append(t)
                b.append(_num(d.get("battery_remaining")))
        elif not use_state and topic in _MAV_TRACK:
            d = m.decoded() or {}
            t = (tn - t0) * 1e-9
            if topic == "/mavlink/LOCAL_POSITION_NED":
                ts.append(t)
                pos.extend((_num(d.get("x")), _num(d.get("y")), _num(d.get("z"))))
            elif topic == "/mavlink/POSITION_TARGET_LOCAL_NED":
                tgt_t.append(t)
                tgt.extend((_num(d.get("x")), _num(d.get("y")), _num(d.get("z"))))
            elif d.get("type") != 6 and d.get("autopilot") != 8:  # HEARTBEAT of a vehicle
                armed = int(_num(d.get("base_mode")) or 0) & 128
                modes.add(t, _heartbeat_mode(d) + ("" if armed else " (disarmed)"))
    if stats.first_last:
        stats.first_ns = min(a for a, _ in stats.first_last.values())
        stats.last_ns = max(b_ for _, b_ in stats.first_last.values())
    if use_state and not len(ts) and not counts.get(_STATE):
        # The channel exists but has nothing in this window: fall back to MAVLink.
        track, _ = extract_track(log, start_s, end_s, prefer_state=False)
        return track, stats
    if use_state:
        track = Track(
            _a(ts), _a(pos, 3), _STATE, _a(th_t), _a(th), _a(er_t), _a(er), _a(b_t), _a(b),
            tuple(modes.changes), _a(pw_t), _a(pw),
        )  # fmt: skip
        return track, stats
    t_arr, p_arr = _a(ts), _a(pos, 3)
    err_t, err = np.zeros(0), np.zeros(0)
    if len(tgt) and len(ts):
        # Error against the setpoint echoed by the vehicle, at the latest target before each fix.
        tt, pt = _a(tgt_t), _a(tgt, 3)
        idx = np.searchsorted(tt, t_arr, side="right") - 1
        ok = idx >= 0
        err_t = t_arr[ok]
        err = np.linalg.norm(p_arr[ok] - pt[idx[ok]], axis=1)
        good = np.isfinite(err)
        err_t, err = err_t[good], err[good]
    track = Track(
        t_arr, p_arr, "/mavlink/LOCAL_POSITION_NED", np.zeros(0), np.zeros(0), err_t, err,
        _a(b_t), _a(b), tuple(modes.changes), _a(pw_t), _a(pw),
    )  # fmt: skip
    return track, stats


def _counted(
    log: LogFile, start_s: float | None, end_s: float | None, stats: ChannelStats, wanted: set[str]
) -> Iterator[LogMessage]:
    """Count every message of the window into ``stats``; yield those of ``wanted`` topics.

    MCAP goes by batches (``LogFile.iter_batches``): counts and first/last times come from the
    arrays, and only the wanted messages' bytes are taken out of the chunk. For the whole log
    they come from the file's Statistics record and message indexes
    (``LogFile.channel_extents``), and only the wanted channels are read.
    """
    counts, first_last = stats.counts, stats.first_last
    if log.kind != "mcap":
        for m in log.iter_messages(start_s=start_s, end_s=end_s):
            topic, tn = m.topic, m.log_time_ns
            n = counts.get(topic)
            if n is None:
                counts[topic] = 1
                first_last[topic] = (tn, tn)
            else:
                counts[topic] = n + 1
                first_last[topic] = (first_last[topic][0], tn)
            if topic in wanted:
                yield m
        return
    chans = log._channels
    extents = log.channel_extents() if start_s is None and end_s is None else None
    if extents is not None:
        # The whole log: counts and first/last times from the file's statistics and indexes;
        # only the wanted channels' index records and messages are read.
        for c, (k, a, b) in extents.items():
            topic = chans[c][0]
            old = first_last.get(topic)
            counts[topic] = counts.get(topic, 0) + k
            first_last[topic] = (a, b) if old is None else (min(old[0], a), max(old[1], b))
        for batch in log.iter_batches(wanted, lazy=True):
            cid, t = batch.channel_id, batch.log_time_ns
            idx = list(range(len(batch)))
            for c, tn, data in zip(cid.tolist(), t.tolist(), batch.datas(idx), strict=True):
                topic, schema, enc = chans[c]
                yield LogMessage(tn, topic, schema, enc, data)
        return
    wanted_ids = np.fromiter(log.channel_ids(wanted), dtype=np.uint16)
    for batch in log.iter_batches(start_s=start_s, end_s=end_s, lazy=True):
        cid, t = batch.channel_id, batch.log_time_ns
        if not cid.size:
            continue
        ids, first, n = np.unique(cid, return_index=True, return_counts=True)
        _, last_rev = np.unique(cid[::-1], return_index=True)
        last = cid.size - 1 - last_rev
        for c, i, j, k in zip(ids.tolist(), first.tolist(), last.tolist(), n.tolist(), strict=True):
            topic = log.topic_of(c)
            if topic is None:
                log.dropped["messages on a channel the file never defines"] += k
                continue
            a, b = int(t[i]), int(t[j])
            old = first_last.get(topic)
            counts[topic] = counts.get(topic, 0) + k
            first_last[topic] = (a, b) if old is None else (min(old[0], a), max(old[1], b))
        idx = np.flatnonzero(np.isin(cid, wanted_ids)).tolist()
        for c, tn, data in zip(cid[idx].tolist(), t[idx].tolist(), batch.datas(idx), strict=True):
            topic, schema, enc = chans[c]
            yield LogMessage(tn, topic, schema, enc, data)


def tracking_mask(track: Track) -> NDArray[np.bool_]:
    """True for position samples flown in a tracking mode (all samples if there is none)."""
    if not track.modes or track.t_s.size == 0:
        return np.ones(track.t_s.size, dtype=bool)
    times = np.array([t for t, _ in track.modes])
    names = ["" if m.endswith("(disarmed)") else m for _, m in track.modes]
    idx = np.searchsorted(times, track.t_s, side="right") - 1
    ok = np.array([n in TRACKING_MODES for n in names])
    mask = np.where(idx >= 0, ok[np.maximum(idx, 0)], False)
    return mask if mask.any() else np.ones(track.t_s.size, dtype=bool)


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
