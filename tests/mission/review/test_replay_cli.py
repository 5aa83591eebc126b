"""``uavmission replay``: CLI, plots, CSV, and UDP re-streaming received on loopback."""

from __future__ import annotations

import csv
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from replay_testlogs import write_test_flight, write_test_tlog
from typer.testing import CliRunner

from links import replay
from mission.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory):
    return write_test_flight(tmp_path_factory.mktemp("replaycli") / "flight.mcap")


def _receive(port: int, expected: int, timeout_s: float) -> list[tuple[float, bytes]]:
    """Collect datagrams on 127.0.0.1:port with their arrival times (perf_counter)."""
    got: list[tuple[float, bytes]] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        s.bind(("127.0.0.1", port))
        s.settimeout(0.2)
        ready.set()
        deadline = time.monotonic() + timeout_s
        while len(got) < expected and time.monotonic() < deadline:
            try:
                data = s.recv(65535)
            except TimeoutError:
                continue
            got.append((time.perf_counter(), data))
    return got


ready = threading.Event()


def _run_receiver(port: int, expected: int, timeout_s: float):
    box: dict[str, list[tuple[float, bytes]]] = {}
    ready.clear()
    th = threading.Thread(
        target=lambda: box.setdefault("got", _receive(port, expected, timeout_s)), daemon=True
    )
    th.start()
    assert ready.wait(5)
    return th, box


@pytest.mark.system
def test_restream_order_content_and_pacing(flight, free_udp_port: int) -> None:
    log = replay.open_log(flight.path)
    start_s, end_s, speed = 1.0, 5.0, 4.0
    frames = replay.mavlink_frames(log, start_s, end_s)
    th, box = _run_receiver(free_udp_port, len(frames), 30.0)
    t_call = time.perf_counter()
    stats = replay.restream(log, f"127.0.0.1:{free_udp_port}", speed, start_s, end_s)
    th.join(35)
    got = box["got"]
    # Content and order: byte-identical frames in log_time order (loopback does not reorder).
    assert [d for _, d in got] == [raw for _, raw in frames]
    assert stats.frames == len(frames)
    # A real MAVLink parser (pymavlink) accepts every frame, as QGC/MAVProxy would.
    parser = mavlink.MAVLink(None)
    names = [parser.decode(bytearray(d)).get_type() for _, d in got]
    assert set(names) == {"HEARTBEAT", "SYS_STATUS", "LOCAL_POSITION_NED", "ATTITUDE"}
    # Pacing: arrival time vs log time has slope 1/speed (least squares over all frames) and the
    # whole window takes (end - start) / speed of wall time; loaded-machine tolerant bounds.
    t_log = np.array([t for t, _ in frames]) * 1e-9
    t_rx = np.array([t for t, _ in got])
    slope = np.polyfit(t_log - t_log[0], t_rx - t_rx[0], 1)[0]
    assert slope == pytest.approx(1 / speed, rel=0.1)
    span = t_rx[-1] - t_rx[0]
    assert (end_s - start_s) / speed * 0.95 <= span <= (end_s - start_s) / speed + 1.0
    # No frame leaves early: the pacing clock starts after t_call, so frame i cannot arrive
    # before t_call + its due time (1 ms slack for timer granularity).
    due = (t_log - t_log[0]) / speed
    assert np.all(t_rx >= t_call + due - 0.001)


@pytest.mark.system
def test_restream_max_speed_sends_everything_fast(flight, free_udp_port: int) -> None:
    log = replay.open_log(flight.path)
    frames = replay.mavlink_frames(log)
    th, box = _run_receiver(free_udp_port, len(frames), 20.0)
    stats = replay.restream(log, f"udpout://127.0.0.1:{free_udp_port}", None)
    th.join(25)
    assert stats.wall_s < log.duration_s / 4  # far faster than real time
    got = [d for _, d in box["got"]]
    # UDP may drop under a burst on a loaded machine; what arrives is in order and complete.
    assert len(got) >= 0.9 * len(frames)
    it = iter(raw for _, raw in frames)
    assert all(any(d == r for r in it) for d in got)  # got is a subsequence of frames


@pytest.mark.system
def test_cli_restreams_a_tlog(tmp_path: Path, free_udp_port: int) -> None:
    path = tmp_path / "f.tlog"
    frames = write_test_tlog(path, n=100)
    th, box = _run_receiver(free_udp_port, len(frames), 20.0)
    res = runner.invoke(
        app, ["replay", str(path), "--udp", f"127.0.0.1:{free_udp_port}", "--speed", "10"]
    )
    th.join(25)
    assert res.exit_code == 0, res.output
    assert f"re-streamed {len(frames)} MAVLink frames" in res.output
    assert [d for _, d in box["got"]] == [raw for _, raw in frames]


