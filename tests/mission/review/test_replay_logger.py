"""Replay of logs written by the project's own logger (links.log.McapLogger), intact and killed."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from replay_testlogs import make_plan_bytes

from links import replay
from links.messages import FlightMode
from mission import review


def _fly(path: Path, snapshot: Path | None = None):
    from links.log import McapLogger

    plan = make_plan_bytes()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sent: list[bytes] = []
    with McapLogger(path, "ground", plan, vehicle="test", flush_period_s=1e9) as log:
        for i in range(300):  # 6 s at 50 Hz
            boot_ms = 1000 + 20 * i
            msgs = [mavlink.MAVLink_local_position_ned_message(boot_ms, 0.01 * i, 0, -1, 0, 0, 0)]
            if i % 50 == 0:
                mode = FlightMode.OFFBOARD if i >= 100 else FlightMode.POSCTL
                msgs.insert(
                    0, mavlink.MAVLink_heartbeat_message(2, 12, 129, mode.custom_mode, 4, 3)
                )
            for m in msgs:
                raw = m.pack(mav)
                decoded = mavlink.MAVLink(None).decode(bytearray(raw))
                log.log_mavlink(decoded, raw=raw)
                sent.append(raw)
            log.log_state(
                boot_ms * 1_000_000,
                position_ned_m=[0.01 * i, 0.0, -1.0],
                velocity_ned_m_s=[0.5, 0.0, 0.0],
                attitude_q_wxyz=[1.0, 0.0, 0.0, 0.0],
                mode="OFFBOARD" if i >= 100 else "POSCTL",
                armed=True,
                thrust_newton=14.7 + 0.01 * (i % 10),
                tracking_error_m=0.02,
            )
            if snapshot is not None and i == 199:
                log.flush()
                shutil.copy(path, snapshot)  # the file as a SIGKILL at this instant leaves it
    return plan, sent


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("logger")
    plan, sent = _fly(d / "flight.mcap", snapshot=d / "killed.mcap")
    return d, plan, sent


def test_replay_reads_the_loggers_file(logged) -> None:
    d, plan, sent = logged
    log = replay.open_log(d / "flight.mcap")
    assert not log.recovered
    assert log.attachments["plan.json"] == plan
    assert log.metadata["uavmission"]["role"] == "ground"
    assert [raw for _, raw in replay.mavlink_frames(log)] == sent
    s = review.summarize(log)
    assert s.position_source == "/uav/state"
    assert s.distance_m == pytest.approx(0.01 * 299)
    assert [m for _, m in s.modes] == ["POSCTL", "OFFBOARD"]
    assert s.modes[1][0] == pytest.approx(2.0, abs=1e-3)  # t0: a receive-time stamp
    assert s.tracking_rms_m == pytest.approx(0.02)
    assert s.thrust_max_newton == pytest.approx(14.79)
    assert s.has_plan and s.path_deviation_max_m is not None


def test_csv_of_the_loggers_protobuf_channels(logged, tmp_path: Path) -> None:
    pytest.importorskip("google.protobuf")
    d, _, _ = logged
    log = replay.open_log(d / "flight.mcap")
    files = {p.name for p in replay.write_csv(log, tmp_path)}
    assert {"uav_state.csv", "mavlink_LOCAL_POSITION_NED.csv", "uav_pose.csv"} <= files
    with open(tmp_path / "uav_pose.csv") as f:
        rows = list(csv.DictReader(f))
    # Foxglove's 3D frame is ENU: x = east = 0, y = north = 0.01 i, z = up = 1.
    y = np.array([float(r["pose.position.y"]) for r in rows])
    assert y[:3] == pytest.approx([0.0, 0.01, 0.02])
    assert float(rows[0]["pose.position.z"]) == pytest.approx(1.0)


def test_replay_reads_a_killed_loggers_file(logged) -> None:
    d, plan, sent = logged
    log = replay.open_log(d / "killed.mcap")
    assert log.recovered and "truncated" in log.notes[0]
    assert log.attachments["plan.json"] == plan
    frames = [raw for _, raw in replay.mavlink_frames(log)]
    assert frames == sent[: len(frames)] and len(frames) >= 200  # everything before the flush
