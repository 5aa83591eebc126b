"""Clearance of a flown path to boxes, cylinders and walls, against independent oracles.

Oracles: the closest point of a box is found by bounded L-BFGS-B over the box (scipy), of a
cylinder by a dense parametrisation of its surface; the minimum along a polyline by brute-force
dense sampling of every segment. None of them shares code with ``mission.campaign.geometry``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from mission.campaign.geometry import (
    box_signed_distance,
    cylinder_signed_distance,
    path_clearance,
    polyline_min_distance,
)
from mission.maps import Box, Cylinder, MapSpec

coord = st.floats(-4.0, 4.0, allow_nan=False)
size = st.floats(0.1, 3.0, allow_nan=False)


def _box_oracle(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Distance to the box by optimisation; inside: depth to the nearest face."""
    inside = bool(np.all(p > lo) and np.all(p < hi))
    if inside:
        return -float(min(np.min(p - lo), np.min(hi - p)))
    res = minimize(
        lambda q: float(np.sum((q - p) ** 2)),
        x0=(lo + hi) / 2,
        bounds=list(zip(lo, hi, strict=True)),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12},
    )
    return math.sqrt(max(res.fun, 0.0))


def _cylinder_oracle(p: np.ndarray, c: np.ndarray, r: float, d0: float, d1: float) -> float:
    """Distance to the solid cylinder by dense sampling of its surface (sides and caps)."""
    rho = math.hypot(p[0] - c[0], p[1] - c[1])
    inside = rho < r and d0 < p[2] < d1
    if inside:
        return -min(r - rho, p[2] - d0, d1 - p[2])
    # The closest surface point lies in the half-plane through the axis and p (symmetry).
    ang = math.atan2(p[1] - c[1], p[0] - c[0]) if rho > 0 else 0.0
    u = np.array([math.cos(ang), math.sin(ang)])
    z = np.linspace(d0, d1, 4001)
    s = np.linspace(0.0, r, 4001)[:, None]
    side = np.column_stack([np.repeat([c + r * u], z.size, axis=0), z])
    caps = [np.column_stack([c + s * u, np.full(s.size, d)]) for d in (d0, d1)]
    pts = np.vstack([side, *caps])
    return float(np.min(np.linalg.norm(pts - p, axis=1)))


@settings(max_examples=60, deadline=None)
@given(coord, coord, coord, coord, coord, coord, size, size, size)
def test_box_distance_matches_optimiser(px, py, pz, cx, cy, cz, wx, wy, wz) -> None:
    lo = np.array([cx, cy, cz])
    hi = lo + np.array([wx, wy, wz])
    p = np.array([px, py, pz])
    got = float(box_signed_distance(p[None], lo, hi)[0])
    assert got == pytest.approx(_box_oracle(p, lo, hi), abs=2e-6)


@settings(max_examples=40, deadline=None)
@given(coord, coord, coord, coord, coord, st.floats(0.1, 2.0), coord, size)
def test_cylinder_distance_matches_surface_sampling(px, py, pz, cx, cy, r, d0, h) -> None:
    c = np.array([cx, cy])
    p = np.array([px, py, pz])
    got = float(cylinder_signed_distance(p[None], c, r, d0, d0 + h)[0])
    # Sampling step <= 3/4000 m along the surface bounds the oracle's error.
    assert got == pytest.approx(_cylinder_oracle(p, c, r, d0, d0 + h), abs=1e-3)


def _dense_min(fn, path: np.ndarray, per_segment: int = 20001) -> float:  # type: ignore[no-untyped-def]
    t = np.linspace(0.0, 1.0, per_segment)[:, None]
    best = math.inf
    for a, b in itertools.pairwise(path):
        best = min(best, float(np.min(fn(a + t * (b - a)))))
    return best


