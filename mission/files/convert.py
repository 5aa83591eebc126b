"""plan.json <-> MAVLink missions: the local-NED world of the plan and the WGS-84 world of
mission files and of a vehicle's mission protocol, converted once (``links.geo``, pymap3d).

Used by ``uavmission export``/``import`` (``mission.commands.files``) and by the ground side's
mission upload (``mission.ground.mission``): both go through :func:`mission_from_waypoints`.

Altitudes in a mission are relative to its home (frame 3), home itself is AMSL; the local frame's
origin may differ from home (a vehicle's local NED origin is not its home): then
``frame_origin`` says where the waypoints' frame is anchored.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from links.geo import ned_to_geodetic
from mission.errors import InputError
from mission.files.mission_items import (
    Fence,
    FenceCircle,
    FencePolygon,
    FlightPath,
    MavCmd,
    Mission,
    flight_path,
    mission_from_path,
)
from mission.files.planjson import PlanDocument, document_from_result
from mission.types import GeoOrigin

__all__ = [
    "FIRMWARE_TYPES",
    "MAX_IMPORT_SAMPLES",
    "fence_from_map",
    "mission_from_plan",
    "mission_from_waypoints",
    "plan_from_mission",
]

FloatArray = NDArray[np.float64]
#: ``--firmware`` names -> MAV_AUTOPILOT (the .plan's firmwareType).
FIRMWARE_TYPES = {"px4": 12, "ardupilot": 3, "generic": 0}
#: Upper bound of trajectory samples an import produces (km-scale missions get a coarser h).
MAX_IMPORT_SAMPLES = 20_000
#: The items that carry a plan waypoint (an enum member lookup per item is slow on 3.11).
_WAYPOINT_COMMANDS = frozenset({int(MavCmd.NAV_TAKEOFF), int(MavCmd.NAV_WAYPOINT)})


def _stderr_note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


def mission_from_waypoints(
    waypoints_ned_m: FloatArray,
    home: GeoOrigin,
    *,
    frame_origin: GeoOrigin | None = None,
    end: Literal["land", "rtl"] = "land",
    hover_speed_m_s: float = 5.0,
    firmware_type: int = 12,
) -> Mission:
    """The mission (takeoff, waypoints, land or RTL) flying local NED waypoints.

    ``frame_origin`` anchors the waypoints' frame on WGS-84 (default: ``home``); each
    waypoint's altitude in the mission is its geodetic altitude minus home's (frame 3).
    """
    origin = home if frame_origin is None else frame_origin
    lla = ned_to_geodetic(origin, np.asarray(waypoints_ned_m, dtype=np.float64))
    rows = np.column_stack([lla[:, 0], lla[:, 1], lla[:, 2] - home.alt_amsl_m])
    return mission_from_path(
        home.lat_deg,
        home.lon_deg,
        home.alt_amsl_m,
        rows.tolist(),
        end=end,
        hover_speed_m_s=hover_speed_m_s,
        firmware_type=firmware_type,
    )


def waypoint_heights_m(mission: Mission) -> list[float]:
    """Height above home of each takeoff/waypoint item (one per plan waypoint, in order)."""
    return [it.z_alt_m for it in mission.items if it.command in _WAYPOINT_COMMANDS]


def mission_from_plan(
    doc: PlanDocument,
    origin: GeoOrigin,
    *,
    end: Literal["land", "rtl"] | None = None,
    firmware: str | None = None,
    fence: bool = False,
    note: Callable[[str], None] | None = None,
) -> Mission:
    """The mission flying plan.json's waypoints from ``origin`` (no LOCAL_NED item ever).

    ``fence`` adds a geofence built from the plan's map (:func:`fence_from_map`). Notes for
    the user (a waypoint at or below home) go to ``note`` (default: a line on stderr).
    """
    note = note or _stderr_note
    saved = doc.generator.get("mission") if isinstance(doc.generator, dict) else None
    saved = saved if isinstance(saved, dict) else {}
    if end is None:
        end = "rtl" if saved.get("end") == "rtl" else "land"
    if firmware is None:
        fw = int(saved.get("firmware_type", 12))
    else:
        fw = FIRMWARE_TYPES[firmware]
    hover = saved.get("hover_speed_m_s")
    if not isinstance(hover, int | float) or not math.isfinite(hover) or hover <= 0:
        # QGC uses hoverSpeed for its time estimates: the plan's mean speed over the path.
        traj = doc.trajectory
        length = float(np.sum(np.linalg.norm(np.diff(traj.position_ned_m, axis=0), axis=1)))
        hover = round(length / traj.duration_s, 2) if traj.duration_s > 0 else 5.0
        hover = hover if hover > 0 else 5.0
    mission = mission_from_waypoints(
        doc.waypoints_ned_m, origin, end=end, hover_speed_m_s=float(hover), firmware_type=fw
    )
    low = [i for i, z in enumerate(waypoint_heights_m(mission)) if z <= 0.0]
    if low:
        note(
            f"waypoint(s) {', '.join(map(str, low[:5]))} are at or below the home "
            "altitude (NED D >= 0): check the plan's origin or --home"
        )
    if fence:
        mission = replace(mission, fence=fence_from_map(doc.map, origin, note=note))
    return mission


def fence_from_map(
    map_obj: dict[str, Any] | None,
    origin: GeoOrigin,
    note: Callable[[str], None] | None = None,
) -> Fence:
    """A QGC geofence from plan.json's map: the bounds as an inclusion polygon, and obstacles
    that span the full height (a pillar, a wall) as exclusion circles/polygons.

    A 2D fence cannot express an obstacle the vehicle may fly over (a desk): those are left out,
    with a note. Vertices are the map's corners at D = 0, converted with ``links.geo``.
    """
    _note = note or _stderr_note
    if not isinstance(map_obj, dict) or "bounds_ned_m" not in map_obj:
        _note("--fence: plan.json has no map with bounds_ned_m: the geofence stays empty")
        return Fence()
    try:
        lo = [float(v) for v in map_obj["bounds_ned_m"]["min"]]
        hi = [float(v) for v in map_obj["bounds_ned_m"]["max"]]
    except (KeyError, TypeError, ValueError):
        raise InputError("plan.json: map.bounds_ned_m must have min and max [n, e, d]") from None

    def latlon(ne: list[list[float]]) -> tuple[tuple[float, float], ...]:
        lla = ned_to_geodetic(origin, [[n, e, 0.0] for n, e in ne])
        return tuple((float(a), float(b)) for a, b, _ in lla)

    polygons = [
        FencePolygon(
            latlon([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]]), inclusion=True
        )
    ]
    circles = []
    for ob in map_obj.get("obstacles") or []:
        name = ob.get("name", ob.get("type", "obstacle"))
        kind = ob.get("type")
        if kind == "cylinder":
            d_rng = (float(ob.get("d_min_m", lo[2])), float(ob.get("d_max_m", hi[2])))
        elif kind == "box":
            d_rng = (float(ob["min_ned_m"][2]), float(ob["max_ned_m"][2]))
        else:
            _note(f"--fence: obstacle {name!r} of type {kind!r} is not exported")
            continue
        if d_rng[0] > lo[2] or d_rng[1] < hi[2]:
            _note(
                f"--fence: {name!r} does not span the full height (it can be overflown): "
                "not in the 2D fence"
            )
            continue
        if kind == "cylinder":
            (c,) = latlon([[float(v) for v in ob["center_ne_m"]]])
            circles.append(FenceCircle(c, float(ob["radius_m"]), inclusion=False))
        else:
            a, b = ob["min_ned_m"], ob["max_ned_m"]
            polygons.append(
                FencePolygon(
                    latlon([[a[0], a[1]], [b[0], a[1]], [b[0], b[1]], [a[0], b[1]]]),
                    inclusion=False,
                )
            )
    return Fence(tuple(polygons), tuple(circles))


def _auto_step(points_ned: np.ndarray, speed_m_s: float, accel_m_s2: float) -> float:
    """h = 0.01 s unless the mission is so long that it would exceed MAX_IMPORT_SAMPLES."""
    length = float(np.sum(np.linalg.norm(np.diff(points_ned, axis=0), axis=1)))
    est_s = length / speed_m_s + len(points_ned) * (2 * speed_m_s / accel_m_s2 + 0.5)
    return max(0.01, math.ceil(est_s / MAX_IMPORT_SAMPLES * 100) / 100)


def plan_from_mission(
    mission: Mission,
    *,
    source: str = "",
    speed_m_s: float | None = None,
    h_s: float | None = None,
    path: FlightPath | None = None,
) -> tuple[PlanDocument, FlightPath]:
    """plan.json content for a mission: local NED waypoints about its home, and a trajectory."""
    from links.geo import geodetic_to_ned
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    fp = flight_path(mission) if path is None else path
    if not math.isfinite(mission.home_alt_amsl_m):
        raise InputError(
            "the planned home has no altitude (null in plannedHomePosition): set the home "
            "altitude in QGroundControl and save again"
        )
    try:
        origin = GeoOrigin(mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_amsl_m)
    except ValueError as err:
        raise InputError(f"planned home: {err}") from None
    lla = np.array(
        [(lat, lon, mission.home_alt_amsl_m + rel) for lat, lon, rel in fp.points_deg_rel_m]
    )
    ned = geodetic_to_ned(origin, lla)
    speed = float(speed_m_s) if speed_m_s is not None else float(mission.hover_speed_m_s)
    if not (math.isfinite(speed) and speed > 0):
        raise InputError(f"speed must be > 0 m/s, got {speed}")
    base = TrajConfig()
    h = _auto_step(ned, speed, base.accel_m_s2) if h_s is None else float(h_s)
    config = TrajConfig(h_s=h, speed_m_s=speed)
    result = generate(Waypoints(ned), config)
    doc = document_from_result(
        Waypoints(ned),
        config,
        result,
        origin=origin,
        generator={
            "source": "uavmission import",
            "file": source,
            "speed_m_s": speed,
            "h_s": h,
            "mission": {
                "end": fp.end,
                "hover_speed_m_s": mission.hover_speed_m_s,
                "cruise_speed_m_s": mission.cruise_speed_m_s,
                "firmware_type": mission.firmware_type,
            },
            "notes": list(fp.notes),
        },
    )
    return doc, fp
