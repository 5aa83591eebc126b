"""Map files: JSON documents ``{"format": "uavmission.map", "version": 1, ...}``.

Schema (all lengths in metres, frame local NED, D positive down)::

    {
      "format": "uavmission.map", "version": 1, "name": "indoor",
      "bounds_ned_m": {"min": [N, E, D], "max": [N, E, D]},
      "resolution_m": 0.5,
      "vehicle_radius_m": 0.25, "margin_m": 0.05,
      "obstacles": [
        {"type": "box", "name": "desk", "min_ned_m": [N, E, D], "max_ned_m": [N, E, D]},
        {"type": "cylinder", "name": "pillar", "center_ne_m": [N, E], "radius_m": 0.3,
         "d_min_m": -3.0, "d_max_m": 0.0}
      ],
      "start_ned_m": [N, E, D], "goal_ned_m": [N, E, D],      (optional)
      "notes": "free text"                                      (optional)
    }

Every problem is reported as ``InputError`` with one line naming the field.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mission.errors import InputError
from mission.maps.model import Box, Cylinder, MapSpec, Obstacle, validate

MAP_FORMAT = "uavmission.map"
MAP_VERSION = 1


def _vec(doc: dict[str, Any], key: str, n: int, where: str) -> tuple[float, ...]:
    v = doc.get(key)
    if not isinstance(v, list) or len(v) != n:
        raise InputError(f"map {where}: '{key}' must be a list of {n} numbers")
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise InputError(f"map {where}: '{key}' must be a list of {n} numbers") from None
    if not all(np.isfinite(out)):
        raise InputError(f"map {where}: '{key}' must be finite")
    return out


def _num(doc: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in doc:
        if default is None:
            raise InputError(f"map {where}: missing '{key}'")
        return default
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise InputError(f"map {where}: '{key}' must be a finite number")
    return float(v)


def _obstacle(doc: Any, i: int) -> Obstacle:
    where = f"obstacle #{i}"
    if not isinstance(doc, dict):
        raise InputError(f"map {where}: must be an object")
    kind = doc.get("type")
    name = str(doc.get("name", ""))
    if kind == "box":
        lo = _vec(doc, "min_ned_m", 3, where)
        hi = _vec(doc, "max_ned_m", 3, where)
        return Box(min_ned_m=lo, max_ned_m=hi, name=name)  # type: ignore[arg-type]
    if kind == "cylinder":
        c = _vec(doc, "center_ne_m", 2, where)
        return Cylinder(
            center_ne_m=c,  # type: ignore[arg-type]
            radius_m=_num(doc, "radius_m", where),
            d_min_m=_num(doc, "d_min_m", where),
            d_max_m=_num(doc, "d_max_m", where),
            name=name,
        )
    raise InputError(f"map {where}: 'type' must be 'box' or 'cylinder', got {kind!r}")


def map_from_dict(doc: Any) -> MapSpec:
    """Build and validate a ``MapSpec`` from a parsed map document."""
    if not isinstance(doc, dict):
        raise InputError("map file must contain a JSON object")
    if doc.get("format", MAP_FORMAT) != MAP_FORMAT:
        raise InputError(f"map 'format' must be '{MAP_FORMAT}', got {doc.get('format')!r}")
    if int(doc.get("version", MAP_VERSION)) != MAP_VERSION:
        raise InputError(f"map 'version' {doc.get('version')} is not supported (expected 1)")
    b = doc.get("bounds_ned_m")
    if not isinstance(b, dict):
        raise InputError('map: \'bounds_ned_m\' must be an object {"min": [N,E,D], "max": [N,E,D]}')
    lo = _vec(b, "min", 3, "bounds_ned_m")
    hi = _vec(b, "max", 3, "bounds_ned_m")
    obstacles = doc.get("obstacles", [])
    if not isinstance(obstacles, list):
        raise InputError("map: 'obstacles' must be a list")
    start = _vec(doc, "start_ned_m", 3, "start") if doc.get("start_ned_m") is not None else None
    goal = _vec(doc, "goal_ned_m", 3, "goal") if doc.get("goal_ned_m") is not None else None
    spec = MapSpec(
        bounds_min_ned_m=lo,  # type: ignore[arg-type]
        bounds_max_ned_m=hi,  # type: ignore[arg-type]
        resolution_m=_num(doc, "resolution_m", "file"),
        obstacles=tuple(_obstacle(o, i) for i, o in enumerate(obstacles)),
        vehicle_radius_m=_num(doc, "vehicle_radius_m", "file", 0.25),
        margin_m=_num(doc, "margin_m", "file", 0.05),
        start_ned_m=start,  # type: ignore[arg-type]
        goal_ned_m=goal,  # type: ignore[arg-type]
        name=str(doc.get("name", "")),
        notes=str(doc.get("notes", "")),
    )
    return validate(spec)


def map_to_dict(spec: MapSpec) -> dict[str, Any]:
    """The JSON document of a map (inverse of ``map_from_dict``)."""
    obstacles: list[dict[str, Any]] = []
    for ob in spec.obstacles:
        if isinstance(ob, Box):
            obstacles.append(
                {
                    "type": "box",
                    "name": ob.name,
                    "min_ned_m": list(ob.min_ned_m),
                    "max_ned_m": list(ob.max_ned_m),
                }
            )
        else:
            obstacles.append(
                {
                    "type": "cylinder",
                    "name": ob.name,
                    "center_ne_m": list(ob.center_ne_m),
                    "radius_m": ob.radius_m,
                    "d_min_m": ob.d_min_m,
                    "d_max_m": ob.d_max_m,
                }
            )
    doc: dict[str, Any] = {
        "format": MAP_FORMAT,
        "version": MAP_VERSION,
        "name": spec.name,
        "frame": "local_ned",
        "bounds_ned_m": {"min": list(spec.bounds_min_ned_m), "max": list(spec.bounds_max_ned_m)},
        "resolution_m": spec.resolution_m,
        "vehicle_radius_m": spec.vehicle_radius_m,
        "margin_m": spec.margin_m,
        "obstacles": obstacles,
    }
    if spec.start_ned_m is not None:
        doc["start_ned_m"] = list(spec.start_ned_m)
    if spec.goal_ned_m is not None:
        doc["goal_ned_m"] = list(spec.goal_ned_m)
    if spec.notes:
        doc["notes"] = spec.notes
    return doc


def load_map(path: str | Path) -> MapSpec:
    """Read and validate a map file; ``InputError`` (one line) on any problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise InputError(f"cannot read map file {p}: {err.strerror}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"map file {p} is not valid JSON (line {err.lineno}: {err.msg})") from None
    return map_from_dict(doc)


def save_map(path: str | Path, spec: MapSpec) -> None:
    """Write a map file."""
    Path(path).write_text(json.dumps(map_to_dict(spec), indent=2) + "\n", encoding="utf-8")


def indoor_map() -> MapSpec:
    """The built-in ``indoor`` scenario (paper Fig. 3), shipped as ``mission/data/indoor.json``."""
    return load_map(Path(__file__).resolve().parents[1] / "data" / "indoor.json")
