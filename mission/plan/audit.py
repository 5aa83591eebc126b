"""An independent collision audit of a flown trajectory (for benchmarks and evaluation).

It shares nothing with the planning gate (``mission.plan.verify``) or the map's grid and
distance code (``mission.maps``): it reads the primitives' numbers from the map (box corners,
cylinder axis / radius / extent, room bounds) and computes exact distances itself, on the
trajectory resampled by linear interpolation at ``spacing_m`` (default 1 cm: 5x denser than the
gate's tenth of a 0.5 m cell). A sample collides when it is closer than the vehicle radius to a
box, a vertical cylinder or a wall (1e-9 m tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Audit:
    """Outcome: whether any sample collides, how many, and the least clearance found (m)."""

    collides: bool
    colliding_samples: int
    min_clearance_m: float
    samples: int


def resample(positions: FloatArray, spacing_m: float) -> FloatArray:
    """Points along the polyline of ``positions`` at most ``spacing_m`` apart (ends kept)."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 2:
        return p
    seg = np.sqrt(((p[1:] - p[:-1]) ** 2).sum(axis=1))
    n = np.maximum(1, np.ceil(seg / spacing_m).astype(np.int64))
    out = [p[:1]]
    for k in range(len(seg)):
        f = (np.arange(1, n[k] + 1) / n[k])[:, None]
        out.append(p[k] + f * (p[k + 1] - p[k]))
    return np.vstack(out)


def _box_distance(pts: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    nearest = np.minimum(np.maximum(pts, lo), hi)  # closest point of the solid box
    return np.asarray(np.sqrt(((pts - nearest) ** 2).sum(axis=1)))


def _cylinder_distance(
    pts: FloatArray, cn: float, ce: float, r: float, d0: float, d1: float
) -> FloatArray:
    rho = np.hypot(pts[:, 0] - cn, pts[:, 1] - ce)
    out_r = np.maximum(rho - r, 0.0)
    out_d = np.maximum(np.maximum(d0 - pts[:, 2], pts[:, 2] - d1), 0.0)
    return np.asarray(np.sqrt(out_r**2 + out_d**2))


def audit_trajectory(spec: Any, positions_ned_m: FloatArray, spacing_m: float = 0.01) -> Audit:
    """Audit a trajectory's positions (K, 3) against the map's primitives (module doc)."""
    pts = resample(positions_ned_m, spacing_m)
    lo = np.asarray(spec.bounds_min_ned_m, dtype=np.float64)
    hi = np.asarray(spec.bounds_max_ned_m, dtype=np.float64)
    clear = np.min(np.concatenate([pts - lo, hi - pts], axis=1), axis=1)  # walls
    for ob in spec.obstacles:
        if ob.kind == "box":
            d = _box_distance(pts, np.asarray(ob.min_ned_m), np.asarray(ob.max_ned_m))
        else:
            cn, ce = ob.center_ne_m
            d = _cylinder_distance(pts, cn, ce, ob.radius_m, ob.d_min_m, ob.d_max_m)
        clear = np.minimum(clear, d)
    bad = clear < float(spec.vehicle_radius_m) - 1e-9
    return Audit(bool(bad.any()), int(bad.sum()), float(clear.min()), len(pts))
