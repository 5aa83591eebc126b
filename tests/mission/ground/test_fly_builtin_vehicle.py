"""End-to-end flights against the REAL built-in vehicle (``uavmission sim``) over loopback UDP.

Every test starts the vehicle as a child process and talks to it only through MAVLink on real
sockets. Oracles: the vehicle's own ground-truth MCAP log (``sim --log``), read back with the
official reader; the plan's trajectory; the MAVLink traffic in the ground log.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from links.logjson import STATE_SCHEMA
from links.transport import UdpEndpoint

REPO = Path(__file__).resolve().parents[3]
UAVMISSION = [sys.executable, "-m", "mission"]

pytestmark = pytest.mark.system


def _short_plan(path: Path) -> Path:
    """Three waypoints, ~4 s of optimal trajectory starting 1 m above the vehicle's home."""
    from mission.files.planjson import document_from_result, write_plan
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    wps = np.array([[0.0, 0.0, -1.0], [1.5, 0.5, -1.2], [2.5, 0.0, -1.0]])
    config = TrajConfig(speed_m_s=1.5, accel_m_s2=1.5)
    res = generate(Waypoints(wps), config)
    doc = document_from_result(Waypoints(wps), config, res)
    return write_plan(path, doc)


@pytest.fixture(scope="module")
def plan_path(tmp_path_factory) -> Path:
    return _short_plan(tmp_path_factory.mktemp("plan") / "short.json")


def _messages(path: Path, topics=None):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [(c.topic, m) for _s, c, m in reader.iter_messages(topics=topics)]


def _json(path: Path, topic: str) -> list[dict]:
    return [json.loads(m.data) for _t, m in _messages(path, [topic])]


def _figure(text: str, pattern: str) -> float:
    m = re.search(pattern, text)
    assert m, f"{pattern!r} not in:\n{text}"
    return float(m.group(1))


