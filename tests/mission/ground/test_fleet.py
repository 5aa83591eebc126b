"""Fleets on the wire: ``uavmission sim --count N`` as PX4 SITL instances, flown by ``fly``.

Oracles: PX4's own port arithmetic (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``, written
out again here), pymap3d for the spawn points, pymavlink and MAVSDK as independent clients, and
the flights' MCAP logs read back with the official reader.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from links.geo import PX4_SITL_HOME

UAVMISSION = [sys.executable, "-m", "mission"]


def test_instances_follow_px4_rc_mavlink() -> None:
    from mission.sitl import Px4Instance

    for i in range(0, 20):
        inst = Px4Instance(i)
        # px4-rc.mavlink: udp_offboard_port_local=$((14580+px4_instance)), ..._remote=
        # $((14540+px4_instance)) and 14549 above instance 9, udp_gcs_port_local=
        # $((18570+px4_instance)); rcS: MAV_SYS_ID=$((px4_instance+1)).
        assert inst.system_id == i + 1
        assert inst.api_local_port == 14580 + i
        assert inst.api_remote_port == (14540 + i if i <= 9 else 14549)
        assert inst.gcs_local_port == 18570 + i
        assert inst.gcs_remote_port == 14550
        lat, lon, alt = pymap3d.ned2geodetic(
            3.0 * i, 0.0, 0.0, PX4_SITL_HOME.lat_deg, PX4_SITL_HOME.lon_deg, 488.0
        )
        h = inst.home(PX4_SITL_HOME)
        assert (h.lat_deg, h.lon_deg, h.alt_amsl_m) == pytest.approx((lat, lon, alt), abs=1e-9)
    with pytest.raises(ValueError):
        Px4Instance(-1)


def _free_block(n: int) -> int:
    """A base port with n consecutive free loopback UDP ports (bound, then released)."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n > 65535:
            continue
        socks = []
        try:
            for p in range(base, base + n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError("no block of free UDP ports")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--count", "0"], "--count must be within 1..64"),
        (["--count", "2", "--instance", "1"], "not both"),
        (["--count", "2", "--plan", "x.json"], "give one --plan per vehicle"),
        (["--instance", "99"], "--instance must be within 0..63"),
        (["--count", "2", "--udp", "serial:///dev/ttyS0:57600"], "--udp"),
    ],
)
def test_sim_fleet_bad_options_are_one_line(args, needle) -> None:
    res = subprocess.run([*UAVMISSION, "sim", *args], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and needle in last, res.stderr


@pytest.mark.system
@pytest.mark.slow
def test_sim_count_3_each_vehicle_its_port_sysid_and_spawn_point(tmp_path: Path) -> None:
    from pymavlink import mavutil

    pytest.importorskip("mavsdk")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    base = _free_block(3)
    proc = subprocess.Popen(
        [
            *UAVMISSION,
            "sim",
            "--count",
            "3",
            "--udp",
            f"127.0.0.1:{base}",
            "--gcs",
            "none",
            "--bind",
            "127.0.0.1:0",
            "--path",
            "builtin",
            "--speed",
            "2",
            "--duration",
            "120",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, f"sim exited: {proc.stderr.read() if proc.stderr else ''}"
            lines.append(line)
            if line.startswith("ready"):
                break
        assert "ready: 3 vehicles" in lines[-1], lines
        # pymavlink, one vehicle per port: its own system id and its own spawn point.
        for i in range(3):
            conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + i}", source_system=250)
            try:
                hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
                assert hb is not None, f"no heartbeat on {base + i}"
                assert hb.get_srcSystem() == i + 1
                gp = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=10)
                assert gp is not None and gp.get_srcSystem() == i + 1
                n, e, _d = pymap3d.geodetic2ned(
                    gp.lat / 1e7,
                    gp.lon / 1e7,
                    PX4_SITL_HOME.alt_amsl_m,
                    PX4_SITL_HOME.lat_deg,
                    PX4_SITL_HOME.lon_deg,
                    PX4_SITL_HOME.alt_amsl_m,
                )
                assert (n, e) == pytest.approx((3.0 * i, 0.0), abs=0.05)
            finally:
                conn.close()
        # MAVSDK on two of them at once: two systems, telemetry from both, arm one.
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            for i in (0, 2):
                assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{base + i}")) == 0
            end = time.monotonic() + 15
            while len(sdk.get_systems()) < 2 and time.monotonic() < end:
                time.sleep(0.1)
            systems = {s.get_system_id(): s for s in sdk.get_systems()}
            assert set(systems) == {1, 3}
            tel = {k: Telemetry(s) for k, s in systems.items()}
            end = time.monotonic() + 15
            while not all(t.health_all_ok() for t in tel.values()) and time.monotonic() < end:
                time.sleep(0.1)
            lat = {k: t.position().latitude_deg for k, t in tel.items()}
            north = (lat[3] - lat[1]) * np.pi / 180 * 6.36e6  # ~6 m at Zurich
            assert 5.5 < north < 6.5
            Action(systems[3]).arm()
            end = time.monotonic() + 5
            while not tel[3].armed() and time.monotonic() < end:
                time.sleep(0.05)
            assert tel[3].armed() and not tel[1].armed()
            Action(systems[3]).disarm()
        finally:
            sdk.destroy()
    finally:
        proc.terminate()
        _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert err.count("stopped at sim time") == 3, err


@pytest.mark.system
@pytest.mark.slow
def test_fly_two_plans_on_two_builtin_vehicles_and_replay_each(tmp_path: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_fly_parts import write_short_plan

    a = write_short_plan(tmp_path / "a.json")
    b = write_short_plan(tmp_path / "b.json")
    log = tmp_path / "runs" / "f.mcap"
    res = subprocess.run(
        [
            *UAVMISSION,
            "fly",
            str(a),
            str(b),
            "--udp",
            # Twice real time: under this machine's load a faster clock shrinks the vehicle's
            # 1 s offboard-loss timeout below the ground's worst scheduling gap.
            "--speed",
            "2",
            "--log",
            str(log),
            "--summary-json",
            str(tmp_path / "s.json"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=400,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "fleet: 2 of 2 flights completed" in res.stdout
    doc = json.loads((tmp_path / "s.json").read_text())
    assert [f["name"] for f in doc["flights"]] == ["v1", "v2"]
    for k, f in enumerate(doc["flights"], 1):
        assert f["error"] is None
        assert f["summary"]["outcome"] == "completed"
        assert f["summary"]["rms_tracking_error_m"] < 0.3
        assert Path(f["log"]) == tmp_path / "runs" / f"f-v{k}.mcap"
    # Vehicle k was PX4's instance k-1: its own system id on the wire (the ground log).
    from mcap.reader import make_reader

    for k in (1, 2):
        with open(tmp_path / "runs" / f"f-v{k}.mcap", "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            hb = next(
                json.loads(m.data)
                for _s, _c, m in reader.iter_messages(topics=["/mavlink/HEARTBEAT"])
            )
        assert hb["_src_system"] == k
        # The ground truth of each vehicle of the one child process, beside the flight logs.
        assert (tmp_path / "runs" / f"f-vehicle-{k}.mcap").stat().st_size > 0
    text = (tmp_path / "runs" / "f-vehicle.txt").read_text()
    assert "vehicle: sysid 1 " in text and "vehicle: sysid 2 " in text, text
    assert "ready: 2 vehicles" in text, text
    rep = subprocess.run(
        [
            *UAVMISSION,
            "replay",
            str(tmp_path / "runs" / "f-v1.mcap"),
            str(tmp_path / "runs" / "f-v2.mcap"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stderr
    docs = json.loads(rep.stdout)
    assert [Path(d["log"]).name for d in docs] == ["f-v1.mcap", "f-v2.mcap"]
    assert all(d["duration_s"] > 3 for d in docs), docs[0].keys()


@pytest.mark.system
@pytest.mark.slow
def test_ctrl_c_holds_and_lands_the_whole_fleet(tmp_path: Path) -> None:
    import signal

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_fly_parts import write_short_plan

    a = write_short_plan(tmp_path / "a.json")
    proc = subprocess.Popen(
        [*UAVMISSION, "fly", str(a), str(a), "--udp", "--log", str(tmp_path / "c.mcap")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    assert proc.stderr is not None
    seen = []
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        assert line, "fly ended before the trajectory"
        seen.append(line.strip())
        if line.startswith(("v1: trajectory", "v2: trajectory")):
            break
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 130, out + err
    assert out.count("outcome: interrupted: held, landed and disarmed") == 2, out
    assert "fleet: 0 of 2 flights completed" in out
    assert err.strip().splitlines()[-1].startswith("error: 2 of 2 flights did not complete")
