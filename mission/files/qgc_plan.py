"""QGroundControl `.plan` files (JSON, fileType "Plan", version 1), both directions.

Writing follows FORMATS.md section 1 so that QGC releases (<= v5.0.x) and QGC master (which
rejects ``null`` for Double keys since Dec 2025) both load the file: ``null`` appears only in
``params[]``, ``plannedHomePosition`` and ``AMSLAltAboveTerrain``; every other number is finite;
``geoFence`` and ``rallyPoints`` are present at version 2 (version 1 is silently ignored by QGC);
``doJumpId`` runs 1..N; keys are sorted with 4-space indent, as QGC (Qt) writes them.

Reading applies the checks of QGC's load path (``PlanMasterController::loadFromFile``,
``MissionController::_loadJsonMissionFileV2``, ``MissionItem::load``, ``SimpleMissionItem::load``,
``GeoFenceController::load``, ``RallyPointController::load``) and reports the first problem with
its JSON path (``mission.items[3].autoContinue``) and the reason.

Precision: latitude/longitude are written with 8 decimals (1.1 mm), altitudes with 3 (1 mm).
"""

from __future__ import annotations

import json
import math
from typing import Any

from mission.errors import InputError
from mission.files.mission_items import (
    Fence,
    FenceCircle,
    FencePolygon,
    MavCmd,
    Mission,
    MissionItem,
)

__all__ = ["LATLON_DECIMALS", "read_plan_file", "write_plan_file"]

LATLON_DECIMALS = 8
ALT_DECIMALS = 3
PLAN_FILE_VERSION = 1

#: Commands whose 7th parameter is an altitude (QGC's "specifiesAltitude"): these carry the
#: AltitudeMode / Altitude / AMSLAltAboveTerrain triple.
_ALTITUDE_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 82, 84, 85, 195, 201})
#: QGC AltitudeMode -> the frame QGC pairs it with (QGroundControlQmlGlobal.h AltMode).
_ALT_MODE_FRAME = {1: 3, 2: 0, 3: 0, 4: 10}
_FRAME_ALT_MODE = {3: 1, 6: 1, 0: 2, 5: 2, 10: 4, 11: 4}
_COMPLEX_TYPES = (
    "survey",
    "CorridorScan",
    "StructureScan",
    "fwLandingPattern",
    "vtolLandingPattern",
)


# --- writing -----------------------------------------------------------------------------------


def _num(x: float, decimals: int) -> float | int:
    """A finite JSON number; integral values are written as ints like QGC does (20, not 20.0)."""
    if not math.isfinite(x):
        raise ValueError(f"non-finite value {x} where QGC master requires a number")
    r = round(float(x), decimals) + 0.0  # + 0.0 turns -0.0 into 0.0
    return int(r) if r.is_integer() and abs(r) < 2**53 else r


def _num_or_null(x: float, decimals: int) -> float | int | None:
    return None if not math.isfinite(x) else _num(x, decimals)


def _item_json(item: MissionItem, do_jump_id: int) -> dict[str, Any]:
    params = [
        _num_or_null(item.param1, 6),
        _num_or_null(item.param2, 6),
        _num_or_null(item.param3, 6),
        _num_or_null(item.param4, 6),
    ]
    if item.is_global:
        params += [
            _num_or_null(item.x_lat_deg, LATLON_DECIMALS),
            _num_or_null(item.y_lon_deg, LATLON_DECIMALS),
            _num_or_null(item.z_alt_m, ALT_DECIMALS),
        ]
    else:
        params += [_num_or_null(v, 6) for v in (item.x_lat_deg, item.y_lon_deg, item.z_alt_m)]
    out: dict[str, Any] = {
        "autoContinue": bool(item.autocontinue),
        "command": int(item.command),
        "doJumpId": do_jump_id,
        "frame": int(item.frame),
        "params": params,
        "type": "SimpleItem",
    }
    if item.command in _ALTITUDE_COMMANDS and item.is_global:
        if item.above_terrain_m is not None:
            out["AltitudeMode"] = 3
            out["Altitude"] = _num(item.above_terrain_m, ALT_DECIMALS)
        else:
            out["AltitudeMode"] = _FRAME_ALT_MODE[item.frame]
            out["Altitude"] = _num(item.z_alt_m, ALT_DECIMALS)
        out["AMSLAltAboveTerrain"] = None
    return out


