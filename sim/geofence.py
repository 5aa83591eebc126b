"""Geofence of the simulated vehicle: the fence items of mission_type 1, checked in local NED.

PX4 semantics (``src/modules/navigator/geofence.cpp``): polygons (MAV_CMD_NAV_FENCE_POLYGON_
VERTEX_INCLUSION 5001 / _EXCLUSION 5002, param1 = vertex count, consecutive items) and circles
(MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION 5003 / _EXCLUSION 5004, param1 = radius in metres). The
vehicle breaches when it is inside any exclusion zone, or outside every inclusion zone when
there is at least one. GF_MAX_HOR_DIST / GF_MAX_VER_DIST (0 = off) add a cylinder about home.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from links.geo import GeoOrigin, geodetic_to_ned
from links.vocab import MavCmd

FloatArray = NDArray[np.float64]

POLYGON_INCLUSION = MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION
POLYGON_EXCLUSION = MavCmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_INCLUSION = MavCmd.NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_EXCLUSION = MavCmd.NAV_FENCE_CIRCLE_EXCLUSION


@dataclass(frozen=True, slots=True)
class Zone:
    """One fence zone in local NED (north, east): a polygon (vertices) or a circle."""

    inclusion: bool
    vertices_ne_m: FloatArray | None = None
    center_ne_m: FloatArray | None = None
    radius_m: float = 0.0

    def contains(self, ne: FloatArray) -> bool:
        """Whether the horizontal point ``ne`` is inside the zone (ray casting for polygons)."""
        if self.vertices_ne_m is None:
            assert self.center_ne_m is not None
            return float(np.hypot(*(ne - self.center_ne_m))) <= self.radius_m
        v = self.vertices_ne_m
        x, y = float(ne[0]), float(ne[1])
        inside = False
        j = len(v) - 1
        for i in range(len(v)):
            xi, yi = v[i]
            xj, yj = v[j]
            if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
                inside = not inside
            j = i
        return inside


def zones_from_items(items: Sequence[object], origin: GeoOrigin) -> tuple[list[Zone], int]:
    """Fence zones from mission_type 1 items (``WireMissionItem``-like: command, param1, x, y).

    Returns the zones and the number of items that could not be used (a polygon with fewer
    than 3 vertices or cut short, an unknown command, a non-positive radius).
    """
    zones: list[Zone] = []
    bad = 0
    i = 0
    n = len(items)

    def ne_of(item: object) -> FloatArray:
        lat, lon = item.x * 1e-7, item.y * 1e-7  # type: ignore[attr-defined]
        p = geodetic_to_ned(origin, (lat, lon, origin.alt_amsl_m))
        return np.asarray(p[:2], dtype=np.float64)

    while i < n:
        it = items[i]
        cmd = int(it.command)  # type: ignore[attr-defined]
        if cmd in (POLYGON_INCLUSION, POLYGON_EXCLUSION):
            count = int(it.param1) if np.isfinite(it.param1) else 0  # type: ignore[attr-defined]
            run = items[i : i + count] if count >= 3 else []
            if len(run) == count >= 3 and all(int(r.command) == cmd for r in run):  # type: ignore[attr-defined]
                zones.append(Zone(cmd == POLYGON_INCLUSION, np.array([ne_of(r) for r in run])))
                i += count
                continue
            bad += 1
            i += 1
        elif cmd in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            r = float(it.param1)  # type: ignore[attr-defined]
            if np.isfinite(r) and r > 0:
                zones.append(Zone(cmd == CIRCLE_INCLUSION, center_ne_m=ne_of(it), radius_m=r))
            else:
                bad += 1
            i += 1
        else:
            bad += 1
            i += 1
    return zones, bad


def breached(
    zones: Sequence[Zone],
    position_ned_m: FloatArray,
    home_ned_m: FloatArray,
    max_horizontal_m: float = 0.0,
    max_vertical_m: float = 0.0,
) -> str | None:
    """Why the vehicle is outside its fence, or None when it is inside."""
    ne = np.asarray(position_ned_m[:2], dtype=np.float64)
    if max_horizontal_m > 0 and float(np.hypot(*(ne - home_ned_m[:2]))) > max_horizontal_m:
        return "max horizontal distance"
    if max_vertical_m > 0 and float(home_ned_m[2] - position_ned_m[2]) > max_vertical_m:
        return "max altitude"
    inclusions = [z for z in zones if z.inclusion]
    if any(z.contains(ne) for z in zones if not z.inclusion):
        return "exclusion zone"
    if inclusions and not any(z.contains(ne) for z in inclusions):
        return "outside the inclusion zone"
    return None
