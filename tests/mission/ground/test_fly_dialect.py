"""mission.ground.dialect against pymavlink's own tables of the two families' modes
(``mavutil.px4_map`` for PX4's main/sub modes, the ardupilotmega dialect's COPTER_MODE)."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega

from links.vocab import MavAutopilot
from mission.ground.dialect import ArduPilotDialect, Px4Dialect, autopilot_name, dialect_for
from mission.ground.link import Telemetry

_CUSTOM = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
#: The session's names -> pymavlink's PX4 names (PX4 calls HOLD "AUTO.LOITER").
_PX4_NAMES = {"OFFBOARD": "OFFBOARD", "MISSION": "MISSION", "HOLD": "LOITER", "LAND": "LAND"}
_COPTER = {e.name.removeprefix("COPTER_MODE_"): v for v, e in
           ardupilotmega.enums["COPTER_MODE"].items()}  # fmt: skip


@pytest.mark.parametrize("name", sorted(_PX4_NAMES))
@pytest.mark.parametrize("armed", [False, True])
def test_px4_mode_requests_match_pymavlink(name: str, armed: bool) -> None:
    _base, main, sub = mavutil.px4_map[_PX4_NAMES[name]]
    req = Px4Dialect().mode_request(name, armed)
    assert req.params == (_CUSTOM | (_ARMED if armed else 0), main, sub)
    tel = Telemetry(base_mode=_CUSTOM, custom_mode=(main << 16) | (sub << 24))
    assert req.reached(tel) and Px4Dialect().mode_name(tel) == name
    tel.custom_mode = (main << 16) | ((sub + 1) << 24)
    assert not req.reached(tel)


@pytest.mark.parametrize(
    ("name", "copter"),
    [("OFFBOARD", "GUIDED"), ("MISSION", "AUTO"), ("HOLD", "LOITER"), ("LAND", "LAND")],
)
def test_ardupilot_mode_requests_match_copter_modes(name: str, copter: str) -> None:
    d = ArduPilotDialect()
    req = d.mode_request(name, armed=True)
    assert req.params == (_CUSTOM, _COPTER[copter]) and req.shown == copter
    tel = Telemetry(custom_mode=_COPTER[copter])
    assert req.reached(tel) and d.mode_name(tel) == copter
    assert d.accepts(name, copter) and not d.accepts(name, "STABILIZE")


def test_the_family_differences() -> None:
    px4, ap = dialect_for(MavAutopilot.PX4), dialect_for(MavAutopilot.ARDUPILOTMEGA)
    assert isinstance(px4, Px4Dialect) and isinstance(ap, ArduPilotDialect)
    assert isinstance(dialect_for(MavAutopilot.GENERIC), Px4Dialect)  # MAVSDK's assumption
    # Takeoff: PX4 wants the AMSL altitude in param7, ArduCopter the height above home.
    p = px4.takeoff_params(2.5, 488.0)
    assert p[6] == 490.5 and all(math.isnan(v) for v in p[:6])
    assert ap.takeoff_params(2.5, 488.0)[6] == 2.5
    assert (px4.upload_rule, ap.upload_rule) == ("px4", "ardupilot")
    assert not px4.arm_in_offboard_mode and ap.arm_in_offboard_mode
    assert not px4.needs_mission_start and ap.needs_mission_start
    assert not px4.lands_by_mode and ap.lands_by_mode
    assert Px4Dialect().mode_name(Telemetry(base_mode=0)) == "UNKNOWN"
    assert ArduPilotDialect().mode_name(Telemetry(custom_mode=99)) == "MODE99"
    assert [autopilot_name(a) for a in (12, 3, 0)] == ["PX4", "ArduPilot", "autopilot 0"]
