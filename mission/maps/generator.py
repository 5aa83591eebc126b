"""Seeded random maps for training and evaluation: boxes and vertical cylinders in a room.

``random_map(seed, size=16)`` builds a room of ``size x size x max(4, size // 2)`` cells of
0.5 m (an 8 x 8 x 4 m room for the default size), places obstacles until the requested fraction
of interior cells is blocked after inflation, then draws a start and a goal in free cells that
are at least half the room apart and connected by allowed moves. The same seed and arguments
always give the same map (one ``np.random.Generator`` is the only source of randomness).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mission.errors import InputError
from mission.maps.grid import connected_components
from mission.maps.model import Box, Cylinder, MapSpec, Obstacle

DEFAULT_SIZE = 16
DEFAULT_RESOLUTION_M = 0.5


def map_shape(size: int) -> tuple[int, int, int]:
    """Grid shape of a random map of a given size: N x N horizontally, max(4, N // 2) high."""
    return size, size, max(4, size // 2)


def _density(rng: np.random.Generator, density: float | tuple[float, float]) -> float:
    if isinstance(density, tuple | list):
        lo, hi = float(density[0]), float(density[1])
        return float(rng.uniform(lo, hi))
    return float(density)


def random_map(
    seed: int,
    size: int = DEFAULT_SIZE,
    density: float | tuple[float, float] = (0.1, 0.25),
    shapes: Sequence[str] = ("box", "cylinder"),
    resolution_m: float = DEFAULT_RESOLUTION_M,
    vehicle_radius_m: float = 0.25,
    margin_m: float = 0.05,
    max_attempts: int = 50,
    shape: tuple[int, int, int] | None = None,
    floating: bool = False,
) -> MapSpec:
    """Build a random map with a reachable start and goal.

    Parameters
    ----------
    seed : the only source of randomness.
    size : cells along N and E (the height is ``max(4, size // 2)`` cells).
    density : target fraction of interior cells blocked after inflation, or a (low, high) range
        sampled uniformly per map.
    shapes : obstacle kinds to use, any of ``"box"`` and ``"cylinder"``.
    resolution_m, vehicle_radius_m, margin_m : as in ``MapSpec``.
    max_attempts : maps redrawn when start and goal cannot be connected.
    shape : explicit grid shape (Nx, Ny, Nz), overriding ``size`` (rooms of other proportions).
    floating : a third of the obstacles float in the air (touching neither floor nor ceiling);
        off by default, which leaves the maps of every seed as they were.

    Returns
    -------
    A validated ``MapSpec`` with ``start_ned_m`` and ``goal_ned_m`` at free cell centres.
    """
    if size < 6 or size > 64:
        raise InputError(f"random map size must be in 6..64 cells, got {size}")
    if not shapes or any(s not in ("box", "cylinder") for s in shapes):
        raise InputError(f"random map shapes must be 'box' and/or 'cylinder', got {list(shapes)}")
    rng = np.random.default_rng(seed)
    target = _density(rng, density)
    if not 0.0 <= target <= 0.6:
        raise InputError(f"random map density must be in 0..0.6, got {target}")
    nx, ny, nz = shape if shape is not None else map_shape(size)
    if min(nx, ny) < 6 or nz < 4:
        raise InputError(f"random map shape must be at least 6 x 6 x 4 cells, got {(nx, ny, nz)}")
    res = resolution_m
    hi = (nx * res, ny * res, 0.0)
    lo = (0.0, 0.0, -nz * res)
    for _ in range(max_attempts):
        base = MapSpec(lo, hi, res, (), vehicle_radius_m, margin_m, name=f"random-{seed}")
        centers = base.cell_centers_ned_m()
        blocked = base.blocked()
        interior = ~blocked
        n_interior = int(interior.sum())
        obstacles: list[Obstacle] = []
        for _ in range(400):
            if (blocked & interior).sum() >= target * n_interior:
                break
            ob = _random_obstacle(rng, shapes, lo, hi, res, floating)
            obstacles.append(ob)
            # Same rule as MapSpec.blocked(), one obstacle at a time.
            blocked = blocked | (ob.distance_m(centers) < base.inflation_m - 1e-9)
        spec = MapSpec(
            lo, hi, res, tuple(obstacles), vehicle_radius_m, margin_m, name=f"random-{seed}"
        )
        pair = _start_goal(rng, spec, blocked)
        if pair is None:
            continue
        s, g = pair
        return MapSpec(
            lo,
            hi,
            res,
            tuple(obstacles),
            vehicle_radius_m,
            margin_m,
            start_ned_m=tuple(float(x) for x in spec.cell_center(s)),  # type: ignore[arg-type]
            goal_ned_m=tuple(float(x) for x in spec.cell_center(g)),  # type: ignore[arg-type]
            name=f"random-{seed}",
            notes=f"random_map(seed={seed}, size={size}, density={target:.3f}, "
            f"shapes={list(shapes)}, shape={(nx, ny, nz)}, floating={floating})",
        )
    raise InputError(f"could not draw a connected random map for seed {seed}; lower the density")


def _random_obstacle(
    rng: np.random.Generator,
    shapes: Sequence[str],
    lo: tuple[float, float, float],
    hi: tuple[float, float, float],
    res: float,
    floating: bool = False,
) -> Obstacle:
    kind = shapes[int(rng.integers(len(shapes)))]
    height = hi[2] - lo[2]
    # Obstacles stand on the floor (desks, shelves, pillars) or hang from the ceiling (beams,
    # lamps); a third reach the ceiling, so the vehicle cannot always fly over them.
    reach = rng.uniform(0.25, 1.0) * height if rng.random() > 0.33 else height
    from_floor = rng.random() > 0.2
    d_min, d_max = (-reach, 0.0) if from_floor else (lo[2], lo[2] + reach)
    if floating and rng.random() < 1.0 / 3.0:
        # In the air (a duct, a shelf on a wall, a hanging sign): gaps above and below.
        thick = rng.uniform(0.15, 0.5) * height
        top = rng.uniform(lo[2] + 0.15 * height, -0.15 * height - thick)
        d_min, d_max = top, top + thick
    if kind == "cylinder":
        r = float(rng.uniform(0.15, 0.6))
        c = (float(rng.uniform(lo[0], hi[0])), float(rng.uniform(lo[1], hi[1])))
        return Cylinder(c, r, float(d_min), float(d_max))
    w = rng.uniform(0.4, 2.5, size=2)
    c = rng.uniform([lo[0], lo[1]], [hi[0], hi[1]])
    return Box(
        (float(c[0] - w[0] / 2), float(c[1] - w[1] / 2), float(d_min)),
        (float(c[0] + w[0] / 2), float(c[1] + w[1] / 2), float(d_max)),
    )


def _start_goal(
    rng: np.random.Generator, spec: MapSpec, blocked: np.ndarray
) -> tuple[tuple[int, int, int], tuple[int, int, int]] | None:
    free = np.argwhere(~blocked)
    if len(free) < 2:
        return None
    comp = connected_components(blocked)
    idx = np.indices(blocked.shape).transpose(1, 2, 3, 0)
    min_sep = 0.5 * max(spec.shape[0], spec.shape[1])
    for _ in range(20):
        s = tuple(int(x) for x in free[int(rng.integers(len(free)))])
        far = np.argwhere(
            (comp == comp[s]) & (np.linalg.norm(idx - np.array(s), axis=-1) >= min_sep)
        )
        if len(far):
            g = tuple(int(x) for x in far[int(rng.integers(len(far)))])
            return s, g  # type: ignore[return-value]
    return None
