"""Exact planner for the flown cost: A* over straight segments between free cell centres.

Problem 1 with the flown cost of ``mission.plan.flown``: choose waypoints w_0 = start, ...,
w_k = goal minimising ``F_pred = sum_i f(w_i, w_i+1)`` where every segment is in sight. Because
f is additive over segments, this is a shortest path on the visibility graph of the candidate
waypoints; the waypoints found are the ones flown (no pruning afterwards).

**The claim** (default, ``candidates="all", rule="closed"``): the plan is optimal for F_pred
over every chain of straight segments whose interior waypoints are free cell centres and whose
segments pass ``sight.clear_closed`` (no point of a segment touches a blocked cell's closed
box or leaves the room). Tested against scipy's Dijkstra on the explicitly built graph over
every free cell under hypothesis. It rests on f obeying the triangle inequality (tested on the
table): that makes f(v, goal) a consistent heuristic and f(a, b) a bound on every chain a -> b.

Why every cell and not corner cells: with a per-segment time overhead, an optimal waypoint can
sit in open space where both of its segments graze obstacles further along; the previous
planner's corner cells (``candidates="corners", rule="sampled"``, kept as the bench's
baseline) missed such plans by up to 7 % on 64 x 64 x 16 rooms and 5 % on 16 x 16 x 8 ones.
Why the closed rule: the sampled rule (``sight.clear_in_cells``) lets a segment cut a blocked
cell's corner between two samples, which the trajectory gate then rejects and no repair on the
same line can fix (the held-out map that had no verifiable plan).

Search, in three passes, each exact for what it is given:

1. the seed plan: the shortest 26-move grid path (scipy Dijkstra) reduced to its best
   closed-sight waypoints, an upper bound U;
2. A* over the corner cells and the seed path's cells, which tightens U cheaply;
3. A* over every free cell centre that can lie on a plan cheaper than U: a cell w is kept only
   if G(w) + H(w) < U, with H(w) = f(w, goal) when w sees the goal, else min over cells b that
   see the goal of f(w, b) + f(b, goal) (a plan from w bends last at such a b), and G the same
   from the start; H is the heuristic (``_bounds_all_cells``).

Every pass prunes pairs with ``f >= rho m g t(d) - c_d dD`` (``lower_bound_factor``) and whole
4 x 4 x 4-cell blocks of nodes by the same bound; a segment's sight is checked only when it
would improve its end node. Compiled with numba.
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
from mission.plan.flown import SegmentCosts, allocated_time_kernel, segment_cost_kernel
from mission.plan.sight import best_waypoints, clear_closed, clear_in_cells, free_runs, to_cells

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
    return _walk_parents(parent, goal), g[goal], expanded


@numba.njit(cache=True)
def _walk_parents(parent: NDArray[np.int64], goal: int) -> NDArray[np.int64]:
    """The node chain from the search's root to ``goal``, following ``parent`` (-1 ends)."""
    n = 0
    k = goal
    while k >= 0:
        n += 1
        k = parent[k]
    res = np.empty(n, dtype=np.int64)
    k = goal
    for q in range(n - 1, -1, -1):
        res[q] = k
        k = parent[k]
    return res


@numba.njit(cache=True)
def _segment_lb(
    d: float,
    dd: float,
    rho_mg: float,
    v: float,
    acc: float,
    t_min: float,
    h_s: float,
    drag: float,
) -> float:
    """A bound below f for segments of length >= d descending <= dd (``lower_bound_factor``)."""
    return rho_mg * allocated_time_kernel(d, v, acc, t_min, h_s) - drag * dd


