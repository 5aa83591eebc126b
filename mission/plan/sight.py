"""Line of sight on the inflated grid, and the best waypoints along a given path.

``segment_clear`` decides whether the straight segment a-b may be flown as one segment: every
cell the segment touches is free (a supercover walk, Amanatides & Woo 1987, that also checks the
side cells where the segment passes exactly through a cell edge or corner, so diagonal segments
never cut a blocked corner; for a unit move this is the grid's own no-corner-cutting rule).
Points outside the grid count as blocked. Constraint (3) of the paper applied to the straight
segment; the smooth trajectory is verified separately (``mission.plan.verify``).

``best_waypoints`` chooses, among the points of a path (e.g. the cell centres of the DQN's grid
path), the subsequence whose consecutive points are in sight of each other and whose predicted
F (``mission.plan.flown``) is least: a shortest path in the DAG of the path's points, exact for
the points it is given. It replaces greedy "farthest visible" pruning, which is not optimal for
a cost with a per-segment overhead.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from mission.maps.model import MapSpec
from mission.plan.flown import SegmentCosts, segment_cost_kernel

FloatArray = NDArray[np.float64]
_TIE = 1e-9


@numba.njit(cache=True)
def _is_free(blocked: NDArray[np.bool_], i: int, j: int, k: int) -> bool:
    nx, ny, nz = blocked.shape
    if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
        return False
    return not blocked[i, j, k]


@numba.njit(cache=True)
def clear_in_cells(blocked: NDArray[np.bool_], a: FloatArray, b: FloatArray) -> bool:
    """Supercover walk from a to b, both in cell coordinates (cell i spans [i, i + 1))."""
    cur = np.empty(3, dtype=np.int64)
    step = np.zeros(3, dtype=np.int64)
    t_next = np.full(3, np.inf)
    t_delta = np.full(3, np.inf)
    for ax in range(3):
        cur[ax] = int(np.floor(a[ax]))
        d = b[ax] - a[ax]
        if d > 0:
            step[ax] = 1
            t_delta[ax] = 1.0 / d
            t_next[ax] = (cur[ax] + 1 - a[ax]) / d
        elif d < 0:
            step[ax] = -1
            t_delta[ax] = -1.0 / d
            t_next[ax] = (a[ax] - cur[ax]) / -d
    if not _is_free(blocked, cur[0], cur[1], cur[2]):
        return False
    while True:
        t = min(t_next[0], min(t_next[1], t_next[2]))
        if t > 1.0 - _TIE:
            return True
        tied = np.zeros(3, dtype=np.bool_)
        n_tied = 0
        for ax in range(3):
            if t_next[ax] <= t + _TIE:
                tied[ax] = True
                n_tied += 1
        if n_tied > 1:
            # The segment passes through an edge or a corner: every cell around it counts.
            for mask in range(1, 7):
                ok_subset = True
                di = np.zeros(3, dtype=np.int64)
                for ax in range(3):
                    if mask >> ax & 1:
                        if not tied[ax]:
                            ok_subset = False
                        di[ax] = step[ax]
                if ok_subset and not _is_free(
                    blocked, cur[0] + di[0], cur[1] + di[1], cur[2] + di[2]
                ):
                    return False
        for ax in range(3):
            if tied[ax]:
                cur[ax] += step[ax]
                t_next[ax] += t_delta[ax]
        if not _is_free(blocked, cur[0], cur[1], cur[2]):
            return False


def to_cells(spec: MapSpec, points_ned_m: FloatArray) -> FloatArray:
    """Points (..., 3) in metres -> continuous cell coordinates."""
    lo = np.asarray(spec.bounds_min_ned_m, dtype=np.float64)
    return np.asarray((np.asarray(points_ned_m, dtype=np.float64) - lo) / spec.resolution_m)


def segment_clear(
    spec: MapSpec, blocked: NDArray[np.bool_], a_ned_m: FloatArray, b_ned_m: FloatArray
) -> bool:
    """Whether the straight segment a-b (metres) touches only free cells (module doc)."""
    ca, cb = to_cells(spec, np.asarray(a_ned_m)), to_cells(spec, np.asarray(b_ned_m))
    return bool(clear_in_cells(blocked, ca, cb))


@numba.njit(cache=True)
def _best_subsequence(
    blocked: NDArray[np.bool_],
    cells: FloatArray,
    metres: FloatArray,
    lengths: FloatArray,
    slopes: FloatArray,
    ratio: FloatArray,
    mg: float,
    v: float,
    acc: float,
    t_min: float,
    h: float,
) -> NDArray[np.int64]:
    n = cells.shape[0]
    best = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    best[0] = 0.0
    for j in range(1, n):
        # Visibility from j back along the path is not monotone, so every i < j is tried; the
        # direct predecessor is always in sight (the path's own moves are allowed moves).
        for i in range(j - 1, -1, -1):
            if best[i] == np.inf:
                continue
            c = best[i] + segment_cost_kernel(
                metres[i], metres[j], lengths, slopes, ratio, mg, v, acc, t_min, h
            )
            if c < best[j] and (i == j - 1 or clear_in_cells(blocked, cells[i], cells[j])):
                best[j] = c
                parent[j] = i
    out = []
    k = n - 1
    while k >= 0:
        out.append(k)
        k = parent[k]
    res = np.empty(len(out), dtype=np.int64)
    for q in range(len(out)):
        res[q] = out[len(out) - 1 - q]
    return res


def best_waypoints(
    spec: MapSpec, blocked: NDArray[np.bool_], points_ned_m: FloatArray, costs: SegmentCosts
) -> NDArray[np.int64]:
    """Indices of the least-F subsequence of a path whose segments are in sight (module doc).

    The first and last points are always kept; consecutive input points must be in sight of
    each other (true for the cell centres of a grid path of allowed moves, and for start/goal in
    their cells).
    """
    pts = np.ascontiguousarray(points_ned_m, dtype=np.float64)
    if len(pts) <= 2:
        return np.arange(len(pts), dtype=np.int64)
    cells = np.ascontiguousarray(to_cells(spec, pts))
    return np.asarray(_best_subsequence(blocked, cells, pts, *costs.params), dtype=np.int64)
