"""Pure SO(3) math: hat/vee, exp/log, the Cayley map, quaternions (``wxyz``), re-orthonormalisation.

Every function is a small numba kernel (``@njit(cache=True)``) so the dynamics and controllers can
call it without Python overhead; with ``NUMBA_DISABLE_JIT=1`` the same code runs as plain numpy
(that is the plain-numpy baseline of ``bench/sim.py``).

Conventions: ``hat(a) @ b == cross(a, b)``; ``vee(R - R.T) == 2 sin(theta) n`` for
``R = exp(theta hat(n))`` (SIM_NOTES pitfall 2: the factor 2 matters).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.core import config as _numba_config
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# Small dense products. Compiled, numba's ``@`` calls BLAS (gemm/gemv), whose call overhead
# dominated the step (lgvi_step: 7.9 us with ``@``); explicit loops are several times faster.
# With NUMBA_DISABLE_JIT=1 (the plain-numpy baseline) they are numpy's own ``@``.
if getattr(_numba_config, "DISABLE_JIT", 0):

    def mm(A: FloatArray, B: FloatArray) -> FloatArray:
        """Matrix product ``A @ B``."""
        return A @ B

    def mv(A: FloatArray, x: FloatArray) -> FloatArray:
        """Matrix-vector product ``A @ x``."""
        return A @ x

else:

    @njit(cache=True)
    def mm(A: FloatArray, B: FloatArray) -> FloatArray:
        """Matrix product ``A @ B`` (explicit loops: small matrices)."""
        n, k = A.shape
        m = B.shape[1]
        C = np.zeros((n, m))
        for i in range(n):
            for j in range(m):
                acc = 0.0
                for r in range(k):
                    acc += A[i, r] * B[r, j]
                C[i, j] = acc
        return C

    @njit(cache=True)
    def mv(A: FloatArray, x: FloatArray) -> FloatArray:
        """Matrix-vector product ``A @ x`` (explicit loops: small matrices)."""
        n, k = A.shape
        y = np.zeros(n)
        for i in range(n):
            acc = 0.0
            for r in range(k):
                acc += A[i, r] * x[r]
            y[i] = acc
        return y


@njit(cache=True)
def hat(a: FloatArray) -> FloatArray:
    """The skew matrix of a 3-vector: ``hat(a) @ b == a x b``."""
    out = np.zeros((3, 3))
    out[0, 1] = -a[2]
    out[0, 2] = a[1]
    out[1, 0] = a[2]
    out[1, 2] = -a[0]
    out[2, 0] = -a[1]
    out[2, 1] = a[0]
    return out


@njit(cache=True)
def vee(S: FloatArray) -> FloatArray:
    """Inverse of ``hat`` for a skew matrix (uses the antisymmetric part)."""
    out = np.empty(3)
    out[0] = 0.5 * (S[2, 1] - S[1, 2])
    out[1] = 0.5 * (S[0, 2] - S[2, 0])
    out[2] = 0.5 * (S[1, 0] - S[0, 1])
    return out


@njit(cache=True)
def cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a x b`` for 3-vectors (written out: cheaper than ``np.cross`` on tiny arrays)."""
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def exp_so3(w: FloatArray) -> FloatArray:
    """Rodrigues' formula ``exp(hat(w))``, with a Taylor branch near zero."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    if th < 1e-6:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    W = hat(w)
    return np.eye(3) + a * W + b * mm(W, W)


@njit(cache=True)
def log_so3(R: FloatArray) -> FloatArray:
    """The rotation vector ``theta n`` of ``R`` (inverse of ``exp_so3`` for theta in [0, pi]).

    Uses ``vee(R - R^T) = 2 sin(theta) n`` away from pi and the symmetric part near pi, where
    the antisymmetric part vanishes.
    """
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    v = np.empty(3)
    v[0] = R[2, 1] - R[1, 2]
    v[1] = R[0, 2] - R[2, 0]
    v[2] = R[1, 0] - R[0, 1]
    # atan2 of (sin, cos) is well conditioned at both ends, unlike acos(c) near 0 and pi.
    th = math.atan2(0.5 * math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), c)
    if th < 1e-6:
        # sin(th)/th ~ 1 - th^2/6; v = 2 sin(th) n
        return v * (0.5 * (1.0 + th * th / 6.0))
    if th < math.pi - 1e-3:
        return v * (th / (2.0 * math.sin(th)))
    # Near pi the antisymmetric part vanishes: use n n^T = (sym(R) - cos(th) I) / (1 - cos(th)),
    # take its largest column, and the sign of n from v = 2 sin(th) n.
    B = (0.5 * (R + R.T) - c * np.eye(3)) / (1.0 - c)
    k = 0
    if B[1, 1] > B[k, k]:
        k = 1
    if B[2, 2] > B[k, k]:
        k = 2
    n = B[:, k] / math.sqrt(B[k, k])
    n = n / math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    s = n[0] * v[0] + n[1] * v[1] + n[2] * v[2]
    if s < 0.0:
        n = -n
    return n * th


@njit(cache=True)
def cayley(phi: FloatArray) -> FloatArray:
    """Cayley map ``(I + hat(p))(I - hat(p))^-1 = I + 2 (hat(p) + hat(p)^2) / (1 + |p|^2)``."""
    P = hat(phi)
    n2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    return np.eye(3) + (2.0 / (1.0 + n2)) * (P + mm(P, P))


@njit(cache=True)
def rotation_angle(R: FloatArray) -> float:
    """Angle in [0, pi] of a rotation matrix (robust near 0 via the antisymmetric part)."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    s = 0.5 * math.sqrt(
        (R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2
    )
    return math.atan2(s, c)


