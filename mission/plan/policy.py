"""The DQN planner as a grid planner: greedy masked rollout, verification, fallback."""

from __future__ import annotations

from typing import Any

from mission.plan.costs import MoveCosts
from mission.plan.dqn import DqnConfig, QNetwork, greedy_rollout
from mission.plan.gridworld import Problem


def dqn_grid_planner(net: Any, cfg: DqnConfig, costs: MoveCosts) -> Any:
    """A ``GridPlanner`` (problem -> (moves, reached)) that plays the greedy DQN policy."""
    q: QNetwork = net

    def plan(p: Problem) -> tuple[list[int], bool]:
        return greedy_rollout(q, cfg.world, costs, p)

    return plan