@numba.njit(cache=True)
def _exact_search(
    blocked: NDArray[np.bool_],
    runs: NDArray[np.int32],
    cells: FloatArray,
    metres: FloatArray,
    start: int,
    goal: int,
    block_of: NDArray[np.int64],
    block_lo: FloatArray,
    block_hi: FloatArray,
    h: FloatArray,
    lengths: FloatArray,
    slopes: FloatArray,
    ratio: FloatArray,
    mg: float,
    v: float,
    acc: float,
    t_min: float,
    h_s: float,
    rho_mg: float,
    drag: float,
    upper: float,
) -> tuple[NDArray[np.int64], float, int]:
    """A* over straight ``clear_closed`` segments between the given nodes, with heuristic h
    (admissible on every node of a path cheaper than ``upper``; stale heap entries are
    skipped, so a node is expanded again if it ever improves)."""
    n = cells.shape[0]
    nb = block_lo.shape[0]
    g = np.full(n, np.inf)
    g[goal] = upper  # a known plan's cost: only strictly cheaper ones are searched
    parent = np.full(n, -1, dtype=np.int64)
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
        key, u = heapq.heappop(heap)
        if key > g[u] + h[u] + 1e-12 * abs(key):
            continue  # stale entry
        if u == goal or key >= g[goal]:
            break
        expanded += 1
        gu = g[u]
        for q in range(nb):
            # A whole block is skipped when even its nearest point plus its least h cannot
            # beat the best plan known.
            dsq = 0.0
            for ax in range(3):
                x = metres[u, ax]
                gap = max(block_lo[q, ax] - x, 0.0, x - block_hi[q, ax])
                dsq += gap * gap
            lb_q = _segment_lb(
                np.sqrt(dsq), block_hi[q, 2] - metres[u, 2], rho_mg, v, acc, t_min, h_s, drag
            )
            if gu + lb_q + h_min[q] >= g[goal]:
                continue
            for w in range(first[q], first[q + 1]):
                if w == u:
                    continue
                dn = metres[w, 0] - metres[u, 0]
                de = metres[w, 1] - metres[u, 1]
                dd = metres[w, 2] - metres[u, 2]
                lb = _segment_lb(
                    np.sqrt(dn * dn + de * de + dd * dd), dd, rho_mg, v, acc, t_min, h_s, drag
                )
                if gu + lb >= g[w] or gu + lb + h[w] >= g[goal]:
                    continue
                c = gu + segment_cost_kernel(
                    metres[u], metres[w], lengths, slopes, ratio, mg, v, acc, t_min, h_s
                )
                if c >= g[w] or c + h[w] >= g[goal]:
                    continue
                if not clear_closed(blocked, runs, cells[u], cells[w]):
                    continue
                g[w] = c
                parent[w] = u
                heapq.heappush(heap, (c + h[w], w))
    if parent[goal] < 0:  # nothing cheaper than ``upper`` exists
        return np.empty(0, dtype=np.int64), g[goal], expanded
    return _walk_parents(parent, goal), g[goal], expanded


@numba.njit(cache=True)
def _direct(
    metres: FloatArray,
    src: int,
    towards: bool,
    lengths: FloatArray,
    slopes: FloatArray,
    ratio: FloatArray,
    mg: float,
    v: float,
    acc: float,
    t_min: float,
    h_s: float,
) -> FloatArray:
    """f(k, src) for every node k (towards), else f(src, k); 0 at src."""
    n = metres.shape[0]
    out = np.empty(n)
    for k in range(n):
        if towards:
            out[k] = segment_cost_kernel(
                metres[k], metres[src], lengths, slopes, ratio, mg, v, acc, t_min, h_s
            )
        else:
            out[k] = segment_cost_kernel(
                metres[src], metres[k], lengths, slopes, ratio, mg, v, acc, t_min, h_s
            )
    out[src] = 0.0
    return out


@numba.njit(cache=True)
def _visible(
    blocked: NDArray[np.bool_],
    runs: NDArray[np.int32],
    cells: FloatArray,
    src: int,
    mask: NDArray[np.bool_],
    towards: bool,
) -> NDArray[np.bool_]:
    """Nodes k (of mask) with the segment k -> src (towards) or src -> k in sight."""
    n = cells.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        if mask[k] and k != src:
            if towards:
                out[k] = clear_closed(blocked, runs, cells[k], cells[src])
            else:
                out[k] = clear_closed(blocked, runs, cells[src], cells[k])
    return out


