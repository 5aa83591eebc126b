"""The peak objective (default): exact solution of its final re-weighted problem, lower peak.

Oracles: the sparse KKT of :mod:`mission.traj.kkt` (solves the final time-varying-weight problem
in the paper's 12-state form, sharing only ``discretize``), and a second-order cone program in
cvxpy/Clarabel written here from scratch (its own ZOH by ``scipy.linalg.expm``) for the lowest
peak thrust any trajectory through the same waypoints with no more snap energy can have.
"""

from __future__ import annotations

from dataclasses import replace

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.traj import TrajConfig, TrajWeights, generate
from mission.traj.kkt import solve_banded, solve_sparse_oracle
from mission.traj.riccati import cost, solve_riccati
from mission.types import Waypoints

INDOOR = np.array(
    [(0.6, 1.3, -1.0), (1.6, 2.6, -1.2), (2.2, 4.4, -1.25), (4.5, 4.2, -1.4), (6.6, 2.2, -1.0)]
)


def _rel_err(x: np.ndarray, ref: np.ndarray) -> float:
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-300)
    return float(np.max(np.abs(x - ref) / scale))


def _snap_energy(res) -> float:
    s = res.trajectory.snap_ned_m_s4[:-1]
    return float(res.config.h_s * np.sum(s**2))


def _random_set(rng: np.random.Generator, k: int, cube: float, speed: float) -> Waypoints:
    p = rng.uniform(0.0, cube, (k, 3))
    p[:, 2] -= cube
    seg = np.maximum(np.linalg.norm(np.diff(p, axis=0), axis=1) / speed, 0.5)
    return Waypoints(p, np.concatenate(([0.0], np.cumsum(seg))))


@pytest.mark.parametrize("terminal_rest", [True, False])
def test_final_reweighted_problem_matches_sparse_kkt_oracle(terminal_rest: bool) -> None:
    """generate()'s samples are the exact optimum of the problem it reports (default S)."""
    res = generate(Waypoints(INDOOR), TrajConfig(terminal_rest=terminal_rest))
    prob = res.problem
    assert res.objective == "peak" and prob is not None and prob.accel_weights is not None
    assert res.peak_trace is not None and res.peak_trace.iterations >= 1
    assert np.count_nonzero(prob.accel_weights) > 0  # really re-weighted, time-varying
    assert np.unique(prob.accel_weights).size > 1
    xo, uo = solve_sparse_oracle(prob, regularised=True)
    tr = res.trajectory
    states = np.stack(
        (tr.position_ned_m, tr.velocity_ned_m_s, tr.acceleration_ned_m_s2, tr.jerk_ned_m_s3),
        axis=1,
    )
    # default (terminal rest): measured ~1.4e-10; the paper's free end leaves the last P
    # without the rest penalty and the sweep keeps fewer digits there (measured 4.2e-9)
    tol = 1e-9 if terminal_rest else 1e-8
    assert _rel_err(states, xo) <= tol
    assert _rel_err(tr.snap_ned_m_s4[:-1], uo[:-1]) <= tol
    assert res.cost == pytest.approx(cost(prob, xo, uo), rel=1e-9)
    # and the banded KKT solves the same time-varying-weight problem
    xb, _ = solve_banded(prob)
    assert _rel_err(xb, xo) <= 1e-9


def test_time_varying_riccati_matches_oracle_on_random_weights(rng: np.random.Generator) -> None:
    """The compiled sweep with per-sample acceleration weights and targets, 1e-9 at S = 1e8."""
    res = generate(_random_set(rng, 6, 20.0, 2.0))
    prob = res.problem
    assert prob is not None
    n = prob.n_steps
    for _ in range(2):
        p = replace(
            prob,
            accel_weights=rng.uniform(0.0, 1e3, n + 1) * (rng.uniform(size=n + 1) < 0.3),
            accel_target=rng.normal(size=(n + 1, 3)) * 3.0,
        )
        x, u = solve_riccati(p)
        xo, uo = solve_sparse_oracle(p, regularised=True)
        assert _rel_err(x, xo) <= 1e-9
        assert _rel_err(u[:-1], uo[:-1]) <= 1e-9


def test_peak_lower_and_smoother_than_snap_objective_on_indoor() -> None:
    peak = generate(Waypoints(INDOOR))
    snap = generate(Waypoints(INDOOR), objective="snap")
    assert snap.objective == "snap" and snap.problem is not None
    assert snap.problem.accel_weights is None  # the paper's Problem 2, constant Q
    assert peak.peak_thrust_newton < snap.peak_thrust_newton
    assert _snap_energy(peak) <= _snap_energy(snap)
    assert peak.max_miss_m < 1e-3 and peak.end_speed_m_s < 1e-3
    m = peak.metrics()
    assert m["objective"] == "peak"
    assert m["snap_objective_peak_thrust_newton"] == pytest.approx(snap.peak_thrust_newton)


