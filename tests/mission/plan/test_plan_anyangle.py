"""Line of sight and the exact any-angle planner against independent oracles.

Oracles reuse nothing of the code under test: the sampled sight rule is written again in numpy,
the closed rule as a slab test of the segment against every blocked cell's box; the optimum is
scipy's Dijkstra on an explicitly built visibility graph over every free cell centre (the
previous planner's: over corner cells found by loops here).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from mission.errors import PlanningError
from mission.maps.model import MapSpec
from mission.plan.anyangle import lower_bound_factor, plan_any_angle
from mission.plan.flown import allocated_time_kernel, load_segment_costs
from mission.plan.sight import best_waypoints, clear_closed, clear_in_cells, free_runs


def oracle_clear(blocked: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """The sight rule written directly: samples every 1/8 cell, each in a free cell."""
    n = max(2, int(np.ceil(np.linalg.norm(b - a) * 8)) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    shape = np.asarray(blocked.shape)
    if np.any(pts < 0) or np.any(pts > shape):
        return False
    idx = np.clip(np.ceil(pts - 1e-9).astype(int) - 1, 0, shape - 1)  # faces: lower cell
    return not bool(blocked[idx[:, 0], idx[:, 1], idx[:, 2]].any())


def random_grid(seed: int, shape: tuple[int, int, int], density: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.random(shape) < density


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.floats(0.0, 0.35), st.booleans())
def test_sight_equals_the_sampling_rule(seed: int, density: float, centres: bool) -> None:
    blocked = random_grid(seed, (6, 5, 4), density)
    rng = np.random.default_rng(seed + 1)
    free = np.argwhere(~blocked)
    if len(free) < 2:
        return
    for _ in range(8):
        i, j = rng.integers(len(free), size=2)
        a, b = free[i] + 0.5, free[j] + 0.5
        if not centres:  # anywhere inside the two cells
            a, b = free[i] + rng.uniform(0.05, 0.95, 3), free[j] + rng.uniform(0.05, 0.95, 3)
        assert clear_in_cells(blocked, a, b) == oracle_clear(blocked, a, b)


def oracle_closed(blocked: np.ndarray, a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    """The closed rule as a slab test: the open segment meets no blocked cell's closed box
    (the room's outside counts as blocked cells); the end points lie in free cells."""
    shape = np.asarray(blocked.shape)

    def own_free(p: np.ndarray) -> bool:
        if np.any(p < 0) or np.any(p > shape):
            return False
        return not blocked[tuple(np.clip(np.ceil(p - 1e-9).astype(int) - 1, 0, shape - 1))]

    if not own_free(a) or not own_free(b):
        return False
    d = b - a
    lo = np.argwhere(np.pad(blocked, 1, constant_values=True)) - 1.0 - tol
    hi = lo + 1.0 + 2 * tol
    with np.errstate(divide="ignore", invalid="ignore"):
        u0, u1 = (lo - a) / d, (hi - a) / d
    flat = d == 0.0  # parallel to a slab: inside it for every t, or never
    inside = (lo <= a) & (a <= hi)
    enter = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(u0, u1))
    leave = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(u0, u1))
    t0 = np.maximum(enter.max(axis=1), 0.0)
    t1 = np.minimum(leave.min(axis=1), 1.0)
    return not bool(np.any((t0 <= t1) & (t1 > 1e-12) & (t0 < 1.0 - 1e-12)))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.floats(0.0, 0.4), st.booleans())
def test_closed_sight_equals_the_box_test(seed: int, density: float, centres: bool) -> None:
    blocked = random_grid(seed, (6, 5, 4), density)
    runs = free_runs(blocked)
    rng = np.random.default_rng(seed + 2)
    free = np.argwhere(~blocked)
    if len(free) < 2:
        return
    for _ in range(8):
        i, j = rng.integers(len(free), size=2)
        a, b = free[i] + 0.5, free[j] + 0.5
        if not centres:
            a, b = free[i] + rng.uniform(0.05, 0.95, 3), free[j] + rng.uniform(0.05, 0.95, 3)
        got = clear_closed(blocked, runs, a, b)
        assert got == oracle_closed(blocked, a, b)
        assert not got or oracle_clear(blocked, a, b)  # stricter than the sampled rule


