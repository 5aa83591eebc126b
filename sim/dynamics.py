"""Rigid-body quadrotor dynamics: the Lie group variational integrator (paper eqs. 27-28).

Frames and signs (paper eq. 4, SIM_NOTES §1): NED world (e3 down, gravity ``+g e3``), FRD body,
``R`` maps body to world, thrust force ``-f R e3`` with ``f >= 0``.

One step of length h with thrust f_k, body torque M_k and an external world force F_k held
constant (SIM_NOTES §1.1):

1. solve ``h hat(J Omega_k) = F_k J_d - J_d F_k^T`` with ``J_d = tr(J)/2 I - J`` for
   ``F_k in SO(3)``. With ``F = cay(phi)`` this is ``G(phi) = g + g x phi + (g.phi) phi - 2 J phi
   = 0``, ``g = h J Omega_k``, solved by Newton to round-off (not the ``exp(h Omega)`` shortcut,
   which is not variational and does not conserve energy);
2. ``R_{k+1} = R_k F_k``;
3. ``J Omega_{k+1} = F_k^T J Omega_k + h M_k`` (carried as the momentum ``Pi = J Omega``);
4. ``b_{k+1} = b_k + h R_k nu_k`` (eq. 27);
5. ``m nu_{k+1} = m F_k^T nu_k + h m g R_{k+1}^T e3 - h f_k e3 (+ h R_{k+1}^T F_ext)`` (eq. 28).

The state keeps the world velocity ``v = R nu``; multiplying (5) by ``R_{k+1} = R_k F_k`` gives
exactly ``v_{k+1} = v_k + h (g e3 - f_k R_{k+1} e3 / m + F_ext / m)``, and (4) is
``b_{k+1} = b_k + h v_k``: the same integrator, first order in position (pitfall 6).

Ground contact: the vehicle cannot go below the floor plane ``D = floor_d``; contact is
perfectly inelastic (no bounce), and while resting (on the floor with vertical thrust below its
weight) it sits level on its legs: no horizontal motion, no rotation except its heading.

All kernels are ``@njit(cache=True)``; with ``NUMBA_DISABLE_JIT=1`` they run as plain numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sim.errors import NumericalError
from sim.so3 import cayley, cross, hat, mm, mv, rotation_z, yaw_of

FloatArray = NDArray[np.float64]

#: Newton stops when ``|d phi| <= NEWTON_TOL (1 + |phi|)`` (1e-15 can stall at round-off).
NEWTON_TOL = 1e-14
#: Iteration cap; convergence takes 2-4 iterations at any sane |h Omega|.
NEWTON_MAXIT = 12

# Status codes returned by kernels (numba cannot raise our exception classes with messages).
OK = 0
NEWTON_FAILED = 1
NON_FINITE = 2


@njit(cache=True)
def solve3(M: FloatArray, b: FloatArray) -> FloatArray:
    """``M^-1 b`` for a 3x3 matrix by the adjugate (no LAPACK call on a tiny matrix)."""
    c0 = M[:, 0].copy()
    c1 = M[:, 1].copy()
    c2 = M[:, 2].copy()
    r0 = cross(c1, c2)
    r1 = cross(c2, c0)
    r2 = cross(c0, c1)
    det = c0[0] * r0[0] + c0[1] * r0[1] + c0[2] * r0[2]
    out = np.empty(3)
    out[0] = (r0[0] * b[0] + r0[1] * b[1] + r0[2] * b[2]) / det
    out[1] = (r1[0] * b[0] + r1[1] * b[1] + r1[2] * b[2]) / det
    out[2] = (r2[0] * b[0] + r2[1] * b[1] + r2[2] * b[2]) / det
    return out


@njit(cache=True)
def solve_implicit(g: FloatArray, J: FloatArray, phi0: FloatArray) -> tuple[FloatArray, int]:
    """Newton solve of ``G(phi) = g + g x phi + (g.phi) phi - 2 J phi = 0`` (SIM_NOTES §1.1).

    Jacobian ``dG/dphi = hat(g) + (g.phi) I + phi g^T - 2 J``. Returns ``(phi, iterations)``;
    ``iterations = -1`` if it did not converge within ``NEWTON_MAXIT``.
    """
    phi = phi0.copy()
    for it in range(NEWTON_MAXIT):
        gp = g[0] * phi[0] + g[1] * phi[1] + g[2] * phi[2]
        G = g + cross(g, phi) + gp * phi - 2.0 * mv(J, phi)
        Jac = hat(g) - 2.0 * J
        for i in range(3):
            Jac[i, i] += gp
            for j in range(3):
                Jac[i, j] += phi[i] * g[j]
        d = solve3(Jac, G)
        phi = phi - d
        nd = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        nphi = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
        if nd <= NEWTON_TOL * (1.0 + nphi):
            return phi, it + 1
    return phi, -1


@njit(cache=True)
def initial_guess(w: FloatArray) -> FloatArray:
    """Newton start for ``w = h Omega``: the exact solution for a spin about a principal axis,
    ``phi = w (1 - sqrt(1 - |w|^2)) / |w|^2`` (= w/2 + O(|w|^3)), or ``w / 2`` if ``|w| >= 1``."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if th2 < 1e-16 or th2 >= 1.0:
        return 0.5 * w
    return w * ((1.0 - math.sqrt(1.0 - th2)) / th2)