@numba.njit(cache=True)
def _two_hop(
    metres: FloatArray,
    members: NDArray[np.int64],
    mfirst: NDArray[np.int64],
    mlo: FloatArray,
    mhi: FloatArray,
    mval: FloatArray,
    mmin: FloatArray,
    targets: NDArray[np.bool_],
    cap: FloatArray,
    towards: bool,
    lengths: FloatArray,
    slopes: FloatArray,
    ratio: FloatArray,
    mg: float,
    v: float,
    acc: float,
    t_min: float,
    h_s: float,
    rho_mg: float,
    drag: float,
) -> FloatArray:
    """min over members b of f(w, b) + val(b) (towards) or val(b) + f(b, w), for each target w,
    capped at cap[w] (branch and bound over the members' blocks)."""
    n = metres.shape[0]
    out = cap.copy()
    nb = mlo.shape[0]
    for w in range(n):
        if not targets[w]:
            continue
        best = cap[w]
        for q in range(nb):
            dsq = 0.0
            for ax in range(3):
                x = metres[w, ax]
                gap = max(mlo[q, ax] - x, 0.0, x - mhi[q, ax])
                dsq += gap * gap
            if towards:
                desc = mhi[q, 2] - metres[w, 2]
            else:
                desc = metres[w, 2] - mlo[q, 2]
            if _segment_lb(np.sqrt(dsq), desc, rho_mg, v, acc, t_min, h_s, drag) + mmin[q] >= best:
                continue
            for kk in range(mfirst[q], mfirst[q + 1]):
                b = members[kk]
                dn = metres[b, 0] - metres[w, 0]
                de = metres[b, 1] - metres[w, 1]
                dd = metres[b, 2] - metres[w, 2]
                length = np.sqrt(dn * dn + de * de + dd * dd)
                lb = _segment_lb(length, dd if towards else -dd, rho_mg, v, acc, t_min, h_s, drag)
                if lb + mval[kk] >= best:
                    continue
                if towards:
                    c = segment_cost_kernel(
                        metres[w], metres[b], lengths, slopes, ratio, mg, v, acc, t_min, h_s
                    )
                else:
                    c = segment_cost_kernel(
                        metres[b], metres[w], lengths, slopes, ratio, mg, v, acc, t_min, h_s
                    )
                best = min(best, c + mval[kk])
        out[w] = best
    return out


def lower_bound_factor(costs: SegmentCosts) -> float:
    """rho with f(a, b) >= rho m g t(|b - a|) - c_d dD for every segment (t as the table's).

    f = r(d, s) m g t(d) with r bilinear in the table; the drag work c_d dD is split off
    (r + c_d s d / (m g t(d)) is about 1 at every slope), and on every table cell (and the
    clamped ends) the bound takes the cell's least r and the least value of the drag term
    over the cell's slopes and lengths, so it holds between the nodes too. Tested on random
    segments against the table's own f.
    """
    mg = costs.mass_kg * costs.gravity_m_s2
    v, a = costs.speed_m_s, costs.accel_m_s2
    lengths = np.concatenate([[0.0], costs.lengths_m, [1e6]])
    t = np.array(
        [
            allocated_time_kernel(float(d), v, a, costs.min_segment_time_s, costs.h_s)
            for d in lengths
        ]
    )
    # d / t(d) grows with d on every branch of t, and stays below v (t >= d / v); 1 % covers
    # the rounding of t to h.
    q = costs.drag_kg_s * lengths / (mg * t)
    q_max = costs.drag_kg_s * v / mg * 1.01
    q_lo = 0.99 * q[:-1]
    q_hi = np.minimum(1.01 * q[1:], q_max)
    r = np.vstack([costs.ratio[:1], costs.ratio, costs.ratio[-1:]])
    s = costs.slopes
    r_min = np.minimum(np.minimum(r[:-1, :-1], r[1:, :-1]), np.minimum(r[:-1, 1:], r[1:, 1:]))
    drag_term = np.where(
        s[None, :-1] >= 0, s[None, :-1] * q_lo[:, None], s[None, :-1] * q_hi[:, None]
    )
    return float((r_min + drag_term).min()) - 1e-9


