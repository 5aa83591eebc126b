"""Pure logic of the vehicle: commander transitions, mission protocol, path profile, params."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from links.messages import FlightMode
from links.vocab import MavMissionResult, WireMissionItem
from sim.battery import Battery
from sim.commander import (
    ARM_CHECKS,
    MODE_REQUIREMENTS,
    Commander,
    Conditions,
    EventKind,
    Requirement,
    Result,
)
from sim.mission_protocol import (
    MissionProtocol,
    OutAck,
    OutCount,
    OutItem,
    OutRequest,
)
from sim.params import DEFAULT_PARAMS, INT32, ParamTable
from sim.pathgen import straight_line_path

GCS = (245, 190)


def _item(seq: int, command: int = 16, mission_type: int = 0, frame: int = 6) -> WireMissionItem:
    return WireMissionItem(
        seq,
        frame,
        command,
        int(seq == 0),
        1,
        0.5,
        1.0,
        0.0,
        math.nan,
        473977420 + seq,
        85455940,
        10.0,
        mission_type,
    )


# ---------------------------------------------------------------------------- commander
@pytest.mark.parametrize("mode", sorted(MODE_REQUIREMENTS, key=lambda m: m.name))
def test_every_mode_requirement_is_enforced(mode: FlightMode) -> None:
    """Each requirement of the table, when unmet alone, refuses the switch with a reason."""
    full = Conditions(landed=False, home_valid=True, mission_valid=True, offboard_signal=True)
    for req in MODE_REQUIREMENTS[mode]:
        cmd = Commander(
            ParamTable(), FlightMode.MANUAL if mode is not FlightMode.MANUAL else FlightMode.HOLD
        )
        field = {
            Requirement.HOME: "home_valid",
            Requirement.MISSION: "mission_valid",
            Requirement.OFFBOARD_SIGNAL: "offboard_signal",
        }[req]
        bad = Conditions(**{**{f: getattr(full, f) for f in full.__slots__}, field: False})
        assert cmd.request_mode(mode, bad, 0.0) is Result.TEMPORARILY_REJECTED
        texts = [e.text for e in cmd.events if e.kind is EventKind.STATUSTEXT]
        assert texts and "denied" in texts[-1]
    cmd = Commander(
        ParamTable(), FlightMode.MANUAL if mode is not FlightMode.MANUAL else FlightMode.HOLD
    )
    epoch = cmd.mode_epoch
    assert cmd.request_mode(mode, full, 0.0) is Result.ACCEPTED
    assert cmd.mode is mode and cmd.mode_epoch == epoch + 1
    # Re-selecting the current mode is accepted and has no side effect.
    assert cmd.request_mode(mode, full, 1.0) is Result.ACCEPTED
    assert cmd.mode_epoch == epoch + 1


def test_unsupported_modes_are_denied() -> None:
    cmd = Commander(ParamTable())
    for mode in (FlightMode.READY, FlightMode.UNKNOWN):
        assert cmd.request_mode(mode, Conditions(landed=True), 0.0) is Result.DENIED


def test_arming_checks_and_disarm_rules() -> None:
    p = ParamTable()
    assert Requirement.LANDED in ARM_CHECKS
    cmd = Commander(p)
    assert cmd.request_arm(Conditions(landed=False), 0.0) is Result.TEMPORARILY_REJECTED
    assert (
        cmd.request_arm(Conditions(landed=True, battery_fraction=0.01), 0.0)
        is Result.TEMPORARILY_REJECTED
    )
    cmd.mode = FlightMode.OFFBOARD  # armed in offboard needs the signal (mode must be ready)
    assert cmd.request_arm(Conditions(landed=True), 0.0) is Result.TEMPORARILY_REJECTED
    cmd.mode = FlightMode.HOLD
    assert cmd.request_arm(Conditions(landed=True), 0.0) is Result.ACCEPTED
    assert cmd.request_arm(Conditions(landed=True), 0.1) is Result.ACCEPTED  # idempotent
    assert cmd.request_disarm(Conditions(landed=False), 1.0) is Result.DENIED
    assert cmd.armed
    assert cmd.request_disarm(Conditions(landed=False), 1.0, force=True) is Result.ACCEPTED
    assert not cmd.armed


def test_auto_disarm_preflight_and_after_landing() -> None:
    p = ParamTable()
    cmd = Commander(p)
    cmd.request_arm(Conditions(landed=True), 0.0)
    for t in np.arange(0.0, 9.9, 0.1):
        cmd.update(Conditions(landed=True), float(t))
    assert cmd.armed
    cmd.update(Conditions(landed=True), 10.05)
    assert not cmd.armed  # COM_DISARM_PRFLT = 10 s
    cmd.request_arm(Conditions(landed=True), 20.0)
    cmd.update(Conditions(landed=False), 21.0)  # took off
    for t in np.arange(21.1, 40.0, 0.1):
        cmd.update(Conditions(landed=False), float(t))
    assert cmd.armed  # never in the air
    cmd.update(Conditions(landed=True), 40.0)  # touchdown
    cmd.update(Conditions(landed=True), 41.9)
    assert cmd.armed
    cmd.update(Conditions(landed=True), 42.05)
    assert not cmd.armed  # COM_DISARM_LAND = 2 s after touchdown


def test_offboard_loss_holds_then_lands() -> None:
    p = ParamTable()
    cmd = Commander(p)
    cmd.request_arm(Conditions(landed=True), 0.0)
    air = Conditions(landed=False, offboard_signal=True)
    cmd.update(air, 0.5)
    assert cmd.request_mode(FlightMode.OFFBOARD, air, 1.0) is Result.ACCEPTED
    cmd.update(air, 1.5)
    lost = Conditions(landed=False, offboard_signal=False)
    cmd.update(lost, 2.0)
    assert cmd.mode is FlightMode.HOLD and cmd.in_failsafe
    cmd.update(lost, 2.0 + p.real("COM_FAIL_ACT_T") - 0.1)
    assert cmd.mode is FlightMode.HOLD
    cmd.update(lost, 2.0 + p.real("COM_FAIL_ACT_T") + 0.01)
    assert cmd.mode is FlightMode.LAND  # COM_OBL_RC_ACT = 4 (land)
    # With RTL as the action:
    cmd2 = Commander(p)
    p.set("COM_OBL_RC_ACT", 3)
    cmd2.request_arm(Conditions(landed=True), 0.0)
    cmd2.update(air, 0.5)
    cmd2.request_mode(FlightMode.OFFBOARD, air, 1.0)
    cmd2.update(lost, 2.0)
    cmd2.request_mode(FlightMode.POSCTL, lost, 3.0)  # the user takes over: no action later
    cmd2.update(lost, 30.0)
    assert cmd2.mode is FlightMode.POSCTL
    # Nobody takes over: the RTL action runs after COM_FAIL_ACT_T (the flight test checks that
    # the vehicle then really returns and lands at home).
    cmd3 = Commander(p)
    cmd3.request_arm(Conditions(landed=True), 0.0)
    cmd3.update(air, 0.5)
    cmd3.request_mode(FlightMode.OFFBOARD, air, 1.0)
    cmd3.update(lost, 2.0)
    cmd3.update(lost, 2.0 + p.real("COM_FAIL_ACT_T") - 0.1)
    assert cmd3.mode is FlightMode.HOLD
    cmd3.update(lost, 2.0 + p.real("COM_FAIL_ACT_T") + 0.01)
    assert cmd3.mode is FlightMode.RTL


# ---------------------------------------------------------------------------- params
def test_param_table_types_and_set() -> None:
    p = ParamTable()
    assert len(p) == len(DEFAULT_PARAMS)
    for name in (
        "MIS_TAKEOFF_ALT",
        "RTL_RETURN_ALT",
        "MPC_XY_CRUISE",
        "COM_OF_LOSS_T",
        "NAV_ACC_RAD",
        "COM_DISARM_LAND",
        "COM_DISARM_PRFLT",
    ):
        assert name in p
    assert p.get("MIS_TAKEOFF_ALT") == 2.5 and p.get("RTL_RETURN_ALT") == 60.0
    assert p.set("MIS_TAKEOFF_ALT", 7.25) and p.get("MIS_TAKEOFF_ALT") == 7.25
    assert not p.set("MIS_TAKEOFF_ALT", math.nan)
    assert p.spec("COM_OBL_RC_ACT").param_type == INT32
    assert not p.set("COM_OBL_RC_ACT", 2.5) and p.set("COM_OBL_RC_ACT", 3)
    assert isinstance(p.get("COM_OBL_RC_ACT"), int)


# ---------------------------------------------------------------------------- battery
def test_battery_drains_with_thrust_momentum_theory() -> None:
    b = Battery(capacity_mah=5000, n_cells=4, rotor_disc_area_m2=0.2)
    # Independent check of the hover power: T^1.5 / sqrt(2 rho A) / FM + avionics.
    t = 2.0 * 9.81
    expected_w = t**1.5 / math.sqrt(2 * 1.225 * 0.2) / 0.5 + 5.0
    assert b.power_w(t, True) == pytest.approx(expected_w)
    for _ in range(600):
        b.step(1.0, t, True)  # ten minutes of hover
    r = b.reading()
    assert 0.2 < r.remaining_fraction < 0.6  # an x500 hovers ~15-20 min on 5 Ah
    assert r.voltage_v < 4 * 4.05 and r.time_remaining_s > 0
    idle = Battery()
    idle.step(600.0, 0.0, False)
    assert idle.remaining_fraction > 0.98


# ---------------------------------------------------------------------------- paths
@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.floats(-30, -1)),
        min_size=2,
        max_size=5,
    ),
    st.floats(1.0, 12.0),
)
def test_straight_line_path_is_smooth_and_bounded(pts: list, cruise: float) -> None:
    w = np.array(pts, dtype=np.float64)
    path = straight_line_path(w, cruise, None, accel_max_m_s2=2.5, vertical_speed_max_m_s=1.5)
    assert np.allclose(path.position_ned_m[0], w[0])
    assert np.allclose(path.position_ned_m[-1], w[-1], atol=1e-6)
    speed = np.linalg.norm(path.velocity_ned_m_s, axis=1)
    assert speed.max() <= cruise + 1e-9
    assert np.abs(path.velocity_ned_m_s[:, 2]).max() <= 1.5 + 1e-9
    assert np.linalg.norm(path.acceleration_ned_m_s2, axis=1).max() <= 2.5 + 1e-6
    if len(path.t_s) < 2:  # all waypoints coincide (legs under 1 µm are skipped as empty)
        assert np.linalg.norm(w - w[0], axis=1).max() < 1e-6 * len(w)
        return
    # velocity is the derivative of position (independent finite-difference check)
    dt = np.diff(path.t_s)
    fd = np.diff(path.position_ned_m, axis=0) / dt[:, None]
    mid = 0.5 * (path.velocity_ned_m_s[1:] + path.velocity_ned_m_s[:-1])
    assert np.abs(fd - mid).max() < 0.05
    # it visits every waypoint (rest-to-rest segments)
    for p in w:
        assert (
            np.linalg.norm(path.position_ned_m - p, axis=1).min() < 1e-6
            or np.linalg.norm(w[0] - p) < 1e-6
        )


# ---------------------------------------------------------------------------- mission protocol
def _upload(proto: MissionProtocol, items: list[WireMissionItem], now: float = 0.0) -> list:
    out = proto.on_count(GCS, len(items), items[0].mission_type, now)
    log = list(out)
    while out and isinstance(out[-1], OutRequest):
        out = proto.on_item(GCS, items[out[-1].seq], now)
        log += out
    return log


def test_upload_download_round_trip_keeps_items_bit_for_bit() -> None:
    committed = []
    proto = MissionProtocol(lambda t, items: committed.append((t, items)))
    items = [_item(i) for i in range(5)]
    log = _upload(proto, items)
    assert isinstance(log[-1], OutAck) and log[-1].result is MavMissionResult.ACCEPTED
    assert [o.seq for o in log if isinstance(o, OutRequest)] == [0, 1, 2, 3, 4]
    assert committed == [(0, items)]
    (count,) = proto.on_request_list(GCS, 0)
    assert isinstance(count, OutCount) and count.count == 5
    back = [proto.on_request_item(GCS, i, 0)[0] for i in range(5)]
    assert all(isinstance(b, OutItem) for b in back)
    got = [b.item for b in back]
    assert [g.x for g in got] == [i.x for i in items]
    assert all(math.isnan(g.param4) for g in got)  # NaN stays NaN
    assert proto.on_request_item(GCS, 5, 0)[0].result is MavMissionResult.INVALID_SEQUENCE


def test_duplicates_out_of_sequence_restart_and_timeout() -> None:
    proto = MissionProtocol()
    items = [_item(i) for i in range(4)]
    assert proto.on_count(GCS, 4, 0, 0.0) == [OutRequest(GCS, 0, 0)]
    assert proto.on_item(GCS, items[0], 0.1) == [OutRequest(GCS, 1, 0)]
    assert proto.on_item(GCS, items[0], 0.1) == []  # duplicate: ignored
    assert proto.on_item(GCS, items[2], 0.2) == [OutRequest(GCS, 1, 0)]  # out of sequence
    assert proto.on_item((1, 2), items[1], 0.2) == []  # someone else's item
    # lost item: re-requested every retry period (PX4: 0.25 s) while the client is silent, then
    # dropped once nothing arrived from it for the protocol timeout (PX4: 5 s since t = 0.2)
    assert proto.tick(0.3) == []
    ticks = [(float(t), proto.tick(float(t))) for t in np.arange(0.55, 6.0, 0.3)]
    requests = [t for t, outs in ticks if outs == [OutRequest(GCS, 1, 0)]]
    assert requests == [t for t, _ in ticks if t - 0.2 <= 5.0]
    t_cancel, outs = next((t, outs) for t, outs in ticks if t not in requests)
    assert t_cancel - 0.2 > 5.0 and t_cancel - 0.3 <= 5.2
    assert isinstance(outs[0], OutAck) and outs[0].result is MavMissionResult.OPERATION_CANCELLED
    assert all(outs == [] for t, outs in ticks if t > t_cancel)
    assert proto.upload is None and proto.stored[0] == [] and proto.dropped == 1
    # a repeated COUNT restarts the transfer from item 0
    proto.on_count(GCS, 4, 0, 5.0)
    proto.on_item(GCS, items[0], 5.0)
    assert proto.on_count(GCS, 4, 0, 5.1) == [OutRequest(GCS, 0, 0)]
    log = _upload(proto, items, 6.0)
    assert log[-1].result is MavMissionResult.ACCEPTED and proto.stored[0] == items


def test_fence_rally_clear_and_refusals() -> None:
    proto = MissionProtocol()
    fence = [_item(i, command=5001, mission_type=1, frame=5) for i in range(3)]
    assert _upload(proto, fence)[-1].result is MavMissionResult.ACCEPTED
    assert proto.on_request_list(GCS, 1)[0].count == 3
    assert proto.on_request_list(GCS, 2)[0].count == 0
    assert proto.on_count(GCS, 10_000, 0, 0.0)[0].result is MavMissionResult.NO_SPACE
    bad = [WireMissionItem(0, 1, 16, 1, 1, 0, 0, 0, 0, 0, 0, 5.0)]  # local frame waypoint
    assert _upload(proto, bad)[-1].result is MavMissionResult.UNSUPPORTED_FRAME
    unknown = [WireMissionItem(0, 6, 99, 1, 1, 0, 0, 0, 0, 1, 1, 5.0)]
    assert _upload(proto, unknown)[-1].result is MavMissionResult.UNSUPPORTED
    assert proto.on_clear_all(GCS, 255)[0].result is MavMissionResult.ACCEPTED
    assert proto.stored == {0: [], 1: [], 2: []}
    assert proto.on_count(GCS, 0, 0, 0.0)[0].result is MavMissionResult.ACCEPTED


@settings(max_examples=150, deadline=None)
@given(
    st.integers(min_value=1, max_value=30),
    st.floats(min_value=0.0, max_value=0.4),
    st.floats(min_value=0.0, max_value=0.4),
    st.integers(min_value=0, max_value=2**31),
)
def test_mission_upload_over_lossy_channel_is_exact_or_cancelled(
    n: int, drop: float, dup: float, seed: int
) -> None:
    """A MAVSDK-like client (0.5 s timeout, 5 retries) over a channel that drops and duplicates
    both ways, on a virtual clock: the vehicle either stores exactly the sent items or keeps its
    old mission; it never stores a partial or reordered one."""
    rnd = np.random.default_rng(seed)
    committed: list[list[WireMissionItem]] = []
    proto = MissionProtocol(lambda t, items: committed.append(list(items)))
    old = [_item(0)]
    proto.stored[0] = old
    items = [_item(i) for i in range(n)]
    now = 0.0
    to_vehicle: list = []
    to_client: list = []

    def chan(queue: list, msg: object) -> None:
        if rnd.random() < drop:
            return
        queue.append(msg)
        if rnd.random() < dup:
            queue.append(msg)

    chan(to_vehicle, ("count", n))
    last_client_activity, retries, done = 0.0, 0, None
    while now < 200.0 and done is None:
        now += 0.05
        while to_vehicle:
            kind, arg = to_vehicle.pop(0)
            outs = (
                proto.on_count(GCS, arg, 0, now)
                if kind == "count"
                else proto.on_item(GCS, items[arg], now)
            )
            for o in outs:
                chan(to_client, o)
        for o in proto.tick(now):
            chan(to_client, o)
        while to_client:
            o = to_client.pop(0)
            last_client_activity, retries = now, 0
            if isinstance(o, OutRequest):
                chan(to_vehicle, ("item", o.seq))
            elif isinstance(o, OutAck):
                done = o.result
        if done is None and now - last_client_activity > 0.5:
            retries += 1
            last_client_activity = now
            if retries > 5:
                done = "client gave up"
            else:
                chan(to_vehicle, ("count", n))  # MAVSDK restarts by re-sending the COUNT
    event(f"outcome: {done}")
    for c in committed:
        assert c == items  # anything ever committed is the exact mission
    if proto.stored[0] != items:
        assert proto.stored[0] == old
    if done is MavMissionResult.ACCEPTED:
        assert proto.stored[0] == items


def test_lost_final_ack_is_answered_again_and_silence_not_retries_ends_a_transfer() -> None:
    """PX4 (mavlink_mission.cpp): the last item repeated after completion gets ACCEPTED again;
    a client that keeps sending items keeps the transfer alive however many re-requests."""
    proto = MissionProtocol()
    items = [_item(i) for i in range(3)]
    assert _upload(proto, items)[-1].result is MavMissionResult.ACCEPTED
    again = proto.on_item(GCS, items[2], 1.0)
    assert len(again) == 1 and again[0].result is MavMissionResult.ACCEPTED
    assert proto.on_item(GCS, items[1], 1.0) == []  # not the last one: ignored
    assert proto.on_item((1, 2), items[2], 1.0) == []  # another client: ignored
    assert proto.stored[0] == items and proto.completed == 1
    proto.on_count(GCS, 3, 0, 10.0)
    proto.on_item(GCS, items[0], 10.0)
    for k in range(40):  # 10 s of re-requests, an item (a duplicate) heard every 0.5 s
        t = 10.25 + 0.25 * k
        proto.tick(t)
        if k % 2:
            proto.on_item(GCS, items[0], t)
    assert proto.upload is not None and proto.upload.retries >= 20
    assert _upload(proto, items, 21.0)[-1].result is MavMissionResult.ACCEPTED
    assert proto.on_item(GCS, items[2], 21.0)[0].result is MavMissionResult.ACCEPTED
    proto.on_clear_all(GCS, 0)
    assert proto.on_item(GCS, items[2], 22.0) == []  # nothing completed since the clear


def test_re_request_timeout_follows_the_round_trip_within_bounds() -> None:
    """RFC 6298 on request -> item times: a short link re-requests after min_retry_s, a slow or
    erratic one never later than PX4's fixed 0.25 s; the first request waits the full 0.25 s."""
    items = [_item(i) for i in range(30)]

    def first_rerequest(rtt: float) -> float:
        proto = MissionProtocol()
        now = 0.0
        proto.on_count(GCS, 30, 0, now)
        for it in items[:20]:
            now += rtt
            proto.on_item(GCS, it, now)
        t = now
        while not proto.tick(t):  # item 20 is lost: when does the vehicle ask again?
            t += 0.001
        return t - now

    assert first_rerequest(0.002) == pytest.approx(0.05, abs=0.002)
    assert first_rerequest(0.04) == pytest.approx(0.05, abs=0.002)  # 0.04 + 4 * ~0
    assert first_rerequest(0.5) == pytest.approx(0.25, abs=0.002)
    fresh = MissionProtocol()
    fresh.on_count(GCS, 3, 0, 0.0)
    assert fresh.tick(0.2) == [] and fresh.tick(0.251) == [OutRequest(GCS, 0, 0)]