@njit(cache=True)
def rotational_step(
    R: FloatArray, Pi: FloatArray, M: FloatArray, J: FloatArray, Jinv: FloatArray, h: float
) -> tuple[FloatArray, FloatArray, FloatArray, int]:
    """Rotational LGVI on the body momentum ``Pi = J Omega`` (steps 1-3).

    Returns ``(R_{k+1}, Pi_{k+1}, F_k, newton_iterations)``. The momentum, not Omega, is the
    state: ``Pi_{k+1} = F^T Pi_k`` is an exact rotation, and converting to Omega and back every
    step would add a rounding bias (1.2e-10 relative energy drift over 10^6 steps, against
    2e-13 when carrying Pi).
    """
    g = h * Pi
    phi, iters = solve_implicit(g, J, initial_guess(h * mv(Jinv, Pi)))
    F = cayley(phi)
    R1 = mm(R, F)
    Pi1 = mv(F.T, Pi) + h * M
    return R1, Pi1, F, iters


@njit(cache=True)
def lgvi_step(
    pos: FloatArray,
    vel: FloatArray,
    R: FloatArray,
    Pi: FloatArray,
    f: float,
    M: FloatArray,
    F_ext: FloatArray,
    m: float,
    g: float,
    J: FloatArray,
    Jinv: FloatArray,
    h: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, int]:
    """One LGVI step of the full rigid body (eqs. 27-28 + rotational part), no ground.

    ``Pi = J Omega`` is the body angular momentum. Returns ``(pos, vel, R, Pi,
    newton_iterations)`` at k+1 (``vel`` is the world velocity).
    """
    R1, Pi1, _, iters = rotational_step(R, Pi, M, J, Jinv, h)
    pos1 = pos + h * vel
    vel1 = vel.copy()
    for i in range(3):
        vel1[i] += h * (-f * R1[i, 2] / m + F_ext[i] / m)
    vel1[2] += h * g
    return pos1, vel1, R1, Pi1, iters


@njit(cache=True)
def ground_contact(
    pos: FloatArray,
    vel: FloatArray,
    R: FloatArray,
    Pi: FloatArray,
    f: float,
    m: float,
    g: float,
    floor_d: float,
) -> bool:
    """Apply the floor in place (no tunnelling, no bounce); return True if resting (landed).

    Resting = touching the floor with vertical thrust ``f (R e3)_z`` below the weight: the
    vehicle then sits level on its legs (heading kept) with zero velocity and body rate.
    """
    if pos[2] < floor_d:
        return False
    pos[2] = floor_d
    if vel[2] > 0.0:
        vel[2] = 0.0  # perfectly inelastic: no bounce
    if f * R[2, 2] < m * g:
        vel[0] = 0.0
        vel[1] = 0.0
        vel[2] = 0.0
        Rz = rotation_z(yaw_of(R))
        for i in range(3):
            Pi[i] = 0.0
            for j in range(3):
                R[i, j] = Rz[i, j]
        return True
    return False


