"""Map model: bounds, resolution and obstacles in local NED metres; the grid function M (eq. 2-3).

A map is a room (its bounds are walls) discretised into ``Nx x Ny x Nz`` cubic cells of side
``resolution_m`` (the paper's ``N x N x N`` grid is the case ``Nx = Ny = Nz``). Cell ``(i, j, k)``
has its centre at ``bounds_min + (index + 0.5) * resolution`` along N, E and D; ``k = 0`` is the
top layer (most negative D).

Obstacles are axis-aligned boxes and vertical cylinders. For planning they are *inflated* by the
vehicle radius plus a safety margin: a cell is blocked (``M = -10``) when its centre is closer
than ``vehicle_radius_m + margin_m`` to an obstacle or to a wall (configuration space, so the
vehicle's centre may visit every free cell centre). The smooth trajectory is verified against the
obstacles inflated by the vehicle radius alone: the margin is the slack that smoothing may use.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from mission.errors import InputError

FloatArray = NDArray[np.float64]

#: Values of the grid function M of eq. (2)-(3).
M_START = 1
M_GOAL = 10
M_OBSTACLE = -10
M_FREE = 0


@dataclass(frozen=True, slots=True)
class Box:
    """Axis-aligned box obstacle, corners in local NED metres."""

    min_ned_m: tuple[float, float, float]
    max_ned_m: tuple[float, float, float]
    name: str = ""
    kind: Literal["box"] = "box"

    def distance_m(self, points_ned_m: FloatArray) -> FloatArray:
        """Euclidean distance (m) from each point (K, 3) to the box; 0 inside."""
        lo = np.asarray(self.min_ned_m)
        hi = np.asarray(self.max_ned_m)
        gap = np.maximum(np.maximum(lo - points_ned_m, points_ned_m - hi), 0.0)
        return np.asarray(np.linalg.norm(gap, axis=-1), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Cylinder:
    """Vertical cylinder obstacle: axis at ``center_ne_m``, from ``d_min_m`` up to ``d_max_m``."""

    center_ne_m: tuple[float, float]
    radius_m: float
    d_min_m: float
    d_max_m: float
    name: str = ""
    kind: Literal["cylinder"] = "cylinder"

    def distance_m(self, points_ned_m: FloatArray) -> FloatArray:
        """Euclidean distance (m) from each point (K, 3) to the solid cylinder; 0 inside."""
        c = np.asarray(self.center_ne_m)
        radial = np.linalg.norm(points_ned_m[..., :2] - c, axis=-1) - self.radius_m
        radial = np.maximum(radial, 0.0)
        d = points_ned_m[..., 2]
        axial = np.maximum(np.maximum(self.d_min_m - d, d - self.d_max_m), 0.0)
        return np.asarray(np.hypot(radial, axial), dtype=np.float64)


Obstacle = Box | Cylinder


def _bbox(ob: Obstacle) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Axis-aligned bounding box (min, max) of an obstacle, NED metres."""
    if isinstance(ob, Box):
        return ob.min_ned_m, ob.max_ned_m
    (n, e), r = ob.center_ne_m, ob.radius_m
    return (n - r, e - r, ob.d_min_m), (n + r, e + r, ob.d_max_m)


