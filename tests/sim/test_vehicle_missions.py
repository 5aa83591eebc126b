"""Mission semantics in flight: takeoff/land items, mode re-selection, smooth injected paths,
RTL altitude, global offboard setpoints."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from test_vehicle_pymavlink import HOLD, MISSION, OFFBOARD, LossyMissionClient, _mode, _wp
from vehicle_rig import M

pytestmark = pytest.mark.system


def _fly_until_disarmed(rig, sim_budget_s: float) -> dict:
    log = {"reached": [], "modes": [], "states": [], "track": []}
    t0 = rig.ap.stats()["sim_time_s"]
    seen_armed = False
    while rig.ap.stats()["sim_time_s"] - t0 < sim_budget_s:
        m = rig.gcs.recv(0.05)
        if m is None:
            continue
        kind = m.get_type()
        if kind == "MISSION_ITEM_REACHED":
            log["reached"].append((m.seq, rig.ap.state.position_ned_m.copy()))
        elif kind == "HEARTBEAT":
            log["modes"].append(_mode(m))
            armed = bool(m.base_mode & 128)
            seen_armed |= armed
            if seen_armed and not armed:
                return log
        elif kind == "MISSION_CURRENT":
            log["states"].append((m.seq, m.mission_state))
        elif kind == "LOCAL_POSITION_NED":
            log["track"].append((m.time_boot_ms * 1e-3, m.x, m.y, m.z, m.vx, m.vy, m.vz))
    raise AssertionError("not disarmed within the budget")


def test_takeoff_waypoint_land_items_and_reselect_has_no_side_effect(rig_factory) -> None:
    rig = rig_factory(speed=6.0)
    gcs = rig.gcs
    items = [
        _wp(0, 0.0, 0.0, 6.0, cmd=22),  # NAV_TAKEOFF to 6 m
        _wp(1, 15.0, 0.0, 6.0, hold_s=1.0),
        _wp(2, 15.0, 8.0, 0.0, cmd=21),  # NAV_LAND there
    ]
    assert LossyMissionClient(gcs, 0.0, 0.0).upload(items) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(400, 1).result == 0
    assert gcs.set_mode(*MISSION, armed=True) == 0
    # Once the waypoint is active, re-selecting MISSION must not restart the mission.
    rig.sim_wait(lambda: rig.ap.navigator.executor.current_seq == 1, 20.0, "item 1 active")
    assert gcs.set_mode(*MISSION, armed=True) == 0
    gcs.collect(0.2)
    assert rig.ap.navigator.executor.current_seq == 1
    log = _fly_until_disarmed(rig, 90.0)
    seqs = [m.seq for m in gcs.seen if m.get_type() == "MISSION_ITEM_REACHED"]
    assert seqs == [0, 1, 2]
    (at_wp,) = [p for q, p in log["reached"] if q == 1]
    assert math.hypot(at_wp[0] - 15.0, at_wp[1]) < 1.3
    lp = rig.last("LOCAL_POSITION_NED")
    assert math.hypot(lp.x - 15.0, lp.y - 8.0) < 1.0 and abs(lp.z) < 0.2  # landed on the item
    assert set(log["modes"]) == {MISSION}  # takeoff and landing included
    gcs.collect(0.5)
    texts = [m.text for m in gcs.seen if m.get_type() == "STATUSTEXT"]
    for event in (
        "Takeoff detected",
        "Landing detected",
        "Mission finished",
        "Disarmed by landing",
    ):
        assert event in texts, (event, texts)
    assert log["states"][-1][1] == M.MISSION_STATE_COMPLETE
    # Climb of the takeoff item: vertical (before item 0 was reached), reaching 6 m.
    climb = []
    for m in gcs.seen:
        if m.get_type() == "MISSION_ITEM_REACHED":
            break
        if m.get_type() == "LOCAL_POSITION_NED":
            climb.append((m.x, m.y, m.z))
    climb = np.array(climb)
    assert climb[:, 2].min() < -5.0 and np.abs(climb[:, :2]).max() < 1.0


def test_injected_optimal_trajectory_flies_through_waypoints_smoothly(rig_factory) -> None:
    from mission.sitl import optimal_path_generator

    gen = optimal_path_generator(mass_kg=2.0)
    rig = rig_factory(speed=4.0)
    rig.gcs.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 12.0, M.MAV_PARAM_TYPE_REAL32)
    rig.gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    rig.ap.navigator.path_generator = gen
    rig.ap.navigator.executor.path_generator = gen
    pts = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]
    items = [_wp(i, n, e, 6.0, hold_s=0.0, radius_m=1.0) for i, (n, e) in enumerate(pts)]
    items.append((4, 2, 20, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0))  # RTL
    assert LossyMissionClient(rig.gcs, 0.0, 0.0).upload(items) == M.MAV_MISSION_ACCEPTED
    assert rig.gcs.command(400, 1).result == 0
    assert rig.gcs.set_mode(*MISSION, armed=True) == 0
    log = _fly_until_disarmed(rig, 150.0)
    seqs = [s for s, _ in log["reached"]]
    assert seqs[:4] == [0, 1, 2, 3]
    track = np.array(log["track"])
    speed = np.hypot(track[:, 4], track[:, 5])
    # Fly-through waypoints are passed without stopping (the optimal path is one smooth curve)
    for seq, pos in log["reached"][1:3]:
        n, e = pts[seq]
        assert math.hypot(pos[0] - n, pos[1] - e) < 1.3
        k = int(np.argmin(np.hypot(track[:, 1] - n, track[:, 2] - e)))
        assert speed[k] > 1.5, f"stopped at fly-through waypoint {seq}"
    assert speed.max() > 4.0  # cruise close to MPC_XY_CRUISE (5 m/s)
    # RTL came home at RTL_RETURN_ALT (12 m > 6 m: it climbed first) and landed there.
    assert (4, 5) in log["modes"]
    assert -track[:, 3].min() > 11.0
    assert math.hypot(track[-1, 1], track[-1, 2]) < 2.0


def test_rtl_keeps_return_altitude_until_home(rig_factory) -> None:
    rig = rig_factory(speed=6.0)
    gcs = rig.gcs
    gcs.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 15.0, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 5.0, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: _mode(rig.last("HEARTBEAT")) == HOLD and rig.last("LOCAL_POSITION_NED").z < -4.5,
        15.0,
        "takeoff",
    )
    from links.geo import PX4_SITL_HOME, ned_to_geodetic

    lat, lon, _ = (float(v) for v in ned_to_geodetic(PX4_SITL_HOME, (30.0, 20.0, 0.0)))
    gcs.mav.command_int_send(
        1,
        1,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        M.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1,
        1,
        0,
        math.nan,
        round(lat * 1e7),
        round(lon * 1e7),
        8.0,
    )
    rig.sim_wait(
        lambda: (
            math.hypot(rig.last("LOCAL_POSITION_NED").x - 30, rig.last("LOCAL_POSITION_NED").y - 20)
            < 0.7
        ),
        30.0,
        "goto",
    )
    assert abs(rig.last("LOCAL_POSITION_NED").z + 8.0) < 0.5  # relative altitude frame honoured
    assert gcs.command(20).result == 0
    log = _fly_until_disarmed(rig, 90.0)
    track = np.array(log["track"])
    far = np.hypot(track[:, 1], track[:, 2]) > 5.0
    cruising = track[far & (track[:, 0] > track[0, 0] + 8.0)]
    assert cruising.size and -cruising[:, 3].min() > 15.0 - 1.5
    assert math.hypot(track[-1, 1], track[-1, 2]) < 2.0
    assert {m for m in log["modes"] if m != HOLD} <= {(4, 5)}


def test_offboard_global_int_setpoint_and_body_velocity(rig_factory) -> None:
    rig = rig_factory(speed=2.0)
    gcs = rig.gcs
    mav = gcs.mav
    from links.geo import PX4_SITL_HOME, ned_to_geodetic

    lat, lon, _ = (float(v) for v in ned_to_geodetic(PX4_SITL_HOME, (6.0, -4.0, 0.0)))

    def stream(seconds: float, kind: str) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if kind == "global":
                mav.set_position_target_global_int_send(
                    0,
                    1,
                    1,
                    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    0x09F8,
                    round(lat * 1e7),
                    round(lon * 1e7),
                    5.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0.0,
                    0,
                )
            else:  # 1 m/s forward in the body frame with yaw rate 0 (BODY_NED, 0x05C7)
                mav.set_position_target_local_ned_send(
                    0, 1, 1, M.MAV_FRAME_BODY_NED, 0x05C7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0.0
                )
            gcs.collect(0.025)

    gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 3.0, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    stream(0.5, "global")
    assert gcs.command(400, 1).result == 0
    assert gcs.set_mode(*OFFBOARD, armed=True) == 0
    stream(6.0, "global")
    lp = rig.last("LOCAL_POSITION_NED")
    assert math.hypot(lp.x - 6.0, lp.y + 4.0) < 0.5 and abs(lp.z + 5.0) < 0.5
    yaw = rig.last("ATTITUDE").yaw
    stream(3.0, "body")
    lp = rig.last("LOCAL_POSITION_NED")
    assert abs(lp.vx - math.cos(yaw)) < 0.3 and abs(lp.vy - math.sin(yaw)) < 0.3


def test_offboard_attitude_target_tilts_and_accelerates(rig_factory) -> None:
    rig = rig_factory(speed=2.0)
    gcs = rig.gcs
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: rig.ap.commander.mode.name == "HOLD" and rig.last("LOCAL_POSITION_NED").z < -2.2,
        15.0,
        "takeoff",
    )
    gcs.collect(0.5)
    hover = 2.0 * 9.81 / (4 * 8.54858)  # x500: m g / T_max

    def stream(seconds: float, pitch_rad: float) -> list:
        q = [math.cos(pitch_rad / 2), 0.0, math.sin(pitch_rad / 2), 0.0]
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            gcs.mav.set_attitude_target_send(0, 1, 1, 0x07, q, 0, 0, 0, hover / math.cos(pitch_rad))
            out += [m for m in gcs.collect(0.025) if m.get_type() == "LOCAL_POSITION_NED"]
        return out

    stream(0.5, 0.0)
    assert gcs.set_mode(*OFFBOARD, armed=True) == 0
    level = stream(1.5, 0.0)
    assert abs(level[-1].vz) < 0.3 and abs(level[-1].vx) < 0.3  # hover thrust holds
    tilted = stream(1.0, math.radians(-10.0))  # nose down: accelerate forward (north)
    att = rig.last("ATTITUDE")
    assert att.pitch == pytest.approx(math.radians(-10.0), abs=math.radians(2.0))
    assert tilted[-1].vx > 1.5 and abs(tilted[-1].vz) < 0.5


@pytest.mark.parametrize("airframe", ["hummingbird", "lee2010"])
def test_other_airframes_take_off_hover_and_land(rig_factory, airframe: str) -> None:
    rig = rig_factory(speed=6.0, airframe=airframe)
    gcs = rig.gcs
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: rig.ap.commander.mode.name == "HOLD" and rig.last("LOCAL_POSITION_NED").z < -2.2,
        15.0,
        "takeoff",
    )
    gcs.collect(0.5)
    assert rig.last("LOCAL_POSITION_NED").z == pytest.approx(-2.5, abs=0.3)
    assert gcs.set_mode(4, 6, armed=True) == 0
    rig.sim_wait(lambda: not rig.ap.commander.armed, 25.0, "land and disarm")
    assert rig.ap.stats()["physics_errors"] == 0
    assert np.linalg.norm(rig.ap.state.position_ned_m[:2]) < 0.5
