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
from mission.plan.astar import GridPath, path_from_moves
from mission.plan.costs import MoveCosts
from mission.plan.dqn import DqnConfig, QNetwork, greedy_rollout
from mission.plan.gridworld import Problem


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


def dqn_grid_path(
    net: QNetwork, cfg: DqnConfig, costs: MoveCosts, problem: Problem
) -> tuple[GridPath | None, str | None]:
    """The DQN's verified grid path, or (None, reason to fall back)."""
    moves, _ = greedy_rollout(net, cfg.world, costs, problem)
    why = check_grid_path(problem, moves)
    if why is not None:
        return None, f"the DQN rollout failed: {why}"
    return path_from_moves(problem.start, moves, costs), None


def dqn_grid_planner(net: Any, cfg: DqnConfig, costs: MoveCosts) -> Any:
    """A ``GridPlanner`` (problem -> (moves, reached)) that plays the greedy DQN policy."""
    q: QNetwork = net

    def plan(p: Problem) -> tuple[list[int], bool]:
        return greedy_rollout(q, cfg.world, costs, p)

    return plan