def test_cli_summary_plots_and_csv(flight, tmp_path: Path) -> None:
    res = runner.invoke(
        app,
        [
            "replay",
            str(flight.path),
            "--summary",
            "--plot",
            str(tmp_path / "p"),
            "--csv",
            str(tmp_path / "c"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "distance flown" in res.output and "OFFBOARD" in res.output
    assert "deviation from planned path: rms 0.099" in res.output
    for name in ("path3d.png", "error.png", "thrust.png"):
        png = (tmp_path / "p" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    with open(tmp_path / "c" / "mavlink_LOCAL_POSITION_NED.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == flight.counts["/mavlink/LOCAL_POSITION_NED"]
    assert "_raw" not in rows[0] and rows[0]["_src_system"] == "1"
    x = np.array([float(r["x"]) for r in rows])
    np.testing.assert_allclose(x, flight.position_ned_m[:, 0].astype(np.float32), rtol=1e-6)
    with open(tmp_path / "c" / "uav_state.csv") as f:
        state = list(csv.DictReader(f))
    assert float(state[5]["position_ned_m[2]"]) == pytest.approx(flight.position_ned_m[5, 2])
    assert float(state[5]["log_time_s"]) == pytest.approx(0.1)


def test_cli_json_summary_window(flight) -> None:
    import json

    res = runner.invoke(app, ["replay", str(flight.path), "--json", "--start", "1", "--end", "2"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert s["window_s"] == pytest.approx([1.0, 2.0])
    assert {t: c for t, c, _ in s["messages_per_channel"]}["/uav/state"] == 51


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["nope.mcap"], "no such file"),
        (["EMPTY"], "empty file"),
        (["TEXT"], "not an MCAP"),
        (["FLIGHT", "--speed", "0"], "--speed"),
        (["FLIGHT", "--udp", "localhost"], "bad UDP address"),
        (["FLIGHT", "--start", "5", "--end", "1"], "before --start"),
    ],
)
def test_cli_bad_input_one_line_exit_2(flight, tmp_path: Path, args, match) -> None:
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("not a log\n")
    subst = {
        "EMPTY": tmp_path / "empty.mcap",
        "TEXT": tmp_path / "text.mcap",
        "FLIGHT": flight.path,
        "nope.mcap": tmp_path / "nope.mcap",
    }
    res = runner.invoke(app, ["replay", *[str(subst.get(a, a)) for a in args]])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0]


def test_cli_reads_a_truncated_log_and_says_so(flight, tmp_path: Path) -> None:
    data = flight.path.read_bytes()
    p = tmp_path / "killed.mcap"
    p.write_bytes(data[: len(data) - 2000])
    res = runner.invoke(app, ["replay", str(p)])
    assert res.exit_code == 0, res.output
    assert "recovered a truncated log" in res.stderr
    assert "(mcap, recovered)" in res.output


_MAVUTIL_CLIENT = """
import json, sys, time
from pymavlink import mavutil
port, expected = int(sys.argv[1]), int(sys.argv[2])
m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
print("ready", flush=True)
counts, last, deadline = {}, None, time.time() + 30
while time.time() < deadline and sum(counts.values()) < expected:
    msg = m.recv_match(blocking=True, timeout=0.5)
    if msg is None or msg.get_type() == "BAD_DATA":
        continue
    counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    if msg.get_type() == "LOCAL_POSITION_NED":
        last = [msg.x, msg.y, msg.z]
print(json.dumps({"counts": counts, "last": last, "mode": m.flightmode}), flush=True)
"""


@pytest.mark.system
def test_a_mavproxy_style_client_watches_the_replay(flight, free_udp_port: int) -> None:
    """pymavlink's mavutil (MAVProxy's link layer) receives the re-stream and decodes it."""
    import json
    import os
    import subprocess
    import sys

    log = replay.open_log(flight.path)
    frames = replay.mavlink_frames(log, 7.0, 11.0)  # the window includes the switch to LAND
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.Popen(
        [sys.executable, "-c", _MAVUTIL_CLIENT, str(free_udp_port), str(len(frames))],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        res = runner.invoke(
            app,
            [
                "replay",
                str(flight.path),
                "--udp",
                f"udpout://127.0.0.1:{free_udp_port}",
                "--speed",
                "8",
                "--start",
                "7",
                "--end",
                "11",
            ],
        )
        assert res.exit_code == 0, res.output
        out = json.loads(proc.stdout.readline())
    finally:
        proc.kill()
        proc.wait(10)
    parser = mavlink.MAVLink(None)
    want: dict[str, int] = {}
    for _, raw in frames:
        name = parser.decode(bytearray(raw)).get_type()
        want[name] = want.get(name, 0) + 1
    assert out["counts"] == want
    assert out["mode"] == "LAND"  # mavutil's own PX4 custom_mode decoding of our heartbeats
    pos = [
        m
        for m in (parser.decode(bytearray(r)) for _, r in frames)
        if m.get_type() == "LOCAL_POSITION_NED"
    ][-1]
    assert out["last"] == [pos.x, pos.y, pos.z]
