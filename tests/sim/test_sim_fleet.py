"""``sim.fleet``: several vehicles on one physics thread and one io thread.

Each vehicle must stay its own MAVLink endpoint: checked with pymavlink ground stations (an
independent MAVLink implementation, ``vehicle_rig.Gcs``), one per vehicle. The scheduler's point,
a number of wake-ups that does not grow with the fleet, is checked as a count, not a time.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from vehicle_rig import Gcs, M

from links.messages import FlightMode, Setpoint
from sim.autopilot import Autopilot, AutopilotConfig
from sim.commander import Conditions, Result
from sim.fleet import FleetScheduler


def _fleet(n: int, speed: float) -> tuple[list[Autopilot], list[Gcs]]:
    aps, gcss = [], []
    for i in range(n):
        gcs = Gcs()
        ap = Autopilot(
            AutopilotConfig(
                links=(f"127.0.0.1:{gcs.port}",),
                speed=speed,
                system_id=1 + i,
                start_position_ned_m=(3.0 * i, 0.0, 0.0),
            )
        )
        ap.add_link(f"127.0.0.1:{gcs.port}", bind="127.0.0.1:0")
        aps.append(ap)
        gcss.append(gcs)
    return aps, gcss


def test_fleet_vehicles_are_separate_endpoints_on_two_shared_threads() -> None:
    aps, gcss = _fleet(3, speed=2.0)
    before = threading.active_count()
    fleet = FleetScheduler(aps)
    try:
        fleet.start()
        # Two threads for the whole fleet, whatever its size (each vehicle alone starts two).
        assert threading.active_count() == before + 2
        assert fleet.running
        for i, gcs in enumerate(gcss):
            hb = gcs.wait("HEARTBEAT", 10.0)
            assert hb.get_srcSystem() == 1 + i
            pos = gcs.wait("LOCAL_POSITION_NED", 5.0)
            assert pos.get_srcSystem() == 1 + i
            assert pos.x == pytest.approx(3.0 * i, abs=0.05)
        # Arm vehicle 2 through its own link; 1 and 3 stay disarmed.
        gcs2 = gcss[1]
        gcs2.mav.command_long_send(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs2.wait("COMMAND_ACK", 5.0, lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.get_srcSystem() == 2 and ack.result == M.MAV_RESULT_ACCEPTED
        armed = M.MAV_MODE_FLAG_SAFETY_ARMED
        gcs2.wait("HEARTBEAT", 5.0, lambda m: bool(m.base_mode & armed))
        for gcs in (gcss[0], gcss[2]):
            assert not gcs.wait("HEARTBEAT", 5.0).base_mode & armed
        assert [ap.commander.armed for ap in aps] == [False, True, False]
        # Every vehicle's clock runs (generous: at least half the speed asked for).
        t0 = [ap.runner.sim_t_s for ap in aps]
        w0 = time.monotonic()
        time.sleep(1.0)
        wall = time.monotonic() - w0
        for ap, t in zip(aps, t0, strict=True):
            assert ap.runner.sim_t_s - t > 0.5 * 2.0 * wall
        # A link opened while the fleet runs is served too (the io thread rebuilds its set).
        extra = Gcs()
        try:
            aps[2].add_link(f"127.0.0.1:{extra.port}", bind="127.0.0.1:0")
            assert extra.wait("HEARTBEAT", 5.0).get_srcSystem() == 3
        finally:
            extra.close()
    finally:
        fleet.stop()
        for gcs in gcss:
            gcs.close()
    assert not fleet.running and threading.active_count() == before
    assert fleet.errors == 0, fleet.last_error
    for ap in aps:
        s = ap.stats()
        assert s["physics_errors"] == 0 and s["io_errors"] == 0, ap.last_handler_error
        assert all(link.endpoint.fileno() == -1 for link in ap.links)


def test_physics_wakeups_do_not_grow_with_the_fleet() -> None:
    # Six vehicles at 500 Hz: per-vehicle threads would wake about six times per physics
    # period; the shared thread steps every vehicle within half a step of its time at once,
    # so it wakes at most about twice per period (fewer on a loaded machine, where each wake
    # catches up several steps).
    aps, gcss = _fleet(6, speed=1.0)
    fleet = FleetScheduler(aps)
    try:
        fleet.start()
        time.sleep(0.5)
        w0, s0 = fleet.physics_wakeups, [ap.runner.steps for ap in aps]
        time.sleep(2.0)
        wakes = fleet.physics_wakeups - w0
        steps = [ap.runner.steps - s for ap, s in zip(aps, s0, strict=True)]
    finally:
        fleet.stop()
        for gcs in gcss:
            gcs.close()
    assert min(steps) > 0
    periods = max(steps)  # physics periods that passed (the busiest vehicle's steps)
    assert wakes <= 3 * periods, (wakes, steps)
    assert wakes < sum(steps) / 2, (wakes, steps)


def test_a_fleet_vehicle_waits_for_its_offboard_stream_at_a_speed_factor() -> None:
    # The lockstep of a vehicle on its own threads (sim.runner.PhysicsRunner.lockstep_pass):
    # at speed > 1 in OFFBOARD its clock waits for the next setpoint, at most
    # STREAM_WAIT_MAX_WALL_S per setpoint; a fleet vehicle must keep it, and only its own clock
    # may stop (vehicle 2, not in OFFBOARD, runs on).
    speed = 8.0
    aps, gcss = _fleet(2, speed=speed)
    ap = aps[0]
    t_s = ap.vehicle.state.t_s
    ap.navigator.offboard_setpoint(Setpoint.hold(np.array([0.0, 0.0, -1.0]), 0.0, t_s), t_s)
    assert ap.commander.request_arm(Conditions(landed=True), t_s) is Result.ACCEPTED
    ok = Conditions(landed=True, offboard_signal=True)
    assert ap.commander.request_mode(FlightMode.OFFBOARD, ok, t_s) is Result.ACCEPTED
    fleet = FleetScheduler(aps)
    try:
        fleet.start()
        time.sleep(1.0)
        waiting, running = aps[0].runner.sim_t_s, aps[1].runner.sim_t_s
        # Waiting from half the extrapolation cap (0.05 s) on; the other ran ~8 s.
        assert waiting < 0.3 < 2.0 < running, (waiting, running)
        assert ap.commander.mode is FlightMode.OFFBOARD
        # A setpoint arrives: the clock runs on to the next wait.
        gcss[0].mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000, 0.0, 0.0, -1.0,
            0, 0, 0, 0, 0, 0, 0, 0,
        )
        deadline = time.monotonic() + 1.5
        while ap.runner.sim_t_s < waiting + 0.02 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert waiting + 0.02 <= ap.runner.sim_t_s < 0.6, (waiting, ap.runner.sim_t_s)
        assert ap.commander.mode is FlightMode.OFFBOARD
        # A sender that stopped: the wait is bounded, then the offboard-loss failsafe acts.
        deadline = time.monotonic() + 15.0
        while ap.commander.mode is FlightMode.OFFBOARD and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ap.commander.mode is not FlightMode.OFFBOARD
    finally:
        fleet.stop()
        for gcs in gcss:
            gcs.close()
    assert fleet.errors == 0, fleet.last_error


def test_fleet_needs_a_vehicle() -> None:
    with pytest.raises(ValueError, match="at least one vehicle"):
        FleetScheduler([])


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--count", "2", "--scheduler", "bogus"], "--scheduler"),
        (["--processes", "2"], "--processes splits a fleet"),
        (["--count", "2", "--processes", "3"], "--processes must be within 1..2"),
    ],
)
def test_sim_fleet_options_are_checked_in_one_line(args: list[str], needle: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "mission", "sim", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr


def _free_block(n: int) -> int:
    """A base port with n consecutive free loopback UDP ports (bound, then released)."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = int(s.getsockname()[1])
        if base + n > 65535:
            continue
        socks = []
        try:
            for port in range(base, base + n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError("no block of free UDP ports")


@pytest.mark.system
def test_sim_count_3_on_2_processes_keeps_each_instance() -> None:
    from pymavlink import mavutil

    base = _free_block(3)
    cmd = [sys.executable, "-m", "mission", "sim", "--count", "3", "--processes", "2"]
    cmd += ["--udp", f"127.0.0.1:{base}", "--gcs", "none", "--bind", "127.0.0.1:0"]
    cmd += ["--path", "builtin", "--speed", "2", "--duration", "120"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        lines = []
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, "sim exited before it was ready"
            lines.append(line)
            if line.startswith("ready"):
                break
        assert lines[-1].startswith("ready: 3 vehicles"), lines
        assert sorted(ln.split()[2] for ln in lines[:-1]) == ["1", "2", "3"], lines
        # Each instance on its own port with its own system id and spawn point (3 m north each),
        # whichever process runs it.
        for i in range(3):
            conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + i}", source_system=250)
            try:
                hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=15)
                assert hb is not None and hb.get_srcSystem() == i + 1
                gp = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=10)
                assert gp is not None and gp.get_srcSystem() == i + 1
                # 3 m north of the previous one: latitude steps of 3 m / (111.2 km per degree).
                assert (gp.lat / 1e7 - 47.397742) * 111_200 == pytest.approx(3.0 * i, abs=0.2)
            finally:
                conn.close()
    finally:
        proc.terminate()
        _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert err.count("stopped at sim time") == 3, err
    assert err.count("fleet: one physics and one io thread") == 2, err
