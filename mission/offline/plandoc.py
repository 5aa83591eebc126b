"""Waypoints -> optimal trajectory (+ baselines) -> one :class:`PlanDocument` (plan.json).

What ``uavmission plan`` and ``fly``'s default plan write: the discrete-time optimal trajectory
(paper Section III, :func:`mission.traj.generate`) and, for comparison, the not-a-knot and
clamped cubic splines and the minimum-snap polynomial through the same waypoints at the same
times and samples.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from mission.files.planjson import PlanDocument, document_from_result
from mission.traj import TrajConfig, TrajectoryResult, generate
from mission.types import GeoOrigin, Waypoints

__all__ = ["build_plan_document"]


def build_plan_document(
    waypoints: Waypoints,
    config: TrajConfig | None = None,
    *,
    baselines: bool = True,
    origin: GeoOrigin | None = None,
    map_doc: dict[str, Any] | None = None,
    planner_doc: dict[str, Any] | None = None,
    extra_generator: dict[str, Any] | None = None,
) -> tuple[PlanDocument, list[TrajectoryResult]]:
    """Generate the optimal trajectory and the baselines; package them as a ``PlanDocument``.

    Returns ``(document, results)`` with ``results[0]`` the optimal trajectory followed by the
    baselines (not-a-knot spline, clamped spline, min-snap) when ``baselines``.
    """
    from mission.traj.riccati import warm_up

    config = TrajConfig() if config is None else config
    warm_up()  # numba cache load / JIT stays out of the reported compute time
    opt = generate(waypoints, config)
    # Baselines use the (possibly stretched) times of the optimal trajectory so that all of
    # them pass the same waypoints at the same samples.
    same_times = Waypoints(waypoints.position_ned_m, opt.waypoint_times_s, waypoints.yaw_rad)
    base_cfg = replace(config, stretch_to_feasible=False)
    results = [opt]
    if baselines:
        from mission.traj import baselines as bl  # scipy.interpolate: only when asked for

        results += bl.all_baselines(same_times, base_cfg)
    generator = {
        "method": "discrete-time optimal trajectory (paper Section III), Riccati / banded KKT",
        "time_allocation": "given" if waypoints.times_s is not None else "trapezoidal",
        **(extra_generator or {}),
    }
    doc = document_from_result(
        waypoints,
        config,
        opt,
        baselines=results[1:],
        origin=origin,
        generator=generator,
        map_doc=map_doc,
        planner_doc=planner_doc,
    )
    return doc, results
