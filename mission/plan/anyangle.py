"""Exact planner for the flown cost: A* over straight segments between corner cells.

Problem 1 with the flown cost of ``mission.plan.flown``: choose waypoints w_0 = start, ...,
w_k = goal minimising ``F_pred = sum_i f(w_i, w_i+1)`` where every segment is in sight on the
inflated grid (``mission.plan.sight``: it touches free cells only, constraint (3)). Because f is
additive over segments, this is a shortest path on the visibility graph of the candidate
waypoints; the waypoints found are the ones flown (no pruning afterwards).

Candidate waypoints: start, goal and the centres of *corner cells*, free cells at a convex edge
or corner of the blocked region (a diagonal neighbour in some axis plane is blocked while both
cells beside it are free, or only the 3-D diagonal cell of a 2x2x2 block is). Why corners: f
grows with segment length, and an interior waypoint that is not against an obstacle can move
along the bisector of its bend, shortening both of its segments; so an optimal waypoint sits
where that move is blocked, against a convex edge or corner. On the grid this is a restriction
(the claim is "optimal over waypoints at corner cells"), and ``candidates="all"`` searches every
free cell centre instead (exact over all cell centres, slow on large maps); the bench reports
how often the two differ.

Search: A* with ``h(v) = f(v, goal)``, consistent because f obeys the triangle inequality (each
extra waypoint adds a segment's time overhead; tested on the table); an edge's sight check runs
only when the edge would improve its end node. Compiled with numba: a 64 x 64 x 16 map with a
few thousand corner cells plans in well under a second. Checked against scipy's Dijkstra on an
explicitly built graph in the tests.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
from numpy.typing import NDArray

from mission.errors import PlanningError
from mission.maps.model import MapSpec
from mission.plan.flown import SegmentCosts, segment_cost_kernel
from mission.plan.sight import clear_in_cells, to_cells

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class AnyAnglePath:
    """The exact plan.

    Attributes
    ----------
    points_ned_m : (k, 3) waypoints from start to goal (metres).
    cost : predicted flown F (N s), ``SegmentCosts.path(points_ned_m)``.
    n_candidates : candidate waypoints searched (corner cells + start + goal).
    expanded : nodes A* expanded.
    seed_points_ned_m : the seed plan that bounded the search (the shortest grid path's best
        in-sight waypoints); the pipeline falls back to it when the optimum needs repairs.
    """

    points_ned_m: FloatArray
    cost: float
    n_candidates: int
    expanded: int
    seed_points_ned_m: FloatArray | None = None


def corner_cells(blocked: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Free cells at a convex edge or corner of the blocked region (outside counts as blocked)."""
    nx, ny, nz = blocked.shape
    pad = np.pad(blocked, 1, constant_values=True)

    def sh(d: tuple[int, ...]) -> NDArray[np.bool_]:
        return pad[1 + d[0] : 1 + d[0] + nx, 1 + d[1] : 1 + d[1] + ny, 1 + d[2] : 1 + d[2] + nz]

    free = ~blocked
    out = np.zeros_like(blocked)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for si, sj in itertools.product((-1, 1), repeat=2):
            di, dj, dd = [0, 0, 0], [0, 0, 0], [0, 0, 0]
            di[i], dj[j] = si, sj
            dd[i], dd[j] = si, sj
            out |= free & sh(tuple(dd)) & ~sh(tuple(di)) & ~sh(tuple(dj))
    for s in itertools.product((-1, 1), repeat=3):
        ok = free & sh(s)
        for sub in itertools.product(*[(0, x) for x in s]):
            if sub not in ((0, 0, 0), s):
                ok &= ~sh(sub)
        out |= ok
    return np.asarray(out)


