"""The MAVLink vocabulary, spoken once: MAV_CMD, MAV_FRAME, MAV_AUTOPILOT and the mission wire item.

Every number here comes from pymavlink's generated ``common`` dialect (the MAVLink XML
definitions); nothing is typed in by hand. The enums are static classes (so type checkers and
readers see the members) whose values are pymavlink's constants; ``tests/links/test_links_vocab.py``
checks each member against ``mavlink.enums`` by name, so a renamed or renumbered entry fails there.

:class:`WireMissionItem` is a mission item exactly as ``MISSION_ITEM_INT`` carries it (x/y in
degE7 for global frames, z in metres), with the one encoder of that 14-field message
(:meth:`WireMissionItem.encode`) and its decoders (:meth:`WireMissionItem.from_message` for the INT
message and the deprecated float ``MISSION_ITEM``). The vehicle's mission protocol and the ground
side's upload/download both use it; file formats (``.plan``, WPL) convert to and from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "GLOBAL_FRAMES",
    "RELATIVE_ALT_FRAMES",
    "MavAutopilot",
    "MavCmd",
    "MavFrame",
    "MavMissionResult",
    "MavMissionType",
    "MavResult",
    "WireMissionItem",
    "enum_name",
]


class MavCmd(IntEnum):
    """MAV_CMD values the project sends, receives, stores or flies (pymavlink's numbers)."""

    NAV_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
    NAV_LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM
    NAV_LOITER_TURNS = mavlink.MAV_CMD_NAV_LOITER_TURNS
    NAV_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
    NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    NAV_LAND = mavlink.MAV_CMD_NAV_LAND
    NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
    NAV_LOITER_TO_ALT = mavlink.MAV_CMD_NAV_LOITER_TO_ALT
    NAV_SPLINE_WAYPOINT = mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT
    NAV_DELAY = mavlink.MAV_CMD_NAV_DELAY
    NAV_FENCE_RETURN_POINT = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT
    NAV_FENCE_POLYGON_VERTEX_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    NAV_FENCE_POLYGON_VERTEX_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    NAV_FENCE_CIRCLE_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
    NAV_FENCE_CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    NAV_RALLY_POINT = mavlink.MAV_CMD_NAV_RALLY_POINT
    DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
    DO_JUMP = mavlink.MAV_CMD_DO_JUMP
    DO_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
    DO_SET_HOME = mavlink.MAV_CMD_DO_SET_HOME
    DO_SET_ROI_LOCATION = mavlink.MAV_CMD_DO_SET_ROI_LOCATION
    DO_SET_ROI = mavlink.MAV_CMD_DO_SET_ROI
    DO_REPOSITION = mavlink.MAV_CMD_DO_REPOSITION
    DO_FLIGHTTERMINATION = mavlink.MAV_CMD_DO_FLIGHTTERMINATION
    MISSION_START = mavlink.MAV_CMD_MISSION_START
    COMPONENT_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    GET_MESSAGE_INTERVAL = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
    SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
    REQUEST_AUTOPILOT_CAPABILITIES = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES


class MavFrame(IntEnum):
    """MAV_FRAME values (pymavlink's numbers)."""

    GLOBAL = mavlink.MAV_FRAME_GLOBAL
    LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
    MISSION = mavlink.MAV_FRAME_MISSION
    GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    LOCAL_ENU = mavlink.MAV_FRAME_LOCAL_ENU
    GLOBAL_INT = mavlink.MAV_FRAME_GLOBAL_INT
    GLOBAL_RELATIVE_ALT_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    LOCAL_OFFSET_NED = mavlink.MAV_FRAME_LOCAL_OFFSET_NED
    BODY_NED = mavlink.MAV_FRAME_BODY_NED
    BODY_OFFSET_NED = mavlink.MAV_FRAME_BODY_OFFSET_NED
    GLOBAL_TERRAIN_ALT = mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT
    GLOBAL_TERRAIN_ALT_INT = mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    BODY_FRD = mavlink.MAV_FRAME_BODY_FRD
    LOCAL_FRD = mavlink.MAV_FRAME_LOCAL_FRD
    LOCAL_FLU = mavlink.MAV_FRAME_LOCAL_FLU


class MavAutopilot(IntEnum):
    """MAV_AUTOPILOT values of HEARTBEAT.autopilot (pymavlink's numbers)."""

    GENERIC = mavlink.MAV_AUTOPILOT_GENERIC
    ARDUPILOTMEGA = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    INVALID = mavlink.MAV_AUTOPILOT_INVALID
    PX4 = mavlink.MAV_AUTOPILOT_PX4


class MavResult(IntEnum):
    """MAV_RESULT of COMMAND_ACK (pymavlink's numbers)."""

    ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink.MAV_RESULT_FAILED
    IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS


class MavMissionType(IntEnum):
    """MAV_MISSION_TYPE (pymavlink's numbers)."""

    MISSION = mavlink.MAV_MISSION_TYPE_MISSION
    FENCE = mavlink.MAV_MISSION_TYPE_FENCE
    RALLY = mavlink.MAV_MISSION_TYPE_RALLY
    ALL = mavlink.MAV_MISSION_TYPE_ALL


class MavMissionResult(IntEnum):
    """MAV_MISSION_RESULT of MISSION_ACK (pymavlink's numbers)."""

    ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
    ERROR = mavlink.MAV_MISSION_ERROR
    UNSUPPORTED_FRAME = mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    UNSUPPORTED = mavlink.MAV_MISSION_UNSUPPORTED
    NO_SPACE = mavlink.MAV_MISSION_NO_SPACE
    INVALID = mavlink.MAV_MISSION_INVALID
    INVALID_PARAM1 = mavlink.MAV_MISSION_INVALID_PARAM1
    INVALID_PARAM2 = mavlink.MAV_MISSION_INVALID_PARAM2
    INVALID_PARAM3 = mavlink.MAV_MISSION_INVALID_PARAM3
    INVALID_PARAM4 = mavlink.MAV_MISSION_INVALID_PARAM4
    INVALID_PARAM5_X = mavlink.MAV_MISSION_INVALID_PARAM5_X
    INVALID_PARAM6_Y = mavlink.MAV_MISSION_INVALID_PARAM6_Y
    INVALID_PARAM7 = mavlink.MAV_MISSION_INVALID_PARAM7
    INVALID_SEQUENCE = mavlink.MAV_MISSION_INVALID_SEQUENCE
    DENIED = mavlink.MAV_MISSION_DENIED
    OPERATION_CANCELLED = mavlink.MAV_MISSION_OPERATION_CANCELLED


#: Frames whose x/y are latitude/longitude (degE7 in the INT messages).
GLOBAL_FRAMES = frozenset(
    {
        MavFrame.GLOBAL,
        MavFrame.GLOBAL_RELATIVE_ALT,
        MavFrame.GLOBAL_INT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
        MavFrame.GLOBAL_TERRAIN_ALT,
        MavFrame.GLOBAL_TERRAIN_ALT_INT,
    }
)
#: Global frames whose z is relative to home.
RELATIVE_ALT_FRAMES = frozenset({MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT})


def enum_name(enum: str, value: int) -> str:
    """The MAVLink name of ``value`` in ``enum`` (``MAV_RESULT`` 4 -> ``MAV_RESULT_FAILED``).

    Unknown values come back as ``"<enum>(<value>)"`` rather than raising: a peer may send anything.
    """
    entries = mavlink.enums.get(enum)
    if entries is not None and value in entries:
        return str(entries[value].name)
    return f"{enum}({value})"


def _int32(x: float) -> int:
    if not math.isfinite(x):
        return 0
    return max(-(2**31), min(2**31 - 1, round(x)))


@dataclass(frozen=True, slots=True)
class WireMissionItem:
    """One mission item exactly as MISSION_ITEM_INT carries it (x/y degE7 for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0

    def encode(self, mav: Any, target_system: int, target_component: int) -> Any:
        """This item as a ``MISSION_ITEM_INT`` message of pymavlink's ``MAVLink`` object ``mav``."""
        return mav.mission_item_int_encode(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    @classmethod
    def from_message(cls, msg: Any) -> WireMissionItem:
        """Decode ``MISSION_ITEM_INT`` or the deprecated float ``MISSION_ITEM``.

        The float variant carries degrees in x/y for global frames; they are converted to degE7 so
        both arrive in one form. Non-finite floats in x/y become 0 (a hostile peer can send NaN).
        """
        frame = int(msg.frame)
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e7 if frame in GLOBAL_FRAMES else 1.0
            x, y = _int32(float(msg.x) * scale), _int32(float(msg.y) * scale)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(
            seq=int(msg.seq),
            frame=frame,
            command=int(msg.command),
            current=int(msg.current),
            autocontinue=int(msg.autocontinue),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=x,
            y=y,
            z=float(msg.z),
            mission_type=int(getattr(msg, "mission_type", 0)),
        )
