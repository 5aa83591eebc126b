"""Typed MAVLink mission items: the in-memory form shared by `.plan`, `.waypoints` and upload.

A :class:`Mission` is what QGroundControl, Mission Planner, MAVProxy, PX4 and ArduPilot exchange:
a home position (WGS-84, altitude AMSL) and an ordered list of :class:`MissionItem` (MAVLink
``MISSION_ITEM_INT`` fields: command, frame, param1..4, x/y = lat/lon in degrees, z in metres).
The project's own waypoints are local NED; they never appear here as LOCAL_NED items (neither PX4
nor ArduPilot accepts MAV_FRAME_LOCAL_NED in a mission). The conversion NED <-> WGS-84 is done in
``mission.files.convert`` with ``links.geo`` (pymap3d); the functions here take and return geodetic
points with the altitude relative to home. MAV_CMD and MAV_FRAME are ``links.vocab``'s
(pymavlink's numbers; re-exported here under their old names), and :meth:`MissionItem.to_wire`
and :meth:`MissionItem.from_wire` convert to and from the one wire item,
``links.vocab.WireMissionItem``.

PX4's acceptance rules are those of ``PX4/PX4-Autopilot src/modules/mavlink/mavlink_mission.cpp
parse_mavlink_mission_item`` (FORMATS.md section 3): :func:`px4_refusal` says, for one item, what
PX4 would answer instead of MAV_MISSION_ACCEPTED, and :func:`check_px4` raises on the first one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

from links.vocab import MavCmd, MavFrame, WireMissionItem
from mission.errors import InputError

__all__ = [
    "Fence",
    "FenceCircle",
    "FencePolygon",
    "FlightPath",
    "MavCmd",
    "MavFrame",
    "Mission",
    "MissionItem",
    "check_px4",
    "flight_path",
    "mission_from_path",
    "px4_refusal",
    "upload_items",
]


#: Frames with a WGS-84 position; the value says what z is measured from.
_ALT_REFERENCE: dict[int, str] = {
    MavFrame.GLOBAL: "amsl",
    MavFrame.GLOBAL_INT: "amsl",
    MavFrame.GLOBAL_RELATIVE_ALT: "home",
    MavFrame.GLOBAL_RELATIVE_ALT_INT: "home",
    MavFrame.GLOBAL_TERRAIN_ALT: "terrain",
    MavFrame.GLOBAL_TERRAIN_ALT_INT: "terrain",
}

# --- PX4 acceptance (mavlink_mission.cpp parse_mavlink_mission_item, PX4 main, 2025) -----------
#: Commands PX4 accepts in a global frame (0/3, or 5/6 in int mode).
PX4_GLOBAL_COMMANDS = frozenset(
    {
        16,
        17,
        19,
        21,
        22,
        31,
        80,
        84,
        85,
        195,
        201,
        4501,
        5000,
        5001,
        5002,
        5003,
        5004,
        5100,
        400,
        212,
    }
)
#: Commands PX4 accepts in MAV_FRAME_MISSION (no coordinate).
PX4_MISSION_FRAME_COMMANDS = frozenset(
    {
        177,
        80,
        201,
        42600,
        211,
        178,
        179,
        189,
        2003,
        203,
        204,
        205,
        1000,
        532,
        1001,
        2000,
        2001,
        2500,
        2501,
        200,
        206,
        260,
        214,
        530,
        534,
        3000,
        93,
        20,
        196,
        197,
        112,
        114,
        187,
        212,
        400,
    }
)
_PX4_GLOBAL_FRAMES = frozenset({0, 3, 5, 6})
_MAV_ROI_LOCATION = 3
_MAV_ROI_NONE_WPNEXT_WPINDEX = frozenset({0, 1, 2})

#: Commands whose x/y/z is a place the vehicle flies to (the rest are actions or ROI targets).
_NAV_POSITION_COMMANDS = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TURNS,
        MavCmd.NAV_LOITER_TIME,
        MavCmd.NAV_LAND,
        MavCmd.NAV_TAKEOFF,
        MavCmd.NAV_LOITER_TO_ALT,
        MavCmd.NAV_SPLINE_WAYPOINT,
    }
)
#: Commands flown as a plain waypoint through their position (their shape is not kept).
_SHAPED_WAYPOINTS = frozenset(_NAV_POSITION_COMMANDS - {MavCmd.NAV_WAYPOINT, MavCmd.NAV_LAND,
                                                        MavCmd.NAV_TAKEOFF})  # fmt: skip
_LOCAL_FRAMES = frozenset({MavFrame.LOCAL_NED, MavFrame.LOCAL_ENU, MavFrame.LOCAL_OFFSET_NED})


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MAVLink mission item (the fields of ``MISSION_ITEM_INT`` a file stores).

    Attributes
    ----------
    command : MAV_CMD.
    frame : MAV_FRAME; 0/5 AMSL, 3/6 relative to home, 10/11 above terrain, 2 no coordinate.
    param1, param2, param3, param4 : command parameters; NaN means "unset" (e.g. yaw = auto).
    x_lat_deg, y_lon_deg : latitude and longitude in degrees (0 for frame 2 items).
    z_alt_m : altitude in metres in the item's frame; NaN when QGC had not resolved a terrain
        altitude yet (``AltitudeMode`` 3 with ``params[6] == null``).
    autocontinue : go on to the next item when this one completes.
    above_terrain_m : QGC "CalcAboveTerrain" height above terrain (``AltitudeMode`` 3), else None.
    """

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x_lat_deg: float = 0.0
    y_lon_deg: float = 0.0
    z_alt_m: float = 0.0
    autocontinue: bool = True
    above_terrain_m: float | None = None

    @property
    def params(self) -> tuple[float, float, float, float, float, float, float]:
        """The seven MAVLink parameters, param5..7 = x, y, z."""
        return (
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x_lat_deg,
            self.y_lon_deg,
            self.z_alt_m,
        )

    @property
    def is_global(self) -> bool:
        """True when x/y/z is a WGS-84 position (frames 0, 3, 5, 6, 10, 11)."""
        return self.frame in _ALT_REFERENCE

    @property
    def flies_to_position(self) -> bool:
        """True for navigation commands that move the vehicle to x/y/z."""
        return self.command in _NAV_POSITION_COMMANDS and self.is_global

    def to_wire(self, seq: int, *, current: bool = False) -> WireMissionItem:
        """This item as MISSION_ITEM_INT carries it at sequence number ``seq``."""
        x, y, z = self.int_fields()
        return WireMissionItem(
            seq=seq,
            frame=int(self.frame),
            command=int(self.command),
            current=int(current),
            autocontinue=int(self.autocontinue),
            param1=float(self.param1),
            param2=float(self.param2),
            param3=float(self.param3),
            param4=float(self.param4),
            x=x,
            y=y,
            z=float(z),
        )

    @classmethod
    def from_wire(cls, wire: WireMissionItem) -> MissionItem:
        """The file model of a received item (degE7 back to degrees for global frames)."""
        scale = 1e-7 if wire.frame in _ALT_REFERENCE else 1.0
        return cls(
            command=wire.command,
            frame=wire.frame,
            param1=wire.param1,
            param2=wire.param2,
            param3=wire.param3,
            param4=wire.param4,
            x_lat_deg=wire.x * scale,
            y_lon_deg=wire.y * scale,
            z_alt_m=wire.z,
            autocontinue=bool(wire.autocontinue),
        )

    def int_fields(self) -> tuple[int, int, float]:
        """(x, y, z) as sent in MISSION_ITEM_INT: lat/lon * 1e7 rounded to int32, z float.

        Frame 2 items carry their raw param5/6 (PX4 rounds them the same way).
        """
        if self.is_global:
            return round(self.x_lat_deg * 1e7), round(self.y_lon_deg * 1e7), self.z_alt_m
        return round(self.x_lat_deg), round(self.y_lon_deg), self.z_alt_m


