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
from mission.plan.flown import SegmentCosts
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


def validation_problems(
    n: int, size: int, density: float | tuple[float, float], floating: bool
) -> list[Problem]:
    """Validation maps for checkpoint choice: seeds 500000.. (not benchmark, not training).

    Every third map is a room of another shape (1.5x the size along N and E, capped at 24, and
    a random height), so the choice also rewards rooms the training sizes do not cover.
    """
    rng = np.random.default_rng(500_000)
    out = []
    for k in range(n):
        seed = 500_000 + k
        shape = None
        if k % 3 == 2:
            big = min(24, (3 * size) // 2)
            shape = (big, big, int(rng.integers(max(4, size // 2), max(5, big // 2) + 1)))
        spec = random_map(seed, size, density, shape=shape, floating=floating and k % 2 == 1)
        assert spec.start_ned_m is not None and spec.goal_ned_m is not None
        out.append(
            make_problem(spec, spec.cell_of(spec.start_ned_m), spec.cell_of(spec.goal_ned_m))
        )
    return out


def validation_summary(
    net: object, cfg: object, costs: SegmentCosts, problems: list[Problem]
) -> dict[str, float]:
    """Success and predicted flown F of the DQN's best waypoints over the straight-line F.

    ``score`` (lower is better; chooses the shipped checkpoint) is the mean of that ratio, with
    3.0 for a failed map; the straight-line F of a map is fixed, so this ranks checkpoints as
    their F does. No exact search is needed, which keeps validation cheap during training.
    """
    from mission.plan.dqn import greedy_rollout
    from mission.plan.policy import cells_from_moves, check_grid_path, predicted_cost_of_cells

    ratios, ok = [], []
    res = cfg.world.resolution_m  # type: ignore[attr-defined]
    for p in problems:
        moves, _ = greedy_rollout(net, cfg.world, costs, p)  # type: ignore[arg-type, attr-defined]
        good = check_grid_path(p, moves) is None
        ok.append(good)
        if good:
            f = predicted_cost_of_cells(p, cells_from_moves(p.start, moves), costs, res)
            straight = float(
                costs.segment(np.asarray(p.start) * res, np.asarray(p.goal) * res)
            )
            ratios.append(f / straight)
    r = np.asarray(ratios) if ratios else np.array([np.nan])
    score = (float(np.sum(ratios)) + 3.0 * (len(problems) - len(ratios))) / max(len(problems), 1)
    return {
        "success_rate": float(np.mean(ok)),
        "ratio_median": float(np.median(r)),
        "ratio_p90": float(np.percentile(r, 90)),
        "score": score,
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


def evaluate_planners(
    n_maps: int = 200,
    seed: int = 0,
    size: int = 16,
    density: float | tuple[float, float] = (0.1, 0.25),
    model_path: str | None = None,
    pipeline: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, dict[str, float]]:
    """The benchmark behind ``uavmission evaluate`` and ``bench/planner.py``.

    Returns a dict of summaries: ``dqn`` (greedy DQN alone, no fallback), ``greedy`` (the
    heuristic baseline), and with ``pipeline`` also ``pipeline`` (DQN + fallback + waypoints +
    trajectory + verification, as ``plan`` runs it; its cost ratio is F of the final trajectory
    over F of the exact path's final trajectory).
    """
    from mission.plan.costs import load_move_costs
    from mission.plan.pipeline import load_planner_model, plan_on_map
    from mission.plan.policy import dqn_grid_planner
    from mission.plan.verify import verify_trajectory

    costs = load_move_costs(0.5)
    net, cfg = load_planner_model(model_path)
    problems = held_out_problems(n_maps, seed, size, density)
    planners: dict[str, GridPlanner] = {
        "dqn": dqn_grid_planner(net, cfg, costs),
        "greedy": greedy_planner(costs, cfg.world),
    }
    stats: dict[str, PlannerStats] = {name: PlannerStats(name) for name in planners}
    pipe = PlannerStats("pipeline")
    fallbacks = 0
    for i, p in enumerate(problems):
        for name, st in run_grid_planners([p], costs, planners).items():
            stats[name].success += st.success
            stats[name].collisions += st.collisions
            stats[name].ratios += st.ratios
            stats[name].latency_s += st.latency_s
        if pipeline:
            spec = p.spec
            assert spec is not None and spec.start_ned_m is not None and spec.goal_ned_m is not None
            try:
                r = plan_on_map(
                    spec, spec.start_ned_m, spec.goal_ned_m, "dqn", model_path, costs=costs
                )
                exact = plan_on_map(spec, spec.start_ned_m, spec.goal_ned_m, "astar", costs=costs)
            except Exception:  # a failure here is exactly what the benchmark must count
                pipe.success.append(False)
            else:
                pipe.success.append(True)
                pipe.latency_s.append(r.latency_s)
                pipe.ratios.append(r.F_ns / exact.F_ns)
                fallbacks += r.fallback_reason is not None
                # Independent re-check of the returned trajectory, sampled 4x finer.
                again = verify_trajectory(spec, p.blocked, r.result.trajectory)
                pipe.collisions += 0 if again.ok else 1
        if progress:
            progress(i + 1, len(problems))
    out = {name: st.summary() for name, st in stats.items()}
    if pipeline:
        out["pipeline"] = pipe.summary()
        out["pipeline"]["fallbacks"] = float(fallbacks)
    return out
