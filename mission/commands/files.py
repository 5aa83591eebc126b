"""``uavmission export`` and ``uavmission import``: plan.json <-> QGC `.plan` / WPL `.waypoints`.

This module is the glue between the local-NED world of plan.json and the WGS-84 world of mission
files: it converts with ``links.geo`` (pymap3d, exact on the WGS-84 ellipsoid), which
``mission.files`` may not import (import-linter: planning stays free of ``links``).

Origin rule of ``export``: ``--home`` if given, else plan.json's ``origin``, else PX4 SITL's home
(47.397742, 8.545594, 488 m AMSL) with a note on stderr. Altitudes in the files are relative to
that home (frame 3), home itself is AMSL. ``import`` makes the file's home the plan's origin.

What ``import`` cannot express in plan.json (how the mission ends, the speeds, the autopilot) is
kept in plan.json's free-form ``generator.mission`` so that export -> import -> export gives the
same file byte for byte.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import typer

from mission.commands.options import home as parse_home
from mission.errors import InputError
from mission.files.mission_items import (
    Fence,
    FenceCircle,
    FencePolygon,
    FlightPath,
    Mission,
    flight_path,
    mission_from_path,
)
from mission.files.planjson import PlanDocument, document_from_result, read_plan, write_plan
from mission.files.qgc_plan import read_plan_file, write_plan_file
from mission.files.wpl import read_wpl, write_wpl
from mission.types import PX4_SITL_HOME, GeoOrigin

__all__ = [
    "detect_format",
    "export_text",
    "fence_from_map",
    "mission_from_plan",
    "parse_home",
    "plan_from_mission",
    "read_mission_file",
    "register",
]

Format = Literal["plan", "waypoints"]
_FIRMWARE = {"px4": 12, "ardupilot": 3, "generic": 0}
#: Upper bound of trajectory samples an import produces (km-scale missions get a coarser h).
MAX_IMPORT_SAMPLES = 20_000


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


def _origin_for_export(doc: PlanDocument, home: GeoOrigin | None) -> GeoOrigin:
    if home is not None:
        return home
    if doc.origin is not None:
        return doc.origin
    h = PX4_SITL_HOME
    _note(
        f"plan.json has no origin and no --home was given: using PX4 SITL's home "
        f"{h.lat_deg},{h.lon_deg},{h.alt_amsl_m:g} (AMSL); pass --home LAT,LON,ALT_AMSL to "
        "place the mission elsewhere"
    )
    return h


def mission_from_plan(
    doc: PlanDocument,
    origin: GeoOrigin,
    *,
    end: Literal["land", "rtl"] | None = None,
    firmware: str | None = None,
    fence: bool = False,
) -> Mission:
    """The mission flying plan.json's waypoints from ``origin`` (no LOCAL_NED item ever).

    ``fence`` adds a geofence built from the plan's map (:func:`fence_from_map`).
    """
    from links.geo import ned_to_geodetic

    saved = doc.generator.get("mission") if isinstance(doc.generator, dict) else None
    saved = saved if isinstance(saved, dict) else {}
    lla = ned_to_geodetic(origin, doc.waypoints_ned_m)
    rows = np.column_stack([lla[:, 0], lla[:, 1], lla[:, 2] - origin.alt_amsl_m])
    low = np.flatnonzero(rows[:, 2] <= 0.0)
    if low.size:
        _note(
            f"waypoint(s) {', '.join(map(str, low[:5].tolist()))} are at or below the home "
            "altitude (NED D >= 0): check the plan's origin or --home"
        )
    if end is None:
        end = "rtl" if saved.get("end") == "rtl" else "land"
    if firmware is None:
        fw = int(saved.get("firmware_type", 12))
    else:
        fw = _FIRMWARE[firmware]
    hover = saved.get("hover_speed_m_s")
    if not isinstance(hover, int | float) or not math.isfinite(hover) or hover <= 0:
        # QGC uses hoverSpeed for its time estimates: the plan's mean speed over the path.
        traj = doc.trajectory
        length = float(np.sum(np.linalg.norm(np.diff(traj.position_ned_m, axis=0), axis=1)))
        hover = round(length / traj.duration_s, 2) if traj.duration_s > 0 else 5.0
        hover = hover if hover > 0 else 5.0
    mission = mission_from_path(
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_amsl_m,
        rows.tolist(),
        end=end,
        hover_speed_m_s=float(hover),
        firmware_type=fw,
    )
    if fence:
        mission = replace(mission, fence=fence_from_map(doc.map, origin))
    return mission


def fence_from_map(map_obj: dict[str, Any] | None, origin: GeoOrigin) -> Fence:
    """A QGC geofence from plan.json's map: the bounds as an inclusion polygon, and obstacles
    that span the full height (a pillar, a wall) as exclusion circles/polygons.

    A 2D fence cannot express an obstacle the vehicle may fly over (a desk): those are left out,
    with a note. Vertices are the map's corners at D = 0, converted with ``links.geo``.
    """
    from links.geo import ned_to_geodetic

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


def export_text(mission: Mission, fmt: Format) -> str:
    """The file text of a mission in the given format."""
    return write_plan_file(mission) if fmt == "plan" else write_wpl(mission)


def detect_format(path: Path, text: str) -> Format:
    """By suffix (.plan; .waypoints/.txt), else by content (JSON object; 'QGC WPL' header)."""
    suffix = path.suffix.lower()
    if suffix == ".plan":
        return "plan"
    if suffix in (".waypoints", ".txt"):
        return "waypoints"
    if suffix == ".mission":
        raise InputError(
            f"{path}: legacy QGC .mission files are not supported; open and save "
            "it as .plan in QGroundControl"
        )
    head = text.lstrip("\ufeff").lstrip()
    if head.startswith("{"):
        return "plan"
    if head.startswith("QGC WPL"):
        return "waypoints"
    raise InputError(
        f"{path}: not a mission file: expected a QGroundControl .plan (JSON) or a "
        "'QGC WPL 110' .waypoints file"
    )


def read_mission_file(path: str | Path) -> Mission:
    """Read a `.plan` or `.waypoints` file; errors name the file and the JSON path or line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file (not UTF-8)") from None
    except OSError as err:
        raise InputError(f"{p}: cannot read ({err.strerror})") from None
    fmt = detect_format(p, text)
    try:
        return read_plan_file(text) if fmt == "plan" else read_wpl(text)
    except InputError as err:
        raise InputError(f"{p}: {err}") from None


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


