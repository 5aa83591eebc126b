"""generate(): defaults meet the waypoints, rest at the end, robust on awkward inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mission.errors import InputError, PlanningError
from mission.traj import TrajConfig, TrajWeights, generate
from mission.traj.generator import lq_problem, make_schedule
from mission.traj.kkt import solve_sparse_oracle
from mission.traj.riccati import cost
from mission.traj.timing import allocate_times, segment_time_s
from mission.types import Waypoints

INDOOR = np.array(
    [(0.6, 1.3, -1.0), (1.6, 2.6, -1.2), (2.2, 4.4, -1.25), (4.5, 4.2, -1.4), (6.6, 2.2, -1.0)]
)


def _check_result(res, k: int) -> None:
    tr = res.trajectory
    n = tr.t_s.size
    for arr in (
        tr.position_ned_m,
        tr.velocity_ned_m_s,
        tr.acceleration_ned_m_s2,
        tr.jerk_ned_m_s3,
        tr.snap_ned_m_s4,
        tr.thrust_direction_ned,
    ):
        assert arr.shape == (n, 3)
        assert np.all(np.isfinite(arr))
    assert tr.thrust_newton.shape == (n,) and np.all(np.isfinite(tr.thrust_newton))
    assert tr.yaw_rad.shape == (n,)
    assert tr.waypoint_indices.shape == (k,) and tr.waypoint_indices[-1] == n - 1
    assert res.miss_m.shape == (k,)
    np.testing.assert_allclose(tr.t_s, np.arange(n) * res.config.h_s)
    for val in (
        res.peak_thrust_newton,
        res.energy_thrust_integral_ns,
        res.energy_hover_deviation,
        res.end_speed_m_s,
    ):
        assert np.isfinite(val)


def test_defaults_meet_indoor_waypoints_and_rest() -> None:
    res = generate(Waypoints(INDOOR))
    _check_result(res, 5)
    assert res.max_miss_m < 1e-2
    tr = res.trajectory
    # terminal rest: v = a = j = 0 at the last waypoint (by a 1e8 penalty)
    assert np.linalg.norm(tr.velocity_ned_m_s[-1]) < 1e-3
    assert np.linalg.norm(tr.acceleration_ned_m_s2[-1]) < 1e-2
    # starts at rest on waypoint 1 and hovers there: thrust m g, straight up
    np.testing.assert_allclose(tr.position_ned_m[0], INDOOR[0])
    assert tr.thrust_newton[0] == pytest.approx(1.5 * 9.81)
    # energy figures are the integrals of the sampled thrust
    assert res.energy_thrust_integral_ns == pytest.approx(
        np.trapezoid(tr.thrust_newton, tr.t_s), rel=1e-12
    )
    assert res.peak_thrust_newton == tr.thrust_newton.max()
    assert res.feasible and res.solver == "riccati"


def test_generate_solution_is_the_kkt_optimum_of_its_problem() -> None:
    """End to end: generate()'s states equal the sparse KKT solve of the same Problem 2."""
    cfg = TrajConfig(
        weights=TrajWeights(s=1e4, s_terminal=1e4), adapt_penalties=False, objective="snap"
    )
    wps = Waypoints(INDOOR[:3], np.array([0.0, 1.0, 2.5]))
    res = generate(wps, cfg)
    prob = lq_problem(make_schedule(wps, cfg), cfg)
    xo, uo = solve_sparse_oracle(prob)
    scale = np.abs(xo).max(axis=0)
    assert np.max(np.abs(res.trajectory.position_ned_m - xo[:, 0, :]) / scale[0]) < 1e-8
    assert np.max(np.abs(res.trajectory.jerk_ned_m_s3 - xo[:, 3, :]) / scale[3]) < 1e-8
    assert res.cost == pytest.approx(cost(prob, xo, uo), rel=1e-9)


def test_free_end_differs_and_keeps_moving() -> None:
    wps = Waypoints(INDOOR)
    rest = generate(wps)
    free = generate(wps, TrajConfig(terminal_rest=False))
    assert free.max_miss_m < 1e-2
    assert free.end_speed_m_s > 100 * rest.end_speed_m_s


