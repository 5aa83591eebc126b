"""Exact clearance of a flown path to a map's primitive geometry (boxes, vertical cylinders, walls).

The planner only ever sees the occupancy grid; a campaign judges the *flown* path against the
primitives themselves. For each obstacle the signed distance (negative inside) of a convex set is
a convex, 1-Lipschitz function of the point, so along one straight segment of the flown polyline
it is convex in the segment parameter and its minimum is found by golden-section search. Only
segments whose Lipschitz lower bound ``(d_a + d_b - |b - a|) / 2`` can beat the best sample are
refined, so the result is the minimum over the whole polyline (to ``1e-9`` m), not over samples.
Walls: inside the room the distance to the nearest wall is the minimum of six affine functions,
concave along a segment, so its minimum over a segment is at an endpoint (the samples are exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mission.maps.model import Box, Cylinder, MapSpec

FloatArray = NDArray[np.float64]

_GOLD = (math.sqrt(5.0) - 1.0) / 2.0


def box_signed_distance(points: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Signed Euclidean distance (m) of points (..., 3) to an axis-aligned box (negative inside)."""
    p = np.asarray(points, dtype=np.float64)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    q = np.abs(p - centre) - half  # per-axis excess over the half extent
    outside = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1))
    inside = np.minimum(np.max(q, axis=-1), 0.0)
    return np.asarray(outside + inside, dtype=np.float64)


def cylinder_signed_distance(
    points: FloatArray, centre_ne: FloatArray, radius: float, d_min: float, d_max: float
) -> FloatArray:
    """Signed distance (m) of points (..., 3) to a solid vertical cylinder (negative inside)."""
    p = np.asarray(points, dtype=np.float64)
    radial = np.sqrt((p[..., 0] - centre_ne[0]) ** 2 + (p[..., 1] - centre_ne[1]) ** 2) - radius
    half = 0.5 * (d_max - d_min)
    axial = np.abs(p[..., 2] - 0.5 * (d_min + d_max)) - half
    outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
    inside = np.minimum(np.maximum(radial, axial), 0.0)
    return np.asarray(outside + inside, dtype=np.float64)


def wall_distance(points: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Distance (m) from points inside the room to its nearest wall (negative outside)."""
    p = np.asarray(points, dtype=np.float64)
    return np.asarray(np.min(np.minimum(p - lo, hi - p), axis=-1), dtype=np.float64)


def _obstacle_fn(ob: Box | Cylinder):  # type: ignore[no-untyped-def]
    if isinstance(ob, Box):
        lo, hi = np.asarray(ob.min_ned_m, float), np.asarray(ob.max_ned_m, float)
        return lambda pts: box_signed_distance(pts, lo, hi)
    c = np.asarray(ob.center_ne_m, float)
    return lambda pts: cylinder_signed_distance(pts, c, ob.radius_m, ob.d_min_m, ob.d_max_m)


def polyline_min_distance(fn, path: FloatArray, tol_m: float = 1e-9) -> tuple[float, int]:  # type: ignore[no-untyped-def]
    """Minimum of a convex 1-Lipschitz ``fn`` over a polyline (K, 3) -> (value, nearest vertex)."""
    d = fn(path)
    k = int(np.argmin(d))
    best = float(d[k])
    if len(path) < 2:
        return best, k
    a, b = path[:-1], path[1:]
    seg_len = np.linalg.norm(b - a, axis=1)
    # f >= d_a - t L and f >= d_b - (1 - t) L on the segment: both lines meet at this value.
    bound = 0.5 * (d[:-1] + d[1:] - seg_len)
    cand = np.flatnonzero(bound < best - tol_m)
    if cand.size == 0:
        return best, k
    a, b = a[cand], b[cand]
    lo = np.zeros(cand.size)
    hi = np.ones(cand.size)
    # Golden-section on each candidate segment at once; the bracket shrinks by 0.618 per round.
    rounds = int(np.ceil(np.log(max(float(seg_len[cand].max()), tol_m) / tol_m) / -np.log(_GOLD)))
    x1 = hi - _GOLD * (hi - lo)
    x2 = lo + _GOLD * (hi - lo)
    f1 = fn(a + x1[:, None] * (b - a))
    f2 = fn(a + x2[:, None] * (b - a))
    for _ in range(rounds):
        left = f1 < f2  # minimum lies in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        nx1 = hi - _GOLD * (hi - lo)
        nx2 = lo + _GOLD * (hi - lo)
        x1n = np.where(left, nx1, x2)
        x2n = np.where(left, x1, nx2)
        f_new = fn(a + np.where(left, nx1, nx2)[:, None] * (b - a))
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
        x1, x2 = x1n, x2n
    t = 0.5 * (lo + hi)
    ft = fn(a + t[:, None] * (b - a))
    j = int(np.argmin(ft))
    if float(ft[j]) < best:
        best = float(ft[j])
        k = int(cand[j]) + (1 if t[j] > 0.5 else 0)
    return best, k


@dataclass(frozen=True, slots=True)
class Clearance:
    """Closest approach of a flown path to the map's geometry (vehicle centre, metres).

    ``obstacle_m`` is the signed distance to the nearest obstacle surface (inf without
    obstacles; negative = the centre went inside one), ``wall_m`` to the nearest wall (negative =
    outside the room), ``body_m`` = min of both minus the vehicle radius (negative = the body
    touched something), ``nearest`` names what was closest, ``at_index`` the path vertex there.
    """

    obstacle_m: float
    wall_m: float
    body_m: float
    nearest: str
    at_index: int


def path_clearance(spec: MapSpec, path_ned_m: FloatArray) -> Clearance:
    """Exact minimum clearance of the polyline ``path_ned_m`` (K, 3) to obstacles and walls."""
    path = np.asarray(path_ned_m, dtype=np.float64).reshape(-1, 3)
    lo = np.asarray(spec.bounds_min_ned_m, float)
    hi = np.asarray(spec.bounds_max_ned_m, float)
    wd = wall_distance(path, lo, hi)
    kw = int(np.argmin(wd))
    wall = float(wd[kw])
    obst, name, ko = math.inf, "", 0
    for i, ob in enumerate(spec.obstacles):
        val, k = polyline_min_distance(_obstacle_fn(ob), path)
        if val < obst:
            obst, name, ko = val, ob.name or f"obstacle #{i}", k
    if wall <= obst:
        return Clearance(obst, wall, wall - spec.vehicle_radius_m, "wall", kw)
    return Clearance(obst, wall, obst - spec.vehicle_radius_m, name, ko)
