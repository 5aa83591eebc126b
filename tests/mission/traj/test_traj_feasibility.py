"""Feasibility check (thrust, tilt, speed) and the time stretch that fixes violations."""

from __future__ import annotations

import numpy as np
import pytest

from mission.errors import PlanningError
from mission.traj import TrajConfig, VehicleLimits, generate
from mission.traj.feasibility import check, tilt_deg
from mission.types import Waypoints

FAST = Waypoints(
    np.array([[0.0, 0.0, -1.0], [6.0, 0.0, -3.0], [0.0, 4.0, -1.0]]), np.array([0, 1.2, 2.4])
)


def test_hover_is_feasible_and_level() -> None:
    res = generate(Waypoints(np.array([[0.0, 0.0, -1.0]])))
    assert res.feasible
    assert np.max(tilt_deg(res.trajectory)) < 1e-9


def test_aggressive_trajectory_reports_each_violation() -> None:
    res = generate(FAST)
    kinds = {f.kind for f in res.findings}
    assert kinds == {"max_thrust", "tilt"}  # peak speed ~ 9 m/s is within the 12 m/s limit
    for f in res.findings:
        assert f.value > f.limit if f.kind != "min_thrust" else f.value < f.limit
        assert 0.0 < f.fraction <= 1.0
        assert f.kind in f.message
    # the reported worst value is the actual extreme of the samples
    thrust = next(f for f in res.findings if f.kind == "max_thrust")
    assert thrust.value == pytest.approx(res.peak_thrust_newton)
    # a stricter speed limit adds a speed finding
    strict = check(res.trajectory, VehicleLimits(max_speed_m_s=1.0))
    assert any(f.kind == "speed" for f in strict)


def test_stretch_makes_it_feasible_with_a_small_factor() -> None:
    cfg = TrajConfig(stretch_to_feasible=True)
    res = generate(FAST, cfg)
    assert res.feasible
    assert res.stretch_factor > 1.0
    np.testing.assert_allclose(res.waypoint_times_s, FAST.times_s * res.stretch_factor, atol=0.01)
    # minimal within the bisection's 1 %: a 2 % shorter stretch is infeasible again
    tighter = generate(
        Waypoints(FAST.position_ned_m, FAST.times_s * res.stretch_factor / 1.02), TrajConfig()
    )
    assert not tighter.feasible


def test_stretch_cannot_beat_a_thrust_limit_below_hover() -> None:
    cfg = TrajConfig(stretch_to_feasible=True, limits=VehicleLimits(max_thrust_newton=10.0))
    with pytest.raises(PlanningError, match="not feasible"):
        generate(FAST, cfg)