def test_polyline_minimum_between_samples() -> None:
    # A path that passes a box corner between two far-apart vertices: the samples alone are 1 m
    # away; the true closest approach is at the segment's midpoint, 0.1 m from the corner.
    lo, hi = np.zeros(3), np.ones(3)
    path = np.array([[-5.0, 1.1, 0.5], [5.0, 1.1, 0.5], [5.0, 5.0, 0.5]])

    def fn(q):  # type: ignore[no-untyped-def]
        return box_signed_distance(q, lo, hi)

    val, _ = polyline_min_distance(fn, path)
    assert float(np.min(fn(path))) > 1.0
    assert val == pytest.approx(0.1, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_polyline_minimum_matches_dense_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    path = rng.uniform(-3, 3, size=(int(rng.integers(2, 6)), 3))
    c = rng.uniform(-1, 1, 2)
    r, d0 = float(rng.uniform(0.2, 1.0)), float(rng.uniform(-2, 0))
    d1 = d0 + float(rng.uniform(0.5, 2.0))

    def fn(q):  # type: ignore[no-untyped-def]
        return cylinder_signed_distance(q, c, r, d0, d1)

    val, _ = polyline_min_distance(fn, path)
    dense = _dense_min(fn, path)
    # Never above the sampled minimum (it is exact), and at most one sampling step below it.
    seg = float(np.max(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    assert val <= dense + 1e-9
    assert val >= dense - seg / 20000 - 1e-9


def test_path_clearance_names_the_nearest_geometry() -> None:
    spec = MapSpec(
        (0.0, 0.0, -3.0),
        (8.0, 6.0, 0.0),
        0.5,
        (
            Box((2.0, 2.0, -1.0), (3.0, 3.0, 0.0), name="desk"),
            Cylinder((6.0, 3.0), 0.3, -3.0, 0.0, name="pillar"),
        ),
        vehicle_radius_m=0.25,
    )
    # Straight run at N = 6 - 0.3 - 0.5: 0.5 m from the pillar's side, 1 m above the desk.
    path = np.array([[5.2, 0.5, -2.0], [5.2, 5.5, -2.0]])
    clr = path_clearance(spec, path)
    assert clr.nearest == "pillar"
    assert clr.obstacle_m == pytest.approx(0.5, abs=1e-9)
    assert clr.wall_m == pytest.approx(0.5, abs=1e-12)  # E = 0.5 to the west wall at the start
    assert clr.body_m == pytest.approx(0.25, abs=1e-9)
    # Into the desk: negative, the depth below its top face.
    clr = path_clearance(spec, np.array([[1.0, 2.5, -0.8], [2.5, 2.5, -0.8]]))
    assert clr.nearest == "desk"
    assert clr.obstacle_m == pytest.approx(-0.2, abs=1e-9)
    assert clr.body_m < 0


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_path_clearance_over_many_obstacles_matches_dense_sampling(seed: int) -> None:
    """Several obstacles: later ones are searched only below the nearest so far (a cutoff), and
    the reported minimum must still be the dense-sampled minimum over all of them."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for k in range(int(rng.integers(2, 7))):
        if rng.uniform() < 0.5:
            lo = rng.uniform([0.5, 0.5, -2.5], [6.0, 4.0, -1.0])
            obstacles.append(Box(tuple(lo), tuple(lo + rng.uniform(0.2, 1.5, 3)), name=f"b{k}"))
        else:
            c = rng.uniform([1.0, 1.0], [7.0, 5.0])
            obstacles.append(Cylinder(tuple(c), float(rng.uniform(0.1, 0.6)), -3.0, 0.0,
                                      name=f"c{k}"))
    spec = MapSpec((0.0, 0.0, -3.0), (8.0, 6.0, 0.0), 0.5, tuple(obstacles),
                   vehicle_radius_m=0.25)
    path = rng.uniform([0.2, 0.2, -2.8], [7.8, 5.8, -0.2], size=(int(rng.integers(2, 8)), 3))
    clr = path_clearance(spec, path)
    dense = {}
    for ob in obstacles:
        if isinstance(ob, Box):
            lo, hi = np.asarray(ob.min_ned_m), np.asarray(ob.max_ned_m)
            dense[ob.name] = _dense_min(lambda q, lo=lo, hi=hi: box_signed_distance(q, lo, hi),
                                        path)
        else:
            c = np.asarray(ob.center_ne_m)
            dense[ob.name] = _dense_min(
                lambda q, c=c, ob=ob: cylinder_signed_distance(q, c, ob.radius_m, ob.d_min_m,
                                                               ob.d_max_m), path)
    best = min(dense.values())
    seg = float(np.max(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    assert best - seg / 20000 - 1e-9 <= clr.obstacle_m <= best + 1e-9
    # The named obstacle (unless a wall is nearer) has (within sampling) the overall minimum.
    assert clr.nearest == "wall" or dense[clr.nearest] <= best + seg / 20000 + 1e-9


def test_an_exact_tie_names_the_first_obstacle_of_the_map() -> None:
    # Obstacles are searched nearest-vertex first; an exact tie must still name the map's first.
    twins = tuple(Box((2.0, 2.0, -1.0), (3.0, 3.0, 0.0), name=n) for n in ("first", "second"))
    far = Cylinder((6.0, 4.5), 0.3, -3.0, 0.0, name="far")
    path = np.array([[1.5, 1.5, -1.5], [4.5, 1.8, -1.5], [4.5, 4.5, -1.5]])
    for obstacles in ((far, *twins), (*twins, far)):
        spec = MapSpec((0.0, 0.0, -3.0), (8.0, 6.0, 0.0), 0.5, obstacles, vehicle_radius_m=0.25)
        assert path_clearance(spec, path).nearest == "first"
