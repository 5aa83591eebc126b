"""Geometry of the flight figures: distance of flown points to a planned polyline."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["path_deviation_m"]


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
    for k in range(0, p.shape[0], 256):  # (block, segments) at a time: bounded memory
        q = p[k : k + 256, None, :]
        s = np.clip(np.einsum("bij,ij->bi", q - seg0, d) / dd, 0.0, 1.0)
        nearest = seg0 + s[..., None] * d
        out[k : k + 256] = np.min(np.linalg.norm(q - nearest, axis=2), axis=1)
    return out
