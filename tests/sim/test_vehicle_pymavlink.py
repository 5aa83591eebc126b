"""The vehicle over real loopback UDP, driven by pymavlink clients (speeds > 1 where only the
logic is checked)."""

from __future__ import annotations

import math
import random
import struct
import time

import numpy as np
import pytest
from vehicle_rig import Gcs, M

from links.geo import PX4_SITL_HOME, geodetic_to_ned, ned_to_geodetic

pytestmark = pytest.mark.system

HOLD = (4, 3)
MISSION = (4, 4)
OFFBOARD = (6, 0)
LAND = (4, 6)


def _mode(hb) -> tuple[int, int]:
    return ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF)


def _rate(msgs, mtype: str) -> float:
    t = [m.time_boot_ms for m in msgs if m.get_type() == mtype]
    assert len(t) > 5, mtype
    return (len(t) - 1) / ((t[-1] - t[0]) * 1e-3)


def test_identity_streams_consistency_and_intervals(rig_factory) -> None:
    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    msgs = gcs.collect(2.5)
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    hb = hbs[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and _mode(hb) == HOLD
    assert hb.system_status == M.MAV_STATE_STANDBY and hb.mavlink_version == 3
    # Stream rates on the vehicle clock (time_boot_ms), robust to a loaded machine.
    assert _rate(msgs, "LOCAL_POSITION_NED") == pytest.approx(30.0, rel=0.15)
    assert _rate(msgs, "GLOBAL_POSITION_INT") == pytest.approx(30.0, rel=0.15)
    assert _rate(msgs, "ATTITUDE") == pytest.approx(20.0, rel=0.15)
    assert _rate(msgs, "ATTITUDE_QUATERNION") == pytest.approx(20.0, rel=0.15)
    types = {m.get_type() for m in msgs}
    for needed in (
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "GPS_RAW_INT",
        "BATTERY_STATUS",
        "HOME_POSITION",
        "ALTITUDE",
        "VFR_HUD",
        "MISSION_CURRENT",
    ):
        assert needed in types, needed
    assert len(hbs) >= 6  # 1 Hz of sim time at speed 4 for 2.5 s of wall time
    ss = rig.last("SYS_STATUS")
    for bit in (
        M.MAV_SYS_STATUS_SENSOR_3D_GYRO,
        M.MAV_SYS_STATUS_SENSOR_GPS,
        M.MAV_SYS_STATUS_PREARM_CHECK,
    ):
        assert ss.onboard_control_sensors_present & bit and ss.onboard_control_sensors_health & bit
    assert rig.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    gps = rig.last("GPS_RAW_INT")
    assert gps.fix_type >= 3 and gps.satellites_visible >= 6
    # REQUEST_MESSAGE: ACK, then the message, from compid 1.
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    av = gcs.wait("AUTOPILOT_VERSION", 3.0)
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert av.flight_sw_version >> 24 == 1 and av.flight_sw_version & 0xFF == 255
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 242).result == M.MAV_RESULT_ACCEPTED
    home = gcs.wait("HOME_POSITION", 3.0)
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 9999).result == M.MAV_RESULT_UNSUPPORTED
    # Consistency: global vs local vs home (within 1 m / 0.5 m), yaw vs quaternion, hdg.
    gp, lp = rig.last("GLOBAL_POSITION_INT"), rig.last("LOCAL_POSITION_NED")
    ned = geodetic_to_ned(PX4_SITL_HOME, (gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3))
    assert np.hypot(ned[0] - lp.x, ned[1] - lp.y) < 1.0
    assert abs(gp.relative_alt * 1e-3 + (lp.z - home.z)) < 0.5
    assert abs(gp.relative_alt - (gp.alt - home.altitude)) < 500
    att, q = rig.last("ATTITUDE"), rig.last("ATTITUDE_QUATERNION")
    yaw_q = math.atan2(2 * (q.q1 * q.q4 + q.q2 * q.q3), 1 - 2 * (q.q3**2 + q.q4**2))
    assert abs(math.remainder(att.yaw - yaw_q, 2 * math.pi)) < 0.02
    assert abs(math.remainder(math.radians(gp.hdg / 100) - att.yaw, 2 * math.pi)) < 0.02
    assert abs(lp.vx) < 0.3 and abs(att.roll) < math.radians(10)
    # SET_MESSAGE_INTERVAL: 50 Hz, off, back to default.
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20000).result == 0
    gcs.collect(0.3)
    assert _rate(gcs.collect(2.0), "LOCAL_POSITION_NED") == pytest.approx(50.0, rel=0.15)
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1).result == 0
    gcs.collect(0.3)
    assert not [m for m in gcs.collect(1.0) if m.get_type() == "LOCAL_POSITION_NED"]
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 0).result == 0
    assert gcs.wait("LOCAL_POSITION_NED", 2.0)
    assert (
        gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == M.MAV_RESULT_UNSUPPORTED
    )