@dataclass(frozen=True, slots=True)
class FencePolygon:
    """A geofence polygon: vertices (lat_deg, lon_deg), inclusion or exclusion."""

    vertices_deg: tuple[tuple[float, float], ...]
    inclusion: bool = True


@dataclass(frozen=True, slots=True)
class FenceCircle:
    """A geofence circle around (lat_deg, lon_deg)."""

    center_deg: tuple[float, float]
    radius_m: float
    inclusion: bool = True


@dataclass(frozen=True, slots=True)
class Fence:
    """A QGC geofence: polygons, circles and an optional breach return point (lat, lon, alt)."""

    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    breach_return: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class Mission:
    """A mission as the files store it.

    Attributes
    ----------
    home_lat_deg, home_lon_deg, home_alt_amsl_m : planned home (QGC ``plannedHomePosition``,
        WPL row 0). The home altitude may be NaN in a `.plan` that did not know it.
    items : the mission items, in order, without the home row.
    fence, rally_points_deg : geofence and rally points (lat, lon, alt relative to home).
    firmware_type, vehicle_type : MAV_AUTOPILOT (12 PX4, 3 ArduPilot) and MAV_TYPE (2 quad).
    cruise_speed_m_s, hover_speed_m_s : QGC's plan-level speeds (used for time estimates).
    global_plan_altitude_mode : QGC's plan-level altitude mode (1 relative, 0 mixed, ...).
    """

    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    items: tuple[MissionItem, ...]
    fence: Fence = field(default_factory=Fence)
    rally_points_deg: tuple[tuple[float, float, float], ...] = ()
    firmware_type: int = 12
    vehicle_type: int = 2
    cruise_speed_m_s: float = 15.0
    hover_speed_m_s: float = 5.0
    global_plan_altitude_mode: int = 1


