"""MAVSDK (the native ``mavsdk`` 4.x binding) as an independent client of the vehicle.

MAVSDK keeps real-time timeouts, so these tests are few and short; the vehicle may still run
faster than real time (its clock only has to be consistent).
"""

from __future__ import annotations

import math
import time

import pytest
from vehicle_rig import Gcs

pytestmark = [pytest.mark.system, pytest.mark.slow]

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action.action import Action  # noqa: E402
from mavsdk.plugins.mission.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.offboard.offboard import Offboard, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.param.param import Param  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import Telemetry  # noqa: E402

from links.geo import PX4_SITL_HOME, ned_to_geodetic  # noqa: E402
from sim.autopilot import Autopilot, AutopilotConfig  # noqa: E402


def _free_port() -> int:
    g = Gcs()
    port = g.port
    g.close()
    return port


class MavsdkRig:
    """The vehicle sending to a port where MAVSDK listens (udpin, PX4 SITL convention)."""

    def __init__(self, speed: float) -> None:
        port = _free_port()
        self.ap = Autopilot(AutopilotConfig(links=(f"127.0.0.1:{port}",), speed=speed))
        self.ap.add_link(f"127.0.0.1:{port}", bind="127.0.0.1:0")
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        assert int(self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
        self.ap.start()
        self.system = self.mavsdk.first_autopilot(10.0)
        assert self.system is not None, "MAVSDK found no autopilot"
        self.telemetry = Telemetry(self.system)
        self.action = Action(self.system)

    def until(self, pred, timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if pred():
                return
            time.sleep(0.05)
        raise AssertionError(f"{what}: not within {timeout_s} s")

    def close(self) -> None:
        self.mavsdk.destroy()
        self.ap.stop()


@pytest.fixture
def mrig_factory():
    rigs = []

    def make(speed: float) -> MavsdkRig:
        r = MavsdkRig(speed)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def test_mavsdk_connect_telemetry_arm_takeoff_land(mrig_factory) -> None:
    r = mrig_factory(speed=2.0)
    tel, act = r.telemetry, r.action
    r.until(tel.health_all_ok, 5.0, "health_all_ok")
    pos = tel.position()
    assert pos.latitude_deg == pytest.approx(PX4_SITL_HOME.lat_deg, abs=1e-6)
    assert pos.absolute_altitude_m == pytest.approx(PX4_SITL_HOME.alt_amsl_m, abs=0.5)
    assert int(tel.flight_mode()) == 3  # HOLD
    assert int(tel.landed_state()) == 1  # ON_GROUND
    assert tel.battery().remaining_percent > 90.0
    tel.set_rate_position(10.0)  # SET_MESSAGE_INTERVAL(GLOBAL_POSITION_INT): raises unless ACKed
    link = r.ap.links[0]
    assert r.ap.streams.interval_s(link, "GLOBAL_POSITION_INT") == pytest.approx(0.1)
    # Parameters through MAVSDK's param plugin (bytewise INT32, echo check) and the takeoff
    # altitude through the Action API (MIS_TAKEOFF_ALT).
    param = Param(r.system)
    param.set_param_int("COM_OBL_RC_ACT", 5)
    assert param.get_param_int("COM_OBL_RC_ACT") == 5
    act.set_takeoff_altitude(3.5)
    assert act.get_takeoff_altitude() == pytest.approx(3.5)
    act.arm()
    r.until(tel.armed, 3.0, "armed")
    act.takeoff()
    r.until(lambda: tel.in_air() and tel.position().relative_altitude_m > 3.0, 10.0, "takeoff")
    r.until(lambda: int(tel.flight_mode()) == 3, 5.0, "HOLD after takeoff")
    assert tel.position().relative_altitude_m == pytest.approx(3.5, abs=0.5)
    act.land()
    r.until(lambda: not tel.armed(), 15.0, "land and auto-disarm")
    assert int(tel.landed_state()) == 1


def test_mavsdk_mission_upload_download_run_and_rtl(mrig_factory) -> None:
    r = mrig_factory(speed=4.0)
    tel, act = r.telemetry, r.action
    mission = Mission(r.system)
    r.until(tel.health_all_ok, 5.0, "health_all_ok")
    act.set_return_to_launch_altitude(10.0)
    points = [(10.0, 0.0), (10.0, 10.0)]
    items = []
    for n, e in points:
        lat, lon, _ = (float(v) for v in ned_to_geodetic(PX4_SITL_HOME, (n, e, 0.0)))
        items.append(
            MissionItem(
                latitude_deg=lat,
                longitude_deg=lon,
                relative_altitude_m=8.0,
                speed_m_s=5.0,
                is_fly_through=False,
                gimbal_pitch_deg=math.nan,
                gimbal_yaw_deg=math.nan,
                camera_action=MissionItem.CameraAction.NONE,
                loiter_time_s=math.nan,
                camera_photo_interval_s=math.nan,
                acceptance_radius_m=1.0,
                yaw_deg=math.nan,
                camera_photo_distance_m=math.nan,
                vehicle_action=MissionItem.VehicleAction.NONE,
            )
        )
    mission.set_return_to_launch_after_mission(True)
    mission.upload_mission(MissionPlan(items))
    back = mission.download_mission()
    assert len(back.mission_items) == 2
    for sent, got in zip(items, back.mission_items, strict=True):
        assert got.latitude_deg == pytest.approx(sent.latitude_deg, abs=1e-7)
        assert got.longitude_deg == pytest.approx(sent.longitude_deg, abs=1e-7)
        assert got.relative_altitude_m == pytest.approx(8.0, abs=1e-3)
        assert got.acceptance_radius_m == pytest.approx(1.0)
    act.arm()
    r.until(tel.armed, 3.0, "armed")
    mission.start_mission()  # armed on the ground: takes off by itself
    r.until(lambda: int(tel.flight_mode()) == 4, 3.0, "MISSION mode")
    r.until(mission.is_mission_finished, 40.0, "mission finished")
    # The RTL appended after the mission flies home and lands.
    r.until(lambda: not tel.armed(), 60.0, "RTL landing and disarm")
    pv = tel.position_velocity_ned()
    assert math.hypot(pv.position.north_m, pv.position.east_m) < 2.0


def test_mavsdk_offboard_position_velocity_stop(mrig_factory) -> None:
    r = mrig_factory(speed=1.0)
    tel, act = r.telemetry, r.action
    off = Offboard(r.system)
    r.until(tel.health_all_ok, 5.0, "health_all_ok")
    act.arm()
    r.until(tel.armed, 3.0, "armed")
    act.takeoff()
    r.until(lambda: tel.position().relative_altitude_m > 2.0, 8.0, "takeoff")
    off.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0))
    off.start()
    r.until(lambda: int(tel.flight_mode()) == 7, 3.0, "OFFBOARD")
    off.set_position_ned(PositionNedYaw(5.0, 0.0, -3.0, 0.0))

    def near() -> bool:
        p = tel.position_velocity_ned().position
        return math.hypot(p.north_m - 5.0, p.east_m) < 0.5 and abs(p.down_m + 3.0) < 0.5

    r.until(near, 8.0, "offboard position step")
    off.set_velocity_ned(VelocityNedYaw(0.0, 1.5, 0.0, 0.0))
    time.sleep(2.5)
    v = tel.position_velocity_ned().velocity
    assert abs(v.east_m_s - 1.5) < 0.3 and abs(v.north_m_s) < 0.3
    off.stop()  # -> HOLD: stops and holds in the air
    time.sleep(2.0)
    v = tel.position_velocity_ned().velocity
    assert math.hypot(v.north_m_s, v.east_m_s) < 0.3 and tel.in_air()
    act.land()
    r.until(lambda: not tel.armed(), 15.0, "land and disarm")
