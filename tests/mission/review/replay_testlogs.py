"""Test logs for the replay tests, written with the official ``mcap`` Writer per docs/logs.md.

A synthetic but self-consistent flight: the vehicle follows the plan's trajectory with a known
vertical offset, reports LOCAL_POSITION_NED / ATTITUDE at 50 Hz (``time_boot_ms``), HEARTBEAT at
1 Hz with PX4 modes POSCTL -> OFFBOARD -> LAND, and ``/uav/state`` at 50 Hz. ``log_time`` is the
vehicle clock (``time_boot_ms * 1e6``), the plan is attached as ``plan.json`` and the
``uavmission`` metadata record is written, as the logger does.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer
from pymavlink.dialects.v20 import common as mavlink

from links.messages import FlightMode

INDOOR_WAYPOINTS = [
    [0.6, 1.3, -1.0],
    [1.6, 2.6, -1.2],
    [2.2, 4.4, -1.25],
    [4.5, 4.2, -1.4],
    [6.6, 2.2, -1.0],
]
BOOT_MS0 = 10_000  # the vehicle booted 10 s before the log starts
OFFSET_D_M = 0.1  # flown path = plan + 0.1 m down
PLAN_START_S = 1.013  # the plan's t = 0, in s after the first message (off the 0.05 s grid)


def make_plan_bytes() -> bytes:
    """plan.json of the indoor reference waypoints (the trajectory engineer's generator)."""
    from mission.files.planjson import document_from_result, plan_to_dict
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    wps = np.array(INDOOR_WAYPOINTS)
    cfg = TrajConfig(h_s=0.02)
    res = generate(Waypoints(wps), cfg)
    doc = document_from_result(Waypoints(wps), cfg, res)
    return json.dumps(plan_to_dict(doc)).encode()


def mavlink_schema(cls: Any) -> dict[str, Any]:
    """JSON schema of a /mavlink/<NAME> channel from pymavlink's definition (docs/logs.md)."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    props: dict[str, Any] = {}
    for name in cls.fieldnames:
        t = types[name]
        base = {"type": ["number", "null"]} if t in ("float", "double") else {"type": "integer"}
        if t == "char":
            base = {"type": "string"}
        n = lengths.get(name, 0)
        props[name] = base if (not n or t == "char") else {"type": "array", "items": base}
    props["_src_system"] = {"type": "integer"}
    props["_src_component"] = {"type": "integer"}
    props["_raw"] = {"type": "string", "contentEncoding": "base64"}
    return {"title": f"mavlink.{cls.msgname}", "type": "object", "properties": props}


STATE_SCHEMA = {
    "title": "uav.State",
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "position_ned_m": {"type": "array"},
        "velocity_ned_m_s": {"type": "array"},
        "attitude_q_wxyz": {"type": "array"},
        "mode": {"type": "string"},
        "armed": {"type": "boolean"},
        "thrust_newton": {"type": ["number", "null"]},
        "battery_remaining_pct": {"type": ["number", "null"]},
        "setpoint_position_ned_m": {"type": ["array", "null"]},
        "tracking_error_m": {"type": ["number", "null"]},
    },
}


@dataclass(repr=False)
class TestFlight:
    """What was written, for the assertions."""

    def __repr__(self) -> str:
        return f"TestFlight({self.path.name}, {len(self.frames)} frames)"

    path: Path
    plan_bytes: bytes
    frames: list[tuple[int, bytes]]  # (log_time_ns, raw) of every /mavlink message, log order
    t_state_s: np.ndarray  # /uav/state times (s from the first message)
    position_ned_m: np.ndarray
    thrust_newton: np.ndarray
    tracking_error_m: np.ndarray
    battery_pct: np.ndarray
    mode_changes: list[tuple[float, str]]
    counts: dict[str, int]


def _mode_at(t_s: float, duration_s: float) -> FlightMode:
    if t_s < PLAN_START_S:
        return FlightMode.POSCTL
    if t_s < duration_s - PLAN_START_S:
        return FlightMode.OFFBOARD
    return FlightMode.LAND


def write_test_flight(
    path: Path,
    *,
    rate_hz: float = 50.0,
    duration_s: float | None = None,
    chunk_size: int = 1024 * 1024,
    with_state: bool = True,
    plan_bytes: bytes | None = None,
    compression: CompressionType = CompressionType.LZ4,
) -> TestFlight:
    """Write the synthetic flight as MCAP; returns what was written."""
    plan_bytes = make_plan_bytes() if plan_bytes is None else plan_bytes
    plan = json.loads(plan_bytes)
    tp = np.array(plan["trajectory"]["t"])
    pp = np.array(plan["trajectory"]["position"])
    fp = np.array(plan["trajectory"]["thrust"])
    duration = float(tp[-1]) + 2 * PLAN_START_S if duration_s is None else duration_s
    n = round(duration * rate_hz) + 1
    t = np.arange(n) / rate_hz
    # The vehicle waits PLAN_START_S at the start, flies the plan, then hovers at its end.
    pos = np.column_stack([np.interp(t - PLAN_START_S, tp, pp[:, i]) for i in range(3)])
    pos[:, 2] += OFFSET_D_M
    thrust = np.interp(t - PLAN_START_S, tp, fp)
    err = np.full(n, OFFSET_D_M)
    battery = 100.0 - 10.0 * t / max(duration, 1e-9)

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    f = open(path, "wb")
    w = Writer(f, chunk_size=chunk_size, compression=compression)
    w.start(profile="", library="uavmission tests")
    w.add_metadata(
        "uavmission",
        {
            "version": "test",
            "role": "ground",
            "vehicle": "synthetic",
            "start_time_utc": "2026-01-01T00:00:00.000+00:00",
        },
    )
    w.add_attachment(
        create_time=0, log_time=0, name="plan.json", media_type="application/json", data=plan_bytes
    )
    channels: dict[str, int] = {}
    counts: dict[str, int] = {}

    def channel(topic: str, schema: dict[str, Any]) -> int:
        if topic not in channels:
            sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            channels[topic] = w.register_channel(topic, "json", sid)
        return channels[topic]

    frames: list[tuple[int, bytes]] = []

    def log_mav(msg: Any, t_ns: int) -> None:
        raw = msg.pack(mav)
        payload = {k: v for k, v in msg.to_dict().items() if k != "mavpackettype"}
        payload["_src_system"] = 1
        payload["_src_component"] = 1
        payload["_raw"] = base64.b64encode(raw).decode()
        topic = f"/mavlink/{msg.get_type()}"
        cid = channel(topic, mavlink_schema(type(msg)))
        w.add_message(cid, log_time=t_ns, publish_time=t_ns, data=json.dumps(payload).encode())
        counts[topic] = counts.get(topic, 0) + 1
        frames.append((t_ns, raw))

    mode_changes: list[tuple[float, str]] = []
    for i in range(n):
        ti = float(t[i])
        boot_ms = BOOT_MS0 + round(ti * 1000)
        t_ns = boot_ms * 1_000_000
        mode = _mode_at(ti, duration)
        if not mode_changes or mode_changes[-1][1] != mode.name:
            mode_changes.append((ti, mode.name))
        if i % int(rate_hz) == 0:
            hb = mavlink.MAVLink_heartbeat_message(2, 12, 128 | 1, mode.custom_mode, 4, 3)
            log_mav(hb, t_ns)
            # 16.0 V, 10.00 A: 160 W (SYS_STATUS units mV and cA).
            sys_status = mavlink.MAVLink_sys_status_message(
                0, 0, 0, 250, 16000, 1000, 90, 0, 0, 0, 0, 0, 0
            )
            log_mav(sys_status, t_ns)
        p = pos[i]
        log_mav(mavlink.MAVLink_local_position_ned_message(boot_ms, *p, 0.0, 0.0, 0.0), t_ns)
        log_mav(mavlink.MAVLink_attitude_message(boot_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), t_ns)
        if with_state:
            state = {
                "t_s": t_ns * 1e-9,
                "position_ned_m": p.tolist(),
                "velocity_ned_m_s": [0.0, 0.0, 0.0],
                "attitude_q_wxyz": [1.0, 0.0, 0.0, 0.0],
                "mode": mode.name,
                "armed": True,
                "thrust_newton": float(thrust[i]),
                "battery_remaining_pct": float(battery[i]),
                "setpoint_position_ned_m": (p - [0, 0, OFFSET_D_M]).tolist(),
                "tracking_error_m": float(err[i]),
            }
            cid = channel("/uav/state", STATE_SCHEMA)
            w.add_message(cid, log_time=t_ns, publish_time=t_ns, data=json.dumps(state).encode())
            counts["/uav/state"] = counts.get("/uav/state", 0) + 1
    w.finish()
    f.close()
    return TestFlight(path, plan_bytes, frames, t, pos, thrust, err, battery, mode_changes, counts)


def write_test_tlog(path: Path, n: int = 200, rate_hz: float = 50.0) -> list[tuple[int, bytes]]:
    """A tlog (8-byte big-endian Unix µs + raw frame) of HEARTBEAT + LOCAL_POSITION_NED."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    t0_us = 1_767_225_600_000_000  # 2026-01-01T00:00:00Z
    out: list[tuple[int, bytes]] = []
    with open(path, "wb") as f:
        for i in range(n):
            us = t0_us + round(i * 1e6 / rate_hz)
            msgs = []
            if i % int(rate_hz) == 0:
                mode = FlightMode.OFFBOARD if i else FlightMode.POSCTL
                msgs.append(mavlink.MAVLink_heartbeat_message(2, 12, 129, mode.custom_mode, 4, 3))
            msgs.append(
                mavlink.MAVLink_local_position_ned_message(i * 20, 0.1 * i, 0.0, -1.0, 0, 0, 0)
            )
            for m in msgs:
                raw = m.pack(mav)
                f.write(struct.pack(">Q", us) + raw)
                out.append((us, raw))
    return out
