"""The file model's mission item <-> the one wire item (links.vocab.WireMissionItem), through
pymavlink's own MISSION_ITEM_INT packing and parsing (the oracle: bytes on the wire)."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from links.vocab import MavCmd, MavFrame, WireMissionItem
from mission.files import mission_items
from mission.files.mission_items import MissionItem

_finite = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.sampled_from([MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND]),
    st.sampled_from([MavFrame.GLOBAL, MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_INT]),
    st.floats(-90, 90),
    st.floats(-180, 180),
    _finite,
    st.tuples(_finite, _finite, _finite, st.one_of(_finite, st.just(math.nan))),
    st.integers(0, 500),
)
def test_a_file_item_crosses_the_wire_unchanged(cmd, frame, lat, lon, alt, params, seq) -> None:
    item = MissionItem(cmd, frame, *params, lat, lon, alt)
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    frame_bytes = item.to_wire(seq, current=seq == 0).encode(mav, 1, 1).pack(mav)
    rx = mavlink.MAVLink(None)
    (msg,) = rx.parse_buffer(frame_bytes)
    assert msg.get_type() == "MISSION_ITEM_INT" and msg.seq == seq
    assert msg.x == round(lat * 1e7) and msg.y == round(lon * 1e7)
    back = MissionItem.from_wire(WireMissionItem.from_message(msg))
    assert (back.command, back.frame, back.autocontinue) == (cmd, frame, True)
    assert abs(back.x_lat_deg - lat) <= 0.6e-7 and abs(back.y_lon_deg - lon) <= 0.6e-7
    f32 = [float(struct.unpack("<f", struct.pack("<f", v))[0]) for v in params]
    got = (back.param1, back.param2, back.param3, back.param4)
    for g, want in zip(got, f32, strict=True):
        assert (math.isnan(g) and math.isnan(want)) or g == want
    assert back.z_alt_m == float(struct.unpack("<f", struct.pack("<f", alt))[0])


def test_the_file_model_speaks_the_links_vocabulary() -> None:
    # The old names stay importable, and they are the one vocabulary (pymavlink's numbers).
    assert mission_items.MavCmd is MavCmd and mission_items.MavFrame is MavFrame
    assert MavCmd.DO_CHANGE_SPEED == mavlink.MAV_CMD_DO_CHANGE_SPEED
