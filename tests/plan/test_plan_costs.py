"""Move costs measured on the trajectory generator: symmetries and asymmetries physics implies."""

from __future__ import annotations

import numpy as np
import pytest

from mission.maps.grid import MOVE_INDEX, MOVES
from mission.plan.costs import (
    NO_MOVE,
    CostConfig,
    build_move_costs,
    load_move_costs,
    segment_costs,
)
from mission.traj import TrajConfig, generate
from mission.types import Waypoints


@pytest.fixture(scope="module")
def fresh():  # type: ignore[no-untyped-def]
    return build_move_costs(0.5)


def _mirror(m: np.ndarray, flip_n: bool, flip_e: bool, swap: bool) -> tuple[int, int, int]:
    n, e, d = int(m[0]), int(m[1]), int(m[2])
    n, e = (-n if flip_n else n), (-e if flip_e else e)
    if swap:
        n, e = e, n
    return n, e, d


def test_horizontal_mirror_and_rotation_symmetry(fresh) -> None:  # type: ignore[no-untyped-def]
    # Gravity and drag do not care about horizontal direction: every element of the square's
    # symmetry group maps the table onto itself.
    for flips in [
        (True, False, False),
        (False, True, False),
        (False, False, True),
        (True, True, True),
    ]:
        perm = [MOVE_INDEX[_mirror(m, *flips)] for m in MOVES]
        perm_prev = [*perm, NO_MOVE]
        assert np.allclose(fresh.table[np.ix_(perm_prev, perm)], fresh.table, rtol=1e-6, atol=1e-6)


def test_climb_costs_more_than_descent(fresh) -> None:  # type: ignore[no-untyped-def]
    up, down = MOVE_INDEX[(0, 0, -1)], MOVE_INDEX[(0, 0, 1)]
    assert fresh.straight[up] > fresh.straight[down] * 1.005
    for n, e in [(1, 0), (1, 1), (0, -1)]:
        assert fresh.straight[MOVE_INDEX[(n, e, -1)]] > fresh.straight[MOVE_INDEX[(n, e, 1)]]


def test_without_drag_climb_and_descent_cost_the_same() -> None:
    # Time reversal: a rest-to-rest descent is the climb played backwards, same |a - g e3|.
    pts = np.arange(7)[:, None] * np.array([0.0, 0.0, -0.5])
    up = generate(Waypoints(pts), TrajConfig()).trajectory
    down = generate(Waypoints(pts[::-1].copy()), TrajConfig()).trajectory
    a = segment_costs(up, CostConfig(drag_coefficient_kg_s=0.0))[0].sum()
    b = segment_costs(down, CostConfig(drag_coefficient_kg_s=0.0))[0].sum()
    # Equal to 1e-4 (the end state is at rest only to the solver tolerance); drag makes ~1e-2.
    assert a == pytest.approx(b, rel=1e-4)


def test_turns_cost_more_than_straight(fresh) -> None:  # type: ignore[no-untyped-def]
    x = MOVE_INDEX[(1, 0, 0)]
    straight = fresh.table[x, x]
    assert fresh.table[x, MOVE_INDEX[(0, 1, 0)]] > fresh.straight[MOVE_INDEX[(0, 1, 0)]]
    assert fresh.table[x, MOVE_INDEX[(-1, 0, 0)]] > straight


def test_shipped_table_is_the_generator_table(fresh) -> None:  # type: ignore[no-untyped-def]
    # If the trajectory generator's defaults change, re-measure the shipped table with
    # python -c "from mission.plan.costs import *; save_move_costs([build_move_costs(0.5)])"
    import json

    from mission.plan.costs import COST_FILE

    entry = json.loads(COST_FILE.read_text())["tables"][0]
    assert entry["source"] == fresh.source, "stale mission/data/move_costs.json (see comment)"
    assert np.allclose(np.asarray(entry["table"]), fresh.table, rtol=1e-9)
    assert np.allclose(load_move_costs(0.5).table, fresh.table, rtol=1e-9)


def test_costs_are_thrust_impulses(fresh) -> None:  # type: ignore[no-untyped-def]
    # A hover-like straight move costs about m g times its allocated time.
    cfg = TrajConfig()
    pts = np.arange(9)[:, None] * np.array([0.5, 0.0, 0.0])
    traj = generate(Waypoints(pts), cfg).trajectory
    hover = cfg.mass_kg * cfg.gravity_m_s2 * traj.duration_s / 8
    assert fresh.straight[MOVE_INDEX[(1, 0, 0)]] == pytest.approx(hover, rel=0.02)