@njit(cache=True)
def quat_from_rotation(R: FloatArray) -> FloatArray:
    """Unit quaternion ``wxyz`` (w >= 0) of a body-to-world rotation matrix (Shepperd's method)."""
    q = np.empty(4)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q[0] = 0.25 * s
        q[1] = (R[2, 1] - R[1, 2]) / s
        q[2] = (R[0, 2] - R[2, 0]) / s
        q[3] = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (R[0, 1] + R[1, 0]) / s
        q[3] = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0] = (R[0, 2] - R[2, 0]) / s
        q[1] = (R[0, 1] + R[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0] = (R[1, 0] - R[0, 1]) / s
        q[1] = (R[0, 2] + R[2, 0]) / s
        q[2] = (R[1, 2] + R[2, 1]) / s
        q[3] = 0.25 * s
    if q[0] < 0.0:
        q = -q
    return q / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


@njit(cache=True)
def rotation_from_quat(q: FloatArray) -> FloatArray:
    """Body-to-world rotation matrix of a quaternion ``wxyz`` (normalised first)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


@njit(cache=True)
def rotation_z(yaw_rad: float) -> FloatArray:
    """Rotation by ``yaw_rad`` about the world down axis (NED heading)."""
    c = math.cos(yaw_rad)
    s = math.sin(yaw_rad)
    R = np.eye(3)
    R[0, 0] = c
    R[0, 1] = -s
    R[1, 0] = s
    R[1, 1] = c
    return R


@njit(cache=True)
def yaw_of(R: FloatArray) -> float:
    """Heading (ZYX Euler yaw) of a body-to-world rotation, in (-pi, pi]."""
    return math.atan2(R[1, 0], R[0, 0])


@njit(cache=True)
def reorthonormalise(R: FloatArray) -> FloatArray:
    """Nearest rotation matrix (SVD polar factor); the LGVI never needs it, noisy inputs may."""
    U, _, Vt = np.linalg.svd(R)
    D = np.eye(3)
    if np.linalg.det(U @ Vt) < 0.0:
        D[2, 2] = -1.0
    return U @ D @ Vt
