"""Grid path -> sparse waypoints by line-of-sight pruning against the inflated map.

From each kept waypoint the pruning jumps to the farthest later path point that is still in
straight-line sight: every point of the segment, sampled at an eighth of a cell, lies in a free
(non-inflated) cell of the grid, which is constraint (3) applied to the straight segment. The
smooth trajectory through the result is verified separately (``mission.plan.verify``), and a
segment that smoothing pushes into an obstacle is repaired by putting back the grid points it
skipped (``kept`` records which they are).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mission.maps.model import MapSpec

FloatArray = NDArray[np.float64]


def cells_of_points(spec: MapSpec, points_ned_m: FloatArray) -> NDArray[np.int64]:
    """Cell index (K, 3) of each point; points outside the grid are clipped to its border."""
    rel = (np.asarray(points_ned_m) - np.asarray(spec.bounds_min_ned_m)) / spec.resolution_m
    idx = np.floor(rel).astype(np.int64)
    return np.clip(idx, 0, np.asarray(spec.shape) - 1)


def segment_is_clear(
    spec: MapSpec, blocked: NDArray[np.bool_], a_ned_m: FloatArray, b_ned_m: FloatArray
) -> bool:
    """Whether the straight segment a-b stays in free cells and inside the room."""
    length = float(np.linalg.norm(np.asarray(b_ned_m) - np.asarray(a_ned_m)))
    n = max(2, int(np.ceil(length / (spec.resolution_m / 8.0))) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = (1.0 - s) * np.asarray(a_ned_m) + s * np.asarray(b_ned_m)
    if not spec.inside_bounds(pts).all():
        return False
    c = cells_of_points(spec, pts)
    return not bool(blocked[c[:, 0], c[:, 1], c[:, 2]].any())


def prune_line_of_sight(
    spec: MapSpec, blocked: NDArray[np.bool_], points_ned_m: FloatArray
) -> NDArray[np.int64]:
    """Indices of the path points kept by line-of-sight pruning (first and last always kept)."""
    pts = np.asarray(points_ned_m, dtype=np.float64)
    n = len(pts)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    kept = [0]
    i = 0
    while i < n - 1:
        j = n - 1
        while j > i + 1 and not segment_is_clear(spec, blocked, pts[i], pts[j]):
            j -= 1
        kept.append(j)
        i = j
    return np.asarray(kept, dtype=np.int64)
