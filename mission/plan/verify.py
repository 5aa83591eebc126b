"""Collision check of a generated trajectory: G(w_i, w_j) of eq. (3) on the smooth samples.

G is taken from the *generated* trajectory, not from the straight segment: the set of cells
that the trajectory passes through, taken as the polyline of its samples (every h). A
trajectory is clear when

1. no cell of G is blocked in the inflated grid (``M(p) != -10``, eq. 3): every sample's cell
   is free, and no chord between consecutive samples enters the interior of a blocked cell
   (an exact segment-box test, so a chord cannot cut a blocked cell's corner between two
   samples that lie outside it), and
2. every sample, and the polyline refined to a tenth of a cell, keeps the vehicle radius from
   every obstacle and wall (exact distances to the boxes and cylinders, so the grid's
   discretisation cannot hide a graze).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mission.maps.model import MapSpec
from mission.plan.simplify import cells_of_points
from mission.types import Trajectory

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Verification:
    """Outcome of the check.

    Attributes
    ----------
    ok : True when both conditions hold everywhere.
    bad_segments : indices i of the waypoint segments (w_i, w_i+1) that violate them.
    min_clearance_m : smallest distance from a sample to an obstacle or wall (m).
    blocked_cells : number of distinct blocked cells in G.
    """

    ok: bool
    bad_segments: tuple[int, ...]
    min_clearance_m: float
    blocked_cells: int


def dense_positions(traj: Trajectory, max_step_m: float) -> tuple[FloatArray, NDArray[np.int64]]:
    """Samples refined so consecutive points are at most ``max_step_m`` apart, with sample ids."""
    p = traj.position_ned_m
    if len(p) < 2:
        return p, np.zeros(len(p), dtype=np.int64)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    sub = np.maximum(1, np.ceil(step / max_step_m).astype(np.int64))
    parts = [p[:1]]
    ids = [np.zeros(1, dtype=np.int64)]
    # Each interval k gets sub[k] points at fractions 1/sub .. 1 of the way to sample k+1.
    rows = np.repeat(np.arange(len(p) - 1), sub)
    first = np.repeat(np.cumsum(sub) - sub, sub)
    offs = (np.arange(len(rows)) - first + 1) / np.repeat(sub, sub)
    parts.append(p[rows] + offs[:, None] * (p[rows + 1] - p[rows]))
    ids.append(rows + 1)
    return np.vstack(parts), np.concatenate(ids)


# A chord that only touches a blocked cell's face (or runs along it) is not inside it; this
# tolerance, in cells, keeps round-off on a face from counting as entering.
_FACE_TOLERANCE_CELLS = 1e-9


def chords_entering_blocked(
    spec: MapSpec, blocked: NDArray[np.bool_], points_ned_m: FloatArray
) -> NDArray[np.bool_]:
    """For each chord (points[k], points[k+1]), whether it enters a blocked cell's interior.

    The chords must be shorter than one cell along each axis (``dense_positions`` at half a
    cell guarantees it), so each chord's cells lie in the 2 x 2 x 2 block at the cell of its
    lower corner. Each blocked cell of that block is tested exactly against the chord with the
    slab method (the chord's parameter interval inside the open box of the cell).
    """
    p = np.asarray(points_ned_m, dtype=np.float64)
    if len(p) < 2:
        return np.zeros(0, dtype=bool)
    rel = (p - np.asarray(spec.bounds_min_ned_m)) / spec.resolution_m
    a, d = rel[:-1], np.diff(rel, axis=0)
    lo = np.floor(np.minimum(rel[:-1], rel[1:])).astype(np.int64)
    hi = np.floor(np.maximum(rel[:-1], rel[1:])).astype(np.int64)
    shape = np.asarray(blocked.shape)
    enters = np.zeros(len(a), dtype=bool)
    eps = _FACE_TOLERANCE_CELLS
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.where(d != 0.0, 1.0 / d, np.inf)
        for offset in np.ndindex(2, 2, 2):
            cell = lo + np.asarray(offset)
            candidate = (cell <= hi).all(axis=1) & (cell >= 0).all(axis=1) & (cell < shape).all(
                axis=1
            )
            if not candidate.any():
                continue
            c = np.clip(cell, 0, shape - 1)
            candidate &= blocked[c[:, 0], c[:, 1], c[:, 2]]
            if not candidate.any():
                continue
            t0 = (cell + eps - a) * inv
            t1 = (cell + 1.0 - eps - a) * inv
            t_in = np.minimum(t0, t1)
            t_out = np.maximum(t0, t1)
            # An axis along which the chord does not move: inside the slab or never.
            still = d == 0.0
            in_slab = (a > cell + eps) & (a < cell + 1.0 - eps)
            t_in = np.where(still, np.where(in_slab, -np.inf, np.inf), t_in)
            t_out = np.where(still, np.where(in_slab, np.inf, -np.inf), t_out)
            enter = np.maximum(t_in.max(axis=1), 0.0)
            leave = np.minimum(t_out.min(axis=1), 1.0)
            enters |= candidate & (enter < leave)
    return enters


def verify_trajectory(spec: MapSpec, blocked: NDArray[np.bool_], traj: Trajectory) -> Verification:
    """Check a trajectory against the inflated grid and the exact obstacles (module doc)."""
    pts, sample_id = dense_positions(traj, spec.resolution_m / 10.0)
    inside = spec.inside_bounds(pts)
    cells = cells_of_points(spec, pts)
    point_blocked = blocked[cells[:, 0], cells[:, 1], cells[:, 2]] & inside
    in_blocked = point_blocked | ~inside
    # The dense points lie on the chords between samples and are at most a tenth of a cell
    # apart, so their chords are the trajectory's polyline in pieces shorter than a cell.
    chord_in_blocked = chords_entering_blocked(spec, blocked, pts)
    in_blocked[1:] |= chord_in_blocked
    clearance = spec.clearance_m(pts)
    too_close = clearance < spec.vehicle_radius_m - 1e-9
    bad = in_blocked | too_close
    wp_idx = np.asarray(traj.waypoint_indices, dtype=np.int64)
    seg_of_sample = np.clip(
        np.searchsorted(wp_idx, sample_id, side="left") - 1, 0, max(len(wp_idx) - 2, 0)
    )
    bad_segments = tuple(sorted({int(s) for s in seg_of_sample[bad]}))
    # A chord can cut a blocked cell whose neighbours hold both its ends: at least one more.
    n_blocked = len({tuple(c) for c in cells[point_blocked]})
    n_blocked = max(n_blocked, int(chord_in_blocked.any()))
    return Verification(
        ok=not bool(bad.any()),
        bad_segments=bad_segments,
        min_clearance_m=float(clearance.min()) if clearance.size else float("inf"),
        blocked_cells=n_blocked,
    )
