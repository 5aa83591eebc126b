"""The Riccati sweep against independent solves of the same Problem 2 (sparse/banded KKT)."""

from __future__ import annotations

import numpy as np
import pytest

from mission.traj.kkt import solve_banded, solve_sparse_oracle
from mission.traj.riccati import LqProblem, cost, solve_riccati, solve_riccati_numpy_12


def _problem(
    rng: np.random.Generator,
    s: float,
    r: float = 1.0,
    n: int = 300,
    k: int = 4,
    q_diag: tuple[float, ...] = (0.0, 2.0, 5.0, 1.0),
    rest: bool = True,
    random_x0: bool = False,
) -> LqProblem:
    idx = np.sort(rng.choice(np.arange(1, n), size=k - 1, replace=False))
    idx = np.concatenate((idx, [n])).astype(np.int64)
    y = rng.uniform(-5.0, 5.0, (k, 3))
    x0 = rng.normal(size=(4, 3)) if random_x0 else np.zeros((4, 3))
    s_t = np.diag([0.0, s, s, s]) if rest else np.zeros((4, 4))
    return LqProblem(
        h_s=0.01,
        q_axis=np.diag(q_diag),
        r=r,
        n_steps=n,
        waypoint_indices=idx,
        waypoint_weights=np.full(k, s),
        waypoint_positions=y,
        terminal_weight=s_t,
        terminal_target=np.zeros((4, 3)),
        x0=x0,
    )


def _rel_err(x: np.ndarray, ref: np.ndarray) -> float:
    """Largest error per state component relative to that component's largest magnitude."""
    scale = np.maximum(np.abs(ref).max(axis=0), 1e-300)
    return float(np.max(np.abs(x - ref) / scale))


@pytest.mark.parametrize("s_over_r", [1.0, 1e2, 1e4])
@pytest.mark.parametrize("rest", [True, False])
def test_riccati_matches_sparse_kkt_oracle(
    rng: np.random.Generator, s_over_r: float, rest: bool
) -> None:
    for r in (1.0, 0.01):
        prob = _problem(rng, s=s_over_r * r, r=r, rest=rest, random_x0=True)
        x, u = solve_riccati(prob)
        xo, uo = solve_sparse_oracle(prob)
        assert _rel_err(x, xo) <= 1e-8
        assert _rel_err(u[:-1], uo[:-1]) <= 1e-8
        c, co = cost(prob, x, u), cost(prob, xo, uo)
        assert abs(c - co) <= 1e-9 * abs(co)


def test_riccati_is_optimal_against_perturbations(rng: np.random.Generator) -> None:
    """Any other snap sequence (rolled out through the same dynamics) costs more."""
    from mission.traj.model import discretize

    prob = _problem(rng, s=1e3)
    x, u = solve_riccati(prob)
    c_opt = cost(prob, x, u)
    a, b = discretize(prob.h_s)
    for _ in range(5):
        du = rng.normal(size=u.shape) * 1e-2
        du[-1] = 0.0
        up = u + du
        xp = np.empty_like(x)
        xp[0] = prob.x0
        for i in range(prob.n_steps):
            xp[i + 1] = a @ xp[i] + b @ up[i][None, :]
        assert cost(prob, xp, up) > c_opt


def test_compiled_sweep_equals_numpy_12_state_paper_form(rng: np.random.Generator) -> None:
    prob = _problem(rng, s=1e6, random_x0=True)
    x, u = solve_riccati(prob)
    x12, u12 = solve_riccati_numpy_12(prob)
    assert _rel_err(x, x12) <= 1e-9
    assert _rel_err(u[:-1], u12[:-1]) <= 1e-9


@pytest.mark.parametrize("s", [1e4, 1e8, 1e12])
def test_banded_kkt_matches_regularised_sparse_oracle(rng: np.random.Generator, s: float) -> None:
    prob = _problem(rng, s=s, n=800, k=6, random_x0=True)
    xb, ub = solve_banded(prob)
    xo, uo = solve_sparse_oracle(prob, regularised=True)
    assert _rel_err(xb, xo) <= 1e-9
    assert abs(cost(prob, xb, ub) - cost(prob, xo, uo)) <= 1e-9 * cost(prob, xo, uo)


def test_large_s_riccati_degrades_gracefully_banded_stays_exact(rng: np.random.Generator) -> None:
    """Documented behaviour: Riccati error grows ~ eps * S/R; the banded KKT does not."""
    errs = []
    for s in (1e4, 1e8, 1e12):
        prob = _problem(rng, s=s, n=3000, k=5)
        x, _ = solve_riccati(prob)
        xb, _ = solve_banded(prob)
        xo, _ = solve_sparse_oracle(prob, regularised=True)
        assert _rel_err(xb, xo) <= 1e-9
        err = _rel_err(x, xo)
        assert np.isfinite(err)
        errs.append(err)
        # waypoints are met to about 1/S however the sweep rounds
        assert np.max(np.abs(x[prob.waypoint_indices, 0] - prob.waypoint_positions)) < 1e3 / s
    assert errs[0] <= 1e-8
    assert errs[1] <= 2e-9  # at the default S = 1e8 (measured 5.7e-10 on this draw)


def test_zero_penalty_and_free_end_is_rest(rng: np.random.Generator) -> None:
    """With S = 0 and no terminal weight the optimum from rest is to stay at rest (u = 0)."""
    prob = _problem(rng, s=0.0, rest=False)
    x, u = solve_riccati(prob)
    assert np.max(np.abs(u)) == 0.0
    assert np.max(np.abs(x)) == 0.0


@pytest.mark.parametrize("s", [1e4, 1e8])
def test_time_varying_acceleration_weights_match_oracle(rng: np.random.Generator, s: float) -> None:
    """The sweep with per-sample acceleration weights/targets (the peak objective's problems)."""
    from dataclasses import replace

    for _ in range(2):
        prob = _problem(rng, s=s, n=1500, k=5, q_diag=(0.0, 0.0, 0.0, 0.0), random_x0=True)
        n = prob.n_steps
        prob = replace(
            prob,
            accel_weights=rng.uniform(0.0, 2e5, n + 1) * (rng.uniform(size=n + 1) < 0.2),
            accel_target=rng.normal(size=(n + 1, 3)) * 5.0,
        )
        x, u = solve_riccati(prob)
        xo, uo = solve_sparse_oracle(prob, regularised=True)
        xb, _ = solve_banded(prob)
        assert _rel_err(x, xo) <= 1e-9
        assert _rel_err(u[:-1], uo[:-1]) <= 1e-9
        assert _rel_err(xb, xo) <= 1e-9
        assert abs(cost(prob, x, u) - cost(prob, xo, uo)) <= 1e-9 * cost(prob, xo, uo)
