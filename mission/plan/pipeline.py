"""Map + start/goal -> verified waypoints and trajectory (the whole of Problem 1, then Problem 2).

Steps (``plan_on_map``):

1. check start and goal (inside the room, clear of obstacles, in a free cell, connected);
2. waypoints: the exact planner's (``mission.plan.anyangle``: least predicted flown F over
   chains of straight segments between free cell centres that touch no blocked cell), or for
   the DQN its greedy masked rollout's cell path (start point, cell centres, goal point)
   reduced to its least-F in-sight waypoints (``sight.best_waypoints``); a DQN rollout that
   dead-ends or runs out of steps falls back to the exact planner and says why
   (``PlanResult.fallback_reason``); a DQN plan that needs a repair (step 4) is planned again
   by the DQN with larger margins (``policy.dqn_plan``);
3. trajectory: ``mission.traj.generate`` through the waypoints;
4. verification of the *smooth* trajectory (``mission.plan.verify``); a failing segment is
   repaired by putting back the path point farthest from its chord (or its midpoint), and,
   once nothing is left to put back, by slowing the whole trajectory down (x1.25 per round);
5. if the DQN path still cannot be made clear, fall back to the exact planner and repeat 3-4;
   a plan that cannot be verified is never returned (``PlanningError``).

Both planners minimise the same cost, the predicted F of the waypoints that are flown
(``mission.plan.flown``); ``PlanResult`` carries that prediction for the final waypoints next
to the F measured on the final trajectory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.errors import PlanningError
from mission.maps.grid import connected_components
from mission.maps.model import MapSpec, check_point
from mission.plan.anyangle import plan_any_angle
from mission.plan.astar import GridPath
from mission.plan.costs import segment_costs
from mission.plan.flown import SegmentCosts, load_segment_costs
from mission.plan.gridworld import Problem, make_problem
from mission.plan.sight import best_waypoints
from mission.plan.verify import Verification, verify_trajectory
from mission.types import Waypoints

FloatArray = NDArray[np.float64]
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "data" / "dqn.pt"
MAX_REPAIRS = 12
#: Extra grid margins (m) tried by the exact-search fallback when a path cannot be verified.
FALLBACK_MARGINS_M = (0.0, 0.05, 0.1, 0.2)


@dataclass(frozen=True, slots=True)
class PlanResult:
    """A verified plan.

    Attributes
    ----------
    waypoints : the sparse waypoints the trajectory passes through.
    result : the trajectory generator's result (``mission.traj.TrajectoryResult``).
    grid_path : the DQN's grid path the waypoints come from (for the exact planner: the
        cells of its waypoints).
    planner : ``"dqn"`` or ``"astar"`` (the exact planner; the name is kept for the CLI).
    requested_planner : what the caller asked for.
    fallback_reason : why the DQN was not used, or None.
    F_ns : F of eq. (1) on the final trajectory: sum of segment thrust impulses (N s).
    grid_cost_ns : predicted F (N s) of the planner's waypoints before any repair.
    predicted_F_ns : predicted F (N s) of the final waypoints (``flown.SegmentCosts.path``).
    verification : the final collision check (always ok).
    repairs : repair rounds applied to the trajectory.
    latency_s : wall time of the whole pipeline.
    """

    waypoints: Waypoints
    result: Any
    grid_path: GridPath
    planner: str
    requested_planner: str
    fallback_reason: str | None
    F_ns: float
    grid_cost_ns: float
    verification: Verification
    repairs: int
    latency_s: float
    predicted_F_ns: float = float("nan")
    notes: list[str] = field(default_factory=list)


_MODELS: dict[str, tuple[Any, Any]] = {}


def load_planner_model(path: Path | str | None = None) -> tuple[Any, Any]:
    """Load (and cache) a DQN model file; ``ModelError`` if it is unusable."""
    import torch

    from mission.plan.dqn import load_model  # torch only when the DQN is used

    # Batch-1 inference: one thread is fastest; more threads only contend on a loaded machine.
    torch.set_num_threads(1)
    p = Path(path) if path is not None else DEFAULT_MODEL
    key = str(p.resolve())
    if key not in _MODELS:
        net, cfg, _ = load_model(p)
        _MODELS[key] = (net, cfg)
    return _MODELS[key]


def _trajectory(points: FloatArray, traj_config: Any, time_scale: float) -> Any:
    from mission.traj import generate, make_schedule

    wp = Waypoints(position_ned_m=points)
    if time_scale != 1.0:
        sched = make_schedule(wp, traj_config)
        wp = Waypoints(position_ned_m=points, times_s=sched.times_s * time_scale)
    return generate(wp, traj_config)


def waypoints_from_dense(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    dense: FloatArray,
    params0: list[float],
    traj_config: Any,
) -> tuple[FloatArray, Any, Verification, int]:
    """Steps 3-4 of the module docstring for one path; ``PlanningError`` if unrepairable.

    Waypoints are points of the dense polyline (e.g. start, cell centres, goal) named by a
    parameter: an integer is a polyline vertex, a fraction a point on a polyline edge (every
    edge of the polyline is in sight). ``params0`` are the waypoints chosen first. A failing
    segment gets the skipped vertex farthest from its chord or, if it skips none, its midpoint:
    both pin the smooth curve closer to the polyline.
    """
    params = [float(k) for k in params0]
    scale = 1.0
    for repairs in range(MAX_REPAIRS + 1):
        params = _dedupe(dense, params)
        pts = np.array([_at(dense, t) for t in params])
        res = _trajectory(pts, traj_config, scale)
        check = verify_trajectory(spec, blocked, res.trajectory)
        if check.ok:
            return pts, res, check, repairs
        if repairs == MAX_REPAIRS:
            break
        added: set[float] = set()
        for seg in check.bad_segments:
            a, b = params[seg], params[min(seg + 1, len(params) - 1)]
            inner = np.arange(np.floor(a + 1e-9) + 1, np.ceil(b - 1e-9), dtype=np.float64)
            if inner.size:
                added.add(_farthest_from_chord(dense, a, b, inner))
            elif b - a > 1.0 / 32.0:
                added.add(0.5 * (a + b))
        if not added:
            scale *= 1.25  # nothing left to put back: re-time (slower, smaller overshoot)
        params = sorted(set(params) | added)
    raise PlanningError(
        f"the smooth trajectory still clips an obstacle after {MAX_REPAIRS} repairs "
        f"(min clearance {check.min_clearance_m:.3f} m); increase the map margin_m"
    )


def waypoints_from_path(
    spec: MapSpec,
    blocked: NDArray[np.bool_],
    path: GridPath,
    start_ned_m: FloatArray,
    goal_ned_m: FloatArray,
    traj_config: Any,
    costs: SegmentCosts,
) -> tuple[FloatArray, Any, Verification, int]:
    """A grid path's least-F in-sight waypoints (``sight.best_waypoints``), flown and verified."""
    centres = spec.cell_center(path.cells)
    dense = np.vstack([start_ned_m, centres, goal_ned_m])
    keep = best_waypoints(spec, blocked, dense, costs)
    return waypoints_from_dense(spec, blocked, dense, [float(k) for k in keep], traj_config)


