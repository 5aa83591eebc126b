"""Waypoint files: JSON ``{"waypoints": [[n, e, d], ...], "times": [...]}`` or CSV ``n,e,d[,t]``.

The input of ``uavmission plan --waypoints FILE``: local NED positions in metres and, optionally,
the time of each waypoint in seconds (strictly increasing). A CSV may start with a header line.
Every error is an :class:`~mission.errors.InputError` that names the file.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from mission.errors import InputError
from mission.types import Waypoints

__all__ = ["load_waypoints_file"]


def _as_waypoints(points: Any, times: Any, where: str) -> Waypoints:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: waypoints must be a list of [n, e, d] numbers") from None
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise InputError(
            f"{where}: waypoints must be a non-empty list of [n, e, d] rows, got shape {p.shape}"
        )
    if not np.all(np.isfinite(p)):
        raise InputError(f"{where}: waypoints contain NaN or inf")
    t = None
    if times is not None:
        try:
            t = np.asarray(times, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where}: times must be a list of numbers (seconds)") from None
        if t.shape != (p.shape[0],):
            raise InputError(f"{where}: {t.size} times for {p.shape[0]} waypoints")
        if not np.all(np.isfinite(t)):
            raise InputError(f"{where}: times contain NaN or inf")
        if np.any(np.diff(t) <= 0.0):
            raise InputError(f"{where}: times must be strictly increasing")
    return Waypoints(p, t)


def load_waypoints_file(path: str | Path) -> Waypoints:
    """Read waypoints from JSON (``waypoints`` and optional ``times``) or CSV (n,e,d[,t])."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"waypoint file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read waypoint file {p}: {err}") from None
    stripped = text.lstrip()
    if p.suffix.lower() == ".json" or stripped.startswith(("{", "[")):
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as err:
            raise InputError(f"{p} is not valid JSON: {err.msg} at line {err.lineno}") from None
        if not isinstance(obj, dict) or "waypoints" not in obj:
            raise InputError(f'{p}: expected an object with a "waypoints" key ([[n, e, d], ...])')
        return _as_waypoints(obj["waypoints"], obj.get("times", obj.get("times_s")), str(p))
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{p}: empty file; give JSON or CSV rows n,e,d[,t]")
    try:
        [float(c) for c in rows[0]]
    except ValueError:
        rows = rows[1:]  # header
    if len({len(r) for r in rows}) > 1:
        raise InputError(f"{p}: CSV rows must all have 3 (n,e,d) or 4 (n,e,d,t) columns")
    try:
        table = np.array([[float(c) for c in r] for r in rows], dtype=np.float64)
    except ValueError:
        raise InputError(f"{p} is neither JSON nor numeric CSV (rows n,e,d[,t])") from None
    if table.ndim != 2 or table.shape[0] < 1 or table.shape[1] not in (3, 4):
        raise InputError(f"{p}: CSV rows must all have 3 (n,e,d) or 4 (n,e,d,t) columns")
    return _as_waypoints(table[:, :3], table[:, 3] if table.shape[1] == 4 else None, str(p))
