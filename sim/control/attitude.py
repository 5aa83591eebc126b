"""Finite-time stable attitude tracking on SO(3) (Sanyal group; SIM_NOTES §1.3).

Errors ``Q = R_d^T R``, ``omega = Omega - Q^T Omega_d`` (so ``Qdot = Q hat(omega)``), Morse
function ``Phi = <K, I - Q>`` with distinct ``K = diag(a_i)``, and

* ``s = sum a_i (Q^T e_i) x e_i`` (``Phidot = omega^T s``),
* ``w = sdot = sum a_i e_i x (omega x Q^T e_i)``,
* ``z = s / (s^T s + eps)^(1-1/p)``, ``zdot = H w / (s^T s + eps)^(1-1/p)``,
  ``H = I - 2 (1-1/p) s s^T / (s^T s + eps)``,
* ``Psi = omega + kappa z``,

``tau = Omega x J Omega - J (omega x Q^T Omega_d) + J Q^T Omegadot_d - kappa J zdot - k_p s
- L Psi / (Psi^T L Psi)^(1-1/p)``,

which gives ``J Psidot = -k_p s - L Psi/(Psi^T L Psi)^(1-1/p)`` and, with
``V = k_p Phi + Psi^T J Psi / 2``, ``Vdot = -k_p kappa (s^T s)^(1/p) - (Psi^T L Psi)^(1/p)``:
finite-time stable for ``1 < p < 2`` (the group's active script has p = 0.75: not finite time).
The regulariser ``eps`` keeps ``zdot`` bounded when ``s -> 0`` with ``omega != 0``.

What is finite-time here (docs/attitude.md has the derivation): with the two regularisers
``eps_s`` (on ``s^T s``) and ``eps_psi`` (on ``Psi^T L Psi``), and ``zdot`` the exact derivative of
the regularised ``z``, the same ``V`` gives ``Vdot = -k_p kappa s^T s/(s^T s + eps_s)^a -
Psi^T L Psi/(Psi^T L Psi + eps_psi)^a`` (``a = 1 - 1/p``): finite-time *outside* the band
``|s| > sqrt(eps_s)``, ``Psi^T L Psi > eps_psi`` (down to about 0.5 mrad of attitude error on the
x500, 0.05 mrad on the other presets), exponential inside it. The statement is for the
continuous-time law with the exact ``Omega_d``, ``Omegadot_d`` of the ``R_d`` in ``Q`` and torque
applied as commanded; sampling, motor lag, mixer saturation and the safety clips are outside it.
In offboard flight the vehicle passes a second-order-filtered ``Omega_d`` (``Vehicle.
reference_period_s``); then ``omega`` and the feed-forward no longer match ``R_d``, the mismatch
enters ``Vdot`` linearly, and what remains is ultimate boundedness (a finite-time approach to a
neighbourhood sized by the filter's error), not convergence to zero.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sim.so3 import cross, mm, mv

FloatArray = NDArray[np.float64]


@njit(cache=True)
def fts_torque(
    R: FloatArray,
    Om: FloatArray,
    Rd: FloatArray,
    Omd: FloatArray,
    dOmd: FloatArray,
    J: FloatArray,
    L: FloatArray,
    K: FloatArray,
    p: float,
    kappa: float,
    kp: float,
    eps_s: float,
    eps_psi: float = 0.0,
) -> FloatArray:
    """Body torque [N m, FRD] of the finite-time attitude law (module docstring)."""
    Q = mm(Rd.T, R)
    QT = Q.T
    QtOmd = mv(QT, Omd)
    om = Om - QtOmd
    s = np.zeros(3)
    w = np.zeros(3)
    for i in range(3):
        qi = QT[:, i].copy()  # Q^T e_i
        ei = np.zeros(3)
        ei[i] = 1.0
        s += K[i] * cross(qi, ei)
        w += K[i] * cross(ei, cross(om, qi))
    sts = s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + eps_s
    a = 1.0 - 1.0 / p
    scale = sts ** (-a)
    z = s * scale
    sw = s[0] * w[0] + s[1] * w[1] + s[2] * w[2]
    zdot = (w - (2.0 * a * sw / sts) * s) * scale
    Psi = om + kappa * z
    LPsi = mv(L, Psi)
    q = Psi[0] * LPsi[0] + Psi[1] * LPsi[1] + Psi[2] * LPsi[2]
    JOm = mv(J, Om)
    tau = (
        cross(Om, JOm)
        - mv(J, cross(om, QtOmd))
        + mv(J, mv(QT, dOmd))
        - kappa * mv(J, zdot)
        - kp * s
    )
    q += eps_psi
    if q > 1e-300:  # 0/0 guard: L Psi / (Psi^T L Psi)^a -> 0 as Psi -> 0 since a < 1/2
        tau -= LPsi * q ** (-a)
    return tau


@njit(cache=True)
def morse_function(R: FloatArray, Rd: FloatArray, K: FloatArray) -> float:
    """``Phi = <K, I - R_d^T R>`` (zero only at R = R_d among its minima)."""
    Q = mm(Rd.T, R)
    return K[0] * (1.0 - Q[0, 0]) + K[1] * (1.0 - Q[1, 1]) + K[2] * (1.0 - Q[2, 2])


def attitude_error_rad(R: FloatArray, Rd: FloatArray) -> float:
    """Angle of ``R_d^T R`` [rad]."""
    Q = np.asarray(Rd).T @ np.asarray(R)
    c = 0.5 * (np.trace(Q) - 1.0)
    s = 0.5 * np.linalg.norm([Q[2, 1] - Q[1, 2], Q[0, 2] - Q[2, 0], Q[1, 0] - Q[0, 1]])
    return float(math.atan2(s, c))
