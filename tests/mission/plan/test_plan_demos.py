"""DQfD pieces: exact-plan demonstrations as grid moves, the large-margin loss, warm start."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from mission.errors import ModelError
from mission.maps import random_map
from mission.maps.grid import MOVES, allowed_moves
from mission.plan.anyangle import plan_any_angle
from mission.plan.demos import exact_demo, moves_through
from mission.plan.dqn import (
    DqnConfig,
    QNetwork,
    file_sha256,
    large_margin_loss,
    save_model,
    train,
    warm_start,
)
from mission.plan.flown import load_segment_costs
from mission.plan.gridworld import Problem, make_problem
from mission.plan.policy import cells_from_moves, check_grid_path, predicted_cost_of_cells


def test_a_leg_in_an_empty_room_is_the_straight_run() -> None:
    blocked = np.zeros((8, 8, 4), dtype=bool)
    p = Problem(blocked, allowed_moves(blocked), (1, 1, 1), (6, 1, 1))
    moves = moves_through(p, [])
    assert moves is not None and [tuple(MOVES[m]) for m in moves] == [(1, 0, 0)] * 5
    # Through a waypoint off the line: the path visits it and stays a valid grid path.
    moves = moves_through(p, [(3, 4, 1)])
    assert moves is not None and check_grid_path(p, moves) is None
    assert (3, 4, 1) in {tuple(c) for c in cells_from_moves(p.start, moves)}


@pytest.mark.parametrize("seed", [11, 12, 13, 14])
def test_demonstration_contains_the_exact_plan(seed: int) -> None:
    # The demonstration is a valid masked path whose best in-sight waypoints cost no more than
    # the exact planner's optimum: the exact plan's waypoints lie on it and stay in sight.
    costs = load_segment_costs()
    spec = random_map(seed, 16, (0.15, 0.25), floating=True)
    p = make_problem(spec, spec.cell_of(spec.start_ned_m), spec.cell_of(spec.goal_ned_m))
    moves = exact_demo(p, costs)
    assert moves is not None and check_grid_path(p, moves) is None
    exact = plan_any_angle(
        spec, p.blocked, spec.cell_center(p.start), spec.cell_center(p.goal), costs
    ).cost
    demo = predicted_cost_of_cells(p, cells_from_moves(p.start, moves), costs, 0.5)
    assert demo <= exact * (1 + 1e-9)
    with pytest.raises(ValueError, match="map"):
        exact_demo(replace(p, spec=None), costs)


def test_large_margin_loss_against_loops() -> None:
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(7, 26, generator=gen)
    mask = torch.rand(7, 26, generator=gen) < 0.6
    action = torch.tensor([int(np.flatnonzero(m.numpy())[0]) for m in mask])
    got = float(large_margin_loss(q, action, mask, 0.8))
    want = []
    for i in range(7):
        best = max(
            float(q[i, a]) + (0.0 if a == int(action[i]) else 0.8)
            for a in range(26)
            if bool(mask[i, a])
        )
        want.append(best - float(q[i, action[i]]))
    assert got == pytest.approx(float(np.mean(want)), rel=1e-6)
    assert min(want) >= 0.0


def _small(cfg: DqnConfig) -> DqnConfig:
    return replace(cfg, hidden=32, conv_channels=(4, 4))


def test_warm_start_from_a_version_1_model_acts_as_saved(tmp_path: Path) -> None:
    cfg = _small(DqnConfig())
    torch.manual_seed(0)
    v1 = QNetwork(cfg.world, cfg.conv_channels, cfg.hidden, vector_size=34)
    path = tmp_path / "v1.pt"
    save_model(path, v1, cfg, load_segment_costs())
    doc = torch.load(path, weights_only=True)
    doc["version"] = 1
    torch.save(doc, path)
    net = QNetwork(cfg.world, cfg.conv_channels, cfg.hidden)
    warm_start(net, replace(cfg, init_from=str(path), init_sha256=file_sha256(path)))
    grid = (torch.rand(5, 3, *cfg.world.crop_shape) < 0.3).float()
    vec = torch.randn(5, 38)
    with torch.no_grad():
        assert torch.allclose(net(grid, vec), v1(grid, vec), atol=1e-6)
    with pytest.raises(ModelError, match="not the file"):
        warm_start(net, replace(cfg, init_from=str(path), init_sha256="0" * 64))
    with pytest.raises(ModelError, match="network shape"):
        warm_start(QNetwork(cfg.world, (8, 8), 32), replace(cfg, init_from=str(path)))


def test_training_with_demonstrations_is_reproducible(tmp_path: Path) -> None:
    cfg = replace(
        _small(DqnConfig()),
        seed=4,
        total_timesteps=120,
        learning_starts=60,
        buffer_size=500,
        batch_size=8,
        demo_batch=4,
        demo_problems=2,
        eval_every=10**9,
    )
    costs = load_segment_costs()
    seen: list[tuple[int, int]] = []
    a = train(cfg, costs, tmp_path / "a.pt", demo_progress=lambda t, k: seen.append((t, k)))
    b = train(cfg, costs, tmp_path / "b.pt")
    assert seen[-1] == (2, 2)
    sa, sb = a.state_dict(), b.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