@dataclass(frozen=True, slots=True)
class MapSpec:
    """A room with obstacles, as read from a map file (see ``mission.maps.io``).

    Attributes
    ----------
    bounds_min_ned_m, bounds_max_ned_m : room corners (m); the bounds are walls.
    resolution_m : cell side (m); each extent must be a whole number of cells.
    obstacles : boxes and vertical cylinders.
    vehicle_radius_m, margin_m : inflation radius = vehicle radius + margin (m).
    start_ned_m, goal_ned_m : optional default start and goal (m).
    name : a label for plots and plan.json.
    """

    bounds_min_ned_m: tuple[float, float, float]
    bounds_max_ned_m: tuple[float, float, float]
    resolution_m: float
    obstacles: tuple[Obstacle, ...] = ()
    vehicle_radius_m: float = 0.25
    margin_m: float = 0.05
    start_ned_m: tuple[float, float, float] | None = None
    goal_ned_m: tuple[float, float, float] | None = None
    name: str = ""
    notes: str = field(default="", compare=False)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid size (Nx, Ny, Nz) along N, E, D."""
        ext = np.asarray(self.bounds_max_ned_m) - np.asarray(self.bounds_min_ned_m)
        n = np.rint(ext / self.resolution_m).astype(int)
        return int(n[0]), int(n[1]), int(n[2])

    @property
    def inflation_m(self) -> float:
        """Radius by which obstacles and walls are grown for the grid (m)."""
        return self.vehicle_radius_m + self.margin_m

    def cell_centers_ned_m(self) -> FloatArray:
        """Centres of all cells, shape (Nx, Ny, Nz, 3), metres."""
        nx, ny, nz = self.shape
        lo = np.asarray(self.bounds_min_ned_m)
        axes = [
            lo[a] + (np.arange(n) + 0.5) * self.resolution_m for a, n in enumerate((nx, ny, nz))
        ]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        return np.asarray(g, dtype=np.float64)

    def cell_of(self, point_ned_m: FloatArray | tuple[float, float, float]) -> tuple[int, int, int]:
        """Index of the cell containing a point (points on a cell face go to the lower cell)."""
        p = np.asarray(point_ned_m, dtype=np.float64)
        rel = (p - np.asarray(self.bounds_min_ned_m)) / self.resolution_m
        idx = np.ceil(rel - 1e-9).astype(int) - 1
        idx = np.maximum(idx, 0)
        return int(idx[0]), int(idx[1]), int(idx[2])

    def cell_center(self, cell: tuple[int, int, int] | NDArray[np.int64]) -> FloatArray:
        """Centre (m) of a cell index, or of an (K, 3) array of indices."""
        c = np.asarray(cell, dtype=np.float64)
        return np.asarray(self.bounds_min_ned_m) + (c + 0.5) * self.resolution_m

    def inside_bounds(
        self, points_ned_m: FloatArray, clearance_m: float = 0.0
    ) -> NDArray[np.bool_]:
        """Whether points (K, 3) lie inside the room shrunk by ``clearance_m`` on every side."""
        p = np.atleast_2d(points_ned_m)
        lo = np.asarray(self.bounds_min_ned_m) + clearance_m
        hi = np.asarray(self.bounds_max_ned_m) - clearance_m
        return np.asarray(np.all((p >= lo - 1e-12) & (p <= hi + 1e-12), axis=-1))

    def obstacle_distance_m(self, points_ned_m: FloatArray) -> FloatArray:
        """Distance (m) from each point (..., 3) to the nearest obstacle (inf if there is none).

        Points (K, 3) are taken in chunks of consecutive points (a trajectory's are close
        together); per chunk, obstacles are visited nearest bounding box first and the visit
        stops once the next box is farther than every point's distance so far: an obstacle
        is never nearer than its bounding box, so the result is the same as visiting all.
        """
        p = np.asarray(points_ned_m, dtype=np.float64)
        if p.ndim != 2 or len(self.obstacles) < 8:
            out = np.full(p.shape[:-1], np.inf)
            for ob in self.obstacles:
                out = np.minimum(out, ob.distance_m(p))
            return out
        lo = np.array([_bbox(ob)[0] for ob in self.obstacles])
        hi = np.array([_bbox(ob)[1] for ob in self.obstacles])
        out = np.full(len(p), np.inf)
        for k in range(0, len(p), 256):
            chunk = p[k : k + 256]
            gap = np.maximum(np.maximum(lo - chunk.max(axis=0), chunk.min(axis=0) - hi), 0.0)
            box_lb = np.linalg.norm(gap, axis=1)
            best = np.full(len(chunk), np.inf)
            for i in np.argsort(box_lb, kind="stable"):
                if box_lb[i] > best.max():
                    break
                best = np.minimum(best, self.obstacles[i].distance_m(chunk))
            out[k : k + 256] = best
        return out

    def wall_distance_m(self, points_ned_m: FloatArray) -> FloatArray:
        """Distance (m) from each point (..., 3) to the nearest wall (negative outside the room)."""
        p = np.asarray(points_ned_m, dtype=np.float64)
        lo = np.asarray(self.bounds_min_ned_m)
        hi = np.asarray(self.bounds_max_ned_m)
        return np.asarray(np.min(np.minimum(p - lo, hi - p), axis=-1), dtype=np.float64)

    def clearance_m(self, points_ned_m: FloatArray) -> FloatArray:
        """Distance (m) to the nearest obstacle or wall, per point."""
        return np.minimum(
            self.obstacle_distance_m(points_ned_m), self.wall_distance_m(points_ned_m)
        )

    def blocked(self) -> NDArray[np.bool_]:
        """Occupancy of the inflated map, shape (Nx, Ny, Nz): True where ``M = -10``.

        Each obstacle's distance is evaluated only on the cells of its bounding box grown by
        the inflation radius (plus a cell): outside it the distance is at least the radius, so
        the result equals ``clearance_m(cell centres) < inflation`` at a fraction of the work.
        """
        centers = self.cell_centers_ned_m()
        infl = self.inflation_m - 1e-9  # strictly closer is blocked; 1e-9 keeps exact ties free
        out = self.wall_distance_m(centers) < infl
        lo = np.asarray(self.bounds_min_ned_m)
        shape = np.asarray(self.shape)
        for ob in self.obstacles:
            if isinstance(ob, Box):
                a, b = np.asarray(ob.min_ned_m), np.asarray(ob.max_ned_m)
            else:
                r = ob.radius_m
                a = np.array([ob.center_ne_m[0] - r, ob.center_ne_m[1] - r, ob.d_min_m])
                b = np.array([ob.center_ne_m[0] + r, ob.center_ne_m[1] + r, ob.d_max_m])
            i0 = np.clip(np.floor((a - infl - lo) / self.resolution_m).astype(int) - 1, 0, shape)
            i1 = np.clip(np.ceil((b + infl - lo) / self.resolution_m).astype(int) + 1, 0, shape)
            if np.any(i1 <= i0):
                continue
            sl = tuple(slice(int(p), int(q)) for p, q in zip(i0, i1, strict=True))
            out[sl] |= ob.distance_m(centers[sl]) < infl
        return np.asarray(out)

    def point_is_free(self, point_ned_m: FloatArray | tuple[float, float, float]) -> bool:
        """Whether the vehicle centre may be at a point (clear by the vehicle radius)."""
        p = np.asarray(point_ned_m, dtype=np.float64).reshape(1, 3)
        return bool(self.clearance_m(p)[0] >= self.vehicle_radius_m)


def grid_function(
    spec: MapSpec, start_cell: tuple[int, int, int], goal_cell: tuple[int, int, int]
) -> NDArray[np.int8]:
    """The grid function M of eq. (2)-(3): start 1, goal 10, inflated obstacle -10, free 0.

    Parameters
    ----------
    spec : the map.
    start_cell, goal_cell : cell indices of w_0 and w_{k-1}.

    Returns
    -------
    (Nx, Ny, Nz) int8 array.
    """
    m = np.where(spec.blocked(), M_OBSTACLE, M_FREE).astype(np.int8)
    m[start_cell] = M_START
    m[goal_cell] = M_GOAL
    return m


def validate(spec: MapSpec) -> MapSpec:
    """Check a map's geometry; raise ``InputError`` with a one-line message if it is unusable."""
    lo = np.asarray(spec.bounds_min_ned_m, dtype=np.float64)
    hi = np.asarray(spec.bounds_max_ned_m, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise InputError("map bounds must be finite numbers")
    if np.any(hi <= lo):
        raise InputError(
            f"map bounds max {hi.tolist()} must exceed min {lo.tolist()} on every axis"
        )
    if not (np.isfinite(spec.resolution_m) and spec.resolution_m > 0):
        raise InputError(f"map resolution_m must be > 0, got {spec.resolution_m}")
    cells = (hi - lo) / spec.resolution_m
    if np.any(np.abs(cells - np.rint(cells)) > 1e-6):
        raise InputError(
            f"map extent {(hi - lo).tolist()} m is not a whole number of "
            f"{spec.resolution_m} m cells"
        )
    if np.any(np.rint(cells) < 2) or np.prod(np.rint(cells)) > 200_000:
        raise InputError(
            f"map grid {np.rint(cells).astype(int).tolist()} must be >= 2 and <= 200k cells"
        )
    if spec.vehicle_radius_m < 0 or spec.margin_m < 0:
        raise InputError("vehicle_radius_m and margin_m must be >= 0")
    for i, ob in enumerate(spec.obstacles):
        label = ob.name or f"#{i}"
        if isinstance(ob, Box):
            a, b = np.asarray(ob.min_ned_m), np.asarray(ob.max_ned_m)
            if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(b > a)):
                raise InputError(f"obstacle {label}: box max must exceed min on every axis")
        else:
            if not (ob.radius_m > 0 and ob.d_max_m > ob.d_min_m):
                raise InputError(
                    f"obstacle {label}: cylinder needs radius_m > 0 and d_max_m > d_min_m"
                )
    for label, p in (("start", spec.start_ned_m), ("goal", spec.goal_ned_m)):
        if p is not None:
            check_point(spec, p, label)
    return spec


