"""Battery failsafe as PX4 does it: warning levels, COM_LOW_BAT_ACT, the Hold delay, user
takeover, and an empty pack that stops the motors.

The expected behaviour is written here from PX4's sources (``Battery::determineWarning``,
``Failsafe::fromBatteryWarningActParam`` and ``checkStateAndMode``, the failsafe framework's
delay and takeover rules), not from ``sim.commander``. The flight tests drive the vehicle through
pymavlink on its real UDP endpoint at a speed factor, with a small battery.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_vehicle_pymavlink import HOLD, LAND, MISSION, LossyMissionClient, _mode, _wp
from vehicle_rig import M

from links.messages import FlightMode
from sim.battery import BatteryWarning, battery_warning
from sim.commander import Commander, Conditions, EventKind
from sim.params import ParamTable

RTL = (4, 5)


# ------------------------------------------------------------------------------ levels
@given(
    remaining=st.floats(0.0, 1.0),
    thresholds=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3).map(sorted),
)
def test_warning_level_counts_the_thresholds_strictly_above_the_charge(
    remaining: float, thresholds: list[float]
) -> None:
    emergen, crit, low = thresholds
    expected = sum(remaining < t for t in (low, crit, emergen))  # PX4: strict "<"
    assert int(battery_warning(remaining, low, crit, emergen)) == expected


# ------------------------------------------------------------------------------ commander
#: Mode after the battery reaches LOW, CRITICAL, EMERGENCY in MISSION, no Hold delay
#: (PX4 fromBatteryWarningActParam; an RTL asked while returning keeps returning).
EXPECTED_MODES = {
    0: ("MISSION", "MISSION", "MISSION"),
    1: ("MISSION", "RTL", "RTL"),
    2: ("MISSION", "LAND", "LAND"),
    3: ("MISSION", "RTL", "LAND"),
}
#: Charge just below each default threshold (BAT_LOW_THR 0.15, CRIT 0.07, EMERGEN 0.05).
CHARGES = (0.14, 0.06, 0.04)


def _armed_commander(params: ParamTable, charge: float = 1.0, force: bool = False) -> Commander:
    cmd = Commander(params)
    ok = cmd.request_arm(Conditions(landed=True, battery_fraction=charge), 0.0, force=force)
    assert ok == 0
    return cmd


def _texts(cmd: Commander) -> list[str]:
    return [e.text for e in cmd.events.drain() if e.kind is EventKind.STATUSTEXT]


@pytest.mark.parametrize("act", [0, 1, 2, 3])
def test_each_level_takes_the_action_com_low_bat_act_gives_it(act: int) -> None:
    p = ParamTable()
    p.set("COM_LOW_BAT_ACT", act)
    p.set("COM_FAIL_ACT_T", 0.0)
    cmd = _armed_commander(p)
    assert cmd.request_mode(FlightMode.MISSION, Conditions(False, mission_valid=True), 0.1) == 0
    modes = []
    for i, charge in enumerate(CHARGES):
        for k in range(3):  # the level is acted on once, not at every update
            cmd.update(Conditions(landed=False, battery_fraction=charge), 1.0 + i + 0.1 * k)
        modes.append(cmd.mode.name)
    assert tuple(modes) == EXPECTED_MODES[act]
    texts = _texts(cmd)
    assert "Low battery level, return advised" in texts
    if act == 0:
        assert "Critical battery level, land now" in texts
        assert "Emergency battery level, land immediately" in texts
    else:
        assert sum(t == "Failsafe activated" for t in texts) == (1 if act in (1, 2) else 2)


def test_the_action_waits_com_fail_act_t_in_hold_and_a_mode_change_takes_over() -> None:
    p = ParamTable()
    p.set("COM_LOW_BAT_ACT", 3)
    cmd = _armed_commander(p)  # COM_FAIL_ACT_T: 5 s by default
    cmd.request_mode(FlightMode.MISSION, Conditions(False, mission_valid=True), 0.1)
    crit = Conditions(landed=False, battery_fraction=0.06)
    cmd.update(crit, 10.0)
    assert cmd.mode is FlightMode.HOLD
    assert "Failsafe activated: entering Hold for 5 seconds" in _texts(cmd)
    cmd.update(crit, 14.9)
    assert cmd.mode is FlightMode.HOLD
    cmd.update(crit, 15.0)
    assert cmd.mode is FlightMode.RTL
    # Emergency while the failsafe's own RTL flies: land at once, no second Hold.
    cmd.update(Conditions(landed=False, battery_fraction=0.04), 16.0)
    assert cmd.mode is FlightMode.LAND

    # The user takes over during the delay: the critical level stays a warning ...
    cmd = _armed_commander(p)
    cmd.request_mode(FlightMode.MISSION, Conditions(False, mission_valid=True), 0.1)
    cmd.update(crit, 10.0)
    assert cmd.request_mode(FlightMode.MISSION, Conditions(False, mission_valid=True), 11.0) == 0
    cmd.update(crit, 20.0)
    assert cmd.mode is FlightMode.MISSION
    # ... until the next level, which is a new failsafe with its own delay.
    emerg = Conditions(landed=False, battery_fraction=0.04)
    cmd.update(emerg, 30.0)
    assert cmd.mode is FlightMode.HOLD
    cmd.update(emerg, 35.0)
    assert cmd.mode is FlightMode.LAND


def test_a_worse_level_during_the_delay_replaces_the_pending_action() -> None:
    p = ParamTable()
    p.set("COM_LOW_BAT_ACT", 3)
    cmd = _armed_commander(p)
    cmd.update(Conditions(landed=False, battery_fraction=0.06), 10.0)
    assert cmd.mode is FlightMode.HOLD
    cmd.update(Conditions(landed=False, battery_fraction=0.04), 12.0)
    assert cmd.mode is FlightMode.HOLD  # the delay runs on
    cmd.update(Conditions(landed=False, battery_fraction=0.04), 15.0)
    assert cmd.mode is FlightMode.LAND


def test_a_level_reached_before_arming_only_warns_and_arming_needs_charge_above_critical() -> None:
    p = ParamTable()
    p.set("COM_LOW_BAT_ACT", 2)
    p.set("COM_FAIL_ACT_T", 0.0)
    cmd = Commander(p)
    assert cmd.request_arm(Conditions(landed=True, battery_fraction=0.06), 0.0) != 0
    assert "battery level below critical" in " ".join(_texts(cmd))
    cmd = _armed_commander(p, charge=0.06, force=True)  # forced: armed at CRITICAL
    cmd.update(Conditions(landed=False, battery_fraction=0.06), 1.0)
    cmd.update(Conditions(landed=False, battery_fraction=0.055), 2.0)
    assert cmd.mode is FlightMode.HOLD
    cmd.update(Conditions(landed=False, battery_fraction=0.04), 3.0)
    assert cmd.mode is FlightMode.LAND
    # Disarmed, the level follows the charge (a fresh pack clears it).
    cmd2 = Commander(p)
    cmd2.update(Conditions(landed=True, battery_fraction=0.04), 0.0)
    assert cmd2.battery_warning is BatteryWarning.EMERGENCY
    cmd2.update(Conditions(landed=True, battery_fraction=0.9), 1.0)
    assert cmd2.battery_warning is BatteryWarning.NONE


# ------------------------------------------------------------------------------ flights
def _pset(rig, name: str, value: float, int32: bool = False) -> None:
    ptype = M.MAV_PARAM_TYPE_INT32 if int32 else M.MAV_PARAM_TYPE_REAL32
    wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if int32 else value
    rig.gcs.mav.param_set_send(1, 1, name.encode(), wire, ptype)
    rig.gcs.wait("PARAM_VALUE", 3.0, lambda x: x.param_id == name)


def _small_battery(rig, act: int, capacity_mah: float, thresholds: tuple[float, ...]) -> None:
    _pset(rig, "BAT1_CAPACITY", capacity_mah)
    for name, thr in zip(
        ("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR"), thresholds, strict=True
    ):
        _pset(rig, name, thr)
    _pset(rig, "COM_LOW_BAT_ACT", act, int32=True)


def _record_until_disarmed(rig, sim_budget_s: float) -> dict:
    """Every STATUSTEXT, mode, charge state, remaining %, and (t, z, vz, x, y) until disarmed."""
    log: dict = {"text": [], "modes": [], "charge": [], "bat_pct": [], "sys_pct": [], "pos": []}
    t0 = rig.ap.stats()["sim_time_s"]
    seen_armed = False
    while rig.ap.stats()["sim_time_s"] - t0 < sim_budget_s:
        m = rig.gcs.recv(0.05)
        if m is None:
            continue
        kind = m.get_type()
        if kind == "STATUSTEXT":
            log["text"].append((m.severity, m.text))
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            mode = _mode(m)
            if not log["modes"] or log["modes"][-1] != mode:
                log["modes"].append(mode)
            armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            seen_armed |= armed
            if seen_armed and not armed:
                # The disarm's STATUSTEXT may follow its heartbeat.
                tail = rig.gcs.collect(0.5)
                log["text"] += [(x.severity, x.text) for x in tail if x.get_type() == "STATUSTEXT"]
                return log
        elif kind == "BATTERY_STATUS":
            log["charge"].append(m.charge_state)
            log["bat_pct"].append((m.time_remaining, m.battery_remaining))
        elif kind == "SYS_STATUS":
            log["sys_pct"].append(m.battery_remaining)
        elif kind == "LOCAL_POSITION_NED":
            log["pos"].append((m.time_boot_ms * 1e-3, m.z, m.vz, m.x, m.y))
    raise AssertionError(f"not disarmed within {sim_budget_s} s of sim time: {log['text']}")


def _takeoff(rig, alt_m: float) -> None:
    _pset(rig, "MIS_TAKEOFF_ALT", alt_m)
    assert rig.gcs.command(400, 1).result == 0
    assert rig.gcs.command(22, *[math.nan] * 7).result == 0


def test_land_action_lands_before_the_pack_is_empty(rig_factory) -> None:
    rig = rig_factory(speed=10.0)
    # About 43 s of hover; CRITICAL (land, after the 5 s Hold) leaves about 17 s.
    _small_battery(rig, act=2, capacity_mah=200.0, thresholds=(0.5, 0.4, 0.3))
    _takeoff(rig, 3.0)
    log = _record_until_disarmed(rig, 90.0)
    texts = [t for _, t in log["text"]]
    assert "Low battery level, return advised" in texts
    assert "Critical battery level: switching to Land in 5 s" in texts
    assert "Failsafe activated: entering Hold for 5 seconds" in texts
    assert "Disarmed by landing" in texts
    assert not any("depleted" in t for t in texts)
    assert log["modes"][-2:] == [HOLD, LAND]
    # A ground station reads the levels: charge_state only rises, OK -> LOW -> CRITICAL ...
    charge = log["charge"]
    assert charge == sorted(charge)
    assert {M.MAV_BATTERY_CHARGE_STATE_OK, M.MAV_BATTERY_CHARGE_STATE_LOW} <= set(charge)
    assert M.MAV_BATTERY_CHARGE_STATE_CRITICAL in charge
    # ... and SYS_STATUS agrees with BATTERY_STATUS on what is left, above 0 at touchdown.
    assert log["sys_pct"][-1] > 0 and log["bat_pct"][-1][1] > 0
    assert abs(log["sys_pct"][-1] - log["bat_pct"][-1][1]) <= 2
    # Never a fall: the descent stays at landing speeds.
    vz = np.array([p[2] for p in log["pos"]])
    assert vz.max() < 2.0


def test_return_at_critical_then_land_at_emergency_from_a_mission(rig_factory) -> None:
    rig = rig_factory(speed=10.0)
    _small_battery(rig, act=3, capacity_mah=300.0, thresholds=(0.6, 0.4, 0.25))
    _pset(rig, "COM_FAIL_ACT_T", 1.0)
    _pset(rig, "RTL_RETURN_ALT", 5.0)
    _pset(rig, "RTL_DESCEND_ALT", 5.0)
    items = [_wp(0, 0.0, 0.0, 5.0, cmd=22), _wp(1, 12.0, 0.0, 5.0, hold_s=300.0)]
    assert LossyMissionClient(rig.gcs, 0.0, 0.0).upload(items) == M.MAV_MISSION_ACCEPTED
    assert rig.gcs.command(400, 1).result == 0
    assert rig.gcs.set_mode(*MISSION, armed=True) == 0
    log = _record_until_disarmed(rig, 150.0)
    texts = [t for _, t in log["text"]]
    assert "Critical battery level: switching to Return in 1 s" in texts
    assert not any("depleted" in t for t in texts)
    modes = log["modes"]
    assert modes[modes.index(MISSION) :] == [MISSION, HOLD, RTL, LAND]
    # The return flew home-wards before the emergency level landed it.
    pos = np.array(log["pos"])
    assert pos[:, 3].max() > 10.0 and pos[-1, 3] < pos[:, 3].max() - 3.0
    assert np.array([p[2] for p in log["pos"]]).max() < 2.0
    assert log["bat_pct"][-1][1] > 0


def test_warning_only_flies_on_until_the_empty_pack_stops_the_motors(rig_factory) -> None:
    # The negative control: COM_LOW_BAT_ACT 0 only warns, and the depletion is real.
    rig = rig_factory(speed=10.0)
    _small_battery(rig, act=0, capacity_mah=100.0, thresholds=(0.5, 0.4, 0.3))
    _takeoff(rig, 3.0)
    log = _record_until_disarmed(rig, 60.0)
    texts = [t for _, t in log["text"]]
    assert "Critical battery level, land now" in texts
    assert "Emergency battery level, land immediately" in texts
    assert "Battery depleted: motors stopped" in texts
    assert LAND not in log["modes"] and RTL not in log["modes"]
    assert M.MAV_BATTERY_CHARGE_STATE_EMERGENCY in log["charge"]
    vz = np.array([p[2] for p in log["pos"]])
    assert vz.max() > 4.0  # it fell
