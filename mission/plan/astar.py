"""Exact search: A* over (cell, previous move) with the cost table of ``costs.py``.

The search state is the pair (cell, move that led into it) because a move's cost depends on the
move before it (turns cost extra). The heuristic is the Euclidean distance to the goal (in
cells) times the smallest cost per cell of any move; every path is at least that long and every
move costs at least that much per cell, so the heuristic is admissible and A* returns the optimum
of Problem 1 over the grid moves (checked against scipy's Dijkstra in the tests).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mission.errors import PlanningError
from mission.maps.grid import MOVES, N_MOVES
from mission.plan.costs import NO_MOVE, MoveCosts

Cell = tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class GridPath:
    """A path on the grid.

    Attributes
    ----------
    cells : (L, 3) cell indices from start to goal.
    moves : (L-1,) move indices.
    cost : F over the grid moves (N s), from the cost table.
    """

    cells: NDArray[np.int64]
    moves: NDArray[np.int64]
    cost: float


def astar(allowed: NDArray[np.bool_], costs: MoveCosts, start: Cell, goal: Cell) -> GridPath:
    """Cheapest grid path from ``start`` to ``goal``.

    Parameters
    ----------
    allowed : (Nx, Ny, Nz, 26) allowed moves (``mission.maps.grid.allowed_moves``).
    costs : the move cost table.
    start, goal : cell indices.

    Raises
    ------
    PlanningError : the goal cannot be reached from the start.
    """
    shape = allowed.shape[:3]
    nx, ny, nz = shape
    n_cells = nx * ny * nz
    flat_allowed = allowed.reshape(n_cells, N_MOVES)
    strides = np.array([ny * nz, nz, 1], dtype=np.int64)
    offsets = MOVES @ strides
    s = int(np.dot(start, strides))
    g = int(np.dot(goal, strides))
    if s == g:
        return GridPath(np.array([start], dtype=np.int64), np.zeros(0, dtype=np.int64), 0.0)
    goal_xyz = np.asarray(goal, dtype=np.float64)
    coords = np.stack(np.unravel_index(np.arange(n_cells), shape), axis=1).astype(np.float64)
    h = np.linalg.norm(coords - goal_xyz, axis=1) * costs.min_cost_per_cell
    n_prev = N_MOVES + 1
    best = np.full(n_cells * n_prev, np.inf)
    parent = np.full(n_cells * n_prev, -1, dtype=np.int64)
    closed = np.zeros(n_cells * n_prev, dtype=bool)
    s_state = s * n_prev + NO_MOVE
    best[s_state] = 0.0
    heap: list[tuple[float, float, int]] = [(h[s], 0.0, s_state)]
    table = costs.table
    while heap:
        _, cost, state = heapq.heappop(heap)
        if closed[state]:
            continue
        closed[state] = True
        cell, prev = divmod(state, n_prev)
        if cell == g:
            return _reconstruct(state, parent, n_prev, shape, cost)
        moves = np.flatnonzero(flat_allowed[cell])
        if moves.size == 0:
            continue
        nxt = cell + offsets[moves]
        new_cost = cost + table[prev, moves]
        nstate = nxt * n_prev + moves
        better = new_cost < best[nstate] - 1e-12
        for ns, nc, nc_cell in zip(nstate[better], new_cost[better], nxt[better], strict=True):
            best[ns] = nc
            parent[ns] = state
            heapq.heappush(heap, (float(nc + h[nc_cell]), float(nc), int(ns)))
    raise PlanningError(
        f"the goal cell {list(goal)} cannot be reached from the start cell {list(start)}: "
        "obstacles (inflated by the vehicle radius and margin) separate them"
    )


def _reconstruct(
    state: int, parent: NDArray[np.int64], n_prev: int, shape: tuple[int, ...], cost: float
) -> GridPath:
    states = [state]
    while parent[states[-1]] >= 0:
        states.append(int(parent[states[-1]]))
    states.reverse()
    cells = np.array([np.unravel_index(st // n_prev, shape) for st in states], dtype=np.int64)
    moves = np.array([st % n_prev for st in states[1:]], dtype=np.int64)
    return GridPath(cells=cells, moves=moves, cost=float(cost))


def path_from_moves(
    start: Cell, moves: list[int] | NDArray[np.int64], costs: MoveCosts
) -> GridPath:
    """Build a ``GridPath`` from a start cell and a move sequence (no collision check)."""
    mv = np.asarray(moves, dtype=np.int64)
    steps = MOVES[mv] if mv.size else np.zeros((0, 3), dtype=np.int64)
    cells = np.vstack(
        [np.asarray(start, dtype=np.int64), np.asarray(start) + np.cumsum(steps, axis=0)]
    )
    return GridPath(cells=cells.astype(np.int64), moves=mv, cost=costs.path_cost(mv))
