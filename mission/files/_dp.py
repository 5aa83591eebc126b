"""The compiled Douglas-Peucker kernel of ``planjson.simplified_path`` (numba, cached).

Douglas & Peucker (1973): a stretch [a, b] keeps its farthest point from the chord a-b (the
first of equals) when that is farther than the tolerance, and both halves are simplified in
turn; an explicit stack instead of recursion.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def douglas_peucker_keep(pts: np.ndarray, tol: float, block: int) -> np.ndarray:  # pragma: no cover
    """Mask of the kept vertices of ``pts`` (K, 3); stretches of ``block`` are independent."""
    n = pts.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    keep[0] = True
    keep[n - 1] = True
    stack = np.empty((2 * n + 2, 2), dtype=np.int64)
    for lo in range(0, n - 1, block):
        hi = min(lo + block, n - 1)
        keep[lo] = True
        keep[hi] = True
        top = 0
        stack[0, 0] = lo
        stack[0, 1] = hi
        top = 1
        while top > 0:
            top -= 1
            a = stack[top, 0]
            b = stack[top, 1]
            if b - a < 2:
                continue
            c0 = pts[b, 0] - pts[a, 0]
            c1 = pts[b, 1] - pts[a, 1]
            c2 = pts[b, 2] - pts[a, 2]
            ll = c0 * c0 + c1 * c1 + c2 * c2
            best = -1.0
            arg = a + 1
            for i in range(a + 1, b):
                q0 = pts[i, 0] - pts[a, 0]
                q1 = pts[i, 1] - pts[a, 1]
                q2 = pts[i, 2] - pts[a, 2]
                s = 0.0
                if ll > 0.0:
                    s = (q0 * c0 + q1 * c1 + q2 * c2) / ll
                    s = min(max(s, 0.0), 1.0)
                r0 = q0 - s * c0
                r1 = q1 - s * c1
                r2 = q2 - s * c2
                d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                if d > best:
                    best = d
                    arg = i
            if best > tol:
                keep[arg] = True
                stack[top, 0] = a
                stack[top, 1] = arg
                stack[top + 1, 0] = arg
                stack[top + 1, 1] = b
                top += 2
    return keep