# --- PX4 rules ---------------------------------------------------------------------------------


def px4_refusal(item: MissionItem) -> str | None:
    """What PX4 would answer to this item instead of MAV_MISSION_ACCEPTED, or None if accepted.

    Follows ``parse_mavlink_mission_item``: global frames 0/3/5/6 with the global command set;
    frame 2 with the mission-frame set; any other frame (LOCAL_NED 1, TERRAIN_ALT 10/11, ...) is
    MAV_MISSION_UNSUPPORTED_FRAME. Also refuses what PX4 cannot fly sensibly from a file: a
    positional item without a finite position.
    """
    cmd, frame = item.command, item.frame
    if frame in _PX4_GLOBAL_FRAMES:
        if cmd not in PX4_GLOBAL_COMMANDS:
            hint = {
                18: " (LOITER_TURNS: use LOITER_TIME 19)",
                82: " (SPLINE_WAYPOINT: use WAYPOINT 16)",
                20: " (RETURN_TO_LAUNCH must use frame 2, MAV_FRAME_MISSION)",
            }.get(cmd, "")
            return f"MAV_MISSION_UNSUPPORTED: command {cmd} in frame {frame}{hint}"
        if cmd in (80, 201) and int(item.param1) != _MAV_ROI_LOCATION:
            return f"MAV_MISSION_INVALID_PARAM1: ROI command {cmd} in a global frame needs param1=3"
        if not (math.isfinite(item.x_lat_deg) and math.isfinite(item.y_lon_deg)):
            return f"MAV_MISSION_INVALID: command {cmd} has no finite latitude/longitude"
        if not (-90.0 <= item.x_lat_deg <= 90.0 and -180.0 <= item.y_lon_deg <= 180.0):
            return f"MAV_MISSION_INVALID: lat/lon {item.x_lat_deg}, {item.y_lon_deg} out of range"
        if not math.isfinite(item.z_alt_m):
            return f"MAV_MISSION_INVALID: command {cmd} has no finite altitude"
        return None
    if frame == MavFrame.MISSION:
        if cmd not in PX4_MISSION_FRAME_COMMANDS:
            return f"MAV_MISSION_UNSUPPORTED: command {cmd} in frame 2 (MAV_FRAME_MISSION)"
        if cmd in (80, 201) and int(item.param1) not in _MAV_ROI_NONE_WPNEXT_WPINDEX:
            return f"MAV_MISSION_INVALID_PARAM1: ROI command {cmd} in frame 2 needs param1 0/1/2"
        return None
    name = MavFrame(frame).name if frame in MavFrame._value2member_map_ else "unknown"
    return f"MAV_MISSION_UNSUPPORTED_FRAME: frame {frame} ({name})"


def check_px4(items: Iterable[MissionItem]) -> None:
    """Raise ``InputError`` naming the first item PX4 would refuse, and why.

    Item numbers in the message are mission sequence numbers (0-based, PX4 has no home row).
    """
    for seq, item in enumerate(items):
        reason = px4_refusal(item)
        if reason is not None:
            raise InputError(
                f"mission item {seq} (command {item.command}): PX4 refuses it: {reason}"
            )


def upload_items(
    mission: Mission, autopilot: Literal["px4", "ardupilot"] = "px4"
) -> tuple[MissionItem, ...]:
    """The item list to send with MISSION_COUNT / MISSION_ITEM_INT.

    PX4 flies seq 0, so no home row is sent (QGC does the same); PX4's rules are checked first.
    ArduPilot overwrites seq 0 with home, so a home item (16, frame 0, AMSL) is prepended.
    """
    if autopilot == "px4":
        check_px4(mission.items)
        return mission.items
    home = MissionItem(
        command=MavCmd.NAV_WAYPOINT,
        frame=MavFrame.GLOBAL,
        x_lat_deg=mission.home_lat_deg,
        y_lon_deg=mission.home_lon_deg,
        z_alt_m=mission.home_alt_amsl_m,
    )
    return (home, *mission.items)