def test_exactly_one_ack_per_command_and_unknown_unsupported(rig_factory) -> None:
    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    gcs.collect(0.2)
    sent = [
        (31337, M.MAV_RESULT_UNSUPPORTED),
        (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED),
        (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED),
    ]  # a byte-identical retransmission
    for cmd, _ in sent:
        gcs.mav.command_long_send(1, 1, cmd, 0, 1, 4, 3, math.nan, math.nan, math.nan, math.nan)
    gcs.mav.command_int_send(1, 1, 0, 4242, 0, 0, 0, 0, 0, 0, 0, 0, 0.0)
    acks = [m for m in gcs.collect(1.5) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [*sent, (4242, M.MAV_RESULT_UNSUPPORTED)]
    assert all((a.progress, a.result_param2) == (0, 0) for a in acks)
    # Unknown modes are refused; messages for another system get no answer at all.
    assert gcs.set_mode(4, 9) == M.MAV_RESULT_DENIED
    gcs.mav.command_long_send(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    gcs.mav.command_long_send(1, 99, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert not [m for m in gcs.collect(1.0) if m.get_type() == "COMMAND_ACK"]
    assert not rig.ap.commander.armed and rig.ap.counters["other_target"] >= 2
    # Pre-arm refusal carries its reason in STATUSTEXT: OFFBOARD without setpoints.
    assert gcs.set_mode(*OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED
    st = gcs.wait("STATUSTEXT", 3.0, lambda m: "denied" in m.text)
    assert "offboard" in st.text.lower()
    assert gcs.set_mode(*MISSION) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no mission stored
    # Disarm in the air is refused; kill (21196) works anywhere.
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: not rig.ap.state.landed and rig.ap.state.position_ned_m[2] < -1.5, 10.0, "climb"
    )
    assert gcs.command(400, 0).result == M.MAV_RESULT_DENIED
    assert gcs.command(400, 0, 21196).result == 0
    assert gcs.wait("HEARTBEAT", 3.0, lambda m: not m.base_mode & 128)


def test_parameters_round_trip_bytewise_and_take_effect(rig_factory) -> None:
    rig = rig_factory(speed=6.0)
    gcs = rig.gcs
    gcs.mav.param_request_list_send(1, 1)
    values = {}
    end = time.monotonic() + 5.0
    count = None
    while time.monotonic() < end and (count is None or len(values) < count):
        m = gcs.recv(0.1)
        if m is not None and m.get_type() == "PARAM_VALUE":
            values[m.param_index] = m
            count = m.param_count
    assert count == len(rig.ap.params) and sorted(values) == list(range(count))
    names = {m.param_id: m for m in values.values()}
    for n in (
        "MIS_TAKEOFF_ALT",
        "RTL_RETURN_ALT",
        "MPC_XY_CRUISE",
        "COM_OF_LOSS_T",
        "NAV_ACC_RAD",
        "COM_DISARM_LAND",
        "COM_DISARM_PRFLT",
        "SIM_POS_P",
    ):
        assert n in names
    assert names["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    # Read by name and by index.
    gcs.mav.param_request_read_send(1, 1, b"RTL_RETURN_ALT", -1)
    m = gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    gcs.mav.param_request_read_send(1, 1, b"", m.param_index)
    assert (
        gcs.wait("PARAM_VALUE", 3.0, lambda x: x.param_index == m.param_index).param_id
        == "RTL_RETURN_ALT"
    )
    # INT32 set bytewise and echoed bytewise with the same type.
    wire = struct.unpack("<f", struct.pack("<i", 3))[0]
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", wire, M.MAV_PARAM_TYPE_INT32)
    echo = gcs.wait("PARAM_VALUE", 3.0, lambda x: x.param_id == "COM_OBL_RC_ACT")
    assert echo.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 3
    assert rig.ap.params.get("COM_OBL_RC_ACT") == 3
    # Unknown name: no answer (PX4).
    gcs.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    assert not [x for x in gcs.collect(0.7) if x.get_type() == "PARAM_VALUE"]
    # MIS_TAKEOFF_ALT takes effect: NaN-altitude takeoff climbs to it.
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 4.0, M.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait("PARAM_VALUE", 3.0, lambda x: x.param_id == "MIS_TAKEOFF_ALT")
    assert echo.param_value == 4.0 and echo.param_type == M.MAV_PARAM_TYPE_REAL32
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: _mode(rig.last("HEARTBEAT")) == HOLD and rig.last("LOCAL_POSITION_NED").z < -3.5,
        20.0,
        "takeoff to MIS_TAKEOFF_ALT",
    )
    gcs.collect(1.0)
    assert rig.last("LOCAL_POSITION_NED").z == pytest.approx(-4.0, abs=0.5)


def test_takeoff_hold_land_auto_disarm_envelope_and_rearm(rig_factory) -> None:
    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    assert gcs.command(400, 1).result == 0
    home = gcs.wait("HOME_POSITION", 3.0)
    assert gcs.command(22, *[math.nan] * 7).result == 0
    zs, landed_states, globals_ = [], [], []
    t0 = rig.ap.stats()["sim_time_s"]
    while rig.ap.stats()["sim_time_s"] - t0 < 8.0:
        m = gcs.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "LOCAL_POSITION_NED":
            zs.append((m.time_boot_ms, m.x, m.y, m.z, m.vz))
        elif m.get_type() == "GLOBAL_POSITION_INT":
            globals_.append((m.time_boot_ms, m.relative_alt * 1e-3, m.vz * 1e-2))
        elif m.get_type() == "EXTENDED_SYS_STATE":
            landed_states.append(m.landed_state)
    # Telemetry is consistent with itself: integrating vz gives the change of z, and
    # GLOBAL_POSITION_INT agrees with LOCAL_POSITION_NED at the same time_boot_ms.
    rec = np.array(zs)
    integral = np.sum(0.5 * (rec[1:, 4] + rec[:-1, 4]) * np.diff(rec[:, 0]) * 1e-3)
    assert integral == pytest.approx(rec[-1, 3] - rec[0, 3], abs=0.15)
    by_t = {int(r[0]): r for r in rec}
    pairs = [(g, by_t[int(g[0])]) for g in globals_ if int(g[0]) in by_t]
    assert len(pairs) > 20
    assert all(abs(g[1] + (lp[3] - home.z)) < 0.05 and abs(g[2] - lp[4]) < 0.02 for g, lp in pairs)
    z = np.array([r[3] for r in zs])
    xy = np.array([r[1:3] for r in zs])
    t = np.array([r[0] for r in zs]) * 1e-3
    assert -z.min() < 2.5 + 1.5  # overshoot < 1.5 m
    assert abs(z[-1] + 2.5) < 0.5  # reached MIS_TAKEOFF_ALT
    assert np.abs(xy - xy[0]).max() < 1.0  # horizontal drift < 1 m
    climb = np.diff(-z) / np.diff(t)
    assert climb.max() >= 1.0
    assert M.MAV_LANDED_STATE_TAKEOFF in landed_states
    assert landed_states[-1] == M.MAV_LANDED_STATE_IN_AIR
    assert _mode(rig.last("HEARTBEAT")) == HOLD
    # Hold: within 0.5 m vertically and 1 m horizontally for 3 s of sim time.
    hold = [m for m in gcs.collect(0.75) if m.get_type() == "LOCAL_POSITION_NED"]
    assert all(
        abs(m.z + 2.5) < 0.5 and math.hypot(m.x - xy[-1, 0], m.y - xy[-1, 1]) < 1.0 for m in hold
    )
    # Land: descent, LANDING, touchdown, auto-disarm within 5 s of touchdown.
    assert gcs.set_mode(*LAND, armed=True) == 0
    touchdown_t = disarm_t = None
    states = []
    t0 = rig.ap.stats()["sim_time_s"]
    while disarm_t is None and rig.ap.stats()["sim_time_s"] - t0 < 20.0:
        m = gcs.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "EXTENDED_SYS_STATE":
            states.append(m.landed_state)
            if m.landed_state == M.MAV_LANDED_STATE_ON_GROUND and touchdown_t is None:
                touchdown_t = rig.ap.stats()["sim_time_s"]
        if m.get_type() == "HEARTBEAT" and not m.base_mode & 128:
            disarm_t = rig.ap.stats()["sim_time_s"]
    assert M.MAV_LANDED_STATE_LANDING in states
    assert touchdown_t is not None and disarm_t is not None
    assert disarm_t - touchdown_t <= 5.0
    lp = rig.last("LOCAL_POSITION_NED")
    assert math.hypot(lp.x - xy[-1, 0], lp.y - xy[-1, 1]) < 1.0 and abs(lp.z - home.z) < 0.2
    # Arming again from LAND mode works, and so does the next takeoff.
    assert _mode(rig.last("HEARTBEAT")) == LAND
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(lambda: rig.last("LOCAL_POSITION_NED").z < -1.5, 10.0, "second takeoff")


class LossyMissionClient:
    """The GCS side of the mission protocol with MAVSDK's timeouts (0.5 s, 5 retries), over a
    link that drops and duplicates datagrams the client sends."""

    def __init__(self, gcs: Gcs, drop: float, dup: float, seed: int = 7) -> None:
        self.gcs, self.drop, self.dup = gcs, drop, dup
        self.rng = random.Random(seed)
        self.sent = 0

    def _send(self, fn, *args) -> None:
        if self.rng.random() < self.drop:
            return
        for _ in range(2 if self.rng.random() < self.dup else 1):
            fn(*args)
            self.sent += 1

    def upload(self, items: list[tuple], mission_type: int = 0, deadline_s: float = 30.0) -> int:
        mav = self.gcs.mav
        end = time.monotonic() + deadline_s
        self._send(mav.mission_count_send, 1, 1, len(items), mission_type)
        last = time.monotonic()
        retries = 0
        while time.monotonic() < end:
            m = self.gcs.recv(0.05)
            if m is not None and m.get_type() == "MISSION_REQUEST_INT":
                assert m.mission_type == mission_type
                self._send(mav.mission_item_int_send, 1, 1, m.seq, *items[m.seq][1:], mission_type)
                last, retries = time.monotonic(), 0
            elif m is not None and m.get_type() == "MISSION_ACK":
                return int(m.type)
            elif time.monotonic() - last > 0.5:
                retries += 1
                assert retries <= 5, "upload timed out"
                # MAVSDK re-sends the COUNT until the first request arrives.
                self._send(mav.mission_count_send, 1, 1, len(items), mission_type)
                last = time.monotonic()
        raise AssertionError("upload did not finish")

    def download(self, mission_type: int = 0, deadline_s: float = 30.0) -> list:
        mav = self.gcs.mav
        end = time.monotonic() + deadline_s
        count = None
        got: dict[int, object] = {}
        last = 0.0
        while time.monotonic() < end:
            if time.monotonic() - last > 0.5:
                if count is None:
                    self._send(mav.mission_request_list_send, 1, 1, mission_type)
                else:
                    nxt = min(set(range(count)) - set(got))
                    self._send(mav.mission_request_int_send, 1, 1, nxt, mission_type)
                last = time.monotonic()
            m = self.gcs.recv(0.05)
            if m is None:
                continue
            if m.get_type() == "MISSION_COUNT" and count is None:
                count = m.count
                last = 0.0
            elif m.get_type() == "MISSION_ITEM_INT" and count is not None:
                got[m.seq] = m
                if len(got) == count:
                    mav.mission_ack_send(1, 1, 0, mission_type)
                    return [got[i] for i in range(count)]
                nxt = min(set(range(count)) - set(got))
                self._send(mav.mission_request_int_send, 1, 1, nxt, mission_type)
                last = time.monotonic()
        raise AssertionError("download did not finish")


def _wp(
    seq: int,
    north_m: float,
    east_m: float,
    alt_m: float,
    hold_s: float = 0.0,
    radius_m: float = 1.0,
    cmd: int = 16,
    frame: int = 6,
) -> tuple:
    lat, lon, _ = (float(v) for v in ned_to_geodetic(PX4_SITL_HOME, (north_m, east_m, 0.0)))
    return (
        seq,
        frame,
        cmd,
        int(seq == 0),
        1,
        hold_s,
        radius_m,
        0.0,
        math.nan,
        round(lat * 1e7),
        round(lon * 1e7),
        alt_m,
    )


def test_mission_round_trip_over_lossy_link(rig_factory) -> None:
    rig = rig_factory(speed=4.0)
    client = LossyMissionClient(rig.gcs, drop=0.25, dup=0.2)
    items = [_wp(i, 5.0 * i, 3.0 * (i % 3), 10.0 + i, hold_s=0.5 * (i % 2)) for i in range(20)]
    assert client.upload(items) == M.MAV_MISSION_ACCEPTED
    back = client.download()
    for sent, got in zip(items, back, strict=True):
        seq, frame, cmd, _cur, auto, p1, p2, p3, _p4, x, y, z = sent
        assert (got.seq, got.frame, got.command, got.autocontinue) == (seq, frame, cmd, auto)
        assert (got.param1, got.param2, got.param3) == (p1, p2, p3) and math.isnan(got.param4)
        assert (got.x, got.y) == (x, y) and got.z == pytest.approx(z, abs=1e-6)
    assert rig.gcs.wait("MISSION_CURRENT", 3.0).total == 20
    rig.gcs.mav.mission_set_current_send(1, 1, 7)
    cur = rig.gcs.wait("MISSION_CURRENT", 3.0, lambda m: m.seq == 7)
    assert cur.mission_state == M.MISSION_STATE_NOT_STARTED and cur.mission_mode == 2
    # Fence and rally types are independent stores.
    fence = [(i, 5, 5003, 0, 1, 4, 0, 0, 0, 473977420 + 100 * i, 85455940, 0.0) for i in range(3)]
    assert client.upload(fence, mission_type=1) == M.MAV_MISSION_ACCEPTED
    assert len(client.download(mission_type=1)) == 3
    assert len(client.download(mission_type=0)) == 20
    rig.gcs.mav.mission_clear_all_send(1, 1, 0)
    assert rig.gcs.wait("MISSION_ACK", 3.0).type == M.MAV_MISSION_ACCEPTED


def test_mission_flight_reaches_items_in_order_then_rtl(rig_factory) -> None:
    rig = rig_factory(speed=6.0)
    gcs = rig.gcs
    gcs.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 12.0, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    square = [(12.0, 0.0), (12.0, 12.0), (0.0, 12.0)]
    items = [_wp(i, n, e, 8.0, hold_s=0.5 if i == 1 else 0.0) for i, (n, e) in enumerate(square)]
    items.append((3, 2, 178, 0, 1, 1.0, 3.0, -1.0, 0.0, 0, 0, math.nan))  # DO_CHANGE_SPEED 3
    items.append((4, 2, 20, 0, 1, math.nan, math.nan, math.nan, math.nan, 0, 0, 0.0))  # RTL
    client = LossyMissionClient(gcs, 0.0, 0.0)
    assert client.upload(items) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(400, 1).result == 0
    assert gcs.set_mode(*MISSION, armed=True) == 0  # armed and landed: takes off by itself
    reached: list[tuple[int, tuple[float, float, float]]] = []
    modes, states = [], []
    lp = None
    t0 = rig.ap.stats()["sim_time_s"]
    disarmed = False
    while not disarmed and rig.ap.stats()["sim_time_s"] - t0 < 120.0:
        m = gcs.recv(0.05)
        if m is None:
            continue
        kind = m.get_type()
        if kind == "LOCAL_POSITION_NED":
            lp = m
        elif kind == "MISSION_ITEM_REACHED":
            s = rig.ap.state.position_ned_m
            reached.append((m.seq, (float(s[0]), float(s[1]), float(s[2]))))
        elif kind == "HEARTBEAT":
            modes.append(_mode(m))
            disarmed = bool(modes.count(MISSION)) and not m.base_mode & 128
        elif kind == "MISSION_CURRENT":
            states.append(m.mission_state)
    assert disarmed, "mission + RTL did not end with a landing and disarm"
    seqs = [r[0] for r in reached]
    assert seqs[:3] == [0, 1, 2] and 4 in seqs
    for seq, pos in reached[:3]:
        n, e = square[seq]
        # reported only when really there: within the 1 m acceptance radius (+ 0.3 m margin
        # for the position sampled a little after the report)
        assert math.hypot(pos[0] - n, pos[1] - e) < 1.3 and abs(pos[2] + 8.0) < 1.0
    # Mode stays MISSION until the RTL item, then RTL; never anything else.
    first = modes.index(MISSION)
    seen = [mm for i, mm in enumerate(modes[first:]) if i == 0 or mm != modes[first + i - 1]]
    assert seen == [MISSION, (4, 5)]
    assert M.MISSION_STATE_ACTIVE in states and M.MISSION_STATE_COMPLETE in states
    assert math.hypot(lp.x, lp.y) < 2.0  # landed at home
    assert rig.ap.navigator.executor.speed_override_m_s == 3.0


def test_offboard_square_position_then_velocity(rig_factory) -> None:
    rig = rig_factory(speed=2.0)
    gcs = rig.gcs
    mav = gcs.mav
    state = {"sp": ("pos", (0.0, 0.0, -5.0))}

    def stream(seconds: float) -> list:
        out = []
        end = time.monotonic() + seconds
        nxt = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= nxt:
                kind, v = state["sp"]
                if kind == "pos":
                    mav.set_position_target_local_ned_send(
                        0, 1, 1, 1, 0x09F8, *v, 0, 0, 0, 0, 0, 0, 0.0, 0
                    )
                else:
                    mav.set_position_target_local_ned_send(
                        0, 1, 1, 1, 0x09C7, 0, 0, 0, *v, 0, 0, 0, 0.0, 0
                    )
                nxt = time.monotonic() + 0.025  # 40 Hz wall = 20 Hz of sim time
            m = gcs.recv(0.005)
            if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                out.append(m)
        return out

    assert gcs.set_mode(*OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED  # nothing streamed
    # A loaded test machine may stall this client; the loss failsafe has its own test.
    mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 3.0, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    stream(0.5)
    assert gcs.command(400, 1).result == 0
    assert gcs.set_mode(*OFFBOARD, armed=True) == 0  # on the ground, armed: climbs
    stream(4.0)
    lp = rig.last("LOCAL_POSITION_NED")
    assert abs(lp.z + 5.0) < 0.5 and math.hypot(lp.x, lp.y) < 0.5
    corners = [(10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 0.0)]
    prev = (0.0, 0.0)
    for n, e in corners:
        state["sp"] = ("pos", (n, e, -5.0))
        track = stream(4.0)  # 8 s of sim time
        end = track[-1]
        assert math.hypot(end.x - n, end.y - e) < 0.5 and abs(end.z + 5.0) < 0.5
        # cross-track error from the straight corner-to-corner line stays < 2 m
        a, b = np.array(prev), np.array([n, e])
        d = (b - a) / np.linalg.norm(b - a)
        cross = [abs(d[0] * (m.y - a[1]) - d[1] * (m.x - a[0])) for m in track]
        assert max(cross) < 2.0
        prev = (n, e)
    # Velocity setpoints: 2 m/s north at constant altitude.
    state["sp"] = ("vel", (2.0, 0.0, 0.0))
    track = stream(3.0)
    steady = [m for m in track if m.time_boot_ms > track[0].time_boot_ms + 2000]
    assert steady and all(abs(m.vx - 2.0) < 0.3 and abs(m.vy) < 0.3 for m in steady)
    assert all(abs(m.z + 5.0) < 1.0 for m in track)
    assert _mode(rig.last("HEARTBEAT")) == OFFBOARD


def test_offboard_setpoint_loss_failsafe_hold_then_land(rig_factory) -> None:
    rig = rig_factory(speed=2.0)
    gcs = rig.gcs
    mav = gcs.mav

    def stream(seconds: float, vel: tuple[float, float, float] | None = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if vel is None:
                mav.set_position_target_local_ned_send(
                    0, 1, 1, 1, 0x09F8, 0, 0, -4.0, 0, 0, 0, 0, 0, 0, 0.0, 0
                )
            else:
                mav.set_position_target_local_ned_send(
                    0, 1, 1, 1, 0x09C7, 0, 0, 0, *vel, 0, 0, 0, 0.0, 0
                )
            gcs.collect(0.025)

    stream(0.5)
    assert gcs.command(400, 1).result == 0
    assert gcs.set_mode(*OFFBOARD, armed=True) == 0
    stream(3.0)
    stream(1.0, (3.0, 0.0, 0.0))
    t_lost = rig.ap.stats()["sim_time_s"]
    hb = gcs.wait("HEARTBEAT", 3.0, lambda m: _mode(m) == HOLD)
    t_hold = rig.ap.stats()["sim_time_s"]
    assert t_hold - t_lost < rig.ap.params.real("COM_OF_LOSS_T") + 0.6
    assert hb.base_mode & 128
    # It stops (does not keep flying the last velocity), then lands after COM_FAIL_ACT_T.
    gcs.collect(1.5)
    lp = rig.last("LOCAL_POSITION_NED")
    assert math.hypot(lp.vx, lp.vy) < 0.5
    gcs.wait("HEARTBEAT", 6.0, lambda m: _mode(m) == LAND)
    assert rig.ap.stats()["sim_time_s"] - t_hold >= rig.ap.params.real("COM_FAIL_ACT_T") - 0.2
    rig.sim_wait(lambda: not rig.ap.commander.armed, 25.0, "land and disarm after failsafe")


def test_offboard_loss_rtl_failsafe_flies_home_and_lands_there(rig_factory) -> None:
    """COM_OBL_RC_ACT = 3: after the loss hold, RTL really returns: it flies back to home
    (set at arming, here the origin), lands within NAV_ACC_RAD-like tolerance and disarms."""
    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    mav = gcs.mav
    rtl = struct.unpack("<f", struct.pack("<i", 3))[0]  # INT32 travels bytewise
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", rtl, M.MAV_PARAM_TYPE_INT32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert rig.ap.params.get("COM_OBL_RC_ACT") == 3
    gcs.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 8.0, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "RTL_RETURN_ALT")
    home = rig.ap.state.position_ned_m.copy()
    far = (18.0, -6.0, -5.0)

    def stream_until(pred, wall_s: float) -> None:
        end = time.monotonic() + wall_s
        while time.monotonic() < end and not pred():
            mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x09F8, *far, 0, 0, 0, 0, 0, 0, 0, 0)
            gcs.collect(0.02)

    stream_until(lambda: False, 0.3)
    assert gcs.command(400, 1).result == 0
    assert gcs.set_mode(*OFFBOARD, armed=True) == 0

    def out_there() -> bool:
        p = rig.ap.state.position_ned_m
        return math.hypot(p[0] - far[0], p[1] - far[1]) < 1.0 and abs(p[2] - far[2]) < 1.0

    stream_until(out_there, 40.0)
    assert out_there(), "offboard flight out did not arrive"
    # Stop streaming: HOLD, then the RTL action after COM_FAIL_ACT_T.
    gcs.wait("HEARTBEAT", 5.0, lambda m: _mode(m) == HOLD)
    gcs.wait("HEARTBEAT", 10.0, lambda m: _mode(m) == (4, 5))  # AUTO.RTL
    track = []
    end_wall = time.monotonic() + 120.0
    while rig.ap.commander.armed and time.monotonic() < end_wall:
        m = gcs.recv(0.05)
        if m is not None and m.get_type() == "LOCAL_POSITION_NED":
            track.append((m.x, m.y, m.z))
    assert not rig.ap.commander.armed, "RTL did not end with a landing and disarm"
    track = np.array(track)
    # It flew back (not landed where it was): the track passes from far out to home...
    assert np.hypot(track[0, 0] - far[0], track[0, 1] - far[1]) < 3.0
    # ...and it stands on the ground at home.
    p = rig.ap.state.position_ned_m
    assert math.hypot(p[0] - home[0], p[1] - home[1]) < 1.0
    assert abs(p[2] - home[2]) < 0.2 and rig.ap.state.landed


def test_do_reposition_and_change_speed(rig_factory) -> None:
    rig = rig_factory(speed=6.0)
    gcs = rig.gcs
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: _mode(rig.last("HEARTBEAT")) == HOLD and rig.last("LOCAL_POSITION_NED").z < -2.0,
        15.0,
        "takeoff",
    )
    assert gcs.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 4.0, -1, 0).result == 0
    lat, lon, _ = (float(v) for v in ned_to_geodetic(PX4_SITL_HOME, (15.0, -10.0, 0.0)))
    gcs.mav.command_int_send(
        1,
        1,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1,
        1,
        0,
        1.0,  # yaw in rad
        round(lat * 1e7),
        round(lon * 1e7),
        494.0,
    )
    ack = gcs.wait("COMMAND_ACK", 3.0, lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
    assert ack.result == 0
    rig.sim_wait(
        lambda: (
            math.hypot(
                rig.last("LOCAL_POSITION_NED").x - 15.0, rig.last("LOCAL_POSITION_NED").y + 10.0
            )
            < 0.5
        ),
        30.0,
        "reposition",
    )
    gcs.collect(1.0)
    lp = rig.last("LOCAL_POSITION_NED")
    assert abs(lp.z + 6.0) < 0.5 and math.hypot(lp.vx, lp.vy) < 0.3
    assert _mode(rig.last("HEARTBEAT")) == HOLD
    assert rig.last("ATTITUDE").yaw == pytest.approx(1.0, abs=0.1)  # p4 = yaw in rad


def test_heartbeat_on_change_and_at_least_1_hz_of_wall_time_when_slow(rig_factory) -> None:
    # A vehicle slower than real time still heartbeats every wall-clock second.
    slow = rig_factory(speed=0.25)
    t = [time.monotonic() for m in slow.gcs.collect(3.2) if m.get_type() == "HEARTBEAT"]
    assert len(t) >= 3 and max(np.diff(t)) < 1.2
    # Every mode change is announced at once, not at the next periodic heartbeat (three
    # changes, so a periodic heartbeat falling in the window by chance cannot pass the test).
    fast = rig_factory(speed=1.0)
    gcs = fast.gcs
    gcs.collect(0.3)
    for main, sub in ((4, 6), (4, 3), (4, 6)):
        gcs.mav.command_long_send(
            1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, math.nan, math.nan, math.nan, math.nan
        )
        t0 = time.monotonic()
        gcs.wait("HEARTBEAT", 1.0, lambda m, ms=(main, sub): _mode(m) == ms)
        assert time.monotonic() - t0 < 0.5
