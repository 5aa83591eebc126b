"""The DQN as a planner: greedy masked rollout, its verification, and the reason to fall back.

``dqn_grid_path`` plays the greedy policy and then checks the resulting path itself (every move
allowed on the inflated grid, no cell visited twice, ends on the goal) instead of trusting the
environment's masks; a failed check returns the reason, and the pipeline falls back to exact
search (``mission.plan.pipeline``). The trajectory built from the path is verified there too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mission.maps.grid import MOVES
from mission.plan.astar import GridPath
from mission.plan.dqn import DqnConfig, QNetwork, greedy_rollout
from mission.plan.flown import SegmentCosts
from mission.plan.gridworld import Problem
from mission.plan.sight import best_waypoints


def check_grid_path(problem: Problem, moves: list[int]) -> str | None:
    """Why a move sequence is not a valid path from start to goal, or None if it is."""
    cell = np.asarray(problem.start)
    seen = {tuple(cell)}
    for k, a in enumerate(moves):
        if not problem.allowed[tuple(cell)][a]:
            return f"move {k} enters an obstacle"
        cell = cell + MOVES[a]
        if tuple(cell) in seen:
            return f"move {k} revisits cell {cell.tolist()} (a loop)"
        seen.add(tuple(cell))
    if tuple(cell) != tuple(problem.goal):
        return f"it stopped after {len(moves)} moves short of the goal (dead end or step limit)"
    return None


def cells_from_moves(start: tuple[int, int, int], moves: list[int]) -> np.ndarray:
    """The cells (L, 3) a move sequence visits from ``start``."""
    mv = np.asarray(moves, dtype=np.int64)
    steps = MOVES[mv] if mv.size else np.zeros((0, 3), dtype=np.int64)
    return np.vstack([np.asarray(start, dtype=np.int64), np.asarray(start) + np.cumsum(steps, 0)])


def dqn_grid_path(
    net: QNetwork, cfg: DqnConfig, costs: SegmentCosts, problem: Problem
) -> tuple[GridPath | None, str | None]:
    """The DQN's verified grid path (cost 0 until waypoints are chosen), or (None, reason)."""
    moves, _ = greedy_rollout(net, cfg.world, costs, problem)
    why = check_grid_path(problem, moves)
    if why is not None:
        return None, f"the DQN rollout failed: {why}"
    cells = cells_from_moves(problem.start, moves)
    return GridPath(cells=cells, moves=np.asarray(moves, dtype=np.int64), cost=0.0), None


def predicted_cost_of_cells(
    problem: Problem, cells: np.ndarray, costs: SegmentCosts, resolution_m: float
) -> float:
    """Predicted flown F of the best waypoints along a cell path (cell centres, metres)."""
    pts = (np.asarray(cells, dtype=np.float64) + 0.5) * resolution_m
    keep = best_waypoints_cells(problem, pts, costs, resolution_m)
    return costs.path(pts[keep])


def best_waypoints_cells(
    problem: Problem, pts: np.ndarray, costs: SegmentCosts, resolution_m: float
) -> np.ndarray:
    """``sight.best_waypoints`` for points whose grid origin is 0 (problems without a map)."""
    from mission.maps.model import MapSpec

    nx, ny, nz = problem.blocked.shape
    spec = MapSpec((0.0, 0.0, 0.0), (nx * resolution_m, ny * resolution_m, nz * resolution_m),
                   resolution_m)
    return best_waypoints(spec, problem.blocked, pts, costs)


def dqn_grid_planner(net: Any, cfg: DqnConfig, costs: SegmentCosts) -> Any:
    """A ``GridPlanner`` (problem -> (moves, reached)) that plays the greedy DQN policy."""
    q: QNetwork = net

    def plan(p: Problem) -> tuple[list[int], bool]:
        return greedy_rollout(q, cfg.world, costs, p)

    return plan