@numba.njit(cache=True)
def _search(
    blocked: NDArray[np.bool_],
    cells: FloatArray,
    metres: FloatArray,
    start: int,
    goal: int,
    block_of: NDArray[np.int64],
    block_lo: FloatArray,
    block_hi: FloatArray,
    lengths: FloatArray,
    slopes: FloatArray,
    ratio: FloatArray,
    mg: float,
    v: float,
    acc: float,
    t_min: float,
    h_s: float,
    lb_per_m: float,
    drag: float,
    upper: float,
) -> tuple[NDArray[np.int64], float, int]:
    n = cells.shape[0]
    nb = block_lo.shape[0]
    g = np.full(n, np.inf)
    g[goal] = upper  # a known path's cost: only strictly cheaper ones are searched
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    h = np.empty(n)
    for k in range(n):
        h[k] = segment_cost_kernel(
            metres[k], metres[goal], lengths, slopes, ratio, mg, v, acc, t_min, h_s
        )
    h[goal] = 0.0
    # Nodes are sorted by block (start and goal have blocks of their own); per block the least h.
    first = np.full(nb + 1, n, dtype=np.int64)
    for k in range(n - 1, -1, -1):
        first[block_of[k]] = k
    for q in range(nb - 1, -1, -1):
        first[q] = min(first[q], first[q + 1])
    h_min = np.full(nb, np.inf)
    for k in range(n):
        h_min[block_of[k]] = min(h_min[block_of[k]], h[k])
    g[start] = 0.0
    heap = [(h[start], start)]
    expanded = 0
    while len(heap) > 0:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        expanded += 1
        if u == goal:
            break
        gu = g[u]
        for q in range(nb):
            # A whole block is skipped when even its nearest point (cruise bound, the most
            # favourable climb) plus its least h cannot beat the best plan known.
            dsq = 0.0
            for ax in range(3):
                x = metres[u, ax]
                gap = max(block_lo[q, ax] - x, 0.0, x - block_hi[q, ax])
                dsq += gap * gap
            lb_q = lb_per_m * np.sqrt(dsq) - drag * (block_hi[q, 2] - metres[u, 2])
            if gu + lb_q + h_min[q] >= g[goal]:
                continue
            for w in range(first[q], first[q + 1]):
                if closed[w]:
                    continue
                dn = metres[w, 0] - metres[u, 0]
                de = metres[w, 1] - metres[u, 1]
                dd = metres[w, 2] - metres[u, 2]
                lb = lb_per_m * np.sqrt(dn * dn + de * de + dd * dd) - drag * dd
                if gu + lb >= g[w] or gu + lb + h[w] >= g[goal]:
                    continue
                c = gu + segment_cost_kernel(
                    metres[u], metres[w], lengths, slopes, ratio, mg, v, acc, t_min, h_s
                )
                if c >= g[w] or c + h[w] >= g[goal]:
                    continue
                if not clear_in_cells(blocked, cells[u], cells[w]):
                    continue
                g[w] = c
                parent[w] = u
                heapq.heappush(heap, (c + h[w], w))
    if parent[goal] < 0:  # nothing cheaper than ``upper`` exists
        return np.empty(0, dtype=np.int64), g[goal], expanded
    out = []
    k = goal
    while k >= 0:
        out.append(k)
        k = parent[k]
    res = np.empty(len(out), dtype=np.int64)
    for q in range(len(out)):
        res[q] = out[len(out) - 1 - q]
    return res, g[goal], expanded


BLOCK_CELLS = 4


def _blocks(spec: MapSpec, pts: FloatArray) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
    """Block id of each candidate (start and goal alone), with each block's bounding box."""
    lo = np.asarray(spec.bounds_min_ned_m)
    ijk = np.floor((pts - lo) / (spec.resolution_m * BLOCK_CELLS)).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    bid = np.ravel_multi_index(tuple(ijk.T), tuple(dims)) + 2
    bid[0], bid[1] = 0, 1
    uniq, inv = np.unique(bid, return_inverse=True)
    nb = len(uniq)
    blo = np.full((nb, 3), np.inf)
    bhi = np.full((nb, 3), -np.inf)
    np.minimum.at(blo, inv, pts)
    np.maximum.at(bhi, inv, pts)
    return inv.astype(np.int64), blo, bhi


def candidate_points(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    start_ned_m: FloatArray,
    goal_ned_m: FloatArray,
    candidates: Literal["corners", "near", "all"] = "corners",
) -> FloatArray:
    """Candidate waypoints (m): start, goal, then corner (or near-corner, or all) cell centres."""
    if candidates == "all":
        mask = ~blocked
    else:
        mask = corner_cells(blocked)
        if candidates == "near":
            from scipy import ndimage

            mask = ndimage.binary_dilation(mask, np.ones((3, 3, 3), dtype=bool)) & ~blocked
    centres = spec.cell_center(np.argwhere(mask))
    return np.vstack([np.asarray(start_ned_m, float), np.asarray(goal_ned_m, float), centres])