# --- local path <-> mission ------------------------------------------------------------------


def mission_from_path(
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_amsl_m: float,
    path_deg_rel_m: Sequence[Sequence[float]],
    *,
    end: Literal["land", "rtl"] = "land",
    hover_speed_m_s: float = 5.0,
    firmware_type: int = 12,
) -> Mission:
    """Build the mission that flies a waypoint path: takeoff, waypoints, land (or RTL).

    Parameters
    ----------
    home_lat_deg, home_lon_deg, home_alt_amsl_m : planned home = the origin of the local frame.
    path_deg_rel_m : (N, 3) rows (lat_deg, lon_deg, alt_rel_home_m), N >= 1. Row 0 becomes
        NAV_TAKEOFF (the vehicle climbs to row 0's altitude and goes there), rows 1.. NAV_WAYPOINT
        (frame 3, hold 0, default acceptance radius, yaw NaN = auto).
    end : "land" appends NAV_LAND at the last row's lat/lon; "rtl" appends RETURN_TO_LAUNCH
        (frame 2, all-zero params, as QGC writes it).
    """
    rows = [tuple(float(v) for v in r) for r in path_deg_rel_m]
    if not rows:
        raise InputError("the plan has no waypoints: nothing to export")
    for i, r in enumerate(rows):
        if len(r) != 3 or not all(math.isfinite(v) for v in r):
            raise InputError(f"waypoint {i} is not a finite (lat, lon, alt) triple: {r}")
    nan = math.nan
    rel = MavFrame.GLOBAL_RELATIVE_ALT
    items = [
        MissionItem(MavCmd.NAV_TAKEOFF, rel, 0.0, 0.0, 0.0, nan, rows[0][0], rows[0][1], rows[0][2])
    ]
    items += [
        MissionItem(MavCmd.NAV_WAYPOINT, rel, 0.0, 0.0, 0.0, nan, r[0], r[1], r[2])
        for r in rows[1:]
    ]
    if end == "land":
        items.append(
            MissionItem(MavCmd.NAV_LAND, rel, 0.0, 0.0, 0.0, nan, rows[-1][0], rows[-1][1])
        )
    elif end == "rtl":
        items.append(MissionItem(MavCmd.NAV_RETURN_TO_LAUNCH, MavFrame.MISSION))
    else:
        raise InputError(f"unknown mission end {end!r}: use land or rtl")
    mission = Mission(
        home_lat_deg,
        home_lon_deg,
        home_alt_amsl_m,
        tuple(items),
        hover_speed_m_s=hover_speed_m_s,
        firmware_type=firmware_type,
    )
    check_px4(mission.items)
    return mission


@dataclass(frozen=True, slots=True)
class FlightPath:
    """The places a mission flies through, altitude relative to home.

    Attributes
    ----------
    points_deg_rel_m : (lat_deg, lon_deg, alt_rel_home_m) per waypoint, in flight order.
    end : how the mission ends: "land", "rtl" or "none" (it stops at the last waypoint).
    notes : one line per item that was approximated or skipped, for the user.
    """

    points_deg_rel_m: tuple[tuple[float, float, float], ...]
    end: Literal["land", "rtl", "none"]
    notes: tuple[str, ...]


