"""Grid world: Gymnasium-style determinism, masking, rewards, and the greedy baseline."""

from __future__ import annotations

import numpy as np

from mission.maps import random_map
from mission.maps.grid import MOVES
from mission.plan.flown import load_segment_costs
from mission.plan.gridworld import GridWorld, WorldConfig, greedy_heuristic_moves, make_problem


def _rollout(env: GridWorld, seed: int, n: int) -> list[tuple]:
    rng = np.random.default_rng(99)
    obs, info = env.reset(seed=seed)
    out = []
    for _ in range(n):
        a = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, r, term, trunc, info = env.step(a)
        out.append((obs[0].copy(), obs[1].copy(), r, term, trunc, info["cell"]))
        if term or trunc:
            obs, info = env.reset()
    return out


def test_two_env_copies_with_one_seed_are_identical() -> None:
    costs = load_segment_costs()
    a = _rollout(GridWorld(WorldConfig(), costs), 7, 300)
    b = _rollout(GridWorld(WorldConfig(), costs), 7, 300)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])
        assert x[2:] == y[2:]
    c = _rollout(GridWorld(WorldConfig(), costs), 8, 300)
    assert any(not np.array_equal(x[0], y[0]) for x, y in zip(a, c, strict=True))


def test_masked_moves_never_enter_obstacles_or_revisit() -> None:
    costs = load_segment_costs()
    env = GridWorld(WorldConfig(), costs)
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=3)
    seen = {info["cell"]}
    for _ in range(500):
        a = int(rng.choice(np.flatnonzero(info["action_mask"])))
        _, _, term, trunc, info = env.step(a)
        assert env.problem is not None and not env.problem.blocked[info["cell"]]
        assert info["cell"] not in seen
        seen.add(info["cell"])
        if term or trunc:
            _, info = env.reset()
            seen = {info["cell"]}


def test_return_is_minus_predicted_flown_cost_plus_telescoped_shaping() -> None:
    # With gamma = 1 the shaping telescopes: sum r = -F / unit + Phi(goal) - Phi(start), where
    # F is the predicted flown F of the waypoints the environment kept, which lies between the
    # best in-sight waypoints of the path and flying every cell as its own segment.
    from mission.plan.policy import best_waypoints_cells, cells_from_moves

    costs = load_segment_costs()
    for seed in (5, 6, 7):
        spec = random_map(seed)
        p = make_problem(spec, spec.cell_of(spec.start_ned_m), spec.cell_of(spec.goal_ned_m))
        moves = greedy_heuristic_moves(p, 200)
        assert moves is not None
        env = GridWorld(WorldConfig(gamma=1.0), costs)
        env.reset(options={"problem": p})
        total = sum(env.step(a)[1] for a in moves)
        start, goal = np.asarray(p.start) * 0.5, np.asarray(p.goal) * 0.5
        expect = -env.cost / env.unit_cost + float(costs.lower_bound(start, goal)) / env.unit_cost
        assert np.isclose(total, expect)
        pts = (cells_from_moves(p.start, moves) + 0.5) * 0.5
        best = costs.path(pts[best_waypoints_cells(p, pts, costs, 0.5)])
        assert best - 1e-9 <= env.cost <= costs.path(pts) + 1e-9


def test_observation_holds_no_search_result() -> None:
    costs = load_segment_costs()
    env = GridWorld(WorldConfig(), costs)
    (grid, vec), _ = env.reset(seed=1)
    assert grid.shape == (3, 9, 9, 7) and vec.shape == (38,)
    # The channels are 0/1 occupancy, goal marker and visited marker; nothing else.
    assert set(np.unique(grid)) <= {0.0, 1.0}
    assert grid[2].sum() == 1.0  # only the start is visited
    assert MOVES.shape == (26, 3)