def write_plan_file(mission: Mission) -> str:
    """Serialise a mission as QGC `.plan` text (sorted keys, 4-space indent, trailing newline)."""
    fence = mission.fence
    doc = {
        "fileType": "Plan",
        "geoFence": {
            "circles": [
                {
                    "circle": {
                        "center": [
                            _num(c.center_deg[0], LATLON_DECIMALS),
                            _num(c.center_deg[1], LATLON_DECIMALS),
                        ],
                        "radius": _num(c.radius_m, ALT_DECIMALS),
                    },
                    "inclusion": bool(c.inclusion),
                    "version": 1,
                }
                for c in fence.circles
            ],
            "polygons": [
                {
                    "inclusion": bool(p.inclusion),
                    "polygon": [
                        [_num(v[0], LATLON_DECIMALS), _num(v[1], LATLON_DECIMALS)]
                        for v in p.vertices_deg
                    ],
                    "version": 1,
                }
                for p in fence.polygons
            ],
            "version": 2,
        },
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": _num(mission.cruise_speed_m_s, 3),
            "firmwareType": int(mission.firmware_type),
            "globalPlanAltitudeMode": int(mission.global_plan_altitude_mode),
            "hoverSpeed": _num(mission.hover_speed_m_s, 3),
            "items": [_item_json(it, i + 1) for i, it in enumerate(mission.items)],
            "plannedHomePosition": [
                _num_or_null(mission.home_lat_deg, LATLON_DECIMALS),
                _num_or_null(mission.home_lon_deg, LATLON_DECIMALS),
                _num_or_null(mission.home_alt_amsl_m, ALT_DECIMALS),
            ],
            "vehicleType": int(mission.vehicle_type),
            "version": 2,
        },
        "rallyPoints": {
            "points": [
                [_num(p[0], LATLON_DECIMALS), _num(p[1], LATLON_DECIMALS), _num(p[2], ALT_DECIMALS)]
                for p in mission.rally_points_deg
            ],
            "version": 2,
        },
        "version": PLAN_FILE_VERSION,
    }
    if fence.breach_return is not None:
        b = fence.breach_return
        doc["geoFence"]["breachReturn"] = [  # type: ignore[index]
            _num(b[0], LATLON_DECIMALS),
            _num(b[1], LATLON_DECIMALS),
            _num(b[2], ALT_DECIMALS),
        ]
    # allow_nan=False: a NaN that slipped through would make the file unreadable for QGC.
    return json.dumps(doc, indent=4, sort_keys=True, allow_nan=False) + "\n"


# --- reading -----------------------------------------------------------------------------------


class _PlanError(InputError):
    pass


def _fail(path: str, reason: str) -> _PlanError:
    return _PlanError(f"{path}: {reason}" if path else reason)


def _reject_constant(name: str) -> float:
    # QJsonDocument is strict JSON: NaN / Infinity literals make QGC refuse the whole file.
    raise ValueError(f"{name} is not valid JSON (QGC writes NaN as null)")


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _get(obj: dict[str, Any], key: str, path: str, kind: str, *, required: bool = True) -> Any:
    """QGC's validateKeys: key presence and JSON type (Double/String/Bool/Array/Object)."""
    here = f"{path}.{key}" if path else key
    if key not in obj:
        if required:
            raise _fail(
                here, f"required key missing (QGC: \"The required key '{key}' is missing\")"
            )
        return None
    v = obj[key]
    ok = {
        "double": _is_number(v),
        "string": isinstance(v, str),
        "bool": isinstance(v, bool),
        "array": isinstance(v, list),
        "object": isinstance(v, dict),
    }[kind]
    if not ok:
        if kind == "double" and v is None and not required:
            return None  # QGC releases accept null (= NaN) for an optional Double; treat as unset
        raise _fail(
            here,
            f"must be a {'number' if kind == 'double' else kind}, got "
            f"{type(v).__name__ if v is not None else 'null'}",
        )
    return v


