"""Held-out evaluation of grid planners against the exact optimum (used by train, evaluate, bench).

Maps are ``random_map(seed)`` for seeds ``seed0 .. seed0 + n - 1``, all below
``HELD_OUT_SEEDS`` (training only ever draws map seeds above it), so no evaluated map was seen
in training. For each map the exact A* optimum, the DQN's greedy masked rollout (no fallback)
and the greedy heuristic are compared on the same cost table.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mission.errors import InputError
from mission.maps.generator import random_map
from mission.plan.astar import astar
from mission.plan.costs import MoveCosts
from mission.plan.gridworld import (
    HELD_OUT_SEEDS,
    Problem,
    WorldConfig,
    greedy_heuristic_moves,
    make_problem,
)

#: A planner under test: problem -> (moves, reached_goal).
GridPlanner = Callable[[Problem], tuple[list[int], bool]]


@dataclass(slots=True)
class PlannerStats:
    """Outcome of one planner over the evaluation maps."""

    name: str
    success: list[bool] = field(default_factory=list)
    collisions: int = 0
    ratios: list[float] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        """Success rate, collisions, median / p90 cost ratio over successes, latency."""
        r = np.asarray(self.ratios) if self.ratios else np.array([np.nan])
        lat = np.asarray(self.latency_s) if self.latency_s else np.array([np.nan])
        return {
            "maps": float(len(self.success)),
            "success_rate": float(np.mean(self.success)) if self.success else float("nan"),
            "collisions": float(self.collisions),
            "ratio_median": float(np.median(r)),
            "ratio_p90": float(np.percentile(r, 90)),
            "ratio_max": float(np.max(r)),
            "within_1_05": float(np.mean(r <= 1.05 + 1e-9)) if self.ratios else float("nan"),
            "latency_median_ms": float(np.median(lat) * 1e3),
            "latency_p90_ms": float(np.percentile(lat, 90) * 1e3),
        }


def held_out_problems(
    n: int, seed: int, size: int, density: float | tuple[float, float]
) -> list[Problem]:
    """The evaluation problems: maps seeded ``seed .. seed + n - 1`` (all held out)."""
    if seed < 0 or seed + n > HELD_OUT_SEEDS:
        raise InputError(
            f"evaluation seeds must lie in 0..{HELD_OUT_SEEDS - 1} (held out from training)"
        )
    out = []
    for s in range(seed, seed + n):
        spec = random_map(s, size, density)
        assert spec.start_ned_m is not None and spec.goal_ned_m is not None
        out.append(
            make_problem(spec, spec.cell_of(spec.start_ned_m), spec.cell_of(spec.goal_ned_m))
        )
    return out


def run_grid_planners(
    problems: list[Problem], costs: MoveCosts, planners: dict[str, GridPlanner]
) -> dict[str, PlannerStats]:
    """Run each planner on each problem; cost ratios are to the exact A* optimum."""
    stats = {name: PlannerStats(name) for name in planners}
    for p in problems:
        optimum = astar(p.allowed, costs, p.start, p.goal).cost
        for name, planner in planners.items():
            t0 = time.perf_counter()
            moves, ok = planner(p)
            stats[name].latency_s.append(time.perf_counter() - t0)
            st = stats[name]
            st.collisions += _collisions(p, moves)
            st.success.append(ok)
            if ok:
                st.ratios.append(costs.path_cost(moves) / optimum if optimum > 0 else 1.0)
    return stats


def _collisions(p: Problem, moves: list[int]) -> int:
    """Moves of a path that are not allowed on the inflated grid (0 for any masked policy)."""
    from mission.maps.grid import MOVES

    cell = np.asarray(p.start)
    bad = 0
    for a in moves:
        if not p.allowed[tuple(cell)][a]:
            bad += 1
        cell = cell + MOVES[a]
    return bad


def greedy_planner(costs: MoveCosts, world: WorldConfig) -> GridPlanner:
    """The greedy heuristic baseline as a ``GridPlanner``."""

    def plan(p: Problem) -> tuple[list[int], bool]:
        cheb = int(np.max(np.abs(np.subtract(p.goal, p.start))))
        moves = greedy_heuristic_moves(p, costs, int(world.max_steps_factor * cheb) + 10)
        return (moves or []), moves is not None

    return plan
