"""Translational control (paper eq. 25) and the desired attitude from the thrust direction.

``F_d = m g e3 + P b~ + L_v v~ - m dv_d``, ``f = e3^T R^T F_d = (R e3) . F_d``, and
``R_d = [r1d r2d r3d]`` with ``r3d = F_d/|F_d|``, ``r2d = r3d x b1d / |.|``, ``r1d = r2d x r3d``,
``b1d = (cos psi, sin psi, 0)`` (SIM_NOTES §1.2). Setpoint semantics per axis follow PX4's
TrajectorySetpoint (NaN = not commanded); see ``position_force``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sim.so3 import cross

FloatArray = NDArray[np.float64]


@njit(cache=True)
def position_force(
    pos: FloatArray,
    vel: FloatArray,
    sp: FloatArray,
    m: float,
    g: float,
    P: FloatArray,
    Lv: FloatArray,
    pos_err_max: float,
    vert_err_max: float,
    tilt_max: float,
    min_vert_frac: float,
) -> tuple[FloatArray, bool]:
    """The desired thrust vector ``F_d`` of eq. 25 [N, NED, pointing where -thrust points].

    ``sp`` = (position_ned_m[3], velocity_ned_m_s[3], acceleration_ned_m_s2[3], yaw, yaw_rate).
    Per axis: finite position -> position control with velocity/acceleration feed-forward (NaN
    feed-forward = 0); NaN position, finite velocity -> velocity control; only acceleration
    finite -> acceleration only. Returns ``(F_d, ok)``; ``ok`` is False when an axis commands
    nothing at all (PX4 rejects such a setpoint too).

    Safety limits outside eq. 25 (inactive while tracking): the horizontal position error is
    clipped to ``pos_err_max`` in norm and the vertical one to ``vert_err_max``; the down
    component of F_d is kept >= ``min_vert_frac m g``; the tilt of F_d is limited to
    ``tilt_max`` by shrinking its horizontal part.
    """
    ep = np.zeros(3)
    F = np.zeros(3)
    ok = True
    for i in range(3):
        if math.isfinite(sp[i]):
            ep[i] = pos[i] - sp[i]
    # Horizontal and vertical errors are clipped apart (as PX4 limits xy and z speeds apart):
    # the approach speed is then about clip * P / L_v (5.7 m/s horizontally, 2.9 m/s vertically).
    n = math.sqrt(ep[0] * ep[0] + ep[1] * ep[1])
    if n > pos_err_max:
        ep[0] *= pos_err_max / n
        ep[1] *= pos_err_max / n
    ep[2] = min(max(ep[2], -vert_err_max), vert_err_max)
    for i in range(3):
        vd = sp[3 + i]
        ad = sp[6 + i]
        if math.isfinite(sp[i]):
            F[i] = P[i] * ep[i]
            F[i] += Lv[i] * (vel[i] - (vd if math.isfinite(vd) else 0.0))
            F[i] -= m * (ad if math.isfinite(ad) else 0.0)
        elif math.isfinite(vd):
            F[i] = Lv[i] * (vel[i] - vd) - m * (ad if math.isfinite(ad) else 0.0)
        elif math.isfinite(ad):
            F[i] = -m * ad
        else:
            ok = False
    F[2] += m * g
    if F[2] < min_vert_frac * m * g:
        F[2] = min_vert_frac * m * g
    hn = math.sqrt(F[0] * F[0] + F[1] * F[1])
    hmax = F[2] * math.tan(tilt_max)
    if hn > hmax:
        F[0] *= hmax / hn
        F[1] *= hmax / hn
    return F, ok


@njit(cache=True)
def desired_attitude(F_d: FloatArray, yaw_rad: float, R_prev: FloatArray) -> FloatArray:
    """``R_d`` with third column along ``F_d`` and heading ``yaw_rad`` (SIM_NOTES §1.2).

    ``R_prev`` supplies r2d if r3d is parallel to b1d (90 degree tilt; the tilt limit prevents it).
    """
    nF = math.sqrt(F_d[0] * F_d[0] + F_d[1] * F_d[1] + F_d[2] * F_d[2])
    r3 = F_d / nF
    b1 = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    r2 = cross(r3, b1)
    n2 = math.sqrt(r2[0] * r2[0] + r2[1] * r2[1] + r2[2] * r2[2])
    if n2 < 1e-9:
        r2 = R_prev[:, 1].copy()
    else:
        r2 = r2 / n2
    r1 = cross(r2, r3)
    Rd = np.empty((3, 3))
    Rd[:, 0] = r1
    Rd[:, 1] = r2
    Rd[:, 2] = r3
    return Rd


@njit(cache=True)
def collective_thrust(R: FloatArray, F_d: FloatArray) -> float:
    """``f = e3^T R^T F_d`` (eq. 25): the projection of F_d on the body down axis [N]."""
    return R[0, 2] * F_d[0] + R[1, 2] * F_d[1] + R[2, 2] * F_d[2]