def _coord(v: Any, path: str, n: int, *, nullable: bool = True) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n:
        raise _fail(path, f"must be an array of exactly {n} numbers")
    out = []
    for i, x in enumerate(v):
        if x is None and nullable:
            out.append(math.nan)
        elif _is_number(x):
            out.append(float(x))
        else:
            raise _fail(f"{path}[{i}]", "must be a number" + (" or null" if nullable else ""))
    return tuple(out)


def _load_simple_item(obj: dict[str, Any], path: str) -> MissionItem:
    frame = int(_get(obj, "frame", path, "double"))
    command = int(_get(obj, "command", path, "double"))
    autocontinue = _get(obj, "autoContinue", path, "bool")
    if "params" in obj:
        params = _get(obj, "params", path, "array")
        if len(params) != 7:
            raise _fail(f"{path}.params", f"must have exactly 7 values, got {len(params)}")
        p: list[float] = []
        for i, x in enumerate(params):
            if x is None:
                p.append(math.nan)
            elif _is_number(x):
                p.append(float(x))
            elif i < 4:
                raise _fail(f"{path}.params[{i}]", "must be a number or null")
            else:
                p.append(0.0)  # QGC: params[4..6] are not type-checked, non-numbers become 0
    else:  # legacy V1 item: param1..param4 + coordinate
        p = []
        for k in ("param1", "param2", "param3", "param4"):
            v = _get(obj, k, path, "double", required=True)
            p.append(float(v))
        p += list(_coord(_get(obj, "coordinate", path, "array"), f"{path}.coordinate", 3))
    above_terrain: float | None = None
    alt_keys = [k for k in ("AltitudeMode", "Altitude", "AMSLAltAboveTerrain") if k in obj]
    if command in _ALTITUDE_COMMANDS and alt_keys:
        if len(alt_keys) != 3:
            missing = sorted({"AltitudeMode", "Altitude", "AMSLAltAboveTerrain"} - set(alt_keys))
            raise _fail(
                f"{path}.{missing[0]}",
                "required when any of AltitudeMode/Altitude/AMSLAltAboveTerrain is present",
            )
        mode = int(_get(obj, "AltitudeMode", path, "double"))
        altitude = float(_get(obj, "Altitude", path, "double"))
        amsl = obj["AMSLAltAboveTerrain"]
        if amsl is not None and not _is_number(amsl):
            raise _fail(f"{path}.AMSLAltAboveTerrain", "must be a number or null")
        if mode not in _ALT_MODE_FRAME:
            raise _fail(
                f"{path}.AltitudeMode",
                f"{mode} is not an item altitude mode "
                "(1 relative, 2 AMSL, 3 above terrain, "
                "4 terrain frame)",
            )
        if mode == 3:
            above_terrain = altitude
    return MissionItem(
        command=command,
        frame=frame,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        x_lat_deg=p[4],
        y_lon_deg=p[5],
        z_alt_m=p[6],
        autocontinue=bool(autocontinue),
        above_terrain_m=above_terrain,
    )


def _load_fence(obj: dict[str, Any]) -> Fence:
    version = obj.get("version")
    if version is None or (_is_number(version) and int(version) == 1):
        return Fence()  # QGC ignores a fence without version or at version 1 (silently)
    if not _is_number(version) or int(version) != 2:
        raise _fail("geoFence.version", f"must be 2, got {version!r}")
    polygons = []
    for i, pg in enumerate(_get(obj, "polygons", "geoFence", "array")):
        path = f"geoFence.polygons[{i}]"
        if not isinstance(pg, dict):
            raise _fail(path, "must be an object")
        inclusion = _get(pg, "inclusion", path, "bool")
        verts = [
            _coord(v, f"{path}.polygon[{j}]", 2, nullable=False)
            for j, v in enumerate(_get(pg, "polygon", path, "array"))
        ]
        polygons.append(FencePolygon(tuple((a, b) for a, b in verts), inclusion))
    circles = []
    for i, c in enumerate(_get(obj, "circles", "geoFence", "array")):
        path = f"geoFence.circles[{i}]"
        if not isinstance(c, dict):
            raise _fail(path, "must be an object")
        inclusion = _get(c, "inclusion", path, "bool")
        circ = _get(c, "circle", path, "object")
        center = _coord(
            _get(circ, "center", f"{path}.circle", "array"),
            f"{path}.circle.center",
            2,
            nullable=False,
        )
        radius = float(_get(circ, "radius", f"{path}.circle", "double"))
        circles.append(FenceCircle((center[0], center[1]), radius, inclusion))
    breach = None
    if "breachReturn" in obj:
        b = _coord(obj["breachReturn"], "geoFence.breachReturn", 3)
        breach = (b[0], b[1], b[2])
    return Fence(tuple(polygons), tuple(circles), breach)


