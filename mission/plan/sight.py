"""Line of sight on the inflated grid, and the best waypoints along a given path.

``segment_clear`` decides whether the straight segment a-b may be flown as one segment: its
points, sampled every eighth of a cell, all lie in free cells of the inflated grid and inside
the room (constraint (3) of the paper applied to the straight segment). A sample-based test can
graze a blocked cell's corner between samples; that is deliberate slack (a blocked cell's
centre is within radius + margin of an obstacle, its corner usually is not), and it is safe
because the smooth trajectory is verified against the exact obstacles afterwards
(``mission.plan.verify``) and repaired where it is not clear.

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
#: Samples per cell length of the sight test (the previous pruning's 1/8 cell).
SAMPLES_PER_CELL = 8


@numba.njit(cache=True)
def clear_in_cells(blocked: NDArray[np.bool_], a: FloatArray, b: FloatArray) -> bool:
    """Whether the samples of a-b (cell coordinates; cell i spans [i, i + 1)) are all free.

    Samples every ``1 / SAMPLES_PER_CELL`` of a cell including both ends; each lies in a cell
    (a point on a face in the lower one, as ``MapSpec.cell_of``), which must be free.
    """
    nx, ny, nz = blocked.shape
    d0, d1, d2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    n = max(2, int(np.ceil(length * SAMPLES_PER_CELL)) + 1)
    for k in range(n):
        t = k / (n - 1)
        x, y, z = a[0] + t * d0, a[1] + t * d1, a[2] + t * d2
        if x < 0.0 or y < 0.0 or z < 0.0 or x > nx or y > ny or z > nz:
            return False
        # A point on a cell face belongs to the lower cell (``MapSpec.cell_of``), within 1e-9.
        i = min(max(int(np.ceil(x - 1e-9)) - 1, 0), nx - 1)
        j = min(max(int(np.ceil(y - 1e-9)) - 1, 0), ny - 1)
        q = min(max(int(np.ceil(z - 1e-9)) - 1, 0), nz - 1)
        if blocked[i, j, q]:
            return False
    return True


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