def _groups(
    spec: MapSpec, pts: FloatArray, idx: NDArray[np.int64], val: FloatArray
) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, FloatArray, FloatArray, FloatArray]:
    """Members idx grouped by block: (members, first, lo, hi, their values, each block's min)."""
    lo0 = np.asarray(spec.bounds_min_ned_m)
    if len(idx) == 0:
        z = np.zeros((0, 3))
        return idx, np.zeros(1, dtype=np.int64), z, z, np.zeros(0), np.zeros(0)
    ijk = np.floor((pts[idx] - lo0) / (spec.resolution_m * BLOCK_CELLS)).astype(np.int64)
    key = np.ravel_multi_index(tuple(ijk.T), tuple(ijk.max(axis=0) + 1))
    order = np.argsort(key, kind="stable")
    idx, key = idx[order], key[order]
    _, starts, inv = np.unique(key, return_index=True, return_inverse=True)
    nb = len(starts)
    first = np.append(starts, len(idx)).astype(np.int64)
    lo = np.full((nb, 3), np.inf)
    hi = np.full((nb, 3), -np.inf)
    np.minimum.at(lo, inv, pts[idx])
    np.maximum.at(hi, inv, pts[idx])
    mval = np.ascontiguousarray(val[idx])
    mmin = np.full(nb, np.inf)
    np.minimum.at(mmin, inv, mval)
    return np.ascontiguousarray(idx), first, lo, hi, mval, mmin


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
    closed: bool = True,
) -> tuple[FloatArray, FloatArray] | None:
    """A good feasible plan to bound the search: the shortest 26-move grid path (scipy's
    Dijkstra on move lengths), reduced to its best in-sight waypoints; returns (those
    waypoints, all the path's points), or None if the goal cell is unreachable."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    from mission.maps.grid import MOVE_LENGTH_CELLS, MOVES, allowed_moves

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
    return np.asarray(dense[best_waypoints(spec, blocked, dense, costs, closed)]), dense


def _prepare(
    spec: MapSpec, pts: FloatArray, h: FloatArray | None, costs: SegmentCosts
) -> tuple[FloatArray, FloatArray, NDArray[np.int64], FloatArray, FloatArray, FloatArray]:
    """Nodes sorted by block (start, goal first) with their cells, blocks and heuristic."""
    block_of, blo, bhi = _blocks(spec, pts)
    order = np.argsort(block_of, kind="stable")
    pts = np.ascontiguousarray(pts[order])
    if h is None:
        h = _direct(pts, 1, True, *costs.params)
    else:
        h = np.ascontiguousarray(h[order])
    return (
        pts,
        np.ascontiguousarray(to_cells(spec, pts)),
        np.ascontiguousarray(block_of[order]),
        blo,
        bhi,
        h,
    )


def _bounds_all_cells(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    runs: NDArray[np.int32],
    pts: FloatArray,
    costs: SegmentCosts,
    upper: float,
    rho_mg: float,
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Which nodes can lie on a plan cheaper than ``upper``, and a heuristic for them.

    Bounds for node w (start 0, goal 1; f obeys the triangle inequality, so f(a, b) bounds
    every chain of segments from a to b):

    * to the goal: H(w) = f(w, goal) if w sees the goal; otherwise a plan from w bends last
      at some b that sees the goal, so H(w) = min_b f(w, b) + f(b, goal) (>= f(w, goal));
    * from the start, the same way: G(w) = f(start, w), or min_a f(start, a) + f(a, w).

    A node with G + H >= upper is on no cheaper plan. H is admissible on every node of such a
    plan (the b of its bound lies on the plan's own last segment, which passes the same test).
    """
    cells = np.ascontiguousarray(to_cells(spec, pts))
    par = costs.params
    hg = _direct(pts, 1, True, *par)
    gs = _direct(pts, 0, False, *par)
    keep = gs + hg < upper
    keep[:2] = True
    drag = costs.drag_kg_s
    lb = (*par, rho_mg, drag)
    sees_g = _visible(blocked, runs, cells, 1, keep, True)
    mem = _groups(spec, pts, np.flatnonzero(sees_g & keep), hg)
    cap = np.maximum(upper - gs, hg)
    h2 = _two_hop(pts, *mem, keep & ~sees_g, cap, True, *lb)
    h = np.where(sees_g, hg, np.maximum(hg, h2))
    h[1] = 0.0
    keep &= gs + h < upper
    sees_s = _visible(blocked, runs, cells, 0, keep, False)
    mem = _groups(spec, pts, np.flatnonzero(sees_s & keep), gs)
    cap = np.maximum(upper - h, gs)
    g2 = _two_hop(pts, *mem, keep & ~sees_s, cap, False, *lb)
    g = np.where(sees_s, gs, np.maximum(gs, g2))
    g[0] = 0.0
    keep &= g + h < upper
    keep[:2] = True
    return keep, h


