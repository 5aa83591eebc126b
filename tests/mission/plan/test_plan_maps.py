"""Maps: file round trip, validation messages, inflation against direct distances, generator."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission.errors import InputError
from mission.maps import (
    Box,
    Cylinder,
    MapSpec,
    grid_function,
    indoor_map,
    load_map,
    map_from_dict,
    map_to_dict,
    random_map,
    save_map,
)
from mission.maps.grid import MOVES, allowed_moves, connected_components, reachable_from


def test_indoor_map_matches_the_fixed_geometry() -> None:
    m = indoor_map()
    assert m.shape == (16, 12, 6)
    assert m.start_ned_m == (0.6, 1.3, -1.0) and m.goal_ned_m == (6.6, 2.2, -1.0)
    b = m.blocked()
    assert not b[m.cell_of(m.start_ned_m)] and not b[m.cell_of(m.goal_ned_m)]
    assert b[m.cell_of((3.5, 2.5, -1.5))]  # pillar
    assert b[m.cell_of((2.2, 4.4, -0.5))]  # small desk
    assert not b[m.cell_of((2.2, 4.4, -1.25))]  # reference waypoint above the small desk
    g = grid_function(m, m.cell_of(m.start_ned_m), m.cell_of(m.goal_ned_m))
    assert g[m.cell_of(m.start_ned_m)] == 1 and g[m.cell_of(m.goal_ned_m)] == 10
    assert set(np.unique(g)) == {-10, 0, 1, 10}


def test_inflation_equals_direct_distance_computation() -> None:
    # Oracle: distances written out per cell centre with scalar math, independent of the
    # vectorised obstacle code.
    box = Box((1.0, 1.0, -2.0), (2.0, 1.6, 0.0))
    cyl = Cylinder((3.0, 2.0), 0.4, -1.5, 0.0)
    spec = MapSpec((0.0, 0.0, -2.0), (4.0, 3.0, 0.0), 0.25, (box, cyl), 0.2, 0.1)
    blocked = spec.blocked()
    nx, ny, nz = spec.shape
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                n, e, d = 0.125 + 0.25 * i, 0.125 + 0.25 * j, -2.0 + 0.125 + 0.25 * k
                dn = max(1.0 - n, 0.0, n - 2.0)
                de = max(1.0 - e, 0.0, e - 1.6)
                dd = max(-2.0 - d, 0.0, d - 0.0)
                d_box = (dn**2 + de**2 + dd**2) ** 0.5
                r = max(((n - 3.0) ** 2 + (e - 2.0) ** 2) ** 0.5 - 0.4, 0.0)
                a = max(-1.5 - d, 0.0, d - 0.0)
                d_cyl = (r**2 + a**2) ** 0.5
                d_wall = min(n, 4.0 - n, e, 3.0 - e, d + 2.0, -d)
                expect = min(d_box, d_cyl, d_wall) < 0.3 - 1e-9
                assert blocked[i, j, k] == expect, (i, j, k)


def test_map_file_round_trip(tmp_path: Path) -> None:
    m = indoor_map()
    save_map(tmp_path / "m.json", m)
    again = load_map(tmp_path / "m.json")
    assert again == m
    assert map_to_dict(again) == map_to_dict(m)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("resolution_m"), "resolution_m"),
        (lambda d: d["bounds_ned_m"].update(max=[0, 6, 0]), "must exceed min"),
        (lambda d: d.update(resolution_m=0.3), "whole number"),
        (lambda d: d["obstacles"].append({"type": "sphere"}), "'box' or 'cylinder'"),
        (
            lambda d: d["obstacles"].append(
                {
                    "type": "cylinder",
                    "center_ne_m": [1, 1],
                    "radius_m": -1,
                    "d_min_m": -1,
                    "d_max_m": 0,
                }
            ),
            "radius_m > 0",
        ),
        (lambda d: d.update(start_ned_m=[3.5, 2.5, -1.0]), "inside an obstacle"),
        (lambda d: d.update(goal_ned_m=[9.0, 2.0, -1.0]), "outside the map"),
        (lambda d: d.update(goal_ned_m=[6.6, "x", -1.0]), "list of 3 numbers"),
    ],
)
def test_bad_maps_are_one_line_input_errors(mutate, message: str) -> None:  # type: ignore[no-untyped-def]
    doc = json.loads(json.dumps(map_to_dict(indoor_map())))
    mutate(doc)
    with pytest.raises(InputError, match=message) as info:
        map_from_dict(doc)
    assert "\n" not in str(info.value)


def test_malformed_json_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_map(p)


def test_random_maps_are_seeded_dense_and_connected() -> None:
    for seed in range(10):
        a, b = random_map(seed), random_map(seed)
        assert a == b
        assert a.shape == (16, 16, 8)
        blocked = a.blocked()
        interior = ~MapSpec(a.bounds_min_ned_m, a.bounds_max_ned_m, a.resolution_m).blocked()
        density = (blocked & interior).sum() / interior.sum()
        assert 0.1 <= density <= 0.25 + 0.25  # the last obstacle may overshoot the target
        s, g = a.cell_of(a.start_ned_m), a.cell_of(a.goal_ned_m)
        assert reachable_from(allowed_moves(blocked), s)[g]
    assert random_map(1) != random_map(2)


def test_connectivity_under_26_moves_is_6_connectivity() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        blocked = rng.random((7, 6, 5)) < 0.35
        allowed = allowed_moves(blocked)
        comp = connected_components(blocked)
        free = np.argwhere(~blocked)
        s = tuple(free[0])
        reach = reachable_from(allowed, s)
        assert np.array_equal(reach, comp == comp[s])
        # no allowed move enters a blocked cell
        for c in free:
            for a in np.flatnonzero(allowed[tuple(c)]):
                assert not blocked[tuple(c + MOVES[a])]