def test_banded_solver_agrees_with_riccati_at_default_weights() -> None:
    wps = Waypoints(INDOOR)
    a = generate(wps, TrajConfig(solver="riccati"))
    b = generate(wps, TrajConfig(solver="banded"))
    assert b.solver == "banded"
    np.testing.assert_allclose(
        a.trajectory.position_ned_m, b.trajectory.position_ned_m, rtol=0, atol=1e-7
    )


def test_single_waypoint_is_a_rest() -> None:
    res = generate(Waypoints(np.array([[1.0, 2.0, -3.0]])))
    _check_result(res, 1)
    assert res.trajectory.duration_s == pytest.approx(0.5)
    np.testing.assert_allclose(res.trajectory.position_ned_m, [[1.0, 2.0, -3.0]] * 51, atol=1e-12)
    np.testing.assert_allclose(res.trajectory.thrust_newton, 1.5 * 9.81)


def test_repeated_waypoints_and_zero_length_segments() -> None:
    p = np.array([[0, 0, -1], [0, 0, -1], [2, 0, -1], [2, 0, -1], [2, 0, -1]], dtype=float)
    res = generate(Waypoints(p))
    _check_result(res, 5)
    assert res.max_miss_m < 1e-2
    assert np.all(np.diff(res.waypoint_times_s) >= 0.5 - 1e-9)  # min segment time


def test_extremes_stay_finite() -> None:
    rng = np.random.default_rng(3)
    # 100 waypoints
    p = np.cumsum(rng.uniform(-2, 2, (100, 3)), axis=0)
    res = generate(Waypoints(p))
    _check_result(res, 100)
    assert res.max_miss_m < 1e-2
    # 50,000-step horizon with S = 1e8 (and the banded solver at S = 1e12)
    long = Waypoints(rng.uniform(0, 20, (5, 3)), np.linspace(0.0, 500.0, 5))
    res = generate(long, TrajConfig(weights=TrajWeights(s=1e8)))
    assert res.trajectory.t_s.size == 50_001
    _check_result(res, 5)
    res = generate(long, TrajConfig(weights=TrajWeights(s=1e12, s_terminal=1e12)))
    assert res.solver == "banded"
    _check_result(res, 5)
    assert res.max_miss_m < 1e-6


def test_given_times_are_used_on_the_grid() -> None:
    wps = Waypoints(INDOOR, np.array([0.0, 1.234, 3.0, 4.5, 7.0]))
    res = generate(wps)
    np.testing.assert_allclose(res.waypoint_times_s, [0.0, 1.23, 3.0, 4.5, 7.0])
    np.testing.assert_array_equal(res.trajectory.waypoint_indices, [0, 123, 300, 450, 700])


