"""The planning pipeline: the shipped model on the indoor room, and every plan collision-free."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mission.errors import InputError, PlanningError
from mission.maps import Box, Cylinder, MapSpec, indoor_map, random_map
from mission.plan.pipeline import DEFAULT_MODEL, plan_on_map


def independent_clearance_m(spec: MapSpec, points: np.ndarray) -> np.ndarray:
    """Oracle: distance to obstacles and walls written out per obstacle kind, per point."""
    out = np.empty(len(points))
    lo, hi = np.array(spec.bounds_min_ned_m), np.array(spec.bounds_max_ned_m)
    for i, p in enumerate(points):
        best = float(np.min(np.concatenate([p - lo, hi - p])))
        for ob in spec.obstacles:
            if isinstance(ob, Box):
                q = np.clip(p, ob.min_ned_m, ob.max_ned_m)  # closest point of the box
                best = min(best, float(np.linalg.norm(p - q)))
            elif isinstance(ob, Cylinder):
                c = np.array(ob.center_ne_m)
                r_vec = p[:2] - c
                r = float(np.linalg.norm(r_vec))
                ne = c + (r_vec / r * min(r, ob.radius_m) if r > 0 else 0.0)
                q = np.array([ne[0], ne[1], np.clip(p[2], ob.d_min_m, ob.d_max_m)])
                best = min(best, float(np.linalg.norm(p - q)))
        out[i] = best
    return out


def test_obstacle_distance_equals_the_per_obstacle_oracle() -> None:
    # MapSpec.obstacle_distance_m skips obstacles whose bounding box is farther than every
    # point's distance so far; the oracle visits every obstacle.
    spec = random_map(7, 24, (0.2, 0.3), shape=(24, 24, 12), floating=True)
    rng = np.random.default_rng(3)
    walk = np.cumsum(rng.normal(0.0, 0.05, (2000, 3)), axis=0) + spec.cell_center((12, 12, 6))
    pts = np.vstack([walk, rng.uniform(spec.bounds_min_ned_m, spec.bounds_max_ned_m, (300, 3))])
    got = spec.clearance_m(pts)
    assert np.allclose(got, independent_clearance_m(spec, pts), rtol=0.0, atol=1e-12)


def test_shipped_model_plans_the_indoor_room() -> None:
    assert DEFAULT_MODEL.is_file() and DEFAULT_MODEL.stat().st_size <= 5_000_000
    m = indoor_map()
    r = plan_on_map(m, m.start_ned_m, m.goal_ned_m, planner="dqn")
    assert r.verification.ok
    traj = r.result.trajectory
    assert np.allclose(traj.position_ned_m[0], m.start_ned_m, atol=1e-6)
    assert np.linalg.norm(traj.position_ned_m[-1] - np.array(m.goal_ned_m)) < 0.01
    clr = independent_clearance_m(m, traj.position_ned_m)
    assert clr.min() >= m.vehicle_radius_m - 1e-9
    # Predicted and flown F of the final waypoints agree (the cost model, on the real room).
    assert abs(r.predicted_F_ns - r.F_ns) <= 0.03 * r.F_ns


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 999_999), planner=st.sampled_from(["dqn", "astar"]))
@example(seed=461, planner="astar")  # a midpoint 0.11 mm into a blocked cell's face
@example(seed=2623, planner="dqn")  # a chord 1-2 mm into a blocked cell between gate samples
def test_every_returned_plan_is_collision_free(seed: int, planner: str) -> None:
    spec = random_map(seed, 12, (0.1, 0.3))
    r = plan_on_map(spec, spec.start_ned_m, spec.goal_ned_m, planner=planner)
    traj = r.result.trajectory
    # Resample finer than h by linear interpolation, then check with the oracle.
    p = traj.position_ned_m
    mid = 0.5 * (p[1:] + p[:-1])
    pts = np.vstack([p, mid])
    assert independent_clearance_m(spec, pts).min() >= spec.vehicle_radius_m - 1e-9
    assert spec.inside_bounds(pts).all()
    # Constraint (3): no point deeper than 1 mm inside a blocked cell. The gate tests every chord
    # between samples exactly against the blocked cells (mission.plan.verify); before it did,
    # midpoints between its samples grazed blocked cells (seed 461: 0.11 mm; seed 2623, DQN:
    # 1-2 mm). The 1 mm allowance is round-off room, not slack the gate relies on; safety
    # itself is the exact clearance asserted above.
    blocked = spec.blocked()
    origin = np.array(spec.bounds_min_ned_m)
    free_nearby = np.zeros(len(pts), dtype=bool)
    for offset in itertools.product((-1e-3, 0.0, 1e-3), repeat=3):
        cells = np.floor((pts + np.array(offset) - origin) / spec.resolution_m).astype(int)
        cells = np.clip(cells, 0, np.array(blocked.shape) - 1)
        free_nearby |= ~blocked[cells[:, 0], cells[:, 1], cells[:, 2]]
    assert free_nearby.all()


def test_exact_plan_segments_are_in_sight_and_its_cost_is_its_prediction() -> None:
    from mission.plan.flown import load_segment_costs

    m = indoor_map()
    r = plan_on_map(m, m.start_ned_m, m.goal_ned_m, planner="astar")
    w = r.waypoints.position_ned_m
    blocked = m.blocked()
    for a, b in itertools.pairwise(w):  # the sampling rule written out (every 1/8 cell)
        s = np.linspace(0, 1, int(np.ceil(np.linalg.norm(b - a) / 0.0625)) + 1)[:, None]
        pts = a + s * (b - a)
        cells = np.array([m.cell_of(q) for q in pts])
        assert not blocked[cells[:, 0], cells[:, 1], cells[:, 2]].any()
    assert r.predicted_F_ns == pytest.approx(load_segment_costs().path(w), rel=1e-12)


def test_exact_plan_verifies_where_a_sampled_segment_cut_a_blocked_corner() -> None:
    # Held-out map 101 of bench/planner.py: the previous planner's sampled sight accepted a
    # segment that cuts a blocked cell's corner between two samples; the smooth trajectory
    # ran through that cell, waypoints added on the same straight line could not clear it,
    # and no plan verified. The closed rule keeps every segment out of blocked cells.
    from mission.plan.anyangle import plan_any_angle
    from mission.plan.flown import load_segment_costs
    from mission.plan.pipeline import waypoints_from_dense
    from mission.traj import TrajConfig

    spec = random_map(101, 16, (0.1, 0.25))
    blocked = spec.blocked()
    old = plan_any_angle(
        spec,
        blocked,
        spec.start_ned_m,
        spec.goal_ned_m,
        load_segment_costs(),
        "corners",
        "sampled",
    )
    with pytest.raises(PlanningError, match="clips an obstacle"):
        params = [float(k) for k in range(len(old.points_ned_m))]
        waypoints_from_dense(spec, blocked, old.points_ned_m, params, TrajConfig())
    r = plan_on_map(spec, spec.start_ned_m, spec.goal_ned_m, planner="astar")
    assert r.verification.ok
    clr = independent_clearance_m(spec, r.result.trajectory.position_ned_m)
    assert clr.min() >= spec.vehicle_radius_m - 1e-9


def test_bad_start_goal_and_unreachable() -> None:
    m = indoor_map()
    with pytest.raises(InputError, match="inside an obstacle"):
        plan_on_map(m, (3.5, 2.5, -1.0), m.goal_ned_m, planner="astar")
    with pytest.raises(InputError, match="outside the map"):
        plan_on_map(m, m.start_ned_m, (6.6, 2.2, 1.0), planner="astar")
    wall = Box((3.9, 0.0, -3.0), (4.1, 6.0, 0.0), name="wall")
    closed = MapSpec(m.bounds_min_ned_m, m.bounds_max_ned_m, 0.5, (*m.obstacles, wall))
    with pytest.raises(PlanningError, match="unreachable"):
        plan_on_map(closed, m.start_ned_m, m.goal_ned_m, planner="dqn")


def test_grid_path_check_catches_what_masks_should_prevent() -> None:
    from mission.maps.grid import MOVE_INDEX
    from mission.plan.gridworld import make_problem
    from mission.plan.policy import check_grid_path

    m = indoor_map()
    p = make_problem(m, (1, 2, 3), (4, 2, 3))
    east, north, south = MOVE_INDEX[(0, 1, 0)], MOVE_INDEX[(1, 0, 0)], MOVE_INDEX[(-1, 0, 0)]
    assert check_grid_path(p, [north] * 3) is None
    assert "short of the goal" in str(check_grid_path(p, [north] * 2))
    assert "loop" in str(check_grid_path(p, [north, south]))
    assert "obstacle" in str(check_grid_path(p, [MOVE_INDEX[(0, 0, 1)]] * 3))  # into the floor
    assert check_grid_path(p, [east, north, north, north, MOVE_INDEX[(0, -1, 0)]]) is None


def test_dqn_replans_with_larger_margins_when_its_plan_needs_repairs() -> None:
    # On some of these maps the DQN's plan on the map as given needs repairs (extra waypoints,
    # about a segment's overhead of F each). The planner's tries include that plan, so what it
    # returns flies no more F, and it is checked against the map as given.
    from mission.plan.costs import trajectory_cost
    from mission.plan.flown import load_segment_costs
    from mission.plan.pipeline import check_problem, load_planner_model, waypoints_from_dense
    from mission.plan.policy import dqn_grid_path, dqn_plan
    from mission.plan.sight import best_waypoints
    from mission.traj import TrajConfig

    costs, tc = load_segment_costs(), TrajConfig()
    net, cfg = load_planner_model()
    repaired = 0
    for seed in (2, 28, 37):
        spec = random_map(seed, 16, (0.1, 0.25))
        s, g = np.asarray(spec.start_ned_m), np.asarray(spec.goal_ned_m)
        p = check_problem(spec, s, g)
        path, why = dqn_grid_path(net, cfg, costs, p)
        assert path is not None, why
        dense = np.vstack([s, spec.cell_center(path.cells), g])
        keep = best_waypoints(spec, p.blocked, dense, costs)
        _, plain, _, plain_repairs = waypoints_from_dense(
            spec, p.blocked, dense, [float(k) for k in keep], tc
        )
        repaired += plain_repairs > 0
        d = dqn_plan(spec, p, s, g, net, cfg, costs, tc)
        assert d.repairs <= plain_repairs
        assert trajectory_cost(d.result.trajectory) <= trajectory_cost(plain.trajectory) + 1e-9
        assert d.verification.ok
        clr = independent_clearance_m(spec, d.result.trajectory.position_ned_m)
        assert clr.min() >= spec.vehicle_radius_m - 1e-9
    assert repaired  # the re-planning was exercised