def read_plan_file(text: str) -> Mission:
    """Parse QGC `.plan` text into a :class:`Mission`; ``InputError`` with the JSON path if bad."""
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except (json.JSONDecodeError, ValueError) as err:
        raise _fail("", f"not valid JSON: {err}") from None
    if not isinstance(doc, dict):
        raise _fail("", "the top level must be a JSON object")
    _get(doc, "groundStation", "", "string")
    file_type = _get(doc, "fileType", "", "string")
    if file_type != "Plan":
        raise _fail("fileType", f'must be "Plan", got {file_type!r}')
    version = _get(doc, "version", "", "double")
    if int(version) != PLAN_FILE_VERSION:
        raise _fail("version", f"plan file version {version} is not supported (QGC reads 1)")
    mission = _get(doc, "mission", "", "object")
    fence = _get(doc, "geoFence", "", "object")
    rally = _get(doc, "rallyPoints", "", "object")

    home = _coord(
        _get(mission, "plannedHomePosition", "mission", "array"), "mission.plannedHomePosition", 3
    )
    items_json = _get(mission, "items", "mission", "array")
    firmware = int(_get(mission, "firmwareType", "mission", "double"))
    vehicle = _get(mission, "vehicleType", "mission", "double", required=False)
    cruise = _get(mission, "cruiseSpeed", "mission", "double", required=False)
    hover = _get(mission, "hoverSpeed", "mission", "double", required=False)
    alt_mode = _get(mission, "globalPlanAltitudeMode", "mission", "double", required=False)

    items: list[MissionItem] = []
    jump_ids: list[int] = []
    for i, obj in enumerate(items_json):
        path = f"mission.items[{i}]"
        if not isinstance(obj, dict):
            raise _fail(path, "must be an object")
        kind = _get(obj, "type", path, "string")
        if kind == "ComplexItem":
            ctype = obj.get("complexItemType")
            if ctype not in _COMPLEX_TYPES:
                raise _fail(f"{path}.complexItemType", f"unknown complex item {ctype!r}")
            raise _fail(
                path,
                f"complex item {ctype!r} is not supported: in QGC, convert it to "
                "simple waypoints (Plan view: 'Convert to simple waypoints') and "
                "save again",
            )
        if kind != "SimpleItem":
            raise _fail(f"{path}.type", f"Unknown item type: {kind}")
        item = _load_simple_item(obj, path)
        jid = _get(obj, "doJumpId", path, "double", required=False)
        jump_ids.append(int(jid) if jid is not None else i + 1)
        items.append(item)
    for i, it in enumerate(items):
        if it.command == MavCmd.DO_JUMP and int(it.param1) not in jump_ids:
            raise _fail(
                f"mission.items[{i}].params[0]", f"Could not find doJumpId: {int(it.param1)}"
            )

    rally_points: list[tuple[float, float, float]] = []
    rv = rally.get("version")
    if _is_number(rv) and int(rv) == 2:
        for j, pt in enumerate(_get(rally, "points", "rallyPoints", "array")):
            a, b, c = _coord(pt, f"rallyPoints.points[{j}]", 3, nullable=False)
            rally_points.append((a, b, c))
    elif rv is not None and not (_is_number(rv) and int(rv) == 1):
        raise _fail("rallyPoints.version", f"must be 2, got {rv!r}")

    return Mission(
        home_lat_deg=home[0],
        home_lon_deg=home[1],
        home_alt_amsl_m=home[2],
        items=tuple(items),
        fence=_load_fence(fence),
        rally_points_deg=tuple(rally_points),
        firmware_type=firmware,
        vehicle_type=int(vehicle) if vehicle is not None else 2,
        cruise_speed_m_s=float(cruise) if cruise is not None else 15.0,
        hover_speed_m_s=float(hover) if hover is not None else 5.0,
        global_plan_altitude_mode=int(alt_mode) if alt_mode is not None else 1,
    )
