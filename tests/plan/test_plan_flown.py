"""The planner's cost: predicted F of the flown waypoints against the generator's flown F."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mission.plan.flown import SEGMENT_FILE, load_segment_costs, measure_segment_costs
from mission.traj import TrajConfig, generate
from mission.types import Waypoints


def flown_F(points: np.ndarray) -> float:
    """Oracle: integral of |m (a - g e3) + c_d v| dt on the generated samples (trapezoid)."""
    cfg = TrajConfig()
    tr = generate(Waypoints(points), cfg).trajectory
    force = cfg.mass_kg * (tr.acceleration_ned_m_s2 - np.array([0.0, 0.0, cfg.gravity_m_s2]))
    thrust = np.linalg.norm(force + 0.25 * tr.velocity_ned_m_s, axis=1)
    return float(np.sum(0.5 * (thrust[1:] + thrust[:-1]) * np.diff(tr.t_s)))


def test_shipped_table_is_the_generator_table() -> None:
    # If the generator's defaults change, re-measure with: python -m mission.plan.flown
    fresh = measure_segment_costs()
    doc = json.loads(SEGMENT_FILE.read_text())
    assert doc["source"] == fresh.source, "stale mission/data/segment_costs.json (see comment)"
    assert np.allclose(np.asarray(doc["ratio"]), fresh.ratio, rtol=1e-9)


def test_prediction_matches_fresh_flights_of_random_waypoints() -> None:
    costs = load_segment_costs()
    rng = np.random.default_rng(11)  # not a seed the table or the benchmark used
    err = []
    for _ in range(25):
        n = int(rng.integers(2, 8))
        pts = np.cumsum(rng.normal(size=(n, 3)) * [2.0, 2.0, 0.6], axis=0)
        err.append(abs(costs.path(pts) - flown_F(pts)) / flown_F(pts))
    assert np.median(err) < 0.02 and max(err) < 0.03


def test_one_segment_costs_less_than_the_same_run_in_pieces() -> None:
    # The per-segment overhead of the time allocation: 1.5 m as one segment or as three.
    costs = load_segment_costs()
    one = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    three = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    assert flown_F(three) - flown_F(one) > 15.0  # measured 44.35 vs 26.06 N s
    assert costs.path(one) == pytest.approx(flown_F(one), rel=0.01)
    assert costs.path(three) == pytest.approx(flown_F(three), rel=0.03)