def register(app: typer.Typer) -> None:
    """Add ``export`` and ``import`` to the root app."""

    @app.command("export")
    def export_cmd(
        plan: Annotated[Path, typer.Argument(help="plan.json to export.")],
        output: Annotated[Path, typer.Option("--output", "-o", help="File to write.")],
        fmt: Annotated[
            str, typer.Option("--format", "-f", help="plan (QGC .plan) or waypoints.")
        ] = "plan",
        home: Annotated[
            str | None,
            typer.Option(help="LAT,LON,ALT_AMSL of the local origin (overrides plan.json)."),
        ] = None,
        end: Annotated[
            str | None, typer.Option(help="land (default) or rtl: how the mission ends.")
        ] = None,
        firmware: Annotated[
            str | None,
            typer.Option(help="px4 (default), ardupilot or generic (.plan firmwareType)."),
        ] = None,
        fence: Annotated[
            bool,
            typer.Option(
                "--fence", help=".plan: geofence from the plan's map (room bounds, pillars)."
            ),
        ] = False,
    ) -> None:
        """Export plan.json as a QGroundControl .plan or a QGC WPL 110 .waypoints mission."""
        if fmt not in ("plan", "waypoints"):
            raise InputError(f"--format {fmt!r}: use plan or waypoints")
        if end is not None and end not in ("land", "rtl"):
            raise InputError(f"--end {end!r}: use land or rtl")
        if firmware is not None and firmware not in _FIRMWARE:
            raise InputError(f"--firmware {firmware!r}: use px4, ardupilot or generic")
        doc = read_plan(plan)
        origin = _origin_for_export(doc, parse_home(home) if home is not None else None)
        if fence and fmt != "plan":
            raise InputError("--fence needs --format plan (WPL files have no geofence)")
        mission = mission_from_plan(doc, origin, end=end, firmware=firmware, fence=fence)  # type: ignore[arg-type]
        text = export_text(mission, fmt)  # type: ignore[arg-type]
        try:
            output.parent.mkdir(parents=True, exist_ok=True)
            with open(output, "w", encoding="utf-8", newline="\n") as f:
                f.write(text)
        except OSError as err:
            raise InputError(f"cannot write {output}: {err.strerror}") from None
        last = "RTL" if mission.items[-1].command == 20 else "land"
        print(
            f"wrote {output} ({fmt}, {len(mission.items)} items: takeoff, "
            f"{len(mission.items) - 2} waypoints, {last}; home "
            f"{origin.lat_deg:.7f},{origin.lon_deg:.7f},{origin.alt_amsl_m:.2f} m AMSL)"
        )

    @app.command("import")
    def import_cmd(
        mission_file: Annotated[Path, typer.Argument(help="A QGC .plan or a .waypoints file.")],
        output: Annotated[Path, typer.Option("--output", "-o", help="plan.json to write.")],
        speed: Annotated[
            float | None,
            typer.Option(
                help="Cruise speed in m/s for the time allocation (default: the file's "
                "hoverSpeed; 5 m/s for .waypoints)."
            ),
        ] = None,
        h_s: Annotated[
            float | None,
            typer.Option("--h", help="Sample step in s (default 0.01; coarser for km-scale)."),
        ] = None,
    ) -> None:
        """Import a mission file as plan.json: NED waypoints about its home and a trajectory."""
        mission = read_mission_file(mission_file)
        try:
            doc, fp = plan_from_mission(mission, source=mission_file.name, speed_m_s=speed, h_s=h_s)
        except InputError as err:
            raise InputError(f"{mission_file}: {err}") from None
        for n in fp.notes:
            _note(n)
        write_plan(output, doc)
        m = doc.metrics
        print(
            f"wrote {output}: {len(doc.waypoints_ned_m)} waypoints (ends with {fp.end}), origin "
            f"{doc.origin.lat_deg:.7f},{doc.origin.lon_deg:.7f},{doc.origin.alt_amsl_m:.2f} m "  # type: ignore[union-attr]
            f"AMSL; trajectory {doc.trajectory.duration_s:.1f} s at h = {doc.h_s:g} s, peak "
            f"thrust {m.get('peak_thrust_newton', float('nan')):.2f} N"
        )