def test_closed_sight_rejects_a_corner_the_samples_skip() -> None:
    # Centre (0.5, 0.5) to (3.5, 1.5) cuts the corner of cell (2, 0) by 1/48 of a cell, less
    # than the 1/8-cell sample spacing; the sampled rule misses it, the closed rule does not.
    blocked = np.zeros((4, 3, 1), dtype=bool)
    blocked[2, 0, 0] = True
    a, b = np.array([0.5, 0.5, 0.5]), np.array([3.5, 1.5, 0.5])
    assert not oracle_closed(blocked, a, b)
    assert not clear_closed(blocked, free_runs(blocked), a, b)


def oracle_corners(blocked: np.ndarray) -> list[tuple[int, int, int]]:
    def blk(c: tuple[int, ...]) -> bool:
        if any(x < 0 or x >= n for x, n in zip(c, blocked.shape, strict=True)):
            return True
        return bool(blocked[c])

    out = []
    for c in itertools.product(*[range(n) for n in blocked.shape]):
        if blk(c):
            continue
        hit = False
        for s in itertools.product((-1, 0, 1), repeat=3):
            nz = [k for k in range(3) if s[k]]
            if len(nz) < 2:
                continue
            diag = tuple(c[k] + s[k] for k in range(3))
            if not blk(diag):
                continue
            # every proper sub-step of the diagonal must be free
            subs = [
                tuple(c[k] + (s[k] if k in keep else 0) for k in range(3))
                for r in range(1, len(nz))
                for keep in itertools.combinations(nz, r)
            ]
            if len(nz) == 3 and any(blk(q) for q in subs):
                continue
            if len(nz) == 2 and any(blk(q) for q in subs):
                continue
            hit = True
        if hit:
            out.append(c)
    return out


def dijkstra_any_angle(
    blocked: np.ndarray,
    s: np.ndarray,
    g: np.ndarray,
    res: float,
    extra: list[np.ndarray],
    clear: object = oracle_clear,
) -> float:
    """scipy Dijkstra over start, goal and the given cell-centre nodes (cell coordinates)."""
    costs = load_segment_costs()
    nodes = np.array([s, g, *extra], dtype=float)
    pairs = [
        (i, j)
        for i, j in itertools.combinations(range(len(nodes)), 2)
        if clear(blocked, nodes[i], nodes[j])  # type: ignore[operator]
    ]
    edges = np.array(pairs + [(j, i) for i, j in pairs], dtype=int).reshape(-1, 2)
    vals = costs.segment(nodes[edges[:, 0]] * res, nodes[edges[:, 1]] * res)
    n = len(nodes)
    graph = coo_matrix((vals, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    return float(dijkstra(graph, indices=0)[1])


def _problem(seed: int, density: float, shape: tuple[int, int, int]) -> tuple:
    blocked = random_grid(seed, shape, density)
    free = np.argwhere(~blocked)
    if len(free) < 2:
        return None
    rng = np.random.default_rng(seed)
    i, j = rng.choice(len(free), size=2, replace=False)
    res = 0.5
    spec = MapSpec((0.0, 0.0, 0.0), tuple(n * res for n in shape), res)
    return blocked, free, spec, free[i] + 0.5, free[j] + 0.5, res


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10**6), st.floats(0.05, 0.35))
def test_exact_planner_equals_dijkstra_over_every_free_cell(seed: int, density: float) -> None:
    # The counter-example search: any map where a chain through some free cell centre beats
    # the planner's plan fails this (hypothesis shrinks it).
    prob = _problem(seed, density, (5, 5, 3))
    if prob is None:
        return
    blocked, free, spec, s_cells, g_cells, res = prob
    costs = load_segment_costs()
    every = dijkstra_any_angle(
        blocked, s_cells, g_cells, res, [c.astype(float) + 0.5 for c in free], oracle_closed
    )
    if not np.isfinite(every):
        with pytest.raises(PlanningError):
            plan_any_angle(spec, blocked, s_cells * res, g_cells * res, costs)
        return
    got = plan_any_angle(spec, blocked, s_cells * res, g_cells * res, costs)
    assert got.cost == pytest.approx(every, rel=1e-9)
    assert got.cost == pytest.approx(costs.path(got.points_ned_m), rel=1e-9)
    for a, b in itertools.pairwise(got.points_ned_m / res):
        assert oracle_closed(blocked, a, b)


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 10**6), st.floats(0.05, 0.3))
def test_previous_planner_equals_dijkstra_over_its_candidates(seed: int, density: float) -> None:
    # The previous planner (bench baseline): corner cells + the seed path's cells, sampled
    # sight; the optimum over every free cell bounds it from below.
    from mission.plan.anyangle import _seed_path

    prob = _problem(seed, density, (5, 5, 3))
    if prob is None:
        return
    blocked, free, spec, s_cells, g_cells, res = prob
    costs = load_segment_costs()
    seed_plan = _seed_path(spec, blocked, s_cells * res, g_cells * res, costs, closed=False)
    if seed_plan is None:
        return
    nodes = {tuple(c) for c in oracle_corners(blocked)}
    nodes |= {tuple(np.floor(p / res).astype(int)) for p in seed_plan[1][1:-1]}
    extra = [np.asarray(c, float) + 0.5 for c in sorted(nodes)]
    expect = dijkstra_any_angle(blocked, s_cells, g_cells, res, extra)
    every = dijkstra_any_angle(
        blocked, s_cells, g_cells, res, [c.astype(float) + 0.5 for c in free]
    )
    got = plan_any_angle(spec, blocked, s_cells * res, g_cells * res, costs, "corners", "sampled")
    assert got.cost == pytest.approx(expect, rel=1e-9)
    assert every <= got.cost * (1 + 1e-9)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.0, 45.0),
    st.floats(-1.0, 1.0),
    st.floats(0.0, 6.28),
    st.floats(-20.0, 20.0),
)
def test_segment_lower_bound_holds(d: float, slope: float, heading: float, x0: float) -> None:
    # What the search's pruning rests on: f(a, b) >= rho m g t(|b - a|) - c_d dD.
    costs = load_segment_costs()
    rho = lower_bound_factor(costs)
    horiz = d * np.sqrt(1.0 - slope * slope)
    a = np.array([x0, 0.3 * x0, -2.0])
    b = a + np.array([horiz * np.cos(heading), horiz * np.sin(heading), d * slope])
    t = allocated_time_kernel(
        d, costs.speed_m_s, costs.accel_m_s2, costs.min_segment_time_s, costs.h_s
    )
    bound = rho * costs.mass_kg * costs.gravity_m_s2 * t - costs.drag_kg_s * (b[2] - a[2])
    assert float(costs.segment(a, b)) >= bound - 1e-9
    assert rho > 0.99  # a useful bound, not a trivial one