def test_free_end_and_hard_waypoints_with_peak_objective() -> None:
    wps = Waypoints(INDOOR)
    free = generate(wps, TrajConfig(terminal_rest=False))
    rest = generate(wps)
    assert free.max_miss_m < 1e-3
    assert free.end_speed_m_s > 100 * rest.end_speed_m_s
    hard = generate(wps, TrajConfig(weights=TrajWeights(s=np.inf, s_terminal=np.inf)))
    assert hard.solver == "banded" and hard.max_miss_m < 1e-9
    assert hard.problem is not None and hard.problem.accel_weights is not None
    for arr in (
        hard.trajectory.velocity_ned_m_s,
        hard.trajectory.acceleration_ned_m_s2,
        hard.trajectory.jerk_ned_m_s3,
    ):
        assert np.abs(arr[-1]).max() < 1e-9


waypoint_sets = st.integers(min_value=2, max_value=9).flatmap(
    lambda k: st.lists(
        st.tuples(*[st.floats(-15.0, 15.0, allow_nan=False, allow_infinity=False)] * 3),
        min_size=k,
        max_size=k,
    )
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=waypoint_sets, speed=st.floats(0.5, 4.0), rest=st.booleans())
def test_property_peak_never_above_snap_objective(
    points: list[tuple[float, float, float]], speed: float, rest: bool
) -> None:
    """The honest property: the default's peak is <= the paper's objective's, at no more snap
    energy, and its waypoint miss stays < 1 mm (the chosen iterate is never worse: the snap
    objective's solution is itself a candidate)."""
    cfg = TrajConfig(speed_m_s=speed, terminal_rest=rest)
    p = np.array(points, dtype=np.float64)
    peak = generate(Waypoints(p), cfg)
    snap = generate(Waypoints(p), cfg, objective="snap")
    tol = 1e-6 * snap.peak_thrust_newton
    assert peak.peak_thrust_newton <= snap.peak_thrust_newton + tol
    assert _snap_energy(peak) <= _snap_energy(snap) * (1 + 1e-6) + 1e-12
    assert peak.max_miss_m < 1e-3
    if rest:
        assert peak.end_speed_m_s < 1e-3


def _zoh(h: float) -> tuple[np.ndarray, np.ndarray]:
    m = np.zeros((5, 5))
    m[:3, 1:4] = np.eye(3)
    m[3, 4] = 1.0
    e = scipy.linalg.expm(m * h)
    return e[:4, :4], e[:4, 4:]


def _socp_min_peak(res, pos: np.ndarray, energy: float) -> float:
    """min max_i m ||a_i - g e3|| s.t. same x0, waypoints (hard), rest, h sum ||u||^2 <= energy."""
    cfg = res.config
    tr = res.trajectory
    h, g, m = cfg.h_s, cfg.gravity_m_s2, cfg.mass_kg
    idx = tr.waypoint_indices
    n = int(idx[-1])
    ad, bd = _zoh(h)
    xs = [cp.Variable((4, n + 1)) for _ in range(3)]
    us = [cp.Variable((1, n)) for _ in range(3)]
    t = cp.Variable()
    cons = []
    x0 = np.stack(
        (
            tr.position_ned_m[0],
            tr.velocity_ned_m_s[0],
            tr.acceleration_ned_m_s2[0],
            tr.jerk_ned_m_s3[0],
        )
    )
    for c in range(3):
        cons += [(xs[c][:, 1:] - ad @ xs[c][:, :-1] - bd @ us[c]) / h == 0]
        cons += [xs[c][:, 0] == x0[:, c], xs[c][0, idx] == pos[:, c], xs[c][1:, n] == 0]
    acc = cp.vstack([xs[0][2], xs[1][2], xs[2][2] - g])
    cons += [cp.norm(acc, 2, axis=0) <= t]
    cons += [cp.norm(cp.hstack(us), 2) <= np.sqrt(energy / h)]
    cp.Problem(cp.Minimize(t), cons).solve(solver=cp.CLARABEL)
    return m * float(t.value)


def test_cvxpy_lower_bound_is_below_default_peak_and_close() -> None:
    """An independent SOCP (Clarabel): no trajectory with our snap energy has a lower peak than
    the bound; ours is within the bench's p90 target (1.6x) of it in excess over hover."""
    wps = Waypoints(INDOOR[:4], np.array([0.0, 1.6, 3.2, 5.5]))
    res = generate(wps)
    energy = _snap_energy(res)
    bound = _socp_min_peak(res, INDOOR[:4], energy)
    hover = res.config.mass_kg * res.config.gravity_m_s2
    assert bound <= res.peak_thrust_newton * (1 + 1e-6)
    assert res.peak_thrust_newton - hover <= 1.6 * (bound - hover)
    snap = generate(wps, objective="snap")
    assert snap.peak_thrust_newton - hover > res.peak_thrust_newton - hover
