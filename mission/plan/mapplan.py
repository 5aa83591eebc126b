"""What ``uavmission plan`` does with a map: choose it, plan on it, describe it, plot it.

Kept out of the command module so the command stays a switchboard: ``resolve_map`` turns the
``--map / --scenario / --random-map`` options into a ``MapSpec`` with start and goal,
``plan_map_waypoints`` runs the verified pipeline (and the exact planner for the F ratio), and
``write_map_plot`` draws the Fig. 3-style 3D view with obstacles, waypoints and trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mission.errors import InputError
from mission.maps.generator import random_map
from mission.maps.io import indoor_map, load_map, map_to_dict
from mission.maps.model import Box, MapSpec
from mission.types import Waypoints


def resolve_map(
    map_file: Path | None, scenario: str | None, random_seed: int | None
) -> MapSpec | None:
    """The map named by the options (at most one of them), or None when none is given."""
    given = [x is not None for x in (map_file, scenario, random_seed)]
    if sum(given) > 1:
        raise InputError("give only one of --map FILE, --scenario NAME, --random-map SEED")
    if map_file is not None:
        return load_map(map_file)
    if scenario is not None:
        if scenario != "indoor":
            raise InputError(f"unknown scenario {scenario!r}; choose indoor")
        return indoor_map()
    if random_seed is not None:
        if random_seed < 0:
            raise InputError(f"--random-map SEED must be >= 0, got {random_seed}")
        return random_map(random_seed)
    return None


@dataclass(frozen=True, slots=True)
class MapPlan:
    """A verified plan on a map, ready for ``build_plan_document``."""

    waypoints: Waypoints
    result: Any
    map_doc: dict[str, Any]
    planner_doc: dict[str, Any]
    messages: list[str]


def plan_map_waypoints(
    spec: MapSpec,
    start: tuple[float, float, float] | None,
    goal: tuple[float, float, float] | None,
    planner: str,
    model: Path | None,
    traj_config: Any,
) -> MapPlan:
    """Run the verified pipeline on a map, and the exact planner for F's ratio to the optimum."""
    from mission.plan.pipeline import DEFAULT_MODEL, plan_on_map

    start = start if start is not None else spec.start_ned_m
    goal = goal if goal is not None else spec.goal_ned_m
    if start is None or goal is None:
        raise InputError("this map has no start/goal: give --start N,E,D and --goal N,E,D")
    r = plan_on_map(spec, start, goal, planner, model, traj_config)
    exact = (
        r if r.planner == "astar" else plan_on_map(spec, start, goal, "astar", None, traj_config)
    )
    messages = []
    if r.fallback_reason:
        messages.append(f"fallback: {r.fallback_reason}")
    ratio = r.F_ns / exact.F_ns if exact.F_ns > 0 else 1.0
    grid_ratio = r.grid_cost_ns / exact.grid_cost_ns if exact.grid_cost_ns > 0 else 1.0
    messages.append(
        f"planner {r.planner}: {len(r.waypoints)} waypoints, F = {r.F_ns:.2f} N s "
        f"(x{ratio:.3f} of the exact plan's {exact.F_ns:.2f}; grid cost x{grid_ratio:.3f}), "
        f"min clearance {r.verification.min_clearance_m:.3f} m, {r.repairs} repairs, "
        f"{1e3 * r.latency_s:.0f} ms"
    )
    planner_doc = {
        "requested": planner,
        "used": r.planner,
        "fallback_reason": r.fallback_reason,
        "model": str(model if model is not None else DEFAULT_MODEL) if planner == "dqn" else None,
        "start_ned_m": [float(x) for x in start],
        "goal_ned_m": [float(x) for x in goal],
        "grid_path_cells": r.grid_path.cells.tolist(),
        "F_ns": r.F_ns,
        "F_exact_ns": exact.F_ns,
        "F_ratio_to_exact": ratio,
        "grid_cost_ns": r.grid_cost_ns,
        "grid_cost_exact_ns": exact.grid_cost_ns,
        "min_clearance_m": r.verification.min_clearance_m,
        "repairs": r.repairs,
        "latency_s": r.latency_s,
        "cost": "F = sum of segment thrust impulses (N s), thrust with linear rotor drag",
    }
    # The generator reproduces the verified trajectory from these exact times.
    wps = Waypoints(r.waypoints.position_ned_m, times_s=r.result.waypoint_times_s)
    return MapPlan(wps, r.result, map_to_dict(spec), planner_doc, messages)


def reverify(spec: MapSpec, trajectory: Any) -> None:
    """Check the trajectory that goes into plan.json once more; refuse it if it collides."""
    from mission.errors import PlanningError
    from mission.plan.verify import verify_trajectory

    check = verify_trajectory(spec, spec.blocked(), trajectory)
    if not check.ok:
        raise PlanningError(
            "the final trajectory clips an obstacle (the generator settings changed it after "
            "verification, e.g. --stretch); plan without --stretch or with a larger margin"
        )


def write_map_plot(out_dir: Path, spec: MapSpec, trajectory: Any, waypoints: Waypoints) -> Path:
    """Fig. 3-style 3D view: room, boxes, cylinders, waypoints, trajectory (``map_3d.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    for ob in spec.obstacles:
        if isinstance(ob, Box):
            _box(ax, ob.min_ned_m, ob.max_ned_m)
        else:
            th = np.linspace(0, 2 * np.pi, 30)
            z = np.array([-ob.d_max_m, -ob.d_min_m])
            t, zz = np.meshgrid(th, z)
            ax.plot_surface(
                ob.center_ne_m[1] + ob.radius_m * np.sin(t),
                ob.center_ne_m[0] + ob.radius_m * np.cos(t),
                zz,
                color="tab:gray",
                alpha=0.5,
            )
    p = trajectory.position_ned_m
    ax.plot(p[:, 1], p[:, 0], -p[:, 2], color="tab:blue", lw=1.5, label="trajectory")
    w = waypoints.position_ned_m
    ax.scatter(w[:, 1], w[:, 0], -w[:, 2], color="k", s=20, label="waypoints")
    ax.scatter([w[0, 1]], [w[0, 0]], [-w[0, 2]], color="tab:green", s=60, label="start")
    ax.scatter([w[-1, 1]], [w[-1, 0]], [-w[-1, 2]], color="tab:red", s=60, label="goal")
    lo, hi = spec.bounds_min_ned_m, spec.bounds_max_ned_m
    ax.set_xlim(lo[1], hi[1])
    ax.set_ylim(lo[0], hi[0])
    ax.set_zlim(-hi[2], -lo[2])
    ax.set_xlabel("E [m]")
    ax.set_ylabel("N [m]")
    ax.set_zlabel("up = -D [m]")
    ax.set_title(f"map {spec.name or ''}: obstacles, waypoints and trajectory")
    ax.legend(fontsize=7)
    path = out_dir / "map_3d.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _box(ax: Any, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    n0, e0, d0 = lo
    n1, e1, d1 = hi
    # Plot axes are (E, N, up = -D).
    c = np.array(
        [[e, n, -d] for n in (n0, n1) for e in (e0, e1) for d in (d0, d1)], dtype=np.float64
    )
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    ax.add_collection3d(Poly3DCollection([c[f] for f in faces], color="tab:brown", alpha=0.35))