def plan_any_angle(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    start_ned_m: FloatArray,
    goal_ned_m: FloatArray,
    costs: SegmentCosts,
    candidates: Literal["all", "corners", "near"] = "all",
    rule: Literal["closed", "sampled"] = "closed",
) -> AnyAnglePath:
    """The least predicted-F waypoints from start to goal (module doc).

    ``candidates="all"`` with ``rule="closed"`` (the default) is exact over every free cell
    centre; ``candidates="corners", rule="sampled"`` is the previous planner (corner cells and
    the seed path's cells, sampled sight), kept as the bench's baseline.

    Raises
    ------
    PlanningError : no chain of in-sight segments joins start and goal.
    """
    start_ned_m = np.asarray(start_ned_m, dtype=np.float64)
    goal_ned_m = np.asarray(goal_ned_m, dtype=np.float64)
    if rule == "sampled":
        return _plan_sampled(spec, blocked, start_ned_m, goal_ned_m, costs, candidates)
    blocked = np.ascontiguousarray(blocked)
    seed = _seed_path(spec, blocked, start_ned_m, goal_ned_m, costs, closed=True)
    seed_pts = seed[0] if seed is not None else None
    runs = free_runs(blocked)
    rho_mg = lower_bound_factor(costs) * costs.mass_kg * costs.gravity_m_s2
    best_pts, best = seed_pts, (costs.path(seed_pts) if seed_pts is not None else np.inf)
    n_cand, expanded = 0, 0

    def search(pts: FloatArray, h: FloatArray | None) -> None:
        nonlocal best_pts, best, n_cand, expanded
        pts, cells, block_of, blo, bhi, hh = _prepare(spec, pts, h, costs)
        idx, cost, exp = _exact_search(
            blocked,
            runs,
            cells,
            pts,
            0,
            1,
            block_of,
            blo,
            bhi,
            hh,
            *costs.params,
            rho_mg,
            costs.drag_kg_s,
            best * (1.0 + 1e-12),
        )
        n_cand, expanded = n_cand + len(pts), expanded + int(exp)
        if idx.size:
            best_pts, best = pts[idx], float(cost)

    # A cheap first pass over corner cells (and the seed path's) tightens the bound that the
    # exact pass over every cell prunes with.
    pts = candidate_points(spec, blocked, start_ned_m, goal_ned_m, "corners")
    if seed is not None:
        pts = np.vstack([pts[:2], np.unique(np.vstack([pts[2:], seed[1][1:-1]]), axis=0)])
    if candidates != "all":
        if candidates == "near":
            pts = candidate_points(spec, blocked, start_ned_m, goal_ned_m, "near")
        search(pts, None)
    else:
        if np.isfinite(best):
            search(pts, None)
        pts = candidate_points(spec, blocked, start_ned_m, goal_ned_m, "all")
        if np.isfinite(best):
            keep, h = _bounds_all_cells(
                spec, blocked, runs, pts, costs, best * (1.0 + 1e-12), rho_mg
            )
            pts, h = pts[keep], h[keep]
            search(pts, h)
        else:
            search(pts, None)
    if best_pts is None:
        raise PlanningError(
            "no chain of straight in-sight segments joins the start and the goal: obstacles "
            f"(inflated by {spec.inflation_m:.2f} m) separate them"
        )
    return AnyAnglePath(np.asarray(best_pts), costs.path(best_pts), n_cand, expanded, seed_pts)


def _plan_sampled(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    start_ned_m: FloatArray,
    goal_ned_m: FloatArray,
    costs: SegmentCosts,
    candidates: Literal["all", "corners", "near"],
) -> AnyAnglePath:
    """The previous planner: sampled sight (``sight.clear_in_cells``), ``_search``."""
    seed = _seed_path(spec, blocked, start_ned_m, goal_ned_m, costs, closed=False)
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
