"""Baseline trajectories through the same waypoints, times and samples as the optimal one.

* :func:`cubic_spline` -- ``scipy.interpolate.CubicSpline`` with ``bc_type="not-a-knot"`` (MATLAB's
  ``spline`` default, the paper's likely comparison) or ``"clamped"`` (zero end velocities).
* :func:`min_snap` -- the classic piecewise-polynomial minimum-snap trajectory (Mellinger &
  Kumar 2011; as in RotorPy and mav_trajectory_generation): one 7th-order polynomial per segment,
  minimising ``sum_i int snap^2 dt`` subject to the waypoint positions, rest (v = a = j = 0) at
  both ends (or the configured initial state) and continuity of v, a, j and snap at interior
  waypoints, solved as one equality-constrained QP (its KKT system) with the three axes as
  three right-hand sides.

All of them are sampled at ``t = n h`` on the optimal trajectory's grid, with the waypoints at the
same sample indices, and get the same thrust formula (eq. 22) and figures via
:func:`mission.traj.result.build_result`.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Literal

import numpy as np
import scipy.interpolate
import scipy.linalg
from numpy.typing import NDArray

from mission.errors import PlanningError
from mission.traj.config import TrajConfig
from mission.traj.generator import Schedule, make_schedule, yaw_profile
from mission.traj.result import TrajectoryResult, build_result
from mission.types import Waypoints

FloatArray = NDArray[np.float64]

_ORDER = 8  # coefficients of a 7th-order polynomial


def _knots(sched: Schedule) -> tuple[FloatArray, FloatArray]:
    """Knot times and positions; the start state is a knot at t = 0 if waypoint 1 is later."""
    t, p = sched.times_s, sched.positions_ned_m
    if sched.indices[0] > 0:
        t = np.concatenate(([0.0], t))
        p = np.vstack((sched.x0[0], p))
    return t, p


def cubic_spline(
    waypoints: Waypoints,
    config: TrajConfig | None = None,
    bc_type: Literal["not-a-knot", "clamped", "natural"] = "not-a-knot",
) -> TrajectoryResult:
    """Cubic-spline baseline (scipy ``CubicSpline``), sampled on the optimal trajectory's grid.

    With a single knot the result is a rest at it. Snap of a cubic is zero between knots (it is
    a sum of impulses at the knots, which sampling cannot show), so ``snap`` is reported as 0.
    """
    config = TrajConfig() if config is None else config
    t0 = time.perf_counter()
    sched = make_schedule(waypoints, config)
    n = sched.n_steps + 1
    t = np.arange(n, dtype=np.float64) * config.h_s
    kt, kp = _knots(sched)
    if kt.size == 1:
        derivs = [np.repeat(kp, n, axis=0)] + [np.zeros((n, 3))] * 3
    else:
        spline = scipy.interpolate.CubicSpline(kt, kp, axis=0, bc_type=bc_type)
        derivs = [spline(t, nu) for nu in range(4)]
    name = "cubic_spline_" + bc_type.replace("-", "_")
    return build_result(
        method=name,
        solver="scipy",
        config=config,
        position_ned_m=derivs[0],
        velocity_ned_m_s=derivs[1],
        acceleration_ned_m_s2=derivs[2],
        jerk_ned_m_s3=derivs[3],
        snap_ned_m_s4=np.zeros((n, 3)),
        waypoints_ned_m=sched.positions_ned_m,
        waypoint_indices=sched.indices,
        yaw_rad=yaw_profile(sched, n, config.h_s),
        compute_time_s=time.perf_counter() - t0,
    )


def _deriv_row(order: int, tau: float, seg_t: float) -> FloatArray:
    """Row ``c -> d^order p / dt^order`` at normalised time ``tau`` of a segment of length T."""
    row = np.zeros(_ORDER)
    for k in range(order, _ORDER):
        row[k] = math.perm(k, order) * tau ** (k - order)
    return row / seg_t**order


def _snap_hessian() -> FloatArray:
    """``H`` with ``int_0^1 (d^4 p / d tau^4)^2 d tau = c' H c`` for ``p = sum c_k tau^k``."""
    hess = np.zeros((_ORDER, _ORDER))
    for k in range(4, _ORDER):
        for m in range(4, _ORDER):
            hess[k, m] = math.perm(k, 4) * math.perm(m, 4) / (k + m - 7)
    return hess


