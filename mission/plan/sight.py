"""Line of sight on the inflated grid, and the best waypoints along a given path.

``segment_clear`` decides whether the straight segment a-b may be flown as one segment: its
points, sampled every eighth of a cell, all lie in free cells of the inflated grid and inside
the room (constraint (3) of the paper applied to the straight segment). A sample-based test can
graze a blocked cell's corner between samples; that is deliberate slack (a blocked cell's
centre is within radius + margin of an obstacle, its corner usually is not), and it is safe
because the smooth trajectory is verified against the exact obstacles afterwards
(``mission.plan.verify``) and repaired where it is not clear.

``clear_closed`` is the exact planner's stricter rule: no point of the open segment may touch a
blocked cell's closed box (faces, edges and corners included) or leave the room. A segment the
sampled rule accepts can still cut a blocked cell's corner between two samples; the smooth
trajectory then runs through that cell and the gate (``mission.plan.verify``, which samples
every tenth of a cell) rejects it, and inserting waypoints on the same straight line cannot
repair it. Under the closed rule a segment never enters a blocked cell, so only the smooth
curve's deviation from the segments is left for the repairs.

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


#: Distance (cells) within which a coordinate counts as on a cell face for ``clear_closed``.
FACE_TOL = 1e-9


def free_runs(blocked: NDArray[np.bool_]) -> NDArray[np.int32]:
    """Chebyshev distance (cells) from each cell to the nearest blocked cell or the outside.

    A free cell with value r has only free cells within r - 1 cells along every axis, so a
    point in it is farther than r - 1 (in every axis) from any blocked cell's closed box;
    ``clear_closed`` skips that far along a segment without looking.
    """
    from scipy import ndimage

    pad = np.pad(~np.asarray(blocked, dtype=bool), 1, constant_values=False)
    d = ndimage.distance_transform_cdt(pad, metric="chessboard")
    return np.ascontiguousarray(d[1:-1, 1:-1, 1:-1], dtype=np.int32)


@numba.njit(cache=True)
def _own_cell_free(blocked: NDArray[np.bool_], p: FloatArray) -> bool:
    nx, ny, nz = blocked.shape
    if p[0] < 0.0 or p[1] < 0.0 or p[2] < 0.0 or p[0] > nx or p[1] > ny or p[2] > nz:
        return False
    i = min(max(int(np.ceil(p[0] - 1e-9)) - 1, 0), nx - 1)
    j = min(max(int(np.ceil(p[1] - 1e-9)) - 1, 0), ny - 1)
    q = min(max(int(np.ceil(p[2] - 1e-9)) - 1, 0), nz - 1)
    return not blocked[i, j, q]


@numba.njit(cache=True, inline="always")
def _axis_range(x: float, n: int) -> tuple[int, int]:
    """Cells along one axis whose closed span holds x (two on a face); (1, 0) if outside."""
    r = np.rint(x)
    if abs(x - r) <= FACE_TOL:
        lo, hi = int(r) - 1, int(r)
    else:
        lo = hi = int(np.floor(x))
    if lo < 0 or hi >= n:
        return 1, 0
    return lo, hi


@numba.njit(cache=True)
def _touches_blocked(
    blocked: NDArray[np.bool_], runs: NDArray[np.int32], x: float, y: float, z: float
) -> int:
    """-1 if the point touches a blocked cell or the outside; else the free run of its cell
    (0 when it lies on a face, where no run is used)."""
    nx, ny, nz = blocked.shape
    i0, i1 = _axis_range(x, nx)
    j0, j1 = _axis_range(y, ny)
    k0, k1 = _axis_range(z, nz)
    if i0 > i1 or j0 > j1 or k0 > k1:
        return -1
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            for k in range(k0, k1 + 1):
                if blocked[i, j, k]:
                    return -1
    if i0 == i1 and j0 == j1 and k0 == k1:
        return int(runs[i0, j0, k0])
    return 0


@numba.njit(cache=True)
def clear_closed(
    blocked: NDArray[np.bool_], runs: NDArray[np.int32], a: FloatArray, b: FloatArray
) -> bool:
    """Whether no point of the open segment a-b (cell coordinates) touches a blocked cell.

    Touching means lying in the cell's closed box, within ``FACE_TOL``; the outside of the room
    counts as blocked. The end points need only lie in free cells (``MapSpec.cell_of``'s rule),
    so a start on a face next to a blocked cell can still leave it. Exact, not sampled: the
    segment is cut where a coordinate crosses a whole number (in between, the cells touched
    do not change; they are checked at each piece's midpoint and at each crossing), and
    stretches that ``runs`` (``free_runs``) proves free are skipped.
    """
    if not _own_cell_free(blocked, a) or not _own_cell_free(blocked, b):
        return False
    d = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    dinf = max(abs(d[0]), abs(d[1]), abs(d[2]))
    if dinf <= 0.0:
        return True
    t = 0.0
    while t < 1.0:
        tn = 1.0
        for ax in range(3):
            x = a[ax] + t * d[ax]
            if d[ax] > 0.0:
                tn = min(tn, (np.floor(x + FACE_TOL) + 1.0 - a[ax]) / d[ax])
            elif d[ax] < 0.0:
                tn = min(tn, (np.ceil(x - FACE_TOL) - 1.0 - a[ax]) / d[ax])
        tn = max(tn, t + 1e-12)
        tm = 0.5 * (t + min(tn, 1.0))
        run = _touches_blocked(blocked, runs, a[0] + tm * d[0], a[1] + tm * d[1], a[2] + tm * d[2])
        if run < 0:
            return False
        if (
            tn < 1.0
            and _touches_blocked(
                blocked, runs, a[0] + tn * d[0], a[1] + tn * d[1], a[2] + tn * d[2]
            )
            < 0
        ):
            return False
        if run >= 2:
            # Points within r - 1 of the midpoint (every axis) touch only free cells.
            tn = max(tn, tm + (run - 1 - 1e-6) / dinf)
        t = tn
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
def _sight(
    blocked: NDArray[np.bool_], runs: NDArray[np.int32], a: FloatArray, b: FloatArray, closed: bool
) -> bool:
    if closed:
        return clear_closed(blocked, runs, a, b)
    return clear_in_cells(blocked, a, b)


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
    runs: NDArray[np.int32],
    closed: bool,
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
            if c < best[j] and (i == j - 1 or _sight(blocked, runs, cells[i], cells[j], closed)):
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
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    points_ned_m: FloatArray,
    costs: SegmentCosts,
    closed: bool = False,
) -> NDArray[np.int64]:
    """Indices of the least-F subsequence of a path whose segments are in sight (module doc).

    The first and last points are always kept; consecutive input points must be in sight of
    each other (true for the cell centres of a grid path of allowed moves, and for start/goal in
    their cells). ``closed`` uses ``clear_closed`` instead of the sampled rule.
    """
    pts = np.ascontiguousarray(points_ned_m, dtype=np.float64)
    if len(pts) <= 2:
        return np.arange(len(pts), dtype=np.int64)
    cells = np.ascontiguousarray(to_cells(spec, pts))
    runs = free_runs(blocked) if closed else np.zeros((1, 1, 1), dtype=np.int32)
    return np.asarray(
        _best_subsequence(blocked, cells, pts, *costs.params, runs, closed), dtype=np.int64
    )
