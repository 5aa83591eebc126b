"""Geometry of the flight figures: distance of flown points to a planned polyline."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["PolylineDistance", "path_deviation_m"]


def path_deviation_m(points_ned_m: FloatArray, path_ned_m: FloatArray) -> FloatArray:
    """Distance from each point (K, 3) to the polyline ``path_ned_m`` (M, 3), exactly."""
    p = np.atleast_2d(np.asarray(points_ned_m, dtype=np.float64))
    a = np.asarray(path_ned_m, dtype=np.float64)
    if a.shape[0] == 1:
        return np.linalg.norm(p - a[0], axis=1)
    seg0, seg1 = a[:-1], a[1:]
    d = seg1 - seg0
    dd = np.einsum("ij,ij->i", d, d)
    dd = np.where(dd > 0, dd, 1.0)
    out = np.empty(p.shape[0])
    # (block, segments) temporaries of at most ~4 M elements: bounded memory on long paths.
    block = max(1, min(256, 4_000_000 // max(1, seg0.shape[0])))
    for k in range(0, p.shape[0], block):
        q = p[k : k + block, None, :]
        s = np.clip(np.einsum("bij,ij->bi", q - seg0, d) / dd, 0.0, 1.0)
        nearest = seg0 + s[..., None] * d
        out[k : k + block] = np.min(np.linalg.norm(q - nearest, axis=2), axis=1)
    return out


class PolylineDistance:
    """Exact distance from single points to a long, densely sampled polyline, in O(log M).

    The closest point ``c`` of the polyline lies on some segment ``[a, b]`` of length at most
    ``L``; then ``|q - a| <= |q - c| + L <= d_nn + L`` where ``d_nn`` is the distance to the
    nearest vertex. So the segments next to the vertices within ``d_nn + L`` (a k-d tree ball
    query, scipy) contain the answer, and only they are measured (:func:`path_deviation_m`).
    For the one-hour survey (360 000 samples) this is microseconds per point instead of the
    ~10 ms of measuring every segment, which the rx thread cannot afford at a speed factor.
    """

    def __init__(self, path_ned_m: FloatArray) -> None:
        from scipy.spatial import cKDTree

        self._path = np.asarray(path_ned_m, dtype=np.float64).reshape(-1, 3)
        self._tree = cKDTree(self._path)
        seg = np.diff(self._path, axis=0)
        self._max_seg_m = float(np.max(np.linalg.norm(seg, axis=1))) if seg.size else 0.0

    def __call__(self, point_ned_m: FloatArray) -> float:
        q = np.asarray(point_ned_m, dtype=np.float64).reshape(3)
        n = self._path.shape[0]
        if n == 1:
            return float(np.linalg.norm(q - self._path[0]))
        d_nn, _ = self._tree.query(q)
        near = self._tree.query_ball_point(q, float(d_nn) + self._max_seg_m + 1e-9)
        idx = np.asarray(near, dtype=np.int64)
        seg = np.unique(np.clip(np.concatenate([idx - 1, idx]), 0, n - 2))
        a = self._path[seg]
        d = self._path[seg + 1] - a
        dd = np.einsum("ij,ij->i", d, d)
        s = np.clip(np.einsum("ij,ij->i", q - a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
        return float(np.min(np.linalg.norm(q - (a + s[:, None] * d), axis=1)))