def _at(dense: FloatArray, t: float) -> FloatArray:
    """Point of the polyline at parameter t (vertex floor(t), fraction t - floor(t))."""
    i = min(int(np.floor(t)), len(dense) - 1)
    f = t - i
    if f <= 1e-12 or i == len(dense) - 1:
        return np.asarray(dense[i])
    return np.asarray(dense[i] + f * (dense[i + 1] - dense[i]))


def _farthest_from_chord(dense: FloatArray, a: float, b: float, inner: FloatArray) -> float:
    pa, pb = _at(dense, a), _at(dense, b)
    mid = dense[inner.astype(np.int64)]
    ab = pb - pa
    t = np.clip((mid - pa) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(mid - (pa + t[:, None] * ab), axis=1)
    if float(d.max()) < 1e-6:  # a straight run: split it in the middle
        return float(inner[len(inner) // 2])
    return float(inner[int(np.argmax(d))])


def _dedupe(dense: FloatArray, params: list[float]) -> list[float]:
    """Drop waypoints closer than 1 cm to the previous one (start on its cell centre, etc.)."""
    out = [params[0]]
    for t in params[1:]:
        if np.linalg.norm(_at(dense, t) - _at(dense, out[-1])) > 1e-2:
            out.append(t)
        elif t == params[-1]:
            out[-1] = t  # the goal itself always stays
    if len(out) == 1:
        out.append(params[-1])
    return out


def check_problem(spec: MapSpec, start_ned_m: FloatArray, goal_ned_m: FloatArray) -> Problem:
    """Step 1: validate start and goal and build the grid problem."""
    check_point(spec, start_ned_m, "start")
    check_point(spec, goal_ned_m, "goal")
    s, g = spec.cell_of(start_ned_m), spec.cell_of(goal_ned_m)
    problem = make_problem(spec, s, g)
    comp = connected_components(problem.blocked)
    if comp[s] != comp[g]:
        raise PlanningError(
            f"the goal {list(map(float, goal_ned_m))} is unreachable from the start "
            f"{list(map(float, start_ned_m))}: obstacles (inflated by "
            f"{spec.inflation_m:.2f} m) separate them"
        )
    return problem


def plan_on_map(
    spec: MapSpec,
    start_ned_m: FloatArray | tuple[float, float, float],
    goal_ned_m: FloatArray | tuple[float, float, float],
    planner: str = "dqn",
    model_path: Path | str | None = None,
    traj_config: Any = None,
    costs: SegmentCosts | None = None,
) -> PlanResult:
    """Plan verified waypoints and trajectory on a map (see the module docstring).

    Raises
    ------
    InputError : start or goal outside the map or in an obstacle.
    PlanningError : the goal is unreachable, or no verifiable trajectory exists.
    ModelError : the DQN model file is missing, corrupt or incompatible.
    """
    from mission.traj import TrajConfig
    from mission.traj.riccati import warm_up

    warm_up()  # one-off numba load/JIT stays out of the measured latency
    if planner == "dqn":
        load_planner_model(model_path)  # likewise the one-off model load
    t0 = time.perf_counter()
    if planner not in ("dqn", "astar"):
        raise PlanningError(f"planner must be 'dqn' or 'astar', got {planner!r}")
    traj_config = traj_config if traj_config is not None else TrajConfig()
    costs = costs or load_segment_costs(traj_config)
    start = np.asarray(start_ned_m, dtype=np.float64)
    goal = np.asarray(goal_ned_m, dtype=np.float64)
    problem = check_problem(spec, start, goal)
    fallback: str | None = None
    path: GridPath | None = None
    used = planner
    planned_cost = float("nan")
    if planner == "dqn":
        from mission.plan.policy import dqn_plan

        net, cfg = load_planner_model(model_path)
        try:  # the DQN's plan, re-planned with larger margins if it needed repairs (policy.py)
            dq = dqn_plan(spec, problem, start, goal, net, cfg, costs, traj_config)
            path, pts, res, check = dq.path, dq.points_ned_m, dq.result, dq.verification
            repairs, planned_cost = dq.repairs, dq.planned_cost
        except PlanningError as err:
            fallback = f"{err}; fell back to exact search"
            path = None
    if path is None:
        used = "astar"
        pts, res, check, repairs, planned_cost = _exact(
            spec, problem, costs, start, goal, traj_config
        )
        path = GridPath(
            cells=np.array([spec.cell_of(p) for p in pts], dtype=np.int64),
            moves=np.zeros(0, dtype=np.int64),
            cost=planned_cost,
        )
    else:
        path = replace(path, cost=planned_cost)
    impulse, _ = segment_costs(res.trajectory)
    return PlanResult(
        waypoints=Waypoints(position_ned_m=pts),
        result=res,
        grid_path=path,
        planner=used,
        requested_planner=planner,
        fallback_reason=fallback,
        F_ns=float(impulse.sum()),
        grid_cost_ns=planned_cost,
        verification=check,
        repairs=repairs,
        latency_s=time.perf_counter() - t0,
        predicted_F_ns=costs.path(pts),
    )


def _exact(
    spec: MapSpec,
    problem: Problem,
    costs: SegmentCosts,
    start: FloatArray,
    goal: FloatArray,
    traj_config: Any,
) -> tuple[FloatArray, Any, Verification, int, float]:
    """Exact plan, verified; larger grid margins only if nothing could be verified.

    The grid only guarantees that cell *centres* keep radius + margin; the smooth trajectory
    through waypoints next to obstacles cuts the corners and may need a repair (an extra
    waypoint, about one segment's time overhead of F) that the plan's cost did not include.
    When the optimum needs a repair, the search's seed plan (``AnyAnglePath.seed_points_ned_m``)
    and the previous planner's optimum (corner cells, sampled sight) are flown too, and the
    verified one with the least flown F is returned. Only when none of them can be verified
    is the map re-planned with a larger grid margin (waypoints further from the obstacles), up
    to ``FALLBACK_MARGINS_M``.
    """
    from mission.plan.costs import trajectory_cost

    last: PlanningError | None = None
    found: list[tuple[float, FloatArray, Any, Verification, int, float]] = []
    for extra in FALLBACK_MARGINS_M:
        if extra == 0.0:
            p, sp = problem, spec
        else:
            sp = replace(spec, margin_m=spec.margin_m + extra)
            p = make_problem(sp, problem.start, problem.goal)
            if p.blocked[problem.start] or p.blocked[problem.goal]:
                continue
        try:
            plan = plan_any_angle(sp, p.blocked, start, goal, costs)
        except PlanningError as err:
            last = err
            continue
        seed_plan = plan.seed_points_ned_m

        def previous_rule(sp: MapSpec = sp, blocked: NDArray[np.bool_] = p.blocked) -> FloatArray:
            # The previous planner's optimum (corner cells, sampled sight): its segments may
            # graze a blocked cell's corner, so it is only an alternative to fly and verify.
            return plan_any_angle(
                sp, blocked, start, goal, costs, "corners", "sampled"
            ).points_ned_m

        tries: list[Any] = [plan.points_ned_m, seed_plan, previous_rule]
        for item in tries:
            if item is None:
                continue
            try:
                dense = item() if callable(item) else item
                pts, res, _, repairs = waypoints_from_dense(
                    sp, p.blocked, dense, [float(i) for i in range(len(dense))], traj_config
                )
            except PlanningError as err:
                last = err
                continue
            # The final check is always against the map as given (radius + its own margin).
            final = verify_trajectory(spec, problem.blocked, res.trajectory)
            if final.ok:
                f = trajectory_cost(res.trajectory)
                found.append((f, pts, res, final, repairs, costs.path(dense)))
                if repairs == 0:
                    break
        if found:
            # A verified plan at this margin: larger margins (a re-plan each) only when
            # nothing here could be verified.
            break
    if found:
        _, pts, res, final, repairs, cost = min(found, key=lambda x: x[0])
        return pts, res, final, repairs, cost
    raise PlanningError(f"no verifiable trajectory found, even by exact search: {last}")
