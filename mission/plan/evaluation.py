"""Held-out evaluation of the planners on the flown F (used by train, evaluate, bench).

Maps are ``random_map(seed)`` for seeds ``seed0 .. seed0 + n - 1``, all below
``HELD_OUT_SEEDS`` (training only ever draws map seeds above it), so no evaluated map was seen
in training. On each map every planner's waypoints are flown (``mission.traj.generate``,
verified and repaired as ``plan`` does) and compared on F of the final trajectory with the
exact planner's flown plan:

* ``exact``: ``plan_on_map(..., "astar")`` (``mission.plan.anyangle``);
* ``dqn``: the DQN alone, no fallback (a failed rollout or an unverifiable trajectory is a
  failure);
* ``greedy``: the greedy heuristic's grid path, flown through its best waypoints (baseline);
* ``old``: the previous planner, A* over the per-move table with greedy line-of-sight pruning
  (``mission.plan.astar`` + ``simplify``), flown the same way (baseline);
* ``pipeline``: ``plan_on_map(..., "dqn")``, the DQN with fallback, as ``plan`` runs it.

Collisions are counted on the flown trajectories by ``mission.plan.audit`` (independent exact
geometry, 1 cm sampling): ``collisions`` on the final (verified) trajectories, and for the DQN
also ``raw_collisions``, the trajectory through its waypoints before any repair.
Prediction error is |predicted F of the final waypoints - flown F| / flown F.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mission.errors import InputError, PlanningError
from mission.maps.generator import random_map
from mission.maps.model import MapSpec
from mission.plan.flown import SegmentCosts
from mission.plan.gridworld import HELD_OUT_SEEDS, Problem, greedy_heuristic_moves, make_problem


@dataclass(slots=True)
class PlannerStats:
    """Outcome of one planner over the evaluation maps."""

    name: str
    success: list[bool] = field(default_factory=list)
    collisions: int = 0
    raw_collisions: int = 0
    ratios: list[float] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    pred_err: list[float] = field(default_factory=list)
    fallbacks: int = 0

    def summary(self) -> dict[str, float]:
        """Success rate, collisions, median / p90 F ratio over successes, latency, errors."""
        r = np.asarray(self.ratios) if self.ratios else np.array([np.nan])
        lat = np.asarray(self.latency_s) if self.latency_s else np.array([np.nan])
        e = np.asarray(self.pred_err) if self.pred_err else np.array([np.nan])
        return {
            "maps": float(len(self.success)),
            "success_rate": float(np.mean(self.success)) if self.success else float("nan"),
            "collisions": float(self.collisions),
            "raw_collisions": float(self.raw_collisions),
            "ratio_median": float(np.median(r)),
            "ratio_p90": float(np.percentile(r, 90)),
            "ratio_max": float(np.max(r)),
            "within_1_05": float(np.mean(r <= 1.05 + 1e-9)) if self.ratios else float("nan"),
            "latency_median_ms": float(np.median(lat) * 1e3),
            "latency_p90_ms": float(np.percentile(lat, 90) * 1e3),
            "pred_err_median": float(np.median(e)),
            "pred_err_p90": float(np.percentile(e, 90)),
            "fallbacks": float(self.fallbacks),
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


def validation_reference(problems: list[Problem], costs: SegmentCosts) -> list[float]:
    """Predicted F of the exact plan (``anyangle``) of each validation problem, cell centre to
    cell centre as the DQN's rollout is scored (``nan`` where it finds none)."""
    from mission.plan.anyangle import plan_any_angle

    out = []
    for p in problems:
        assert p.spec is not None
        s, g = p.spec.cell_center(p.start), p.spec.cell_center(p.goal)
        try:
            out.append(plan_any_angle(p.spec, p.blocked, s, g, costs).cost)
        except PlanningError:
            out.append(float("nan"))
    return out


