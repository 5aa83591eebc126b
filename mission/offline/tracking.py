"""A plan's trajectories tracked by the simulated quadrotor: what ``uavmission simulate`` runs.

The joint of the two rooms offline: ``mission.files.planjson`` reads the plan, ``sim.vehicle``
(LGVI dynamics, paper eq. 25-27, geometric attitude control) flies each trajectory.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from mission.errors import InputError

__all__ = ["simulate_plan"]


def simulate_plan(
    plan_path: Path,
    rate_hz: float = 500.0,
    airframe: str = "x500",
    wind_ned_m_s: tuple[float, float, float] | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Track a plan's trajectories from rest at their first sample.

    Every trajectory of the plan (the optimal one and each baseline it holds) is flown by a
    fresh :class:`sim.vehicle.Vehicle` of ``airframe`` at ``rate_hz``, optionally in a constant
    wind. Returns ``(report, raw)``: the JSON-ready report (per-run tracking and thrust metrics,
    optimal/spline ratios) and ``name -> (trajectory, TrackingResult)`` for the figures.
    """
    import numpy as np

    from mission.files.planjson import read_plan
    from sim.airframes import load_airframe
    from sim.vehicle import Vehicle
    from sim.vehicle_types import Disturbances

    if not (math.isfinite(rate_hz) and 20.0 <= rate_hz <= 20000.0):
        raise InputError(f"the simulation rate must be within 20..20000 Hz, got {rate_hz}")
    plan = read_plan(plan_path)
    params = load_airframe(airframe)
    dist = Disturbances(wind_ned_m_s=wind_ned_m_s) if wind_ned_m_s is not None else None
    trajectories = {"optimal": plan.trajectory}
    trajectories.update({name: b.trajectory for name, b in plan.baselines.items()})
    runs: dict[str, Any] = {}
    raw: dict[str, Any] = {}
    for name, traj in trajectories.items():
        if traj.t_s.size < 2:
            raise InputError(f"plan.json: trajectory {name!r} has fewer than 2 samples")
        vehicle = Vehicle(
            params, rate_hz=rate_hz, disturbances=dist, gravity_m_s2=plan.gravity_m_s2
        )
        yaw = traj.yaw_rad if traj.yaw_rad.size == traj.t_s.size else None
        result = vehicle.track(
            traj.t_s,
            traj.position_ned_m,
            traj.velocity_ned_m_s,
            traj.acceleration_ned_m_s2,
            yaw,
        )
        metrics = result.metrics()
        metrics["planned_peak_thrust_newton"] = float(np.max(traj.thrust_newton))
        runs[name] = metrics
        raw[name] = (traj, result)
    report: dict[str, Any] = {
        "plan": str(plan_path),
        "airframe": params.name,
        "airframe_mass_kg": params.mass_kg,
        "plan_mass_kg": plan.mass_kg,
        "rate_hz": rate_hz,
        "wind_ned_m_s": list(wind_ned_m_s) if wind_ned_m_s else None,
        "airframe_has_drag": params.rotor_drag_coefficient_n_s_m > 0.0
        or params.body_drag_coefficient_n_s_m > 0.0,
        "runs": runs,
    }
    if "cubic_spline_not_a_knot" in runs:
        o, c = runs["optimal"], runs["cubic_spline_not_a_knot"]
        report["comparison"] = {
            "peak_thrust_optimal_over_spline": o["peak_thrust_newton"] / c["peak_thrust_newton"],
            "thrust_energy_optimal_over_spline": o["thrust_energy_n2_s"] / c["thrust_energy_n2_s"],
        }
    return report, raw