def test_main_job_offboard_flight_via_the_cli(tmp_path: Path, plan_path: Path) -> None:
    """``uavmission fly PLAN --udp``: built-in vehicle as a child, real time, over UDP."""
    log = tmp_path / "flight.mcap"
    out = subprocess.run(
        [
            *UAVMISSION,
            "fly",
            str(plan_path),
            "--udp",
            "--log",
            str(log),
            "--summary-json",
            str(tmp_path / "summary.json"),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    s = out.stdout
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert doc["outcome"] == "completed" and doc["log_path"] == str(log)
    assert doc["rms_tracking_error_m"] == pytest.approx(_figure(s, r"RMS ([0-9.]+) m"), abs=1e-3)
    assert "outcome: completed (offboard, PX4)" in s
    rms = _figure(s, r"RMS ([0-9.]+) m")
    worst = _figure(s, r"max ([0-9.]+) m over")
    # 1.5 m/s legs. Before the vehicle reconstructed the 50 Hz stream (sim.navigator) it chased
    # a held setpoint: RMS 0.29 m, max 0.55 m; now ~0.02 / 0.03 m (link timing is the rest).
    assert rms < 0.1 and worst < 0.2, s
    assert _figure(s, r"over (\d+) samples") > 50
    assert "setpoints:" in s and "log: " in s

    vehicle_log = tmp_path / "flight-vehicle.mcap"
    assert vehicle_log.is_file(), "the built-in vehicle wrote its ground truth beside the log"
    # Ground truth: the vehicle really flew the plan and ended on the ground, disarmed.
    truth = _json(vehicle_log, "/uav/state")
    pos = np.array([t["position_ned_m"] for t in truth])
    assert pos[:, 2].min() < -0.9 and np.max(pos[:, 0]) > 2.3
    assert truth[-1]["armed"] is False and abs(truth[-1]["position_ned_m"][2]) < 0.1

    # The ground log: vehicle traffic decoded per message, what was sent, state, plan.
    topics = {t for t, _m in _messages(log)}
    assert {
        "/mavlink/HEARTBEAT",
        "/mavlink/LOCAL_POSITION_NED",
        "/mavlink/COMMAND_ACK",
        "/mavlink/HOME_POSITION",
        "/mavlink_tx/SET_POSITION_TARGET_LOCAL_NED",
        "/mavlink_tx/COMMAND_LONG",
        "/uav/state",
        "/tf",
        "/uav/pose",
        "/uav/gps",
        "/plan/path",
        "/world/scene",
        "/log",
    } <= topics
    sp = _messages(log, ["/mavlink_tx/SET_POSITION_TARGET_LOCAL_NED"])
    payloads = [json.loads(m.data) for _t, m in sp]
    assert all(p["type_mask"] == 0x0800 and p["coordinate_frame"] == 1 for p in payloads)
    # Velocity and acceleration feed-forward were really sent (not just positions).
    assert max(abs(p["vx"]) for p in payloads) > 1.0 and max(abs(p["afx"]) for p in payloads) > 0.5
    # >= 50 Hz on the vehicle's clock (log_time = vehicle time) during the flight.
    t = np.array([m.log_time for _t, m in sp]) * 1e-9
    assert len(t) / (t[-1] - t[0]) > 48.0
    states = _json(log, "/uav/state")
    import jsonschema

    for st in states[::20]:
        jsonschema.validate(st, STATE_SCHEMA)
    errs = [x["tracking_error_m"] for x in states if x["tracking_error_m"] is not None]
    assert len(errs) > 50 and max(errs) < 0.2
    _validate_whole_log(log)
    _validate_whole_log(vehicle_log)


def _validate_whole_log(path: Path) -> None:
    """Every message of a real flight's log: CRCs, Foxglove protobuf decoded from the file's own
    descriptors, json validated against its channel's schema."""
    import jsonschema
    from mcap.decoder import DecoderFactory as JsonFactory
    from mcap_protobuf.decoder import DecoderFactory

    class _Json(JsonFactory):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None

    validators: dict[int, jsonschema.Draft202012Validator] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory(), _Json()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            counts[schema.name] = counts.get(schema.name, 0) + 1
            if schema.encoding == "protobuf":
                assert schema.name.startswith("foxglove.")
                assert decoded.DESCRIPTOR.full_name == schema.name
            else:
                v = validators.get(channel.id)
                if v is None:
                    v = validators[channel.id] = jsonschema.Draft202012Validator(
                        json.loads(schema.data)
                    )
                v.validate(decoded)
    assert counts.get("foxglove.FrameTransform", 0) > 50 and counts.get("uav.State", 0) > 50


def test_mission_mode_flight_visits_every_waypoint(tmp_path: Path, plan_path: Path) -> None:
    """``--mode mission`` at 3x real time: upload, start, follow, land, disarm."""
    log = tmp_path / "mission.mcap"
    out = subprocess.run(
        [
            *UAVMISSION,
            "fly",
            str(plan_path),
            "--udp",
            "--mode",
            "mission",
            "--speed",
            "3",
            "--log",
            str(log),
            "--quiet",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "outcome: completed (mission, PX4)" in out.stdout
    miss = re.search(r"closest approach to each waypoint: ([0-9., ]+) m", out.stdout)
    assert miss, out.stdout
    values = [float(x) for x in miss.group(1).split(",")]
    assert len(values) == 3 and max(values) < 0.5, out.stdout  # acceptance radius 0.3 m
    # The upload on the wire: COUNT, one ITEM_INT per requested seq, ACCEPTED.
    count = _json(log, "/mavlink_tx/MISSION_COUNT")[-1]["count"]
    items = _json(log, "/mavlink_tx/MISSION_ITEM_INT")
    assert sorted({i["seq"] for i in items}) == list(range(count))
    assert [a["type"] for a in _json(log, "/mavlink/MISSION_ACK")] == [0]
    cmds = [i["command"] for i in sorted(items, key=lambda i: i["seq"])]
    assert cmds[0] == 22 and cmds[1] == 178 and cmds[-1] == 21  # takeoff, speed, ..., land
    assert all(i["frame"] == 3 or i["command"] == 178 for i in items)  # never LOCAL_NED
    reached = {r["seq"] for r in _json(log, "/mavlink/MISSION_ITEM_REACHED")}
    assert {0, count - 2} <= reached
    truth = _json(tmp_path / "mission-vehicle.mcap", "/uav/state")
    assert {t["mode"] for t in truth} >= {"MISSION"}
    assert truth[-1]["armed"] is False
    end = np.array(truth[-1]["position_ned_m"])
    assert np.linalg.norm(end[:2] - [2.5, 0.0]) < 0.5  # landed at the last waypoint


def _builtin(tmp_path: Path, plan_path: Path, speed: float, stem: str, start_at_plan=True):
    from mission.commands.fly import BuiltinVehicle

    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    vehicle = BuiltinVehicle(
        ep.local_address[1], speed, plan_path, tmp_path, stem, start_at_plan=start_at_plan
    )
    return ep, vehicle


def test_link_lost_mid_flight_is_reported_and_the_log_kept(tmp_path: Path, plan_path: Path) -> None:
    from mission.commands.fly import _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, fly

    ep, vehicle = _builtin(tmp_path, plan_path, 2.0, "lost")
    killed_at: list[float] = []

    def on_phase(phase: str) -> None:
        if phase == "trajectory" and not killed_at:
            # The vehicle vanishes half a second into the trajectory (wall time).
            def kill() -> None:
                vehicle.proc.send_signal(signal.SIGKILL)
                killed_at.append(time.monotonic())

            threading.Timer(0.5, kill).start()

    log = tmp_path / "lost.mcap"
    summaries = []
    try:
        with pytest.raises(FlightError, match=r"link lost: nothing from the vehicle for 3\.\d s"):
            fly(
                f"udpin://127.0.0.1:{ep.local_address[1]}",
                _load_plan(plan_path),
                log,
                # Give up as soon as the link is declared lost (the default waits 10 s for it).
                FlightOptions(clock_rate=2.0, status=False, link_wait_s=3.0),
                endpoint=ep,
                startup_allowance_s=60.0,
                on_phase=on_phase,
                on_summary=summaries.append,
            )
        detected = time.monotonic()
    finally:
        vehicle.stop()
    assert killed_at and 2.9 < detected - killed_at[0] < 6.0
    assert summaries and summaries[0].outcome.startswith("failed: link lost")
    assert summaries[0].tracking_samples > 0  # what was flown is still summarised
    # The ground log is complete (closed normally) and says what happened.
    with open(log, "rb") as f:
        n = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
    assert n > 100
    texts = [m.data for _t, m in _messages(log, ["/log"])]
    assert any(b"link lost" in t for t in texts)


def test_refusals_come_with_the_vehicle_reason(tmp_path: Path, plan_path: Path) -> None:
    """Mode change and arming refused by the real vehicle: the STATUSTEXT reason is shown."""
    from links.log import McapLogger
    from mission.commands.fly import _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, Session, SetpointStreamer, VehicleLink
    from mission.ground.offboard import setpoint_message

    ep, vehicle = _builtin(tmp_path, plan_path, 1.0, "refuse")
    logger = McapLogger(tmp_path / "refuse.mcap", "ground")
    link = VehicleLink(ep, logger)
    session = Session(link, _load_plan(plan_path), FlightOptions(status=False), logger)
    session.startup_allowance_s = 60.0
    link.start()
    try:
        session.connect()
        session.check_health()
        # OFFBOARD without a setpoint stream: PX4 (and the vehicle) refuse it.
        with pytest.raises(FlightError, match=r"refused mode OFFBOARD.*no offboard setpoint"):
            session.set_mode("OFFBOARD")
        # OFFBOARD on the ground, then the stream stops: arming in it is refused.
        session.record.hold_setpoint((np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3), 0.0))
        streamer = SetpointStreamer(50.0, link.send, lambda: setpoint_message(session))
        streamer.start()
        time.sleep(0.5)
        session.set_mode("OFFBOARD")
        streamer.stop()
        time.sleep(1.5)
        with pytest.raises(FlightError, match=r"arming refused by the vehicle .*Arming denied"):
            session.arm()
    finally:
        link.close()
        logger.close()
        vehicle.stop()


def _fly_into_the_trajectory(
    tmp_path: Path, plan_path: Path, log: Path
) -> tuple[subprocess.Popen[str], list[str], threading.Thread]:
    """``fly PLAN --udp --speed 2`` as a child, returned once its stderr says the trajectory
    started (stderr lines collected by a reader thread)."""
    proc = subprocess.Popen(
        [*UAVMISSION, "fly", str(plan_path), "--udp", "--speed", "2", "--log", str(log)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + 120
    while not any(" trajectory " in x for x in lines):
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            raise AssertionError("".join(lines))
        time.sleep(0.1)
    return proc, lines, reader


def test_ctrl_c_holds_lands_and_closes_the_log(tmp_path: Path, plan_path: Path) -> None:
    log = tmp_path / "int.mcap"
    proc, lines, reader = _fly_into_the_trajectory(tmp_path, plan_path, log)
    try:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)  # (communicate() would race the reader thread for stderr)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=5)
    assert proc.stdout is not None
    stdout = proc.stdout.read()
    err = "".join(lines)
    assert proc.returncode == 130, err
    assert "interrupted: held, landed and disarmed" in err
    assert "Traceback" not in err
    assert "outcome: interrupted" in stdout
    texts = [m.data for _t, m in _messages(log, ["/log"])]
    assert any(b"interrupted by the user" in t for t in texts)
    # HOLD may last less than one 50 Hz truth sample (the vehicle heartbeats the mode change
    # at once, and fly commands LAND when it hears it): judge by the heartbeats fly received.
    # PX4's custom_mode: main mode in bits 16-23 (6 OFFBOARD, 4 AUTO), sub mode in 24-31 (3
    # LOITER, i.e. HOLD).
    px4_modes = [
        ((hb["custom_mode"] >> 16) & 0xFF, (hb["custom_mode"] >> 24) & 0xFF)
        for hb in _json(log, "/mavlink/HEARTBEAT")
    ]
    assert (6, 0) in px4_modes, px4_modes
    assert (4, 3) in px4_modes[px4_modes.index((6, 0)) :], px4_modes
    truth = _json(tmp_path / "int-vehicle.mcap", "/uav/state")
    assert truth[-1]["armed"] is False


def test_a_second_ctrl_c_skips_the_landing_wait(tmp_path: Path, plan_path: Path) -> None:
    """Both Ctrl-Cs act where fly polls for them (``Session.poll_interrupt``), the second one
    inside the HOLD-and-land the first started: exit 130, "interrupted twice", log closed."""
    log = tmp_path / "int2.mcap"
    proc, lines, reader = _fly_into_the_trajectory(tmp_path, plan_path, log)
    try:
        proc.send_signal(signal.SIGINT)
        time.sleep(0.3)  # the vehicle lands in seconds at 2x: the second one finds it landing
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=5)
    err = "".join(lines)
    assert proc.returncode == 130, err
    assert "interrupted twice: landing commanded, not waited for" in err
    assert "Traceback" not in err
    texts = [m.data for _t, m in _messages(log, ["/log"])]  # closed: the reader checks CRCs
    assert any(b"interrupted by the user" in t for t in texts)


def test_newcomers_first_command_plans_and_flies_the_default_scenario(tmp_path: Path) -> None:
    """``uavmission fly --udp`` with no plan: the indoor scenario is planned (shipped DQN on the
    map), written beside the log under runs/, flown on the built-in vehicle (4x here)."""
    out = subprocess.run(
        [*UAVMISSION, "fly", "--udp", "--speed", "4", "--quiet"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "planned the default indoor scenario" in out.stderr
    assert "outcome: completed (offboard, PX4)" in out.stdout
    logs = sorted((tmp_path / "runs").glob("flight-*.mcap"))
    names = {p.name for p in logs}
    flight = [p for p in logs if not p.name.endswith("-vehicle.mcap")]
    assert len(flight) == 1 and flight[0].name.replace(".mcap", "-vehicle.mcap") in names
    plan = json.loads(flight[0].with_name(flight[0].stem + "-plan.json").read_text())
    assert plan["map"]["name"] and plan["planner"]["used"] in ("dqn", "astar")
    # The plan inside the log is the plan that was flown; the scene shows the room.
    with open(flight[0], "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        att = next(a for a in reader.iter_attachments() if a.name == "plan.json")
        assert json.loads(att.data)["waypoints"] == plan["waypoints"]
    assert _messages(flight[0], ["/world/scene"])
    goal = np.array(plan["waypoints"][-1])
    truth = _json(flight[0].with_name(flight[0].stem + "-vehicle.mcap"), "/uav/state")
    end = np.array(truth[-1]["position_ned_m"])
    assert np.linalg.norm(end[:2] - goal[:2]) < 0.5 and truth[-1]["armed"] is False


def test_serial_link_flight_through_a_pty_bridge(tmp_path: Path, plan_path: Path) -> None:
    """``--serial``: the session over a pseudo-terminal, bridged byte-wise to the vehicle's UDP.

    The pty merges and splits frames as a radio's serial port does; the endpoint's stream
    decoding (pymavlink's parser) must cope.
    """
    import os

    from links.codec import MavlinkCodec
    from links.transport import open_endpoint
    from mission.commands.fly import _load_plan
    from mission.ground import FlightOptions, fly

    bridge = MavlinkCodec(0, 0)  # only re-frames the ground's bytes for the UDP side
    ep, vehicle = _builtin(tmp_path, plan_path, 3.0, "serial")
    master, slave = os.openpty()
    stop = threading.Event()
    peer: list[tuple[str, int]] = []

    def vehicle_to_serial() -> None:
        while not stop.is_set():
            got = ep.recv(timeout_s=0.1)
            if got is not None:
                if not peer:
                    peer.append(got[1])
                # Split frames across writes at arbitrary points (as a radio's UART does).
                for k in range(0, len(got[0]), 37):
                    os.write(master, got[0][k : k + 37])

    def serial_to_vehicle() -> None:
        import select

        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.1)
            if r and peer:
                # The UDP side wants whole frames per datagram (as MAVProxy re-frames).
                for msg in bridge.decode_stream(os.read(master, 4096)):
                    ep.send_to(bytes(msg.get_msgbuf()), peer[0])

    threads = [
        threading.Thread(target=f, daemon=True) for f in (vehicle_to_serial, serial_to_vehicle)
    ]
    for t in threads:
        t.start()
    serial = open_endpoint(f"serial://{os.ttyname(slave)}:115200")
    try:
        summary = fly(
            "serial",
            _load_plan(plan_path),
            tmp_path / "serial.mcap",
            FlightOptions(clock_rate=3.0, status=False, connect_timeout_s=60.0),
            endpoint=serial,
        )
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2)
        vehicle.stop()
        ep.close()
        os.close(master)
        os.close(slave)
    assert summary.outcome == "completed"
    assert summary.rms_tracking_error_m < 0.35 and summary.tracking_samples > 30


def test_existing_vehicle_by_udpout_with_its_clock_measured(
    tmp_path: Path, plan_path: Path
) -> None:
    """A vehicle already running (3x real time) reached by ``--udp udpout://``: the ground speaks
    first, measures the vehicle's clock rate from time_boot_ms and streams 50 Hz of *its* time."""
    import socket

    def free_port() -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])

    api, bind = free_port(), free_port()
    sim = subprocess.Popen(
        [*UAVMISSION, "sim", "--udp", f"127.0.0.1:{api}", "--bind", f"127.0.0.1:{bind}",
         "--gcs", "none", "--speed", "3"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert sim.stdout is not None
        assert sim.stdout.readline().startswith("ready"), "the vehicle did not start"
        out = subprocess.run(
            [*UAVMISSION, "fly", str(plan_path), "--udp", f"udpout://127.0.0.1:{bind}",
             "--log", str(tmp_path / "ext.mcap"), "--quiet"],
            cwd=tmp_path, capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    finally:
        sim.send_signal(signal.SIGINT)
        try:
            sim.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sim.kill()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "outcome: completed (offboard, PX4)" in out.stdout
    rate = _figure(out.stdout, r"setpoints: \d+ at ([0-9.]+) Hz")
    assert 120.0 < rate < 160.0, out.stdout  # 50 Hz of vehicle time at 3x (150 Hz wall)
    assert _figure(out.stdout, r"RMS ([0-9.]+) m") < 0.35
    texts = [
        m.data.decode(errors="replace") for _t, m in _messages(tmp_path / "ext.mcap", ["/log"])
    ]
    measured = [
        float(m.group(1)) for t in texts if (m := re.search(r"clock runs at ([0-9.]+)x", t))
    ]
    assert measured and abs(measured[0] - 3.0) < 0.1, texts


def _process_alive(pid: int) -> bool:
    """True while ``pid`` runs; an exited child that nobody has reaped yet (a zombie: its
    parent, the killed ground station, is gone and this sandbox's init may not reap) is dead."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def test_sigkill_of_the_ground_mid_flight_leaves_a_recoverable_log(
    tmp_path: Path, plan_path: Path
) -> None:
    """``kill -9`` of ``uavmission fly`` during the trajectory: the log loses at most about a
    second and the recovery path restores a complete file; the vehicle does not outlive it."""
    import os

    from links.logrecover import recover_log

    log = tmp_path / "k.mcap"
    proc = subprocess.Popen(
        [*UAVMISSION, "fly", str(plan_path), "--udp", "--log", str(log)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while not any(" trajectory " in x for x in lines):
            assert time.monotonic() < deadline and proc.poll() is None, "".join(lines)
            time.sleep(0.05)
        time.sleep(1.0)  # one second into the trajectory
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=5)
    started = re.search(r"built-in vehicle \(pid (\d+)", "".join(lines))
    assert started, "".join(lines)
    pid = int(started.group(1))
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:  # the vehicle got SIGTERM from the kernel and stops
        if not _process_alive(pid):
            break
        time.sleep(0.2)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the built-in vehicle outlived its killed ground station")
    # Its stop line comes after its log is closed: a vehicle gone without it was killed (or
    # failed) before that, and its log has no footer. (One SIGKILL of the multi-threaded ground
    # station reaches it as several SIGTERMs, one per reparenting: see mission.commands.sim.)
    out = (tmp_path / "k-vehicle.txt").read_text(errors="replace")
    assert "stopped at sim time" in out, f"the vehicle did not stop in order: {out[-2000:]}"

    fixed = tmp_path / "k-fixed.mcap"
    rep = recover_log(log, fixed)
    assert not rep.complete, rep
    ground = [m.log_time for _t, m in _messages(fixed, ["/mavlink/LOCAL_POSITION_NED"])]
    truth = _json(tmp_path / "k-vehicle.mcap", "/uav/state")
    # The vehicle's own log runs until the kernel stopped it, right after the kill.
    truth_end_ns = truth[-1]["t_s"] * 1e9
    lost_s = (truth_end_ns - ground[-1]) * 1e-9
    print(f"ground log lost {lost_s:.2f} s at the SIGKILL")
    # (The truth is sampled at 50 Hz, so its last sample may precede the last telemetry a bit.)
    assert -0.05 <= lost_s < 1.5, f"lost {lost_s:.2f} s"
    with open(fixed, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        assert [a.name for a in r.iter_attachments()] == ["plan.json"]
        assert any(b"trajectory start" in m.data for _s, _c, m in r.iter_messages(topics=["/log"]))


def test_plan_with_a_geodetic_origin_is_flown_where_it_is_on_earth(tmp_path: Path) -> None:
    """plan.json with an ``origin`` 5 m north and 3 m west of the vehicle's home (PX4 SITL's,
    the vehicle not told about the plan): the flight is shifted by exactly that in the
    vehicle's frame (NED -> WGS-84 -> NED through pymap3d)."""
    from links.geo import PX4_SITL_HOME, ned_to_geodetic
    from mission.commands.fly import _load_plan
    from mission.ground import FlightOptions, fly

    plan = json.loads(_short_plan(tmp_path / "p.json").read_text())
    lat, lon, alt = ned_to_geodetic(PX4_SITL_HOME, [5.0, -3.0, 0.0])
    plan["origin"] = {"lat_deg": float(lat), "lon_deg": float(lon), "alt_amsl_m": float(alt)}
    geo = tmp_path / "geo.json"
    geo.write_text(json.dumps(plan))
    ep, vehicle = _builtin(tmp_path, geo, 3.0, "geo", start_at_plan=False)
    try:
        summary = fly(
            "udpin://",
            _load_plan(geo),
            tmp_path / "geo.mcap",
            FlightOptions(clock_rate=3.0, status=False),
            endpoint=ep,
            startup_allowance_s=60.0,
        )
    finally:
        vehicle.stop()
    assert summary.outcome == "completed" and summary.rms_tracking_error_m < 0.35
    truth = _json(tmp_path / "geo-vehicle.mcap", "/uav/state")
    flown = np.array([t["position_ned_m"] for t in truth if t["mode"] == "OFFBOARD"])
    # The plan's last waypoint (2.5, 0, -1) lands at (7.5, -3, -1) in the vehicle's frame.
    end = np.array(truth[-1]["position_ned_m"])
    np.testing.assert_allclose(end[:2], [7.5, -3.0], atol=0.3)
    assert np.min(np.linalg.norm(flown - [5.0, -3.0, -1.0], axis=1)) < 0.3  # first waypoint


def test_signed_link_flies_and_a_wrong_key_is_named(tmp_path: Path, plan_path: Path) -> None:
    """``--signing-key``: every frame both ways is signed (MAVLink 2, links.codec); a ground
    with another key hears only rejected frames and says so."""
    key = tmp_path / "key.txt"
    key.write_text("correct horse battery staple\n")
    out = subprocess.run(
        [*UAVMISSION, "fly", str(plan_path), "--udp", "--speed", "3", "--signing-key", str(key),
         "--log", "signed.mcap", "--quiet"],
        cwd=tmp_path, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    import base64

    for topic in ("/mavlink/HEARTBEAT", "/mavlink_tx/SET_POSITION_TARGET_LOCAL_NED"):
        raws = [base64.b64decode(p["_raw"]) for p in _json(tmp_path / "signed.mcap", topic)]
        assert raws and all(r[0] == 0xFD and r[2] & 0x01 and len(r) > 13 for r in raws)

    from mission.commands.fly import _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, fly

    ep, vehicle = _builtin(tmp_path, plan_path, 1.0, "wrongkey")
    try:
        with pytest.raises(FlightError, match=r"wrong signature and \d+ none; use the vehicle"):
            fly(
                "udpin://",
                _load_plan(plan_path),
                tmp_path / "wrong.mcap",
                FlightOptions(status=False, connect_timeout_s=4.0, signing_key=b"k" * 32),
                endpoint=ep,
                startup_allowance_s=60.0,
            )
    finally:
        vehicle.stop()
