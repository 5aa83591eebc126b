"""Exact search: A* equals Dijkstra (scipy) on the expanded (cell, previous move) graph."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from mission.errors import PlanningError
from mission.maps.grid import MOVES, N_MOVES, allowed_moves
from mission.plan.astar import astar
from mission.plan.costs import NO_MOVE, load_move_costs


def dijkstra_optimum(blocked: np.ndarray, start: tuple, goal: tuple) -> float:
    """Independent oracle: scipy Dijkstra over nodes (cell, previous move) plus a sink."""
    costs = load_move_costs(0.5)
    allowed = allowed_moves(blocked)
    shape = blocked.shape
    n_cells = int(np.prod(shape))
    n_prev = N_MOVES + 1
    rows, cols, vals = [], [], []
    for idx in np.argwhere(~blocked):
        c = tuple(int(x) for x in idx)
        cell = np.ravel_multi_index(c, shape)
        for a in np.flatnonzero(allowed[c]):
            nxt = np.ravel_multi_index(tuple(np.asarray(c) + MOVES[a]), shape)
            for p in range(n_prev):
                rows.append(cell * n_prev + p)
                cols.append(nxt * n_prev + a)
                vals.append(costs.table[p, a])
    sink = n_cells * n_prev
    g = np.ravel_multi_index(goal, shape)
    for p in range(n_prev):
        rows.append(g * n_prev + p)
        cols.append(sink)
        vals.append(1e-12)  # csgraph ignores explicit zeros
    graph = coo_matrix((vals, (rows, cols)), shape=(sink + 1, sink + 1)).tocsr()
    s = np.ravel_multi_index(start, shape) * n_prev + NO_MOVE
    return float(dijkstra(graph, indices=s)[sink]) - 1e-12


def test_hand_made_wall_with_a_gap() -> None:
    blocked = np.zeros((7, 7, 3), dtype=bool)
    blocked[3, :, :] = True
    blocked[3, 5, 1] = False  # the only gap
    costs = load_move_costs(0.5)
    path = astar(allowed_moves(blocked), costs, (0, 0, 1), (6, 0, 1))
    assert [3, 5, 1] in path.cells.tolist()
    assert path.cost == pytest.approx(dijkstra_optimum(blocked, (0, 0, 1), (6, 0, 1)), rel=1e-9)
    assert path.cost == pytest.approx(costs.path_cost(path.moves), rel=1e-12)


def test_straight_free_line_is_straight() -> None:
    blocked = np.zeros((6, 3, 3), dtype=bool)
    path = astar(allowed_moves(blocked), load_move_costs(0.5), (0, 1, 1), (5, 1, 1))
    assert len(path.moves) == 5 and len(set(path.moves.tolist())) == 1


def test_unreachable_goal_is_a_planning_error() -> None:
    blocked = np.zeros((5, 5, 3), dtype=bool)
    blocked[2] = True
    with pytest.raises(PlanningError, match="cannot be reached"):
        astar(allowed_moves(blocked), load_move_costs(0.5), (0, 0, 0), (4, 4, 2))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), density=st.floats(0.0, 0.4))
def test_astar_is_optimal_on_random_small_grids(seed: int, density: float) -> None:
    rng = np.random.default_rng(seed)
    blocked = rng.random((6, 5, 4)) < density
    free = np.argwhere(~blocked)
    if len(free) < 2:
        return
    s, g = (tuple(int(x) for x in free[i]) for i in rng.choice(len(free), 2, replace=False))
    expect = dijkstra_optimum(blocked, s, g)
    if not np.isfinite(expect):
        with pytest.raises(PlanningError):
            astar(allowed_moves(blocked), load_move_costs(0.5), s, g)
        return
    path = astar(allowed_moves(blocked), load_move_costs(0.5), s, g)
    assert path.cost == pytest.approx(expect, rel=1e-9, abs=1e-9)
    assert tuple(path.cells[0]) == s and tuple(path.cells[-1]) == g