def check_point(
    spec: MapSpec, point_ned_m: tuple[float, float, float] | FloatArray, label: str
) -> None:
    """Raise ``InputError`` if a start/goal point is outside the room or in an obstacle."""
    p = np.asarray(point_ned_m, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(p)):
        raise InputError(f"{label} {p.tolist()} must be three finite numbers N,E,D in metres")
    if not spec.inside_bounds(p.reshape(1, 3), spec.vehicle_radius_m)[0]:
        raise InputError(
            f"{label} {p.tolist()} is outside the map (bounds {list(spec.bounds_min_ned_m)} .. "
            f"{list(spec.bounds_max_ned_m)} m, less the {spec.vehicle_radius_m} m vehicle radius)"
        )
    if not spec.point_is_free(p):
        raise InputError(
            f"{label} {p.tolist()} is inside an obstacle (or within the {spec.vehicle_radius_m} m "
            "vehicle radius of one); move it to free space"
        )
    cell = spec.cell_of(p)
    centre = spec.cell_center(cell).reshape(1, 3)
    if spec.clearance_m(centre)[0] < spec.inflation_m - 1e-9:  # the cell is blocked (M = -10)
        raise InputError(
            f"{label} {p.tolist()} lies in grid cell {list(cell)}, which the "
            f"{spec.inflation_m:.2f} m inflation blocks; move it further from obstacles and walls"
        )
