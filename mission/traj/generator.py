"""Public entry point: waypoints -> discrete-time optimal trajectory (paper Section III)."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from mission.errors import InputError, PlanningError
from mission.traj import kkt
from mission.traj.config import Objective, TrajConfig
from mission.traj.peak import PeakTrace, reweight
from mission.traj.result import TrajectoryResult, build_result
from mission.traj.riccati import LqProblem, cost, solve_riccati
from mission.traj.timing import allocate_times
from mission.types import Waypoints

FloatArray = NDArray[np.float64]

#: Longest horizon accepted (samples); beyond this memory, not math, is the limit.
MAX_STEPS = 2_000_000


@dataclass(frozen=True, slots=True)
class Schedule:
    """Waypoints placed on the time grid: what every method (optimal or baseline) interpolates.

    Attributes
    ----------
    positions_ned_m : (k, 3) waypoints.
    times_s : (k,) due times on the grid, ``indices * h``.
    indices : (k,) sample indices m_j; ``indices[-1] = N``.
    x0 : (4, 3) initial state (rows p, v, a, j).
    yaw_rad : (k,) or None.
    """

    positions_ned_m: FloatArray
    times_s: FloatArray
    indices: NDArray[np.int64]
    x0: FloatArray
    yaw_rad: FloatArray | None

    @property
    def n_steps(self) -> int:
        """Horizon N = m_k."""
        return int(self.indices[-1])


def _check_waypoints(waypoints: Waypoints) -> FloatArray:
    if not isinstance(waypoints, Waypoints):
        raise InputError(f"waypoints must be mission.types.Waypoints, got {type(waypoints)!r}")
    p = waypoints.position_ned_m
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise InputError(f"waypoints must be a (k, 3) array with k >= 1, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError("waypoints contain NaN or inf; give finite NED metres")
    return p


def make_schedule(waypoints: Waypoints, config: TrajConfig, time_scale: float = 1.0) -> Schedule:
    """Validate the inputs, allocate or check times, and round them to sample indices.

    When ``waypoints.times_s`` is None, times come from :func:`allocate_times`. A single
    waypoint due at t = 0 becomes a rest of ``min_segment_time_s`` at it. ``time_scale``
    multiplies all times (used by the feasibility stretch).
    """
    config.validate()
    p = _check_waypoints(waypoints)
    k = p.shape[0]
    if config.initial_state_ned is None:
        x0 = np.zeros((4, 3))
        x0[0] = p[0]
    else:
        x0 = np.array(config.initial_state_ned, dtype=np.float64)
    if waypoints.times_s is None:
        times = allocate_times(
            p, config.speed_m_s, config.accel_m_s2, config.min_segment_time_s, x0[0]
        )
    else:
        times = np.asarray(waypoints.times_s, dtype=np.float64)
        if times.shape != (k,):
            raise InputError(f"times must have one entry per waypoint ({k}), got {times.shape}")
        if not np.all(np.isfinite(times)):
            raise InputError("times contain NaN or inf")
        if times[0] < 0.0:
            raise InputError(f"times must start at t >= 0 s, got {times[0]}")
        if k > 1 and np.any(np.diff(times) <= 0.0):
            raise InputError("times must be strictly increasing (one per waypoint, in seconds)")
    times = times * float(time_scale)
    if times[-1] <= 0.0:
        times = np.array([config.min_segment_time_s * float(time_scale)])
    indices = np.rint(times / config.h_s).astype(np.int64)
    if k > 1 and np.any(np.diff(indices) <= 0):
        raise InputError(
            f"two waypoint times are closer than h = {config.h_s} s; use a smaller --h "
            "or space the times out"
        )
    if indices[-1] < 1:
        raise InputError(f"the last waypoint is due before the first step h = {config.h_s} s")
    if indices[-1] > MAX_STEPS:
        raise InputError(
            f"horizon of {indices[-1]} steps exceeds {MAX_STEPS}; use a larger h or fewer waypoints"
        )
    yaw = None if waypoints.yaw_rad is None else np.asarray(waypoints.yaw_rad, dtype=np.float64)
    if yaw is not None and (yaw.shape != (k,) or not np.all(np.isfinite(yaw))):
        raise InputError(f"yaw must have one finite entry per waypoint ({k})")
    return Schedule(p, np.multiply(indices, config.h_s, dtype=np.float64), indices, x0, yaw)


def lq_problem(schedule: Schedule, config: TrajConfig) -> LqProblem:
    """Problem 2 for a schedule (per-axis weights; see :mod:`mission.traj.riccati`)."""
    w = config.weights
    s_t = np.zeros((4, 4))
    if config.terminal_rest:
        s_t = np.diag([0.0, w.s_terminal, w.s_terminal, w.s_terminal])
    k = schedule.positions_ned_m.shape[0]
    return LqProblem(
        h_s=config.h_s,
        q_axis=w.q_matrix(),
        r=float(w.r),
        n_steps=schedule.n_steps,
        waypoint_indices=schedule.indices,
        waypoint_weights=np.full(k, float(w.s)),
        waypoint_positions=schedule.positions_ned_m,
        terminal_weight=s_t,
        terminal_target=np.zeros((4, 3)),
        x0=schedule.x0,
    )


def yaw_profile(schedule: Schedule, n_samples: int, h_s: float) -> FloatArray | None:
    """Piecewise-linear (unwrapped) yaw between waypoint times, or None without yaw."""
    if schedule.yaw_rad is None:
        return None
    t = np.arange(n_samples) * h_s
    yaw = np.unwrap(schedule.yaw_rad)
    return np.asarray(np.interp(t, schedule.times_s, yaw), dtype=np.float64)


def _solve(problem: LqProblem, config: TrajConfig) -> tuple[FloatArray, FloatArray, str]:
    max_pen = max(float(problem.waypoint_weights.max()), float(problem.terminal_weight.max()))
    solver = config.resolved_solver(max_pen)
    if solver == "riccati" and not np.isfinite(max_pen):
        raise PlanningError("hard constraints (S = inf) need solver='banded' or 'auto'")
    if solver == "riccati":
        states, snap = solve_riccati(problem)
    else:
        states, snap = kkt.solve_banded(problem)
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(snap))):
        raise PlanningError(
            "the trajectory solve produced non-finite values; lower S/R or use solver='banded'"
        )
    return states, snap, solver


def solve_adapted(
    problem: LqProblem,
    config: TrajConfig,
    first: tuple[FloatArray, FloatArray, str] | None = None,
) -> tuple[LqProblem, FloatArray, FloatArray, str]:
    """Solve Problem 2; with ``config.adapt_penalties`` raise S_j / S_T where misses are large.

    The miss at waypoint j falls like 1/S_j, so a waypoint missed by ``miss`` gets
    ``S_j *= clip(2 miss / tol, 2, 1e4)``; the terminal-rest weight likewise from the final
    speed. At most 4 extra solves; S/R never exceeds ``config.max_penalty_over_r``.
    Returns the problem actually solved (its weights), states, snap and the solver name.
    ``first`` is the already known solution of ``problem`` (skips the first solve).
    """
    states, snap, solver = _solve(problem, config) if first is None else first
    if not config.adapt_penalties:
        return problem, states, snap, solver
    cap = config.max_penalty_over_r * problem.r
    for _ in range(4):
        miss = np.linalg.norm(
            states[problem.waypoint_indices, 0, :] - problem.waypoint_positions, axis=1
        )
        end_speed = float(np.linalg.norm(states[-1, 1, :]))
        s_j = problem.waypoint_weights.copy()
        # x_0 is fixed, so a penalty at index 0 cannot move anything: never raise it
        movable = problem.waypoint_indices > 0
        bad = (miss > config.miss_tolerance_m) & (s_j > 0.0) & (s_j < cap) & movable
        s_t = problem.terminal_weight.copy()
        rest_bad = bool(
            config.terminal_rest and end_speed > config.rest_tolerance_m_s and 0.0 < s_t.max() < cap
        )
        if not bad.any() and not rest_bad:
            break
        s_j[bad] = np.minimum(
            cap, s_j[bad] * np.clip(2.0 * miss[bad] / config.miss_tolerance_m, 2.0, 1e4)
        )
        if rest_bad:
            s_t = np.minimum(
                cap, s_t * float(np.clip(2.0 * end_speed / config.rest_tolerance_m_s, 2.0, 1e4))
            )
        problem = replace(problem, waypoint_weights=s_j, terminal_weight=s_t)
        states, snap, solver = _solve(problem, config)
    return problem, states, snap, solver


def solve_objective(
    problem: LqProblem, config: TrajConfig
) -> tuple[LqProblem, FloatArray, FloatArray, str, PeakTrace | None]:
    """Problem 2 (``objective="snap"``) or its peak re-weighting (``"peak"``, the default).

    The peak objective starts from the adapted Problem-2 solution, re-weights it
    (:func:`mission.traj.peak.reweight`) and, if the chosen iterate misses a waypoint or the
    rest by more than the tolerances, raises its penalties as :func:`solve_adapted` does.
    Returns the problem whose exact solution the states are, states, snap, solver and trace.
    """
    problem, states, snap, solver = solve_adapted(problem, config)
    if config.objective == "snap":
        return problem, states, snap, solver, None
    used = [solver]

    def solve(p: LqProblem) -> tuple[FloatArray, FloatArray]:
        x, u, name = _solve(p, config)
        used.append(name)
        return x, u

    problem, states, snap, trace = reweight(
        problem, states, snap, solve, config.mass_kg, config.gravity_m_s2, config.peak
    )
    if trace.iterations > 0 and problem.accel_weights is not None:
        max_pen = max(float(problem.waypoint_weights.max()), float(problem.terminal_weight.max()))
        first = (states, snap, config.resolved_solver(max_pen))
        problem, states, snap, solver = solve_adapted(problem, config, first)
    return problem, states, snap, solver, trace


def _solve_once(
    waypoints: Waypoints, config: TrajConfig, scale: float
) -> TrajectoryResult:
    t_start = time.perf_counter()
    sched = make_schedule(waypoints, config, scale)
    problem, states, snap, solver, trace = solve_objective(lq_problem(sched, config), config)
    elapsed = time.perf_counter() - t_start
    n = states.shape[0]
    return build_result(
        method="optimal",
        solver=solver,
        config=config,
        position_ned_m=states[:, 0, :],  # Trajectory stores contiguous copies
        velocity_ned_m_s=states[:, 1, :],
        acceleration_ned_m_s2=states[:, 2, :],
        jerk_ned_m_s3=states[:, 3, :],
        snap_ned_m_s4=snap,
        waypoints_ned_m=sched.positions_ned_m,
        waypoint_indices=sched.indices,
        yaw_rad=yaw_profile(sched, n, config.h_s),
        compute_time_s=elapsed,
        stretch_factor=scale,
        cost=cost(problem, states, snap),
        waypoint_penalties=problem.waypoint_weights,
        terminal_penalty=float(problem.terminal_weight.max()),
        objective=config.objective,
        problem=problem,
        peak_trace=trace,
    )


def generate(
    waypoints: Waypoints, config: TrajConfig | None = None, objective: Objective | None = None
) -> TrajectoryResult:
    """The discrete-time optimal trajectory through ``waypoints`` (Problem 2, eqs. 8-22).

    By default (``objective="peak"``) Problem 2 is re-weighted per problem to lower the peak
    thrust (eq. 22) at no more snap energy (:mod:`mission.traj.peak`); ``objective="snap"`` is
    the paper's Problem 2 exactly, with the constant weights of ``config``.

    Parameters
    ----------
    waypoints : k >= 1 NED waypoints, optionally with strictly increasing times (s). Without
        times they are allocated from segment lengths (trapezoidal speed profile, see
        :mod:`mission.traj.timing`).
    config : weights, step, mass, limits; defaults to :class:`TrajConfig()`.
    objective : ``"peak"`` or ``"snap"``; overrides ``config.objective`` when given (the
        returned ``result.config`` then carries it).

    Returns
    -------
    TrajectoryResult with the samples, misses, thrust and energy figures and feasibility
    findings. With ``config.stretch_to_feasible`` the waypoint times are scaled by the smallest
    factor (within 1 %) that makes the check pass; the factor is ``result.stretch_factor``.

    Raises
    ------
    InputError : malformed waypoints, times or configuration.
    PlanningError : the stretch cannot make it feasible within ``config.max_stretch``.
    """
    config = TrajConfig() if config is None else config
    if objective is not None:
        if objective not in ("peak", "snap"):
            raise InputError(f"objective must be peak or snap, got {objective!r}")
        config = replace(config, objective=objective)
    result = _solve_once(waypoints, config, 1.0)
    if not config.stretch_to_feasible or result.feasible:
        return result
    lo, hi = 1.0, 1.0
    best: TrajectoryResult | None = None
    while hi < config.max_stretch:
        lo, hi = hi, min(hi * 1.5, config.max_stretch)
        cand = _solve_once(waypoints, config, hi)
        if cand.feasible:
            best = cand
            break
    if best is None:
        kinds = ", ".join(f.message for f in result.findings)
        raise PlanningError(
            f"not feasible even with times stretched x{config.max_stretch:g} ({kinds}); "
            "raise the limits or max_stretch"
        )
    while hi / lo > 1.01:
        mid = np.sqrt(lo * hi)
        cand = _solve_once(waypoints, config, mid)
        if cand.feasible:
            best, hi = cand, mid
        else:
            lo = mid
    return replace(best, config=config)