def _seed_path(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    start_ned_m: FloatArray,
    goal_ned_m: FloatArray,
    costs: SegmentCosts,
) -> tuple[FloatArray, FloatArray] | None:
    """A good feasible plan to bound the search: the shortest 26-move grid path (scipy's
    Dijkstra on move lengths), reduced to its best in-sight waypoints; returns (those
    waypoints, all the path's points), or None if the goal cell is unreachable."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    from mission.maps.grid import MOVE_LENGTH_CELLS, MOVES, allowed_moves
    from mission.plan.sight import best_waypoints

    shape = blocked.shape
    allowed = allowed_moves(blocked)
    n = int(np.prod(shape))
    src, mv = np.nonzero(allowed.reshape(n, -1))
    dst = np.ravel_multi_index(
        tuple((np.stack(np.unravel_index(src, shape), 1) + MOVES[mv]).T), shape
    )
    graph = coo_matrix((MOVE_LENGTH_CELLS[mv], (src, dst)), shape=(n, n)).tocsr()
    s = int(np.ravel_multi_index(spec.cell_of(start_ned_m), shape))
    g = int(np.ravel_multi_index(spec.cell_of(goal_ned_m), shape))
    dist, pred = dijkstra(graph, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None
    chain = [g]
    while chain[-1] != s:
        chain.append(int(pred[chain[-1]]))
    cells = np.stack(np.unravel_index(np.asarray(chain[::-1]), shape), 1)
    dense = np.vstack([start_ned_m, spec.cell_center(cells), goal_ned_m])
    return np.asarray(dense[best_waypoints(spec, blocked, dense, costs)]), dense


def plan_any_angle(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    start_ned_m: FloatArray,
    goal_ned_m: FloatArray,
    costs: SegmentCosts,
    candidates: Literal["corners", "near", "all"] = "corners",
) -> AnyAnglePath:
    """The least predicted-F waypoints from start to goal (module doc).

    Raises
    ------
    PlanningError : no chain of in-sight segments joins start and goal.
    """
    start_ned_m = np.asarray(start_ned_m, dtype=np.float64)
    goal_ned_m = np.asarray(goal_ned_m, dtype=np.float64)
    seed = _seed_path(spec, blocked, start_ned_m, goal_ned_m, costs)
    seed_pts = seed[0] if seed is not None else None
    pts = candidate_points(spec, blocked, start_ned_m, goal_ned_m, candidates)
    if seed is not None and candidates != "all":  # the seed path's cells are candidates too
        pts = np.unique(np.vstack([pts[2:], seed[1][1:-1]]), axis=0)
        pts = np.vstack([start_ned_m, goal_ned_m, pts])
    block_of, blo, bhi = _blocks(spec, pts)
    order = np.argsort(block_of, kind="stable")  # start (block 0) and goal (block 1) first
    pts = np.ascontiguousarray(pts[order])
    block_of = np.ascontiguousarray(block_of[order])
    cells = np.ascontiguousarray(to_cells(spec, pts))
    mg = costs.mass_kg * costs.gravity_m_s2
    upper = costs.path(seed_pts) * (1.0 + 1e-12) if seed_pts is not None else np.inf
    # lower_bound of flown.py, with 1 % slack for the interpolation and the h-rounding of t(d).
    idx, cost, expanded = _search(
        np.ascontiguousarray(blocked),
        cells,
        pts,
        0,
        1,
        block_of,
        blo,
        bhi,
        *costs.params,
        0.99 * mg / costs.speed_m_s,
        costs.drag_kg_s,
        upper,
    )
    if idx.size == 0 and seed_pts is not None:
        # No candidate chain beats the seed path: it is the optimum (its own cost, exactly).
        return AnyAnglePath(seed_pts, costs.path(seed_pts), len(pts), int(expanded), seed_pts)
    if idx.size == 0:
        raise PlanningError(
            "no chain of straight in-sight segments joins the start and the goal: obstacles "
            f"(inflated by {spec.inflation_m:.2f} m) separate them"
        )
    return AnyAnglePath(pts[idx], float(cost), len(pts), int(expanded), seed_pts)