def min_snap_coefficients(
    knot_times_s: FloatArray, knot_positions: FloatArray, start_state: FloatArray | None = None
) -> FloatArray:
    """Coefficients (M, 8, 3) of the minimum-snap piecewise polynomial (normalised time).

    Segment ``i`` is ``p(t) = sum_k c[i, k] tau^k`` with ``tau = (t - t_i) / T_i``. The QP
    ``min sum_i T_i^-7 c_i' H c_i`` s.t. ``E c = d`` is solved through its KKT system.

    Parameters
    ----------
    knot_times_s : (M+1,) strictly increasing.
    knot_positions : (M+1, 3).
    start_state : (4, 3) rows p, v, a, j at the first knot (default rest); end is rest.
    """
    kt = np.asarray(knot_times_s, dtype=np.float64)
    kp = np.asarray(knot_positions, dtype=np.float64)
    m = kt.size - 1
    seg = np.diff(kt)
    n_var = _ORDER * m
    hess = np.zeros((n_var, n_var))
    h1 = _snap_hessian()
    for i in range(m):
        sl = slice(_ORDER * i, _ORDER * (i + 1))
        hess[sl, sl] = h1 / seg[i] ** 7
    rows: list[FloatArray] = []
    rhs: list[FloatArray] = []

    def add(parts: list[tuple[int, FloatArray]], value: FloatArray) -> None:
        row = np.zeros(n_var)
        for i, r in parts:
            row[_ORDER * i : _ORDER * (i + 1)] += r
        rows.append(row)
        rhs.append(value)

    x0 = np.zeros((4, 3)) if start_state is None else np.asarray(start_state, dtype=np.float64)
    zero = np.zeros(3)
    for d in range(4):  # start: p and v, a, j of the start state
        add([(0, _deriv_row(d, 0.0, seg[0]))], kp[0] if d == 0 else x0[d])
    for d in range(4):  # end: p, then rest
        add([(m - 1, _deriv_row(d, 1.0, seg[-1]))], kp[-1] if d == 0 else zero)
    for i in range(m - 1):  # interior knot between segment i and i + 1
        add([(i, _deriv_row(0, 1.0, seg[i]))], kp[i + 1])
        add([(i + 1, _deriv_row(0, 0.0, seg[i + 1]))], kp[i + 1])
        for d in range(1, 5):  # continuity of v, a, j, snap
            add([(i, _deriv_row(d, 1.0, seg[i])), (i + 1, -_deriv_row(d, 0.0, seg[i + 1]))], zero)
    eq = np.vstack(rows)
    # The optimum does not change when the cost is scaled; scaling it to O(1) keeps the KKT
    # matrix well conditioned when segment times (and so T^-7) differ by orders of magnitude.
    hess /= np.abs(hess).max()
    kkt = np.block([[hess, eq.T], [eq, np.zeros((eq.shape[0], eq.shape[0]))]])
    b = np.vstack((np.zeros((n_var, 3)), np.vstack(rhs)))
    # Symmetric Ruiz equilibration D K D: the T^-r factors of the rows and the T^-7 of the cost
    # span many orders of magnitude when segment times differ; scaling keeps LAPACK accurate.
    ruiz = np.ones(kkt.shape[0])
    for _ in range(20):
        row_max = np.sqrt(np.abs(kkt * ruiz[:, None] * ruiz[None, :]).max(axis=1))
        ruiz /= np.where(row_max > 0.0, row_max, 1.0)
    scaled = kkt * ruiz[:, None] * ruiz[None, :]
    rhs_s = ruiz[:, None] * b
    with warnings.catch_warnings():
        # LAPACK's rcond estimate is pessimistic for very uneven segment times; the residual
        # check below (after one step of iterative refinement) is what decides.
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        lu = scipy.linalg.lu_factor(scaled, check_finite=False)
        sol_s = scipy.linalg.lu_solve(lu, rhs_s, check_finite=False)
        sol_s += scipy.linalg.lu_solve(lu, rhs_s - scaled @ sol_s, check_finite=False)
    resid = np.abs(scaled @ sol_s - rhs_s).max() / max(1.0, np.abs(rhs_s).max())
    if not np.isfinite(resid) or resid > 1e-8:
        raise PlanningError(f"min-snap KKT solve is inaccurate (residual {resid:.1e})")
    sol = ruiz[:, None] * sol_s
    return sol[:n_var].reshape(m, _ORDER, 3)


def sample_polynomials(
    knot_times_s: FloatArray, coeffs: FloatArray, t_s: FloatArray
) -> list[FloatArray]:
    """Position and its first four derivatives (each (K, 3)) of piecewise polynomials at t."""
    kt = np.asarray(knot_times_s, dtype=np.float64)
    seg = np.diff(kt)
    i = np.clip(np.searchsorted(kt, t_s, side="right") - 1, 0, seg.size - 1)
    tau = (t_s - kt[i]) / seg[i]
    out = []
    for d in range(5):
        val = np.zeros((t_s.size, 3))
        for k in range(d, _ORDER):
            val += (math.perm(k, d) * tau ** (k - d))[:, None] * coeffs[i, k, :]
        out.append(val / (seg[i] ** d)[:, None])
    return out


def min_snap(waypoints: Waypoints, config: TrajConfig | None = None) -> TrajectoryResult:
    """Minimum-snap polynomial baseline (Mellinger & Kumar), sampled on the same grid."""
    config = TrajConfig() if config is None else config
    t0 = time.perf_counter()
    sched = make_schedule(waypoints, config)
    n = sched.n_steps + 1
    t = np.arange(n, dtype=np.float64) * config.h_s
    kt, kp = _knots(sched)
    if kt.size == 1:
        derivs = [np.repeat(kp, n, axis=0)] + [np.zeros((n, 3))] * 4
    else:
        coeffs = min_snap_coefficients(kt, kp, sched.x0)
        derivs = sample_polynomials(kt, coeffs, t)
    return build_result(
        method="min_snap",
        solver="kkt",
        config=config,
        position_ned_m=derivs[0],
        velocity_ned_m_s=derivs[1],
        acceleration_ned_m_s2=derivs[2],
        jerk_ned_m_s3=derivs[3],
        snap_ned_m_s4=derivs[4],
        waypoints_ned_m=sched.positions_ned_m,
        waypoint_indices=sched.indices,
        yaw_rad=yaw_profile(sched, n, config.h_s),
        compute_time_s=time.perf_counter() - t0,
    )


def all_baselines(waypoints: Waypoints, config: TrajConfig | None = None) -> list[TrajectoryResult]:
    """Not-a-knot spline, clamped spline and min-snap, in that order."""
    return [
        cubic_spline(waypoints, config, "not-a-knot"),
        cubic_spline(waypoints, config, "clamped"),
        min_snap(waypoints, config),
    ]
