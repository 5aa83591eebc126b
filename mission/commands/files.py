"""``uavmission export`` and ``uavmission import``: plan.json <-> QGC `.plan` / WPL `.waypoints`.

The conversion between the local-NED world of plan.json and the WGS-84 world of mission files
lives in ``mission.files.convert`` (:func:`mission_from_plan`, :func:`fence_from_map`,
:func:`plan_from_mission`, re-exported here); this module parses options and prints.

Origin rule of ``export``: ``--home`` if given, else plan.json's ``origin``, else PX4 SITL's home
(47.397742, 8.545594, 488 m AMSL) with a note on stderr. Altitudes in the files are relative to
that home (frame 3), home itself is AMSL. ``import`` makes the file's home the plan's origin.

What ``import`` cannot express in plan.json (how the mission ends, the speeds, the autopilot) is
kept in plan.json's free-form ``generator.mission`` so that export -> import -> export gives the
same file byte for byte.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Literal

import typer

from mission.commands.options import home as parse_home
from mission.errors import InputError
from mission.files.convert import (
    FIRMWARE_TYPES,
    fence_from_map,
    mission_from_plan,
    plan_from_mission,
)
from mission.files.mission_items import Mission
from mission.files.planjson import PlanDocument, read_plan, write_plan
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
_FIRMWARE = FIRMWARE_TYPES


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
