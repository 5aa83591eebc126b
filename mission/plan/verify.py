"""Collision check of a generated trajectory: G(w_i, w_j) of eq. (3) on the smooth samples.

G is taken from the *generated* trajectory, not from the straight segment: the set of cells
that the samples (every h, plus linear interpolation down to a tenth of a cell) pass through.
A trajectory is clear when

1. no cell of G is blocked in the inflated grid (``M(p) != -10``, eq. 3), and
2. every sample keeps the vehicle radius from every obstacle and wall (exact distances to the
   boxes and cylinders, so the grid's discretisation cannot hide a graze).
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


def verify_trajectory(spec: MapSpec, blocked: NDArray[np.bool_], traj: Trajectory) -> Verification:
    """Check a trajectory against the inflated grid and the exact obstacles (module doc)."""
    pts, sample_id = dense_positions(traj, spec.resolution_m / 10.0)
    inside = spec.inside_bounds(pts)
    cells = cells_of_points(spec, pts)
    in_blocked = blocked[cells[:, 0], cells[:, 1], cells[:, 2]] | ~inside
    clearance = spec.clearance_m(pts)
    too_close = clearance < spec.vehicle_radius_m - 1e-9
    bad = in_blocked | too_close
    wp_idx = np.asarray(traj.waypoint_indices, dtype=np.int64)
    seg_of_sample = np.clip(
        np.searchsorted(wp_idx, sample_id, side="left") - 1, 0, max(len(wp_idx) - 2, 0)
    )
    bad_segments = tuple(sorted({int(s) for s in seg_of_sample[bad]}))
    n_blocked = len({tuple(c) for c in cells[in_blocked & inside]})
    return Verification(
        ok=not bool(bad.any()),
        bad_segments=bad_segments,
        min_clearance_m=float(clearance.min()) if clearance.size else float("inf"),
        blocked_cells=n_blocked,
    )
