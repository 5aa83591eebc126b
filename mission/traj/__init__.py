"""Discrete-time optimal trajectory generation through waypoints (paper Section III).

Public API::

    from mission.traj import generate, TrajConfig, TrajWeights, VehicleLimits, TrajectoryResult
    result = generate(waypoints, TrajConfig(h_s=0.01, mass_kg=1.5))   # objective="peak"
    paper = generate(waypoints, objective="snap")    # the paper's Problem 2 exactly
    result.trajectory            # mission.types.Trajectory, every field filled
    result.miss_m, result.peak_thrust_newton, result.energy_thrust_integral_ns, ...

    from mission.traj import baselines
    baselines.cubic_spline(waypoints, config, bc_type="not-a-knot")   # same TrajectoryResult
    baselines.min_snap(waypoints, config)
"""

from mission.traj.config import Objective, PeakSettings, TrajConfig, TrajWeights, VehicleLimits
from mission.traj.feasibility import Finding
from mission.traj.generator import Schedule, generate, make_schedule
from mission.traj.result import TrajectoryResult

__all__ = [
    "Finding",
    "Objective",
    "PeakSettings",
    "Schedule",
    "TrajConfig",
    "TrajWeights",
    "TrajectoryResult",
    "VehicleLimits",
    "generate",
    "make_schedule",
]
