"""The DQN as a planner: greedy masked rollout, its verification, and the reason to fall back.

``dqn_grid_path`` plays the greedy policy and then checks the resulting path itself (every move
allowed on the inflated grid, no cell visited twice, ends on the goal) instead of trusting the
environment's masks; a failed check returns the reason, and the pipeline falls back to exact
search (``mission.plan.pipeline``).

``dqn_plan`` is the whole DQN planner as ``plan`` runs it: the rollout's cell path is reduced to
its least-F in-sight waypoints (``sight.best_waypoints``), flown and verified
(``pipeline.waypoints_from_dense``). When that smooth trajectory needs a repair (an extra
waypoint, about one segment's overhead of F, which the plan's cost did not include), the
repair is also tried on the waypoints' own polyline (midpoints put back, as for the exact
planner's plan) instead of the cell path's, and the DQN plans again on the map with larger
margins (+0.05, +0.1, +0.2 m: its path keeps further from the corners it cuts), as the exact
planner does (``pipeline._exact``), until a plan needs no repair; the verified plan of least
flown F is returned. Every try is the DQN's own rollout; no search result is used.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from mission.errors import PlanningError
from mission.maps.grid import MOVES
from mission.maps.model import MapSpec
from mission.plan.astar import GridPath
from mission.plan.dqn import DqnConfig, QNetwork, greedy_rollout
from mission.plan.flown import SegmentCosts
from mission.plan.gridworld import Problem, make_problem
from mission.plan.sight import best_waypoints

#: Extra grid margins (m) with which the DQN plans again when its plan needs a repair.
DQN_MARGINS_M = (0.0, 0.05, 0.1, 0.2)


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
    spec = MapSpec(
        (0.0, 0.0, 0.0), (nx * resolution_m, ny * resolution_m, nz * resolution_m), resolution_m
    )
    return best_waypoints(spec, problem.blocked, pts, costs)


def dqn_grid_planner(net: Any, cfg: DqnConfig, costs: SegmentCosts) -> Any:
    """A ``GridPlanner`` (problem -> (moves, reached)) that plays the greedy DQN policy."""
    q: QNetwork = net

    def plan(p: Problem) -> tuple[list[int], bool]:
        return greedy_rollout(q, cfg.world, costs, p)

    return plan


@dataclass(frozen=True, slots=True)
class DqnPlan:
    """The DQN planner's verified plan (``dqn_plan``).

    Attributes
    ----------
    path : the rollout's grid path (on the map with ``extra_margin_m`` added).
    points_ned_m : the flown waypoints (after any repair).
    result : the generated trajectory (``mission.traj.generate``).
    verification : its check against the map as given.
    repairs : repair rounds the chosen plan needed.
    planned_points_ned_m : the waypoints chosen before any repair.
    planned_cost : their predicted F (N s).
    extra_margin_m : the extra grid margin of the chosen plan's rollout.
    """

    path: GridPath
    points_ned_m: np.ndarray
    result: Any
    verification: Any
    repairs: int
    planned_points_ned_m: np.ndarray
    planned_cost: float
    extra_margin_m: float


def dqn_plan(
    spec: MapSpec,
    problem: Problem,
    start_ned_m: np.ndarray,
    goal_ned_m: np.ndarray,
    net: QNetwork,
    cfg: DqnConfig,
    costs: SegmentCosts,
    traj_config: Any,
) -> DqnPlan:
    """The DQN's verified plan of least flown F (module doc); ``PlanningError`` with the reason
    when the rollout on the map as given fails, or when no try can be verified."""
    from mission.plan.costs import trajectory_cost
    from mission.plan.pipeline import waypoints_from_dense
    from mission.plan.verify import verify_trajectory

    found: list[tuple[float, DqnPlan]] = []
    last = ""
    for extra in DQN_MARGINS_M:
        if extra == 0.0:
            sp, p = spec, problem
        else:
            sp = replace(spec, margin_m=spec.margin_m + extra)
            p = make_problem(sp, problem.start, problem.goal)
            if p.blocked[p.start] or p.blocked[p.goal]:
                continue
        path, why = dqn_grid_path(net, cfg, costs, p)
        if path is None:
            if extra == 0.0:
                raise PlanningError(f"{why}")
            continue
        dense = np.vstack([start_ned_m, sp.cell_center(path.cells), goal_ned_m])
        keep = best_waypoints(sp, p.blocked, dense, costs)
        planned = dense[keep]
        # Repairs put back a point of the polyline given: the cell path's (close to the
        # obstacles it hugs) or, like the exact planner's, the waypoints' own (midpoints).
        for poly, params in ((dense, keep), (planned, np.arange(len(planned)))):
            try:
                pts, res, check, repairs = waypoints_from_dense(
                    sp, p.blocked, poly, [float(k) for k in params], traj_config
                )
            except PlanningError as err:
                last = f"the DQN plan could not be verified ({err})"
                continue
            # The final check is always against the map as given (radius + its own margin).
            final = (
                check if extra == 0.0 else verify_trajectory(spec, problem.blocked, res.trajectory)
            )
            if not final.ok:
                continue
            plan = DqnPlan(path, pts, res, final, repairs, planned, costs.path(planned), extra)
            found.append((trajectory_cost(res.trajectory), plan))
            if repairs == 0:
                break
        if found and min(x[1].repairs for x in found) == 0:
            break
    if not found:
        raise PlanningError(last or "the DQN plan could not be verified at any margin")
    return min(found, key=lambda x: x[0])[1]
