"""links.vocab against pymavlink's generated definitions (by name, not by number)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from links.vocab import (
    MavAutopilot,
    MavCmd,
    MavFrame,
    MavMissionResult,
    MavMissionType,
    MavResult,
    WireMissionItem,
    enum_name,
)

_PREFIX = {
    MavCmd: ("MAV_CMD", "MAV_CMD_"),
    MavFrame: ("MAV_FRAME", "MAV_FRAME_"),
    MavAutopilot: ("MAV_AUTOPILOT", "MAV_AUTOPILOT_"),
    MavResult: ("MAV_RESULT", "MAV_RESULT_"),
    MavMissionType: ("MAV_MISSION_TYPE", "MAV_MISSION_TYPE_"),
    MavMissionResult: ("MAV_MISSION_RESULT", "MAV_MISSION_"),
}


@pytest.mark.parametrize("enum_cls", list(_PREFIX))
def test_every_member_is_pymavlinks_entry_of_the_same_name(enum_cls: type) -> None:
    enum, prefix = _PREFIX[enum_cls]
    for member in enum_cls:
        entry = mavlink.enums[enum][int(member)]
        assert entry.name == prefix + member.name


def test_enum_name_of_unknown_value_does_not_raise() -> None:
    assert enum_name("MAV_RESULT", 4) == "MAV_RESULT_FAILED"
    assert enum_name("MAV_RESULT", 250) == "MAV_RESULT(250)"
    assert enum_name("NO_SUCH_ENUM", 1) == "NO_SUCH_ENUM(1)"


_i32 = st.integers(-(2**31), 2**31 - 1)
_f32 = st.floats(-1e6, 1e6, width=32)


@given(
    seq=st.integers(0, 65535),
    frame=st.sampled_from(list(MavFrame)),
    command=st.sampled_from(list(MavCmd)),
    params=st.tuples(_f32, _f32, _f32, _f32),
    x=_i32,
    y=_i32,
    z=_f32,
    mission_type=st.sampled_from([0, 1, 2]),
)
def test_wire_item_round_trips_through_real_mavlink_bytes(
    seq: int,
    frame: MavFrame,
    command: MavCmd,
    params: tuple[float, float, float, float],
    x: int,
    y: int,
    z: float,
    mission_type: int,
) -> None:
    item = WireMissionItem(seq, int(frame), int(command), 0, 1, *params, x, y, z, mission_type)
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame_bytes = item.encode(sender, 1, 1).pack(sender)
    receiver = mavlink.MAVLink(None)
    (msg,) = receiver.parse_buffer(frame_bytes)
    assert msg.get_type() == "MISSION_ITEM_INT"
    assert WireMissionItem.from_message(msg) == item


def test_float_mission_item_global_degrees_become_degE7() -> None:
    mav = mavlink.MAVLink(None)
    msg = mav.mission_item_encode(
        1,
        1,
        3,
        int(MavFrame.GLOBAL_RELATIVE_ALT),
        int(MavCmd.NAV_WAYPOINT),
        0,
        1,
        0,
        0,
        0,
        math.nan,
        47.3977419,
        8.5455938,
        10.0,
        0,
    )
    msg = mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]
    item = WireMissionItem.from_message(msg)
    # float32 on the wire: degrees carry ~1e-6 relative precision.
    assert abs(item.x - 473977419) < 100
    assert abs(item.y - 85455938) < 100
    assert item.z == pytest.approx(10.0)


def test_float_mission_item_nan_position_is_zero_not_an_error() -> None:
    mav = mavlink.MAVLink(None)
    msg = mav.mission_item_encode(
        1,
        1,
        0,
        int(MavFrame.GLOBAL),
        int(MavCmd.NAV_WAYPOINT),
        0,
        1,
        0,
        0,
        0,
        0,
        math.nan,
        math.inf,
        5.0,
        0,
    )
    msg = mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0]
    item = WireMissionItem.from_message(msg)
    assert (item.x, item.y) == (0, 0)
