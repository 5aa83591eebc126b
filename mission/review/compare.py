"""The flight against its plan: the planned trajectory of a plan.json, time alignment, and the
distance of flown points to the planned path (``replay --summary`` and ``--plot``)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from links import dense
from mission.errors import InputError

__all__ = [
    "align_to_plan",
    "distance_to_polyline",
    "planned_path_from_plan_json",
    "planned_trajectory",
    "planned_trajectory_from_plan_json",
]

FloatArray = NDArray[np.float64]


def planned_trajectory(data: bytes) -> tuple[FloatArray, FloatArray]:
    """(t_s, positions (K, 3) NED) of a plan.json, validated by ``mission.files.planjson``.

    ``InputError`` (one line) when the document is not a plan ``planjson`` accepts.
    """
    from mission.files.planjson import plan_from_dict

    try:
        doc = plan_from_dict(json.loads(data))
    except ValueError as err:  # json.JSONDecodeError is one
        raise InputError(f"plan.json is not JSON ({err})") from None
    return doc.trajectory.t_s, doc.trajectory.position_ned_m


def planned_trajectory_from_plan_json(
    data: bytes,
) -> tuple[FloatArray | None, FloatArray] | None:
    """(t_s or None, positions (K, 3) NED) of plan.json's trajectory (its waypoints if none)."""
    try:
        doc = json.loads(data)
    except ValueError:
        return None
    if not isinstance(doc, dict):
        return None
    traj = doc.get("trajectory")
    if isinstance(traj, dict) and traj.get("layout") == "blocks":
        traj = _joined(traj)  # version 3: the series in time blocks
    pts = traj.get("position") if isinstance(traj, dict) else None
    t = traj.get("t") if isinstance(traj, dict) else None
    if pts is None or (isinstance(pts, list) and not pts):
        pts, t = doc.get("waypoints"), None
    try:  # JSON lists (plan.json v1) or encoded arrays (v2, links.dense)
        a = dense.as_array(pts)
        ta = None if t is None else dense.as_array(t)
    except (TypeError, ValueError):
        return None
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
        return None
    if ta is not None and (ta.shape != (a.shape[0],) or np.any(np.diff(ta) <= 0)):
        ta = None
    return ta, a


def _joined(traj: dict[str, Any]) -> dict[str, Any] | None:
    """``t`` and ``position`` of a version 3 trajectory, its blocks joined (None if broken)."""
    blocks = traj.get("blocks")
    try:
        t = np.concatenate([dense.as_array(b["t"]) for b in blocks])
        pos = np.concatenate([dense.as_array(b["position"]) for b in blocks])
    except (TypeError, ValueError, KeyError):
        return None
    return {"t": t, "position": pos}


def planned_path_from_plan_json(data: bytes) -> FloatArray | None:
    """The planned trajectory's positions (K, 3) NED from plan.json bytes (waypoints if none)."""
    got = planned_trajectory_from_plan_json(data)
    return None if got is None else got[1]


