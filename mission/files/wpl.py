"""QGC WPL 110 text missions (`.waypoints`, `.txt`): Mission Planner, MAVProxy, QGC, pymavlink.

Line format (mavlink.io file_formats), TAB-separated, 12 fields::

    <INDEX> <CURRENT> <FRAME> <COMMAND> <P1> <P2> <P3> <P4> <X/LAT> <Y/LON> <Z/ALT> <AUTOCONTINUE>

Row 0 is the home position (command 16, frame 0 = AMSL, current 1); ArduPilot does not fly it
and QGC turns it into the planned home. The readers differ (FORMATS.md section 2): pymavlink's
``mavwp.MAVWPLoader`` splits on any whitespace, skips comments and renumbers; QGC's
``MissionItem::load(QTextStream)`` needs exactly 12 TAB-separated fields on every line and treats
comments or blank lines as a corrupt file. So this writer emits what the stricter reader wants:
tabs, no comments, no blank lines, ``\\n`` endings, INDEX 0..N-1, lat/lon with 8 decimals
(1.1 mm), altitudes and params with 6. The reader applies QGC's rules and names the line.

Yaw (P4) is written as 0, not NaN: QGC's text reader parses numbers with ``QString::toDouble``
and Mission Planner writes 0; ArduPilot Copter ignores it (WP_YAW_BEHAVIOR), PX4 would turn to
north, which is also the project's trajectory yaw reference (yaw 0).
"""

from __future__ import annotations

import math

from mission.errors import InputError
from mission.files.mission_items import MavCmd, MavFrame, Mission, MissionItem

__all__ = ["HEADER", "read_wpl", "write_wpl"]

HEADER = "QGC WPL 110"
LATLON_DECIMALS = 8


def _f(x: float, decimals: int) -> str:
    if not math.isfinite(x):
        x = 0.0  # see module docstring: NaN is not portable in this format
    return f"{round(x, decimals) + 0.0:.{decimals}f}"  # + 0.0: never "-0.000000"


def _row(index: int, current: int, item: MissionItem) -> str:
    ll = LATLON_DECIMALS if item.is_global else 6
    fields = [
        str(index),
        str(current),
        str(int(item.frame)),
        str(int(item.command)),
        _f(item.param1, 6),
        _f(item.param2, 6),
        _f(item.param3, 6),
        _f(item.param4, 6),
        _f(item.x_lat_deg, ll),
        _f(item.y_lon_deg, ll),
        _f(item.z_alt_m, 6),
        "1" if item.autocontinue else "0",
    ]
    return "\t".join(fields)


def write_wpl(mission: Mission) -> str:
    """Serialise a mission as QGC WPL 110 text: header, home row 0, one row per item."""
    if not math.isfinite(mission.home_alt_amsl_m):
        raise InputError("the home altitude is unknown: give --home LAT,LON,ALT_AMSL")
    home = MissionItem(
        command=MavCmd.NAV_WAYPOINT,
        frame=MavFrame.GLOBAL,
        x_lat_deg=mission.home_lat_deg,
        y_lon_deg=mission.home_lon_deg,
        z_alt_m=mission.home_alt_amsl_m,
    )
    lines = [HEADER, _row(0, 1, home)]
    lines += [_row(i + 1, 0, it) for i, it in enumerate(mission.items)]
    return "\n".join(lines) + "\n"


def read_wpl(text: str, firmware_type: int = 3) -> Mission:
    """Parse QGC WPL 110 text; ``InputError`` naming the line (1-based) and the reason.

    ``firmware_type`` defaults to ArduPilot (3): the format comes from Mission Planner and has no
    field for it.
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the final newline
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]  # QTextStream drops CRLF too
    if not lines:
        raise InputError("line 1: empty file; expected the header 'QGC WPL 110'")
    header = lines[0].strip()
    if header != HEADER:
        hint = ""
        if header.startswith("QGC WPL"):
            hint = " (versions 100/120 have no home row and are not supported)"
        raise InputError(f"line 1: header is {header[:40]!r}, expected 'QGC WPL 110'{hint}")
    if len(lines) < 2:
        raise InputError("line 2: missing home row 0")
    rows: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        if line.strip() == "":
            raise InputError(f"line {n}: blank line (QGC: 'The mission file is corrupted.')")
        if line.lstrip().startswith("#"):
            raise InputError(f"line {n}: comment line (QGC: 'The mission file is corrupted.')")
        fields = line.split("\t")
        if len(fields) != 12:
            why = " (fields must be TAB-separated)" if len(line.split()) == 12 else ""
            raise InputError(f"line {n}: {len(fields)} TAB-separated fields, expected 12{why}")
        try:
            index, current, frame, command = (int(f) for f in fields[:4])
        except ValueError:
            raise InputError(
                f"line {n}: INDEX, CURRENT, FRAME and COMMAND must be integers: {fields[:4]}"
            ) from None
        try:
            p = [float(f) for f in fields[4:11]]
        except ValueError:
            raise InputError(f"line {n}: P1..P4, X, Y, Z must be numbers: {fields[4:11]}") from None
        if fields[11].strip() not in ("0", "1"):
            raise InputError(f"line {n}: AUTOCONTINUE must be 0 or 1, got {fields[11]!r}")
        if index != n - 2:
            raise InputError(f"line {n}: INDEX is {index}, expected {n - 2} (rows must be 0..N-1)")
        if current not in (0, 1):
            raise InputError(f"line {n}: CURRENT must be 0 or 1, got {current}")
        rows.append(
            MissionItem(
                command=command,
                frame=frame,
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                x_lat_deg=p[4],
                y_lon_deg=p[5],
                z_alt_m=p[6],
                autocontinue=fields[11].strip() == "1",
            )
        )
    home = rows[0]
    if home.frame not in (MavFrame.GLOBAL, MavFrame.GLOBAL_INT):
        raise InputError(
            f"line 2: home row 0 must be in frame 0 (AMSL altitude), got frame {home.frame}"
        )
    if not (-90.0 <= home.x_lat_deg <= 90.0 and -180.0 <= home.y_lon_deg <= 180.0):
        raise InputError(f"line 2: home lat/lon {home.x_lat_deg}, {home.y_lon_deg} out of range")
    return Mission(
        home_lat_deg=home.x_lat_deg,
        home_lon_deg=home.y_lon_deg,
        home_alt_amsl_m=home.z_alt_m,
        items=tuple(rows[1:]),
        firmware_type=firmware_type,
    )
