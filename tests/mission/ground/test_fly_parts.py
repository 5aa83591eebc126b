"""Parts of the flight session that need no vehicle: geometry, the setpoint stream, CLI errors."""

from __future__ import annotations

import itertools
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from mcap.reader import make_reader

from links.codec import MavlinkCodec
from mission.ground import SetpointStreamer, path_deviation_m

REPO = Path(__file__).resolve().parents[3]
UAVMISSION = [sys.executable, "-m", "mission"]


def write_short_plan(path: Path) -> Path:
    """A 3-waypoint plan.json made by the real generator (about 4 s of trajectory)."""
    from mission.files.planjson import document_from_result, write_plan
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    wps = np.array([[0.0, 0.0, -1.0], [1.5, 0.5, -1.2], [2.5, 0.0, -1.0]])
    config = TrajConfig(speed_m_s=1.5, accel_m_s2=1.5)
    res = generate(Waypoints(wps), config)
    doc = document_from_result(Waypoints(wps), config, res)
    return write_plan(path, doc)


_coord = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    arrays(np.float64, st.tuples(st.integers(1, 6), st.just(3)), elements=_coord),
    arrays(np.float64, st.tuples(st.integers(1, 5), st.just(3)), elements=_coord),
)
def test_path_deviation_is_the_distance_to_the_polyline(path, points) -> None:
    got = path_deviation_m(points, path)
    # Oracle: dense sampling of every segment (an upper bound converging to the distance).
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    if len(path) == 1:
        dense = path
    else:
        dense = np.vstack([a + s * (b - a) for a, b in itertools.pairwise(path)])
    brute = np.min(np.linalg.norm(points[:, None, :] - dense[None], axis=2), axis=1)
    seg = max(float(np.max(np.linalg.norm(np.diff(path, axis=0), axis=1), initial=0.0)), 1e-9)
    assert np.all(got <= brute + 1e-9)
    assert np.all(brute - got <= seg / 2000 + 1e-9)


@pytest.mark.system
def test_setpoint_stream_rate_and_jitter_over_loopback() -> None:
    """50 Hz for 2 s to a real UDP socket: every setpoint arrives, the period error is small."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    codec = MavlinkCodec(245, 190)
    dest = rx.getsockname()

    def sample():
        return codec.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x0800, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    streamer = SetpointStreamer(50.0, lambda m: tx.sendto(codec.encode(m), dest), sample)
    streamer.start()
    time.sleep(2.0)
    streamer.stop()
    got = 0
    while True:
        try:
            data = rx.recv(2048)
        except TimeoutError:
            break
        got += len(codec.decode(data))
    rx.close()
    tx.close()
    n, rate, _p99_ms = streamer.stats()
    assert got == n and n >= 95
    # Absolute deadlines: the mean rate is exact even when single ticks are late.
    assert rate == pytest.approx(50.0, rel=0.02)
    periods = np.diff(streamer.send_times)
    err_ms = np.abs(periods - 0.02) * 1e3
    # The tail (p99) is the OS scheduler's on a loaded 2-core machine: bench/links.py measures
    # it over 60 s. Here: the typical tick is on time and no gap approaches PX4's 1 s offboard
    # loss timeout (nor even 0.2 s).
    assert np.median(err_ms) < 2.0, f"median period error {np.median(err_ms):.2f} ms"
    assert periods.max() < 0.2


@pytest.mark.system
def test_cli_without_a_vehicle_times_out_clearly(tmp_path: Path, free_udp_port: int) -> None:
    plan = write_short_plan(tmp_path / "plan.json")
    log = tmp_path / "nv.mcap"
    t0 = time.monotonic()
    out = subprocess.run(
        [
            *UAVMISSION,
            "fly",
            str(plan),
            "--udp",
            f"127.0.0.1:{free_udp_port}",
            "--timeout",
            "1.5",
            "--log",
            str(log),
            "--quiet",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 1, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("error: no vehicle: no HEARTBEAT on 127.0.0.1:")
    assert "within 2 s" in last or "within 1 s" in last
    assert "Traceback" not in out.stderr
    assert time.monotonic() - t0 < 60
    # The (empty) flight log is complete and carries the plan.
    with open(log, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert [a.name for a in reader.iter_attachments()] == ["plan.json"]
        texts = [m.data for _s, c, m in reader.iter_messages(topics=["/log"])]
        assert texts, "the failure is logged on /log"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--udp", "--mode", "sideways"], "--mode must be offboard or mission"),
        (["--udp", "--speed", "0"], "--speed must be within"),
        (["--udp", "bogus://1.2.3.4:5"], "unsupported connection URL"),
        (["--udp", "127.0.0.1:notaport"], "bad address"),
        (["127.0.0.1:14540"], "needs --udp in front of it"),
        ([], "say how to reach the vehicle"),
        (["--udp", "--log", "x.txt"], "--log must end in .mcap"),
        (["--udp", "serial:///dev/ttyUSB0:57600"], "is a serial port: fly over it with --serial"),
        (["--serial", "serial://:57600"], "bad serial URL"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(tmp_path: Path, monkeypatch, args, message) -> None:
    from typer.testing import CliRunner

    from mission.cli import app

    plan = write_short_plan(tmp_path / "plan.json")
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["fly", str(plan), *args])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[-1].startswith("error: ") and message in lines[-1], result.stderr
    assert result.exception is None or isinstance(result.exception, SystemExit)


def test_cli_missing_serial_device_is_one_line_exit_1(tmp_path: Path, monkeypatch) -> None:
    from typer.testing import CliRunner

    from mission.cli import app

    plan = write_short_plan(tmp_path / "plan.json")
    monkeypatch.chdir(tmp_path)
    dev = str(tmp_path / "no-such-tty")
    result = CliRunner().invoke(app, ["fly", str(plan), "--serial", dev, "--quiet"])
    assert result.exit_code == 1, result.output
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: cannot open serial device {dev}"), result.stderr
    assert result.exception is None or isinstance(result.exception, SystemExit)


def test_cli_missing_plan_file(tmp_path: Path, monkeypatch) -> None:
    from typer.testing import CliRunner

    from mission.cli import app

    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["fly", str(tmp_path / "none.json"), "--udp"])
    assert result.exit_code == 2
    assert "does not exist" in result.stderr.strip().splitlines()[-1]


