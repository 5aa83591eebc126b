"""The peak-thrust objective: Problem 2 re-weighted per problem until the thrust peak stops falling.

The paper's Problem 2 (eqs. 8-21) fixes one constant ``Q``; the peak thrust ``max_i f_i`` of eq.
22 (``f_i = m ||a_i - g e3||``) is then whatever that ``Q`` gives. This objective keeps the
paper's machinery -- the same dynamics (eq. 9), the same waypoint penalties ``S_j`` (eq. 18-19),
the same snap weight ``R`` and the same Riccati sweep -- and chooses *time-varying* acceleration
weights ``c_i`` and targets ``a*_i`` for the extra stage term ``h/2 c_i ||a_i - a*_i||^2``, so
that each iterate is again one linear-quadratic problem (:class:`~mission.traj.riccati.LqProblem`
with ``accel_weights``/``accel_target``), solved exactly and checkable by the KKT oracle.

What it approximates: among trajectories through the waypoints at the given times whose snap
energy ``E = h sum ||u_i||^2`` is at most ``E_0`` (the snap energy of the paper's objective with
the configured weights, i.e. *no rougher than* ``objective="snap"``), the one with the lowest
peak thrust. That convex problem (a second-order cone program) is what ``bench/trajectory.py``
solves with Clarabel to measure how close this gets.

How (a penalty / active-set method, each step one Riccati solve):

1. Solve the paper's Problem 2 (the snap objective): peak ``F_0``, excess ``X_0 = F_0 - m g``,
   snap energy ``E_0``, and the adapted ``S_j``.
2. Thrust level ``tau = F_0 - alpha X_0``. Samples whose thrust exceeds ``tau`` join the active
   set (they stay in it). On the active set ``c_i = R / t_c^4`` (a stiff penalty: the path may
   deviate from the target only on time scales below ``t_c``) and the target ``a*_i`` is the
   current acceleration projected onto the ball ``||a - g e3|| <= tau / m`` (radially, towards
   free fall ``g e3``); elsewhere ``c_i = 0`` (pure snap, ``Q = 0``). Re-solve.
3. Repeat until the peak has stopped falling (changes by less than ``tol X_0``). Then judge
   the level by its snap energy: below ``spare E_0``, lower ``tau`` by a fraction ``deepen`` of
   the remaining excess and go on; above ``E_0``, move ``tau`` halfway back to the last level
   that fitted (at most once more); otherwise stop. At most ``max_iterations`` solves.
4. Return the iterate with the lowest peak among those with ``E <= E_0`` and peak ``<= F_0``
   (the snap objective's solution itself qualifies, so the result is never worse in peak than
   ``objective="snap"`` nor rougher in snap energy).

Every returned trajectory is the exact solution of its own (final) LQ problem, which
``TrajectoryResult`` carries (``accel_weights``) so tests can re-solve it independently.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from mission.traj.config import PeakSettings
from mission.traj.riccati import LqProblem

FloatArray = NDArray[np.float64]

#: An LQ solver: ``problem -> (states (N+1, 4, 3), snap (N+1, 3))``.
SolveFn = Callable[[LqProblem], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True, slots=True)
class PeakTrace:
    """What the iterations did (reported in plan.json metrics and the bench)."""

    iterations: int
    peak_snap_newton: float
    energy_snap: float
    peak_newton: float
    energy: float
    final_level_newton: float


def thrust_and_energy(
    states: FloatArray, snap: FloatArray, gravity_m_s2: float, h_s: float
) -> tuple[FloatArray, FloatArray, float]:
    """``(a - g e3)`` (N+1, 3), its norm (per-mass thrust, eq. 22) and ``E = h sum ||u||^2``."""
    phi = states[:, 2, :].copy()
    phi[:, 2] -= gravity_m_s2
    n = int(states.shape[0]) - 1
    return phi, np.sqrt(np.einsum("ic,ic->i", phi, phi)), h_s * float(np.sum(snap[:n] ** 2))


def reweight(
    problem: LqProblem,
    states: FloatArray,
    snap: FloatArray,
    solve: SolveFn,
    mass_kg: float,
    gravity_m_s2: float,
    settings: PeakSettings | None = None,
) -> tuple[LqProblem, FloatArray, FloatArray, PeakTrace]:
    """Iterate from the snap objective's solution ``(problem, states, snap)`` (see module doc).

    ``solve(problem) -> (states, snap)`` is the LQ solver (Riccati sweep or banded KKT).
    Returns the chosen iterate's problem, states, snap and a :class:`PeakTrace`.
    """
    st = PeakSettings() if settings is None else settings
    g, h = gravity_m_s2, problem.h_s
    phi, f, e0 = thrust_and_energy(states, snap, g, h)
    f0 = float(f.max())
    x0_exc = f0 - g
    trace0 = PeakTrace(0, mass_kg * f0, e0, mass_kg * f0, e0, mass_kg * f0)
    if problem.n_steps < 2 or x0_exc <= 1e-9 * g:
        return problem, states, snap, trace0
    budget = st.energy_budget * e0 * (1.0 + 1e-9)
    c_val = problem.r / st.t_c_s**4
    base = replace(problem, q_axis=np.zeros((4, 4)))
    best = (f0, problem, states, snap, e0)
    tau = f0 - st.alpha * x0_exc
    active = np.zeros(f.size, dtype=bool)
    target = np.empty_like(phi)
    prev_peak = np.inf
    tau_ok = f0  # the last level whose settled energy fitted the budget
    backoffs = 0
    x = states
    it = 0
    for it in range(1, st.max_iterations + 1):  # noqa: B007 - reported after the loop
        out = f > tau
        active |= out
        # target: the current acceleration, pulled radially onto the ball where it is outside
        target[:] = x[:, 2, :]
        scale = tau / f[out]
        target[out] = phi[out] * scale[:, None]
        target[out, 2] += g
        prob = replace(base, accel_weights=np.where(active, c_val, 0.0), accel_target=target.copy())
        x, u = solve(prob)
        phi, f, e = thrust_and_energy(x, u, g, h)
        peak = float(f.max())
        if e <= budget and peak < best[0]:
            best = (peak, prob, x, u, e)
        settled = abs(prev_peak - peak) < st.tol * x0_exc
        prev_peak = peak
        if not settled and e > st.overshoot * budget:
            settled = True  # far too rough to come back under the budget: judge it now
        if not settled:
            continue
        # judge the energy only once the level has settled: the first solves after a new
        # level overshoot in energy and come back down
        prev_peak = np.inf
        if e > budget:
            tau = 0.5 * (tau + tau_ok)  # too rough: back towards the last level that fitted
            backoffs += 1
            if backoffs > 1:
                break
        elif e < st.spare * budget and backoffs == 0:
            tau_ok = tau
            tau -= st.deepen * (peak - g)  # energy to spare: ask for a lower peak
        else:
            break
    peak_b, prob_b, x_b, u_b, e_b = best
    trace = PeakTrace(it, mass_kg * f0, e0, mass_kg * peak_b, e_b, mass_kg * tau)
    return prob_b, x_b, u_b, trace