def test_initial_state_elsewhere_gets_a_lead_in() -> None:
    x0 = ((0.0, 0.0, -1.0), (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    res = generate(Waypoints(INDOOR), TrajConfig(initial_state_ned=x0))
    assert res.waypoint_times_s[0] > 0.0
    np.testing.assert_allclose(res.trajectory.position_ned_m[0], x0[0])
    np.testing.assert_allclose(res.trajectory.velocity_ned_m_s[0], x0[1])
    assert res.max_miss_m < 1e-2


def test_time_allocation_trapezoid() -> None:
    t = segment_time_s(np.array([0.0, 1.0, 2.0, 10.0]), 2.0, 2.0, 0.5)
    # d < v^2/a = 2: triangular 2 sqrt(d/a); d >= 2: d/v + v/a
    np.testing.assert_allclose(t, [0.5, 2 * np.sqrt(0.5), 2.0, 6.0])
    times = allocate_times(np.array([[0, 0, 0], [10.0, 0, 0]]), 2.0, np.inf, 0.5)
    np.testing.assert_allclose(times, [0.0, 5.0])


@pytest.mark.parametrize(
    ("waypoints", "config", "match"),
    [
        (Waypoints(np.array([[np.nan, 0, 0]])), TrajConfig(), "NaN"),
        (Waypoints(np.array([[0, 0, 0], [1, np.inf, 0]])), TrajConfig(), "NaN"),
        (Waypoints(np.zeros((0, 3))), TrajConfig(), "k >= 1"),
        (Waypoints(INDOOR[:2], np.array([1.0, 1.0])), TrajConfig(), "increasing"),
        (Waypoints(INDOOR[:2], np.array([1.0, 0.5])), TrajConfig(), "increasing"),
        (Waypoints(INDOOR[:2], np.array([0.0])), TrajConfig(), "one entry per waypoint"),
        (Waypoints(INDOOR[:2], np.array([0.0, 0.004])), TrajConfig(), "closer than h"),
        (Waypoints(INDOOR), TrajConfig(h_s=0.0), "h_s"),
        (Waypoints(INDOOR), TrajConfig(h_s=-0.01), "h_s"),
        (Waypoints(INDOOR), TrajConfig(mass_kg=float("nan")), "mass_kg"),
        (Waypoints(INDOOR), TrajConfig(weights=TrajWeights(q_diag=(0, -1, 0, 0))), "semi-definite"),
        (
            Waypoints(INDOOR),
            TrajConfig(
                weights=TrajWeights(q_axis=((0, 1, 0, 0), (1, 0, 0, 0), (0,) * 4, (0,) * 4))
            ),
            "semi-definite",
        ),
        (Waypoints(INDOOR), TrajConfig(weights=TrajWeights(r=0.0)), "R"),
        (Waypoints(INDOOR), TrajConfig(weights=TrajWeights(s=-1.0)), "S"),
        (Waypoints(INDOOR), TrajConfig(initial_state_ned=((0, 0, 0),)), "initial_state"),
    ],
)
def test_bad_input_raises_input_error(waypoints: Waypoints, config: TrajConfig, match: str) -> None:
    with pytest.raises(InputError, match=match):
        generate(waypoints, config)


waypoint_sets = st.integers(min_value=1, max_value=12).flatmap(
    lambda k: st.lists(
        st.tuples(*[st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)] * 3),
        min_size=k,
        max_size=k,
    )
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(points=waypoint_sets, repeat=st.booleans(), speed=st.floats(0.5, 5.0))
def test_property_random_waypoints_meet_targets(
    points: list[tuple[float, float, float]], repeat: bool, speed: float
) -> None:
    p = np.array(points, dtype=np.float64)
    if repeat and len(p) > 1:
        p[1] = p[0]  # a repeated waypoint
    cfg = TrajConfig(speed_m_s=speed)
    res = generate(Waypoints(p), cfg)
    _check_result(res, len(p))
    assert res.max_miss_m < 1e-2
    assert res.end_speed_m_s < 1e-2
    assert res.trajectory.thrust_newton.min() >= 0.0
    np.testing.assert_allclose(np.linalg.norm(res.trajectory.thrust_direction_ned, axis=1), 1.0)


@settings(max_examples=25, deadline=None)
@given(
    q=st.tuples(*[st.floats(0.0, 1e4)] * 4),
    r=st.floats(1e-3, 1e3),
    s_over_r=st.floats(1.0, 1e4),
)
@example(q=(0.0, 0.0, 248.0, 0.0), r=1e-3, s_over_r=1.0)  # v, a, j ~1e-5: the scale floor
def test_property_generate_equals_oracle_for_any_psd_weights(
    q: tuple[float, float, float, float], r: float, s_over_r: float
) -> None:
    weights = TrajWeights(q_diag=q, r=r, s=s_over_r * r, s_terminal=s_over_r * r)
    cfg = TrajConfig(weights=weights, adapt_penalties=False, objective="snap")
    wps = Waypoints(INDOOR[:3], np.array([0.0, 0.7, 1.5]))
    res = generate(wps, cfg)
    prob = lq_problem(make_schedule(wps, cfg), cfg)
    xo, uo = solve_sparse_oracle(prob)
    assert res.cost == pytest.approx(cost(prob, xo, uo), rel=1e-9)
    # Per state component (p, v, a, j) and axis, floored at 1e-3 of the problem's own scale
    # (waypoint extent / duration**k): with S/R ~ 1 the waypoints barely pull and v, a, j are
    # ~1e-5 of it, so a pure "relative to itself" error would divide round-off by ~zero.
    extent = float(np.ptp(wps.position_ned_m, axis=0).max())
    duration = float(wps.times_s[-1] - wps.times_s[0])
    floor = 1e-3 * extent / duration ** np.arange(4)
    scale = np.maximum(np.abs(xo).max(axis=0), floor[:, None])
    for d, attr in enumerate(
        ("position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2", "jerk_ned_m_s3")
    ):
        err = np.abs(getattr(res.trajectory, attr) - xo[:, d, :]) / scale[d]
        assert err.max() <= 1e-8


def test_config_is_frozen() -> None:
    cfg = TrajConfig()
    with pytest.raises(AttributeError):
        cfg.h_s = 0.02  # type: ignore[misc]
    assert replace(cfg, h_s=0.02).h_s == 0.02


def test_penalty_adaptation_meets_tolerance_on_short_segments() -> None:
    """A 2 m hop in 0.6 s: fixed S = 1e8 misses by centimetres; adapted S_j meets 1 mm."""
    wps = Waypoints(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -3.0], [4.0, 0.0, -3.0]]), [0, 0.6, 4])
    fixed = generate(wps, TrajConfig(adapt_penalties=False, objective="snap"))
    adapted = generate(wps, TrajConfig(objective="snap"))
    assert fixed.max_miss_m > 0.02
    assert adapted.max_miss_m <= 1e-3 and adapted.end_speed_m_s <= 1e-3
    assert adapted.waypoint_penalties[1] > 1e9  # only the hard waypoint's S was raised
    assert adapted.waypoint_penalties[1] > adapted.waypoint_penalties[0]
    # the adapted solution is the exact optimum of the adapted problem (regularised KKT oracle)
    cfg = TrajConfig(objective="snap")
    prob = lq_problem(make_schedule(wps, cfg), cfg)
    s_t = np.diag([0.0, 1.0, 1.0, 1.0]) * adapted.terminal_penalty
    prob = replace(prob, waypoint_weights=adapted.waypoint_penalties, terminal_weight=s_t)
    xo, _ = solve_sparse_oracle(prob, regularised=True)
    np.testing.assert_allclose(adapted.trajectory.position_ned_m, xo[:, 0, :], rtol=0, atol=1e-7)