def validation_summary(
    net: object,
    cfg: object,
    costs: SegmentCosts,
    problems: list[Problem],
    reference: list[float] | None = None,
) -> dict[str, float]:
    """Success and predicted flown F of the DQN's best waypoints over a reference F.

    The reference is the exact plan's predicted F (``validation_reference``) when given, else
    the straight line's. ``score`` (lower is better; chooses the shipped checkpoint) is the
    mean of that ratio, with 3.0 for a failed map: the mean weighs the tail that a median hides.
    The reference of a map is fixed, so this ranks checkpoints as their F does. Nothing is
    flown, which keeps validation cheap during training (the flown F follows the predicted one
    within about 1 %, ``bench/planner.py``).
    """
    from mission.plan.dqn import greedy_rollout
    from mission.plan.policy import cells_from_moves, check_grid_path, predicted_cost_of_cells

    ratios, ok = [], []
    res = cfg.world.resolution_m  # type: ignore[attr-defined]
    for k, p in enumerate(problems):
        moves, _ = greedy_rollout(net, cfg.world, costs, p)  # type: ignore[arg-type, attr-defined]
        good = check_grid_path(p, moves) is None
        ok.append(good)
        if good:
            f = predicted_cost_of_cells(p, cells_from_moves(p.start, moves), costs, res)
            if reference is not None and np.isfinite(reference[k]):
                ref = reference[k]
            else:
                ref = float(costs.segment(np.asarray(p.start) * res, np.asarray(p.goal) * res))
            ratios.append(f / ref)
    r = np.asarray(ratios) if ratios else np.array([np.nan])
    score = (float(np.sum(ratios)) + 3.0 * (len(problems) - len(ratios))) / max(len(problems), 1)
    return {
        "success_rate": float(np.mean(ok)),
        "ratio_median": float(np.median(r)),
        "ratio_p90": float(np.percentile(r, 90)),
        "within_1_05": float(np.mean(r <= 1.05 + 1e-9)),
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


def held_out_maps(
    n: int,
    seed: int,
    size: int,
    density: float | tuple[float, float],
    shape: tuple[int, int, int] | None = None,
    floating: bool = False,
) -> list[MapSpec]:
    """Held-out maps (seeds ``seed .. seed + n - 1``, all below ``HELD_OUT_SEEDS``)."""
    if seed < 0 or seed + n > HELD_OUT_SEEDS:
        raise InputError(
            f"evaluation seeds must lie in 0..{HELD_OUT_SEEDS - 1} (held out from training)"
        )
    return [
        random_map(s, size, density, shape=shape, floating=floating) for s in range(seed, seed + n)
    ]


@dataclass(frozen=True, slots=True)
class Flown:
    """One planner's flown plan on one map."""

    ok: bool
    F_ns: float = float("nan")
    predicted_F_ns: float = float("nan")
    latency_s: float = float("nan")
    collides: bool = False
    raw_collides: bool = False
    fallback: bool = False
    result: Any = None
    waypoints: Any = None


def fly_waypoints(
    spec: MapSpec, blocked: Any, dense: Any, keep: Any, costs: SegmentCosts, traj_config: Any
) -> tuple[Any, Any, bool]:
    """Fly chosen waypoints of a dense path as the pipeline does; (points, result, raw hit)."""
    from mission.plan.audit import audit_trajectory
    from mission.plan.pipeline import _trajectory, waypoints_from_dense

    raw = _trajectory(np.asarray(dense)[np.asarray(keep)], traj_config, 1.0)
    raw_hit = audit_trajectory(spec, raw.trajectory.position_ned_m).collides
    pts, res, _, _ = waypoints_from_dense(
        spec, blocked, np.asarray(dense), [float(k) for k in keep], traj_config
    )
    return pts, res, raw_hit


def _flown_from_result(
    spec: MapSpec, r: Any, t: float, costs: SegmentCosts, waypoints: Any
) -> Flown:
    from mission.plan.audit import audit_trajectory
    from mission.plan.costs import trajectory_cost

    return Flown(
        ok=True,
        F_ns=trajectory_cost(r.trajectory),
        predicted_F_ns=costs.path(np.asarray(waypoints)),
        waypoints=np.asarray(waypoints),
        latency_s=t,
        collides=audit_trajectory(spec, r.trajectory.position_ned_m).collides,
    )


def evaluate_map(
    spec: MapSpec,
    net: Any,
    cfg: Any,
    costs: SegmentCosts,
    model_path: str | None,
    pipeline: bool = True,
    other_models: dict[str, tuple[Any, Any]] | None = None,
) -> dict[str, Flown]:
    """Every planner of the module doc on one map.

    ``other_models`` maps a row name to another (network, config), flown like ``dqn`` (alone,
    no fallback): the bench compares the previous model with the shipped one this way.
    """
    from mission.plan.astar import astar
    from mission.plan.audit import audit_trajectory
    from mission.plan.costs import load_move_costs
    from mission.plan.pipeline import _trajectory, plan_on_map
    from mission.plan.policy import cells_from_moves, check_grid_path, dqn_plan
    from mission.plan.sight import best_waypoints
    from mission.plan.simplify import prune_line_of_sight
    from mission.traj import TrajConfig

    tc = TrajConfig()
    assert spec.start_ned_m is not None and spec.goal_ned_m is not None
    start, goal = np.asarray(spec.start_ned_m), np.asarray(spec.goal_ned_m)
    problem = make_problem(spec, spec.cell_of(start), spec.cell_of(goal))
    out: dict[str, Flown] = {}
    try:
        ex = plan_on_map(spec, start, goal, "astar", costs=costs)
        out["exact"] = _flown_from_result(
            spec, ex.result, ex.latency_s, costs, ex.waypoints.position_ned_m
        )
    except PlanningError:
        out["exact"] = Flown(ok=False)

    def grid_planner(name: str, moves_fn: Callable[[], list[int] | None]) -> None:
        t0 = time.perf_counter()
        moves = moves_fn()
        if moves is None or check_grid_path(problem, moves) is not None:
            out[name] = Flown(ok=False)
            return
        dense = np.vstack([start, spec.cell_center(cells_from_moves(problem.start, moves)), goal])
        try:
            keep = best_waypoints(spec, problem.blocked, dense, costs)
            pts, res, raw_hit = fly_waypoints(spec, problem.blocked, dense, keep, costs, tc)
        except PlanningError:
            out[name] = Flown(ok=False)
            return
        f = _flown_from_result(spec, res, time.perf_counter() - t0, costs, pts)
        out[name] = Flown(**{**_asdict(f), "raw_collides": raw_hit, "waypoints": pts})

    def dqn_alone(name: str, d_net: Any, d_cfg: Any) -> None:
        # The DQN planner as `plan` runs it, without the exact fallback (policy.dqn_plan).
        t0 = time.perf_counter()
        try:
            d = dqn_plan(spec, problem, start, goal, d_net, d_cfg, costs, tc)
        except PlanningError:
            out[name] = Flown(ok=False)
            return
        f = _flown_from_result(spec, d.result, time.perf_counter() - t0, costs, d.points_ned_m)
        raw = _trajectory(d.planned_points_ned_m, tc, 1.0)
        raw_hit = audit_trajectory(spec, raw.trajectory.position_ned_m).collides
        out[name] = Flown(**{**_asdict(f), "raw_collides": raw_hit})

    dqn_alone("dqn", net, cfg)
    for name, (o_net, o_cfg) in (other_models or {}).items():
        dqn_alone(name, o_net, o_cfg)
    cheb = int(np.max(np.abs(np.subtract(problem.goal, problem.start))))
    grid_planner("greedy", lambda: greedy_heuristic_moves(problem, 3 * cheb + 10))

    # The previous planner: per-move table, A*, greedy farthest-visible pruning.
    t0 = time.perf_counter()
    try:
        old = astar(
            problem.allowed, load_move_costs(spec.resolution_m), problem.start, problem.goal
        )
        dense = np.vstack([start, spec.cell_center(old.cells), goal])
        keep = prune_line_of_sight(spec, problem.blocked, dense)
        pts, res, raw_hit = fly_waypoints(spec, problem.blocked, dense, keep, costs, tc)
        f = _flown_from_result(spec, res, time.perf_counter() - t0, costs, pts)
        out["old"] = Flown(**{**_asdict(f), "raw_collides": raw_hit})
    except PlanningError:
        out["old"] = Flown(ok=False)

    if pipeline:
        try:
            r = plan_on_map(spec, start, goal, "dqn", model_path, costs=costs)
            f = _flown_from_result(spec, r.result, r.latency_s, costs, r.waypoints.position_ned_m)
            out["pipeline"] = Flown(**{**_asdict(f), "fallback": r.fallback_reason is not None})
        except PlanningError:
            out["pipeline"] = Flown(ok=False)
    return out


def _asdict(f: Flown) -> dict[str, Any]:
    return {k: getattr(f, k) for k in Flown.__dataclass_fields__}


def summarise(records: list[dict[str, Flown]]) -> dict[str, dict[str, float]]:
    """Per-planner summaries; ratios are flown F over the exact plan's flown F, same map."""
    known = ("exact", "dqn", "greedy", "old", "pipeline")
    extra = sorted({n for r in records for n in r} - set(known))
    names = [n for n in (*known[:2], *extra, *known[2:]) if any(n in r for r in records)]
    stats = {n: PlannerStats(n) for n in names}
    for rec in records:
        ref = rec["exact"]
        for n in names:
            f = rec.get(n)
            if f is None:
                continue
            st = stats[n]
            st.success.append(f.ok)
            if not f.ok:
                continue
            st.collisions += int(f.collides)
            st.raw_collisions += int(f.raw_collides)
            st.fallbacks += int(f.fallback)
            st.latency_s.append(f.latency_s)
            st.pred_err.append(abs(f.predicted_F_ns - f.F_ns) / f.F_ns)
            if ref.ok:
                st.ratios.append(f.F_ns / ref.F_ns)
    return {n: st.summary() for n, st in stats.items()}


def evaluate_planners(
    n_maps: int = 200,
    seed: int = 0,
    size: int = 16,
    density: float | tuple[float, float] = (0.1, 0.25),
    model_path: str | None = None,
    pipeline: bool = True,
    progress: Callable[[int, int], None] | None = None,
    shape: tuple[int, int, int] | None = None,
    floating: bool = False,
    records: list[dict[str, Flown]] | None = None,
) -> dict[str, dict[str, float]]:
    """The benchmark behind ``uavmission evaluate`` and ``bench/planner.py`` (module doc)."""
    from mission.plan.flown import load_segment_costs
    from mission.plan.pipeline import load_planner_model

    costs = load_segment_costs()
    net, cfg = load_planner_model(model_path)
    maps = held_out_maps(n_maps, seed, size, density, shape, floating)
    recs = records if records is not None else []
    for i, spec in enumerate(maps):
        recs.append(evaluate_map(spec, net, cfg, costs, model_path, pipeline))
        if progress:
            progress(i + 1, len(maps))
    return summarise(recs)