def test_segment_cost_obeys_the_triangle_inequality() -> None:
    # What makes f(v, goal) a consistent A* heuristic; random triples over room scales.
    costs = load_segment_costs()
    rng = np.random.default_rng(4)
    a = rng.uniform(-15, 15, (4000, 3)) * [1, 1, 0.3]
    b = rng.uniform(-15, 15, (4000, 3)) * [1, 1, 0.3]
    m = a + rng.uniform(0, 1, (4000, 1)) * (b - a) + rng.normal(0, 0.3, (4000, 3))
    assert np.all(costs.segment(a, b) <= costs.segment(a, m) + costs.segment(m, b) + 1e-9)


def test_best_waypoints_beat_every_kept_subset_on_a_bent_path() -> None:
    # Oracle: brute force over all subsets of a short L-shaped path's interior points.
    res = 0.5
    blocked = np.zeros((6, 6, 3), dtype=bool)
    blocked[0:4, 2:6, :] = True  # free: an L of two-cell-wide corridors
    spec = MapSpec((0.0, 0.0, 0.0), (3.0, 3.0, 1.5), res)
    cells = [(k, 0, 1) for k in range(5)] + [(4, k, 1) for k in range(1, 6)]
    pts = (np.asarray(cells, float) + 0.5) * res
    costs = load_segment_costs()
    keep = best_waypoints(spec, blocked, pts, costs)
    best = np.inf
    inner = range(1, len(pts) - 1)
    for r in range(len(pts) - 1):
        for sub in itertools.combinations(inner, r):
            seq = [0, *sub, len(pts) - 1]
            if all(
                oracle_clear(blocked, pts[u] / res, pts[v] / res)
                for u, v in itertools.pairwise(seq)
            ):
                best = min(best, costs.path(pts[seq]))
    assert costs.path(pts[keep]) == pytest.approx(best, rel=1e-12)