@pytest.mark.parametrize("objective", ["snap", "peak"])
def test_hard_constraints_are_the_large_s_limit(objective: str) -> None:
    """S = S_T = inf: eq. 10's hard constraints at every waypoint, by the banded KKT."""
    wps = Waypoints(INDOOR)
    inf_w = TrajWeights(s=np.inf, s_terminal=np.inf)
    hard = generate(wps, TrajConfig(weights=inf_w, objective=objective))  # type: ignore[arg-type]
    assert hard.solver == "banded"
    assert hard.max_miss_m < 1e-9
    end = hard.trajectory
    for arr in (end.velocity_ned_m_s, end.acceleration_ned_m_s2, end.jerk_ned_m_s3):
        assert np.abs(arr[-1]).max() < 1e-9
    big_w = TrajWeights(s=1e12, s_terminal=1e12)
    big = generate(wps, TrajConfig(weights=big_w, objective=objective))  # type: ignore[arg-type]
    np.testing.assert_allclose(
        hard.trajectory.position_ned_m, big.trajectory.position_ned_m, rtol=0, atol=1e-5
    )
    assert np.isfinite(hard.cost)
    if objective == "snap":  # the same Problem 2: its hard limit costs at least the soft one
        assert hard.cost >= big.cost * (1 - 1e-9)
    # the Riccati sweep cannot take S = inf: a typed error, not NaN samples
    with pytest.raises(PlanningError):
        generate(wps, TrajConfig(weights=TrajWeights(s=np.inf), solver="riccati"))
