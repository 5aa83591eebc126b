"""The result type every generator and baseline in ``mission.traj`` returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mission.traj.config import TrajConfig
from mission.traj.feasibility import Finding, check
from mission.traj.model import thrust_from_acceleration
from mission.traj.peak import PeakTrace
from mission.traj.riccati import LqProblem
from mission.types import Trajectory

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TrajectoryResult:
    """A sampled trajectory with the figures the comparison table and plan.json report.

    Attributes
    ----------
    method : ``"optimal"``, ``"cubic_spline_not_a_knot"``, ``"cubic_spline_clamped"``,
        ``"min_snap"``.
    trajectory : the samples (t, p, v, a, j, s, thrust magnitude/direction, m_j).
    waypoint_times_s : (k,) times the waypoints are due (``m_j h`` after rounding to the grid).
    miss_m : (k,) distance between each waypoint and the sample at its index m_j.
    peak_thrust_newton : max f over the samples.
    energy_thrust_integral_ns : int f dt (trapezoid over the samples).
    energy_hover_deviation : int (f - m g)^2 dt in N^2 s.
    end_speed_m_s : speed at the last sample.
    compute_time_s : wall time of the solve (sampling included).
    config : the configuration used (after any stretch: see ``stretch_factor``).
    findings : feasibility violations (empty when feasible).
    stretch_factor : factor the waypoint times were multiplied by (1 without stretch).
    cost : Problem-2 cost ``J`` of the solution (``nan`` for baselines).
    solver : which formulation produced it (``riccati``, ``banded``, ``scipy``, ``kkt``).
    waypoint_penalties : (k,) the S_j actually used (after adaptation); empty for baselines.
    terminal_penalty : the terminal-rest weight actually used (0: free end or baseline).
    objective : ``"peak"`` or ``"snap"`` for the optimal trajectory (see ``TrajConfig``);
        empty for baselines.
    problem : the LQ problem (Problem 2, with the peak objective's time-varying acceleration
        weights if any) whose exact solution the samples are; None for baselines.
    peak_trace : what the peak objective's iterations did (None otherwise).
    """

    method: str
    trajectory: Trajectory
    waypoint_times_s: FloatArray
    miss_m: FloatArray
    peak_thrust_newton: float
    energy_thrust_integral_ns: float
    energy_hover_deviation: float
    end_speed_m_s: float
    compute_time_s: float
    config: TrajConfig
    findings: list[Finding] = field(default_factory=list)
    stretch_factor: float = 1.0
    cost: float = float("nan")
    solver: str = ""
    waypoint_penalties: FloatArray = field(default_factory=lambda: np.zeros(0))
    terminal_penalty: float = 0.0
    objective: str = ""
    problem: LqProblem | None = None
    peak_trace: PeakTrace | None = None

    @property
    def max_miss_m(self) -> float:
        """Largest waypoint miss."""
        return float(self.miss_m.max()) if self.miss_m.size else 0.0

    @property
    def feasible(self) -> bool:
        """True when the feasibility check found nothing."""
        return not self.findings

    def metrics(self) -> dict[str, float | int | bool | str]:
        """The scalar figures as a JSON-ready dict (what plan.json stores under ``metrics``)."""
        out: dict[str, float | int | bool | str] = {
            "method": self.method,
            "solver": self.solver,
            "peak_thrust_newton": self.peak_thrust_newton,
            "energy_thrust_integral_ns": self.energy_thrust_integral_ns,
            "energy_hover_deviation_n2s": self.energy_hover_deviation,
            "max_miss_m": self.max_miss_m,
            "end_speed_m_s": self.end_speed_m_s,
            "duration_s": self.trajectory.duration_s,
            "compute_time_s": self.compute_time_s,
            "stretch_factor": self.stretch_factor,
            "feasible": self.feasible,
            "cost": self.cost if np.isfinite(self.cost) else None,  # type: ignore[dict-item]
        }
        if self.objective:
            out["objective"] = self.objective
        if self.peak_trace is not None:
            tr = self.peak_trace
            out["peak_iterations"] = tr.iterations
            out["snap_objective_peak_thrust_newton"] = tr.peak_snap_newton
            out["snap_energy_m2_s7"] = tr.energy
            out["snap_objective_snap_energy_m2_s7"] = tr.energy_snap
        return out


def build_result(
    *,
    method: str,
    solver: str,
    config: TrajConfig,
    position_ned_m: FloatArray,
    velocity_ned_m_s: FloatArray,
    acceleration_ned_m_s2: FloatArray,
    jerk_ned_m_s3: FloatArray,
    snap_ned_m_s4: FloatArray,
    waypoints_ned_m: FloatArray,
    waypoint_indices: NDArray[np.int64],
    yaw_rad: FloatArray | None,
    compute_time_s: float,
    stretch_factor: float = 1.0,
    cost: float = float("nan"),
    waypoint_penalties: FloatArray | None = None,
    terminal_penalty: float = 0.0,
    objective: str = "",
    problem: LqProblem | None = None,
    peak_trace: PeakTrace | None = None,
) -> TrajectoryResult:
    """Sample-level figures (thrust, energy, misses, feasibility) shared by all methods."""
    n_samples = position_ned_m.shape[0]
    h = config.h_s
    t = np.arange(n_samples, dtype=np.float64) * h
    thrust, direction = thrust_from_acceleration(
        acceleration_ned_m_s2, config.mass_kg, config.gravity_m_s2
    )
    traj = Trajectory(
        t_s=t,
        position_ned_m=position_ned_m,
        velocity_ned_m_s=velocity_ned_m_s,
        acceleration_ned_m_s2=acceleration_ned_m_s2,
        jerk_ned_m_s3=jerk_ned_m_s3,
        snap_ned_m_s4=snap_ned_m_s4,
        thrust_newton=thrust,
        thrust_direction_ned=direction,
        waypoint_indices=np.asarray(waypoint_indices, dtype=np.int64),
        mass_kg=config.mass_kg,
        gravity_m_s2=config.gravity_m_s2,
        yaw_rad=np.zeros(n_samples) if yaw_rad is None else yaw_rad,
    )
    miss = np.linalg.norm(position_ned_m[waypoint_indices] - waypoints_ned_m, axis=1)
    hover = config.mass_kg * config.gravity_m_s2
    if n_samples > 1:
        e_thrust = float(np.trapezoid(thrust, dx=h))
        e_dev = float(np.trapezoid((thrust - hover) ** 2, dx=h))
    else:
        e_thrust = e_dev = 0.0
    return TrajectoryResult(
        method=method,
        trajectory=traj,
        waypoint_times_s=np.asarray(waypoint_indices, dtype=np.float64) * h,
        miss_m=miss,
        peak_thrust_newton=float(thrust.max()),
        energy_thrust_integral_ns=e_thrust,
        energy_hover_deviation=e_dev,
        end_speed_m_s=float(np.linalg.norm(velocity_ned_m_s[-1])),
        compute_time_s=compute_time_s,
        config=config,
        findings=check(traj, config.limits),
        stretch_factor=stretch_factor,
        cost=cost,
        solver=solver,
        waypoint_penalties=np.zeros(0) if waypoint_penalties is None else waypoint_penalties,
        terminal_penalty=terminal_penalty,
        objective=objective,
        problem=problem,
        peak_trace=peak_trace,
    )