def flight_path(mission: Mission) -> FlightPath:
    """Reduce a mission to the waypoint path the project's planner and simulator use.

    Rules (each deviation is reported in ``notes``):
    - TAKEOFF, WAYPOINT, LOITER_* and SPLINE_WAYPOINT contribute their position; loiter times,
      turns and spline shaping are not represented (straight path through the point).
    - LAND: the vehicle first flies to the landing lat/lon at its current altitude, so a landing
      point away from the last waypoint adds one waypoint there; lat/lon 0/0 lands in place.
    - Other items at lat/lon 0/0 (ArduPilot's "current position", e.g. TAKEOFF) stay where the
      vehicle is: the previous point's lat/lon, or home for the first item (not when home itself
      is within 0.1 deg of 0 N 0 E, where 0/0 is a real place).
    - RETURN_TO_LAUNCH ends the path (``end="rtl"``); items after LAND/RTL are ignored.
    - Actions (DO_CHANGE_SPEED, ROI, camera, ...) do not move the vehicle: skipped.
    - Altitudes: frame 0/5 AMSL minus home altitude; 3/6 relative; terrain frames 10/11 and
      QGC "CalcAboveTerrain" items need a terrain model this project does not have, so the
      height above terrain is used as height above home (flat terrain at home altitude).
    - DO_JUMP loops and local frames cannot be represented: ``InputError``.
    """
    points: list[tuple[float, float, float]] = []
    notes: list[str] = []
    end: Literal["land", "rtl", "none"] = "none"
    home_alt = mission.home_alt_amsl_m
    # Unless the mission really is at 0 N 0 E (then 0/0 is a place, not "here").
    near_null_island = abs(mission.home_lat_deg) < 0.1 and abs(mission.home_lon_deg) < 0.1
    for seq, it in enumerate(mission.items):
        where = f"item {seq} (command {it.command})"
        if it.frame in _LOCAL_FRAMES:
            raise InputError(
                f"{where} uses local frame {it.frame}: mission files must be global "
                "(lat/lon); re-export it with global coordinates"
            )
        if it.command == MavCmd.DO_JUMP:
            raise InputError(
                f"{where} is DO_JUMP: loops cannot be imported as a waypoint list; unroll the "
                "loop in the ground station first"
            )
        if it.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            end = "rtl"
            _note_rest(mission.items, seq, notes)
            break
        if it.command not in _NAV_POSITION_COMMANDS:
            notes.append(f"{where}: not a flight position, skipped")
            continue
        if not it.is_global:
            raise InputError(f"{where}: navigation command in frame {it.frame} has no position")
        ref = _ALT_REFERENCE[it.frame]
        if it.above_terrain_m is not None:
            alt_rel = it.above_terrain_m
            notes.append(f"{where}: {alt_rel:g} m above terrain taken as above home (flat terrain)")
        elif ref == "terrain":
            alt_rel = it.z_alt_m
            notes.append(f"{where}: {alt_rel:g} m above terrain taken as above home (flat terrain)")
        elif ref == "amsl":
            if not math.isfinite(home_alt):
                raise InputError(f"{where}: AMSL altitude but the planned home has no altitude")
            alt_rel = it.z_alt_m - home_alt
        else:
            alt_rel = it.z_alt_m
        if not math.isfinite(alt_rel):
            raise InputError(f"{where}: altitude is not a number")
        if it.command == MavCmd.NAV_LAND:
            lat, lon = it.x_lat_deg, it.y_lon_deg
            if points and (near_null_island or not (lat == 0.0 and lon == 0.0)):
                last = points[-1]
                if (lat, lon) != last[:2]:
                    points.append((lat, lon, last[2]))
                    notes.append(f"{where}: flies to the landing point at {last[2]:g} m first")
            end = "land"
            _note_rest(mission.items, seq, notes)
            break
        if it.command in _SHAPED_WAYPOINTS:
            notes.append(f"{where}: flown as a plain waypoint (loiter/spline shape not kept)")
        if it.x_lat_deg == 0.0 and it.y_lon_deg == 0.0 and not near_null_island:
            # ArduPilot / Mission Planner: lat/lon 0 means "where the vehicle is" (typical for
            # TAKEOFF). Use the previous point, or home for the first item.
            lat, lon = points[-1][:2] if points else (mission.home_lat_deg, mission.home_lon_deg)
            notes.append(f"{where}: lat/lon 0/0 = current position, taken as {lat:.7f}, {lon:.7f}")
            points.append((lat, lon, float(alt_rel)))
            continue
        if not (-90.0 <= it.x_lat_deg <= 90.0 and -180.0 <= it.y_lon_deg <= 180.0):
            raise InputError(f"{where}: lat/lon {it.x_lat_deg}, {it.y_lon_deg} out of range")
        points.append((it.x_lat_deg, it.y_lon_deg, float(alt_rel)))
    if not points:
        raise InputError(
            "the mission has no takeoff or waypoint items: nothing to fly (a fence- or "
            "rally-only plan cannot become a trajectory)"
        )
    return FlightPath(tuple(points), end, tuple(notes))


def _note_rest(items: Sequence[MissionItem], seq: int, notes: list[str]) -> None:
    if seq + 1 < len(items):
        notes.append(f"items {seq + 1}..{len(items) - 1} come after the mission's end: ignored")
