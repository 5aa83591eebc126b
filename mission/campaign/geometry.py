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

#: Samples per bracket per refinement round of :func:`polyline_min_distance`.
_SAMPLES = 33


def box_signed_distance(points: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Signed Euclidean distance (m) of points (..., 3) to an axis-aligned box (negative inside)."""
    p = np.asarray(points, dtype=np.float64)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    q = np.abs(p - centre) - half  # per-axis excess over the half extent
    # Axis by axis, not reductions over a last axis of 3 (numpy's slow case on long paths);
    # the same operations in the same order as sum / max over that axis.
    qn, qe, qd = q[..., 0], q[..., 1], q[..., 2]
    mn, me, md = np.maximum(qn, 0.0), np.maximum(qe, 0.0), np.maximum(qd, 0.0)
    outside = np.sqrt(mn * mn + me * me + md * md)
    inside = np.minimum(np.maximum(np.maximum(qn, qe), qd), 0.0)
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
    m = np.minimum(p - lo, hi - p)
    return np.asarray(np.minimum(np.minimum(m[..., 0], m[..., 1]), m[..., 2]), dtype=np.float64)


def _obstacle_fn(ob: Box | Cylinder):  # type: ignore[no-untyped-def]
    if isinstance(ob, Box):
        lo, hi = np.asarray(ob.min_ned_m, float), np.asarray(ob.max_ned_m, float)
        return lambda pts: box_signed_distance(pts, lo, hi)
    c = np.asarray(ob.center_ne_m, float)
    return lambda pts: cylinder_signed_distance(pts, c, ob.radius_m, ob.d_min_m, ob.d_max_m)


def polyline_min_distance(  # type: ignore[no-untyped-def]
    fn,
    path: FloatArray,
    tol_m: float = 1e-9,
    cutoff: float = math.inf,
    values: FloatArray | None = None,
) -> tuple[float, int]:
    """Minimum of a convex 1-Lipschitz ``fn`` over a polyline (K, 3) -> (value, nearest vertex).

    Only a minimum below ``cutoff`` is searched for exactly: segments that cannot go below
    ``min(cutoff, best vertex)`` are skipped, so a value >= ``cutoff`` comes back as the best
    vertex (an upper bound). ``path_clearance`` passes the nearest obstacle found so far, and
    ``values`` = ``fn(path)`` when it has them already.
    """
    d = fn(path) if values is None else values
    k = int(np.argmin(d))
    best = float(d[k])
    if len(path) < 2:
        return best, k
    a, b = path[:-1], path[1:]
    seg_len = np.linalg.norm(b - a, axis=1)
    # f >= d_a - t L and f >= d_b - (1 - t) L on the segment: both lines meet at this value.
    bound = 0.5 * (d[:-1] + d[1:] - seg_len)
    cand = np.flatnonzero(bound < min(best, cutoff) - tol_m)
    if cand.size == 0:
        return best, k
    a, b = a[cand], b[cand]
    ab = b - a
    length = seg_len[cand]
    lo = np.zeros(cand.size)
    hi = np.ones(cand.size)
    # Bracket refinement on every candidate segment at once: f is convex along a segment, so
    # its minimiser lies within one sample of the best of _SAMPLES equally spaced samples; each
    # round shrinks the bracket by (_SAMPLES - 1) / 2 (16x: ~6 rounds from 4 mm to 1e-9 m,
    # where golden-section search took ~31 rounds of small-array numpy calls, 70 % of a
    # campaign's clearance time).
    u = np.linspace(0.0, 1.0, _SAMPLES)
    rows = np.arange(cand.size)
    best_t = np.zeros(cand.size)
    best_f = np.full(cand.size, np.inf)
    while float(np.max((hi - lo) * length)) > tol_m:
        t = lo[:, None] + (hi - lo)[:, None] * u[None, :]
        f = fn(a[:, None, :] + t[..., None] * ab[:, None, :])
        i = np.argmin(f, axis=1)
        step = (hi - lo) / (_SAMPLES - 1)
        tb = t[rows, i]
        better = f[rows, i] < best_f
        best_f = np.where(better, f[rows, i], best_f)
        best_t = np.where(better, tb, best_t)
        lo, hi = np.maximum(lo, tb - step), np.minimum(hi, tb + step)
    t = 0.5 * (lo + hi)
    ft = np.minimum(fn(a + t[:, None] * ab), best_f)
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
    obst, name, ko, first = math.inf, "", 0, len(spec.obstacles)
    fns = [_obstacle_fn(ob) for ob in spec.obstacles]
    # Nearest vertex first: its exact minimum is then the cutoff the others are searched below
    # (most need no search at all). On an exact tie the map's first obstacle is named, as when
    # they were searched in map order.
    at_vertices = [fn(path) for fn in fns]
    order = sorted(range(len(fns)), key=lambda i: float(np.min(at_vertices[i])))
    for i in order:
        ob = spec.obstacles[i]
        # Only the nearest obstacle is reported: one that cannot beat it needs no exact search.
        val, k = polyline_min_distance(fns[i], path, cutoff=obst, values=at_vertices[i])
        if val < obst or (val == obst and i < first):
            obst, name, ko, first = val, ob.name or f"obstacle #{i}", k, i
    if wall <= obst:
        return Clearance(obst, wall, wall - spec.vehicle_radius_m, "wall", kw)
    return Clearance(obst, wall, obst - spec.vehicle_radius_m, name, ko)