def implicit_residual(Om: FloatArray, J: FloatArray, h: float) -> tuple[float, int]:
    """``|| hat(h J Omega) - (F J_d - J_d F^T) ||`` of the solved step, and the Newton count."""
    Om = np.asarray(Om, dtype=np.float64)
    J = np.asarray(J, dtype=np.float64)
    phi, iters = solve_implicit(h * (J @ Om), J, initial_guess(h * Om))
    F = cayley(phi)
    Jd = 0.5 * np.trace(J) * np.eye(3) - J
    res = hat(h * (J @ Om)) - (F @ Jd - Jd @ F.T)
    return float(np.max(np.abs(res))), int(iters)


@dataclass(frozen=True, slots=True)
class RigidBodyState:
    """State of the rigid body between steps (inside ``sim``; the public view is ``TrueState``).

    Attributes
    ----------
    position_ned_m, velocity_ned_m_s : (3,) arrays
    rotation : (3, 3) array, body (FRD) to world (NED)
    angular_velocity_frd_rad_s : (3,) array
    """

    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    rotation: FloatArray
    angular_velocity_frd_rad_s: FloatArray


def step_rigid_body(
    state: RigidBodyState,
    thrust_newton: float,
    moment_frd_nm: FloatArray,
    mass_kg: float,
    inertia_kg_m2: FloatArray,
    h_s: float,
    gravity_m_s2: float = 9.81,
    force_ned_newton: FloatArray | None = None,
) -> RigidBodyState:
    """Advance a ``RigidBodyState`` one LGVI step with a held wrench (no ground, no control).

    Raises ``NumericalError`` if Newton fails or the state stops being finite.
    """
    J = np.ascontiguousarray(inertia_kg_m2, dtype=np.float64)
    F_ext = np.zeros(3) if force_ned_newton is None else np.asarray(force_ned_newton, float)
    pos, vel, R, Pi, iters = lgvi_step(
        np.asarray(state.position_ned_m, float),
        np.asarray(state.velocity_ned_m_s, float),
        np.ascontiguousarray(state.rotation, dtype=np.float64),
        J @ np.asarray(state.angular_velocity_frd_rad_s, float),
        float(thrust_newton),
        np.asarray(moment_frd_nm, float),
        F_ext,
        float(mass_kg),
        float(gravity_m_s2),
        J,
        cast(FloatArray, np.linalg.inv(J)),
        float(h_s),
    )
    Om = cast(FloatArray, np.linalg.solve(J, Pi))
    if iters < 0:
        raise NumericalError(
            f"LGVI Newton solve did not converge (|h Omega| = {h_s * np.linalg.norm(Om):.3g})"
        )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(R))):
        raise NumericalError("LGVI step produced a non-finite state")
    return RigidBodyState(pos, vel, R, Om)


@njit(cache=True)
def free_body_run(
    R: FloatArray, Pi: FloatArray, J: FloatArray, Jinv: FloatArray, h: float, n: int
) -> tuple[FloatArray, FloatArray, int]:
    """``n`` torque-free rotational LGVI steps on (R, Pi = J Omega), never re-orthonormalised.

    Returns ``(R_n, Pi_n, max Newton iterations)``; -1 iterations if any solve failed.
    """
    zero = np.zeros(3)
    worst = 0
    for _ in range(n):
        R, Pi, _, iters = rotational_step(R, Pi, zero, J, Jinv, h)
        if iters < 0:
            return R, Pi, -1
        worst = max(worst, iters)
    return R, Pi, worst
