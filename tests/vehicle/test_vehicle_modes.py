"""Mode changes the PX4 way, driven as MAVProxy drives them (pymavlink ``mavutil.set_mode``:
``mode 4`` is DO_SET_MODE(4, 0, 0), a named mode is DO_SET_MODE from ``mavutil.px4_map``, older
ground stations send SET_MODE), and command retransmissions answered without acting twice."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil
from test_vehicle_pymavlink import MISSION, LossyMissionClient, _mode, _wp
from vehicle_rig import M

from links.messages import FlightMode
from sim.commands import px4_mode_request

pytestmark = pytest.mark.system

F_CUSTOM = 1
F_AUTO = 4
F_GUIDED = 8
F_STAB = 16
F_MANUAL = 64
ARMED = 128

#: PX4 commander handle_command(VEHICLE_CMD_DO_SET_MODE), written out from its source: the
#: request (base_mode, main, sub) -> the mode PX4 enters, or None where PX4 refuses or where
#: this vehicle has no such mode (STABILIZED, ACRO).
PX4_TABLE = [
    ((F_AUTO, 0, 0), FlightMode.MISSION),  # MAVProxy "mode 4"
    ((F_AUTO | ARMED, 0, 0), FlightMode.MISSION),
    ((F_MANUAL | F_GUIDED, 0, 0), FlightMode.POSCTL),
    ((F_MANUAL | F_STAB | F_GUIDED, 0, 0), FlightMode.POSCTL),  # GUIDED wins over STABILIZE
    ((F_MANUAL | F_STAB, 0, 0), None),  # STABILIZED: not a mode of this vehicle
    ((F_MANUAL | ARMED, 0, 0), FlightMode.MANUAL),  # mavutil set_mode_manual
    ((F_AUTO | F_MANUAL, 0, 0), FlightMode.MISSION),  # AUTO is checked first
    ((0, 0, 0), None),
    ((F_CUSTOM, 4, 0), FlightMode.MISSION),  # custom AUTO, no sub mode
    ((F_CUSTOM | F_AUTO, 4, 0), FlightMode.MISSION),
    ((F_CUSTOM, 4, 2), FlightMode.TAKEOFF),
    ((F_CUSTOM, 4, 3), FlightMode.HOLD),
    ((F_CUSTOM, 4, 4), FlightMode.MISSION),
    ((F_CUSTOM, 4, 5), FlightMode.RTL),
    ((F_CUSTOM, 4, 6), FlightMode.LAND),
    ((F_CUSTOM, 4, 1), None),  # AUTO_READY is not selectable
    ((F_CUSTOM, 4, 9), None),
    ((F_CUSTOM, 1, 0), FlightMode.MANUAL),
    ((F_CUSTOM, 2, 0), FlightMode.ALTCTL),
    ((F_CUSTOM, 3, 0), FlightMode.POSCTL),
    ((F_CUSTOM, 3, 0), FlightMode.POSCTL),
    ((F_CUSTOM, 5, 0), None),  # ACRO
    ((F_CUSTOM, 6, 0), FlightMode.OFFBOARD),
    ((F_CUSTOM, 7, 0), None),  # STABILIZED
    ((F_CUSTOM | F_AUTO, 9, 0), None),  # custom mode wins; unknown main mode
]


@pytest.mark.parametrize(("request_", "expected"), PX4_TABLE)
def test_do_set_mode_maps_every_form_like_px4(request_, expected) -> None:
    mode, reason = px4_mode_request(*request_)
    assert mode is expected
    assert (reason == "") == (expected is not None)


def test_px4_map_names_land_in_their_modes() -> None:
    # Every mode name MAVProxy / pymavlink know for PX4 either selects that mode or is refused.
    names = {"LOITER": FlightMode.HOLD, "MISSION": FlightMode.MISSION, "RTL": FlightMode.RTL}
    names |= {"LAND": FlightMode.LAND, "TAKEOFF": FlightMode.TAKEOFF}
    names |= {"OFFBOARD": FlightMode.OFFBOARD, "POSCTL": FlightMode.POSCTL}
    names |= {"ALTCTL": FlightMode.ALTCTL, "MANUAL": FlightMode.MANUAL}
    for name, (base, main, sub) in mavutil.px4_map.items():
        mode, _ = px4_mode_request(base, main, sub)
        assert mode is names.get(name), name


def _mavproxy(rig):
    """A mavutil connection that has seen the vehicle's heartbeat, as MAVProxy's master has."""
    conn = rig.gcs.conn
    rig.gcs.wait("HEARTBEAT", 5.0)
    assert conn.field("HEARTBEAT", "autopilot", None) == M.MAV_AUTOPILOT_PX4
    conn.target_system, conn.target_component = 1, 1
    return conn


def _ack(rig, command: int = M.MAV_CMD_DO_SET_MODE):
    return rig.gcs.wait("COMMAND_ACK", 3.0, lambda m: m.command == command)


def test_mavproxy_mode_commands_select_px4_modes(rig_factory) -> None:
    rig = rig_factory(speed=6.0)
    gcs = rig.gcs
    conn = _mavproxy(rig)
    # "mode 4" without a mission: mapped to AUTO_MISSION (not DENIED, not LOITER), refused
    # for want of a mission, with the reason in a STATUSTEXT.
    conn.set_mode(4)
    assert _ack(rig).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    st = gcs.wait("STATUSTEXT", 3.0, lambda m: "MISSION" in m.text)
    assert "denied" in st.text and "mission" in st.text.lower()
    # A mode this vehicle lacks is refused with a reason too.
    conn.set_mode(*mavutil.px4_map["STABILIZED"])
    assert _ack(rig).result == M.MAV_RESULT_DENIED
    assert "not supported" in gcs.wait("STATUSTEXT", 3.0, lambda m: "STAB" in m.text).text
    items = [_wp(0, 0.0, 0.0, 5.0, cmd=22), _wp(1, 8.0, 0.0, 5.0), _wp(2, 8.0, 0.0, 0.0, cmd=21)]
    assert LossyMissionClient(gcs, 0.0, 0.0).upload(items) == M.MAV_MISSION_ACCEPTED
    # Named modes through pymavlink's px4_map ("mode LOITER"), then the SET_MODE message.
    conn.set_mode("LOITER")
    assert _ack(rig).result == M.MAV_RESULT_ACCEPTED
    rig.sim_wait(lambda: rig.ap.commander.mode is FlightMode.HOLD, 5.0, "LOITER")
    gcs.mav.set_mode_send(1, F_CUSTOM, FlightMode.POSCTL.custom_mode)
    assert _ack(rig).result == M.MAV_RESULT_ACCEPTED
    rig.sim_wait(lambda: rig.ap.commander.mode is FlightMode.POSCTL, 5.0, "SET_MODE POSCTL")
    gcs.mav.set_mode_send(1, 0, 0)  # SET_MODE that selects nothing: refused with a reason
    assert _ack(rig).result == M.MAV_RESULT_DENIED
    gcs.wait("STATUSTEXT", 3.0, lambda m: "selects no mode" in m.text)
    # "mode 4" with a mission: AUTO_MISSION, reported so in the heartbeat.
    conn.set_mode(4)
    assert _ack(rig).result == M.MAV_RESULT_ACCEPTED
    gcs.wait("HEARTBEAT", 3.0, lambda m: _mode(m) == MISSION)
    # Custom AUTO with sub mode 0 (DO_SET_MODE(1, 4, 0)) is AUTO_MISSION as well.
    conn.set_mode("LOITER")
    gcs.wait("HEARTBEAT", 3.0, lambda m: _mode(m) == (4, 3))
    conn.set_mode(F_CUSTOM, 4, 0)
    assert _ack(rig).result == M.MAV_RESULT_ACCEPTED
    gcs.wait("HEARTBEAT", 3.0, lambda m: _mode(m) == MISSION)


def test_retransmitted_command_is_answered_again_but_acted_on_once(rig_factory) -> None:
    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    gcs.collect(0.2)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    nan = math.nan
    # A takeoff whose ACK the client "lost": re-sent with confirmation 1, 2 (MAVLink command
    # protocol). Each gets its ACK; the climb is not restarted and the command counted once.
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, nan, 0, 0, nan, nan, nan, nan)
    assert _ack(rig, M.MAV_CMD_NAV_TAKEOFF).result == 0
    rig.sim_wait(lambda: rig.ap.state.position_ned_m[2] < -0.8, 10.0, "climbing")
    epoch = rig.ap.commander.mode_epoch
    task = rig.ap.navigator.task
    for conf in (1, 2):
        gcs.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, conf, nan, 0, 0, nan, nan, nan, nan)
        assert _ack(rig, M.MAV_CMD_NAV_TAKEOFF).result == 0
    assert rig.ap.counters["command_retries"] == 2
    assert rig.ap.navigator.task is task and rig.ap.commander.mode_epoch == epoch
    # The same command sent again as a new request (confirmation 0) is a new command: after a
    # switch to LOITER it takes the vehicle back to TAKEOFF.
    assert gcs.set_mode(4, 3, armed=True) == 0
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, nan, 0, 0, nan, nan, nan, nan)
    assert _ack(rig, M.MAV_CMD_NAV_TAKEOFF).result == 0
    assert rig.ap.commander.mode is FlightMode.TAKEOFF