def align_to_plan(
    t_s: FloatArray, position_ned_m: FloatArray, plan_t_s: FloatArray, plan_ned_m: FloatArray
) -> tuple[float, FloatArray]:
    """Time offset tau of the plan's clock in the log, and the error |p(t) - plan(t - tau)|.

    The log does not say when the plan's t = 0 was (setpoints may stream before the mode
    switch), so tau is the offset that minimises the RMS error: a grid (0.05 s, or coarser for
    very long logs) over every offset that overlaps the plan with the flight, refined by factors
    of 10 down to 1 ms around the best. The plan is held at its ends outside [0, T] (the vehicle
    waits at the start, hovers at the end).
    """

    def rms(tau: float, t: FloatArray, p: FloatArray) -> float:
        q = np.column_stack([np.interp(t - tau, plan_t_s, plan_ned_m[:, i]) for i in range(3)])
        return float(np.sqrt(np.mean(np.sum((p - q) ** 2, axis=1))))

    # Coarse search on at most 2000 evenly spaced samples and 2000 offsets (long logs stay
    # fast), then refine by factors of 10 on all samples down to 1 ms.
    sub = np.unique(np.linspace(0, t_s.size - 1, min(t_s.size, 2000)).astype(int))
    ts, ps = t_s[sub], position_ned_m[sub]
    lo, hi = float(t_s[0] - plan_t_s[-1]), float(t_s[-1] - plan_t_s[0])
    step = max(0.05, (hi - lo) / 2000)
    grid = np.arange(lo, hi + step, step)
    tau = float(grid[int(np.argmin([rms(x, ts, ps) for x in grid]))])
    while step > 0.001 + 1e-12:
        fine_step = max(step / 10, 0.001)
        fine = np.arange(tau - step, tau + step + fine_step / 2, fine_step)
        tau = float(fine[int(np.argmin([rms(x, t_s, position_ned_m) for x in fine]))])
        step = fine_step
    q = np.column_stack([np.interp(t_s - tau, plan_t_s, plan_ned_m[:, i]) for i in range(3)])
    return tau, np.linalg.norm(position_ned_m - q, axis=1)


def _point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance of points p (..., 3) to segments [a, b] (..., 3), elementwise."""
    ab = b - a
    ab2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    u = np.clip(np.sum((p - a) * ab, axis=-1) / ab2, 0.0, 1.0)
    return np.linalg.norm(p - (a + u[..., None] * ab), axis=-1)


def distance_to_polyline(
    points: FloatArray,
    polyline: FloatArray,
    max_exact_vertices: int = 5000,
    prune_above: int = 2_000_000,
) -> FloatArray:
    """Euclidean distance of each point (K, 3) to the polyline (M, 3) (nearest segment).

    Up to ``max_exact_vertices`` the result is exact: every segment is checked (chunked) or,
    when K x M exceeds ``prune_above`` (a long log against a sampled plan), only the 16 segments
    with the nearest midpoints (KD-tree) for each point whose bound proves the rest farther:
    a segment j with midpoint c_j and half-length h_j is at least |p - c_j| - max h away, so
    if the 16th nearest midpoint minus max h is no nearer than the best of the 16, no other
    segment is nearer; points without that proof are checked against every segment. Longer
    polylines (long, finely sampled plans) check the segments around the 16 nearest vertices
    found with a KD-tree (scipy), which is exact whenever the vertex spacing is small against
    the distance to the path -- true for a sampled trajectory.
    """
    if polyline.shape[0] == 1:
        return np.linalg.norm(points - polyline[0], axis=1)
    if polyline.shape[0] <= max_exact_vertices:
        a, b = polyline[:-1], polyline[1:]
        out = np.empty(points.shape[0])
        todo = np.arange(points.shape[0])
        if points.shape[0] * a.shape[0] > prune_above and a.shape[0] > 16:
            from scipy.spatial import cKDTree

            half_max = float(np.max(np.linalg.norm(b - a, axis=1))) / 2
            dk, seg = cKDTree((a + b) / 2).query(points, k=16)
            d = _point_segment_distance(points[:, None, :], a[seg], b[seg])
            best = np.min(d, axis=1)
            proven = dk[:, -1] - half_max >= best
            out[proven] = best[proven]
            todo = np.flatnonzero(~proven)
        for s in range(0, todo.size, 256):  # chunks keep memory at 256 x M x 3
            i = todo[s : s + 256]
            out[i] = np.min(_point_segment_distance(points[i, None, :], a[None], b[None]), axis=1)
        return out
    from scipy.spatial import cKDTree

    k = min(16, polyline.shape[0])
    _, idx = cKDTree(polyline).query(points, k=k)
    seg = np.clip(np.concatenate([idx - 1, idx], axis=1), 0, polyline.shape[0] - 2)
    d = _point_segment_distance(points[:, None, :], polyline[seg], polyline[seg + 1])
    return np.min(d, axis=1)
