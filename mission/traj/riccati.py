"""Backward Riccati sweep and forward rollout for Problem 2 (paper eqs. 11-21).

Cost convention (the one everything in ``mission.traj`` uses, stated once)
-------------------------------------------------------------------------
Problem 2 minimises, per axis (the cost is separable over N, E, D because ``Q``, ``R`` and ``S``
are the same diagonal blocks on each axis, i.e. ``Q_12 = kron(Q_axis, I_3)`` after reordering)::

    J = h * sum_{i=0}^{N} 1/2 (x_i' Q x_i + R u_i^2)
        + 1/2 sum_j S_j (C x_{m_j} - y_j)^2  +  1/2 (x_N - x_T)' S_T (x_N - x_T)

subject to ``x_{i+1} = A_d x_i + B_d u_i`` and ``x_0 = x_init``; ``N = m_k``. ``S_T`` is the
terminal-rest penalty on ``(v, a, j)`` (zero for the paper's free end). ``u_N`` does not move any
state, so it is zero at the optimum. Dividing ``J`` by ``h`` gives an equivalent problem with
stage weights ``Q, R`` and waypoint weights ``S/h`` -- this is where the paper's ``1/h`` of eqs.
18-20 comes from, and with it eqs. 16-18 are exactly the Riccati recursion of ``J/h``::

    P_N     = Q + C' (S/h) C + S_T/h,               eta_N = -C' (S/h) y_k - (S_T/h) x_T
    s_i     = R + B' P_{i+1} B
    G_i     = B' P_{i+1} A / s_i                  (feedback gain, Remark 2)
    P_i     = Q + [C' (S/h) C]_{i = m_j} + A' P_{i+1} A - s_i G_i' G_i          (eqs. 16, 18)
    eta_i   = (A - B G_i)' eta_{i+1} - [C' (S/h) y_j]_{i = m_j}               (eqs. 17, 18)
    u_i     = -G_i x_i - B' eta_{i+1} / s_i                                   (eq. 21)

Our ``P_N`` keeps the ``Q`` term that eq. 19 drops: the sum in Problem 2 runs to ``i = m_k``, so
the last state is weighted by ``Q`` too (with the default ``Q`` this changes nothing measurable,
but it makes the recursion the exact optimum of the stated cost, which the KKT oracle checks).

The gains ``G_i`` and ``s_i`` depend only on ``h``, the weights and the waypoint *indices*, not on
the waypoint values, so one backward sweep of the 4-state system serves all three axes (the
``eta`` sweep and the rollout carry the three axes as three columns).

Numerics: for large ``S/R`` the update ``A'PA - s G'G`` subtracts nearly equal large numbers
(``P`` near a waypoint is ~``S/h`` in the position direction) and the relative error of the
states grows roughly like ``eps * S / R`` times a problem-dependent factor; see
:mod:`mission.traj.kkt` for the banded KKT formulation that stays accurate for any ``S``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from mission.traj.model import N_STATE, discretize

FloatArray = NDArray[np.float64]


@numba.njit(cache=True, fastmath=False)
def _backward_gains(
    a: FloatArray, b: FloatArray, q: FloatArray, r: float, p_n: FloatArray, w_diag: FloatArray
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """Gains ``G_i`` (N, 4) and ``s_i`` (N,) of the backward sweep; ``w_diag[i]`` adds S/h at i."""
    n = w_diag.shape[0] - 1
    gains = np.empty((n, 4))
    s_out = np.empty(n)
    p = p_n.copy()
    pa = np.empty((4, 4))
    apa = np.empty((4, 4))
    pb = np.empty(4)
    bpa = np.empty(4)
    for i in range(n - 1, -1, -1):
        # pb = P b, s = r + b' P b
        s = r
        for row in range(4):
            acc = 0.0
            for col in range(4):
                acc += p[row, col] * b[col]
            pb[row] = acc
            s += b[row] * acc
        # pa = P A
        for row in range(4):
            for col in range(4):
                acc = 0.0
                for m in range(4):
                    acc += p[row, m] * a[m, col]
                pa[row, col] = acc
        # bpa = b' P A = (P b)' A  (P symmetric)
        for col in range(4):
            acc = 0.0
            for m in range(4):
                acc += pb[m] * a[m, col]
            bpa[col] = acc
        # apa = A' P A
        for row in range(4):
            for col in range(4):
                acc = 0.0
                for m in range(4):
                    acc += a[m, row] * pa[m, col]
                apa[row, col] = acc
        for col in range(4):
            gains[i, col] = bpa[col] / s
        s_out[i] = s
        for row in range(4):
            for col in range(row, 4):
                val = q[row, col] + apa[row, col] - bpa[row] * bpa[col] / s
                if row == 0 and col == 0:
                    val += w_diag[i]
                p[row, col] = val
                p[col, row] = val
    return gains, s_out


@numba.njit(cache=True, fastmath=False)
def _eta_and_rollout(
    a: FloatArray,
    b: FloatArray,
    gains: FloatArray,
    s_arr: FloatArray,
    eta_n: FloatArray,
    w_lin: FloatArray,
    x0: FloatArray,
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """eta sweep (3 columns) then forward rollout; returns states (N+1, 4, 3), snap (N+1, 3).

    ``w_lin[i, c]`` is ``(S/h) y`` at waypoint indices (zero elsewhere), per axis ``c``.
    """
    n = gains.shape[0]
    ncol = x0.shape[1]
    eta = np.empty((n + 1, 4, ncol))
    for row in range(4):
        for c in range(ncol):
            eta[n, row, c] = eta_n[row, c]
    acl = np.empty((4, 4))
    for i in range(n - 1, -1, -1):
        # closed-loop A - b G_i
        for row in range(4):
            for col in range(4):
                acl[row, col] = a[row, col] - b[row] * gains[i, col]
        for c in range(ncol):
            for row in range(4):
                acc = 0.0
                for m in range(4):
                    acc += acl[m, row] * eta[i + 1, m, c]
                eta[i, row, c] = acc
            eta[i, 0, c] -= w_lin[i, c]
    xs = np.empty((n + 1, 4, ncol))
    us = np.zeros((n + 1, ncol))
    for row in range(4):
        for c in range(ncol):
            xs[0, row, c] = x0[row, c]
    for i in range(n):
        for c in range(ncol):
            beta = 0.0
            gx = 0.0
            for m in range(4):
                beta += b[m] * eta[i + 1, m, c]
                gx += gains[i, m] * xs[i, m, c]
            u = -gx - beta / s_arr[i]
            us[i, c] = u
            for row in range(4):
                acc = b[row] * u
                for m in range(4):
                    acc += a[row, m] * xs[i, m, c]
                xs[i + 1, row, c] = acc
    return xs, us


@numba.njit(cache=True, fastmath=False)
def _backward_gains_tv(
    a: FloatArray,
    b: FloatArray,
    q: FloatArray,
    r: float,
    p_n: FloatArray,
    w_diag: FloatArray,
    c_acc: FloatArray,
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """:func:`_backward_gains` with a time-varying acceleration weight ``c_acc[i]`` added to Q."""
    n = w_diag.shape[0] - 1
    gains = np.empty((n, 4))
    s_out = np.empty(n)
    p = p_n.copy()
    pa = np.empty((4, 4))
    apa = np.empty((4, 4))
    pb = np.empty(4)
    bpa = np.empty(4)
    for i in range(n - 1, -1, -1):
        s = r
        for row in range(4):
            acc = 0.0
            for col in range(4):
                acc += p[row, col] * b[col]
            pb[row] = acc
            s += b[row] * acc
        for row in range(4):
            for col in range(4):
                acc = 0.0
                for m in range(4):
                    acc += p[row, m] * a[m, col]
                pa[row, col] = acc
        for col in range(4):
            acc = 0.0
            for m in range(4):
                acc += pb[m] * a[m, col]
            bpa[col] = acc
        for row in range(4):
            for col in range(4):
                acc = 0.0
                for m in range(4):
                    acc += a[m, row] * pa[m, col]
                apa[row, col] = acc
        for col in range(4):
            gains[i, col] = bpa[col] / s
        s_out[i] = s
        for row in range(4):
            for col in range(row, 4):
                val = q[row, col] + apa[row, col] - bpa[row] * bpa[col] / s
                if row == 0 and col == 0:
                    val += w_diag[i]
                if row == 2 and col == 2:
                    val += c_acc[i]
                p[row, col] = val
                p[col, row] = val
    return gains, s_out


@numba.njit(cache=True, fastmath=False)
def _eta_and_rollout_tv(
    a: FloatArray,
    b: FloatArray,
    gains: FloatArray,
    s_arr: FloatArray,
    eta_n: FloatArray,
    w_lin: FloatArray,
    lin_acc: FloatArray,
    x0: FloatArray,
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """:func:`_eta_and_rollout` plus ``lin_acc[i] = c_i a_ref_i``, the linear part of the term
    ``c_i/2 ||a_i - a_ref_i||^2`` (per axis column).

    Same recursion, arranged for speed (the peak objective runs it several times per problem):
    ``(A - b G)' eta = A' eta - G' (b' eta)`` with ``A`` upper triangular (eq. 8's ``A_d``), and
    only ``b' eta_{i+1}`` -- all the rollout needs -- is stored.
    """
    n = gains.shape[0]
    ncol = x0.shape[1]
    beta = np.empty((n, ncol))
    eta = np.empty(4)
    nxt = np.empty(4)
    for c in range(ncol):
        for row in range(4):
            eta[row] = eta_n[row, c]
        for i in range(n - 1, -1, -1):
            bt = b[0] * eta[0] + b[1] * eta[1] + b[2] * eta[2] + b[3] * eta[3]
            beta[i, c] = bt
            for row in range(4):
                acc = -gains[i, row] * bt
                for m in range(row + 1):
                    acc += a[m, row] * eta[m]
                nxt[row] = acc
            nxt[0] -= w_lin[i, c]
            nxt[2] -= lin_acc[i, c]
            for row in range(4):
                eta[row] = nxt[row]
    xs = np.empty((n + 1, 4, ncol))
    us = np.zeros((n + 1, ncol))
    for c in range(ncol):
        x_0 = x0[0, c]
        x_1 = x0[1, c]
        x_2 = x0[2, c]
        x_3 = x0[3, c]
        xs[0, 0, c] = x_0
        xs[0, 1, c] = x_1
        xs[0, 2, c] = x_2
        xs[0, 3, c] = x_3
        for i in range(n):
            g = gains[i]
            u = -(g[0] * x_0 + g[1] * x_1 + g[2] * x_2 + g[3] * x_3) - beta[i, c] / s_arr[i]
            us[i, c] = u
            y_0 = a[0, 0] * x_0 + a[0, 1] * x_1 + a[0, 2] * x_2 + a[0, 3] * x_3 + b[0] * u
            y_1 = a[1, 1] * x_1 + a[1, 2] * x_2 + a[1, 3] * x_3 + b[1] * u
            y_2 = a[2, 2] * x_2 + a[2, 3] * x_3 + b[2] * u
            y_3 = a[3, 3] * x_3 + b[3] * u
            x_0, x_1, x_2, x_3 = y_0, y_1, y_2, y_3
            xs[i + 1, 0, c] = x_0
            xs[i + 1, 1, c] = x_1
            xs[i + 1, 2, c] = x_2
            xs[i + 1, 3, c] = x_3
    return xs, us


@numba.njit(cache=True)
def _quadratic_sum(states: FloatArray, q: FloatArray) -> float:  # pragma: no cover - compiled
    """``sum_i sum_axis x' Q x`` over (N+1, 4, 3) states (a loop: no BLAS threads to contend)."""
    total = 0.0
    for i in range(states.shape[0]):
        for c in range(states.shape[2]):
            for a in range(4):
                qa = 0.0
                for b in range(4):
                    qa += q[a, b] * states[i, b, c]
                total += states[i, a, c] * qa
    return total


@dataclass(frozen=True, slots=True)
class LqProblem:
    """One instance of Problem 2 in per-axis form (the three axes share everything but data).

    Attributes
    ----------
    h_s : step.
    q_axis : (4, 4) PSD stage weight on ``[p, v, a, j]`` of one axis.
    r : snap weight (> 0).
    n_steps : N = m_k.
    waypoint_indices : (k,) m_j in [0, N].
    waypoint_weights : (k,) S_j (un-scaled; the solvers divide by h).
    waypoint_positions : (k, 3) y_j in NED metres.
    terminal_weight : (4, 4) S_T on x_N (zero matrix = the paper's free end).
    terminal_target : (4, 3) x_T per axis (only the entries S_T weights matter).
    x0 : (4, 3) initial state per axis.
    accel_weights : optional (N+1,) time-varying weights ``c_i >= 0`` of an extra stage term
        ``h/2 c_i ||a_i - a_ref||^2`` (the peak-thrust objective's weights; with
        ``a_ref = g e3`` it is ``c_i f_i^2 / m^2``, eq. 22). None: the paper's constant Q only.
    accel_target : ``a_ref`` of that term, (3,) or per sample (N+1, 3) (NED); None: zero.
    """

    h_s: float
    q_axis: FloatArray
    r: float
    n_steps: int
    waypoint_indices: NDArray[np.int64]
    waypoint_weights: FloatArray
    waypoint_positions: FloatArray
    terminal_weight: FloatArray
    terminal_target: FloatArray
    x0: FloatArray
    accel_weights: FloatArray | None = None
    accel_target: FloatArray | None = None

    def accel_terms(self) -> tuple[FloatArray, FloatArray]:
        """``(c (N+1,), a_ref (N+1, 3))`` of the time-varying acceleration term (zeros: none)."""
        n1 = self.n_steps + 1
        c = np.zeros(n1) if self.accel_weights is None else self.accel_weights
        a_ref = np.zeros(3) if self.accel_target is None else self.accel_target
        a_ref = np.broadcast_to(np.asarray(a_ref, dtype=np.float64), (n1, 3))
        return np.ascontiguousarray(c, dtype=np.float64), np.ascontiguousarray(a_ref)

    def scaled_penalties(self) -> tuple[FloatArray, FloatArray]:
        """``(w_diag (N+1,), w_lin (N+1, 3))``: ``sum S_j/h`` and ``sum S_j y_j / h`` per index."""
        w_diag = np.zeros(self.n_steps + 1)
        w_lin = np.zeros((self.n_steps + 1, 3))
        np.add.at(w_diag, self.waypoint_indices, self.waypoint_weights / self.h_s)
        np.add.at(
            w_lin,
            self.waypoint_indices,
            (self.waypoint_weights / self.h_s)[:, None] * self.waypoint_positions,
        )
        return w_diag, w_lin


def cost(problem: LqProblem, states: FloatArray, snap: FloatArray) -> float:
    """The Problem-2 cost ``J`` (not divided by h) of a state/snap history (N+1, 4, 3)/(N+1, 3)."""
    h = problem.h_s
    quad = _quadratic_sum(np.ascontiguousarray(states), np.ascontiguousarray(problem.q_axis))
    stage = 0.5 * h * (quad + problem.r * float(np.sum(snap[: problem.n_steps] ** 2)))
    miss = states[problem.waypoint_indices, 0, :] - problem.waypoint_positions
    soft = np.isfinite(problem.waypoint_weights)  # inf weights are constraints, not cost
    wp = 0.5 * float(np.sum(problem.waypoint_weights[soft, None] * miss[soft] ** 2))
    dx = states[-1] - problem.terminal_target
    s_t = np.where(np.isfinite(problem.terminal_weight), problem.terminal_weight, 0.0)
    term = 0.5 * float(np.einsum("ac,ab,bc->", dx, s_t, dx))
    if problem.accel_weights is not None:
        c_acc, a_ref = problem.accel_terms()
        da = states[:, 2, :] - a_ref
        stage += 0.5 * h * float(np.sum(c_acc * np.einsum("ic,ic->i", da, da)))
    return float(stage + wp + term)


def warm_up() -> None:
    """Load (or JIT-compile) the compiled kernels so later timings measure the solve only."""
    a, b = discretize(0.01)
    b1 = np.ascontiguousarray(b[:, 0])
    q = np.eye(4)
    gains, s_arr = _backward_gains(a, b1, q, 1.0, q, np.zeros(3))
    xs, _ = _eta_and_rollout(
        a, b1, gains, s_arr, np.zeros((4, 3)), np.zeros((3, 3)), np.zeros((4, 3))
    )
    _quadratic_sum(xs, q)
    c3 = np.zeros(3)
    gains, s_arr = _backward_gains_tv(a, b1, q, 1.0, q, np.zeros(3), c3)
    _eta_and_rollout_tv(
        a, b1, gains, s_arr, np.zeros((4, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((4, 3))
    )


#: The last time-varying sweep's gains and their exact inputs: the peak objective re-solves
#: with new targets but the same weights once its active set stops growing, and the gains do
#: not depend on the targets (one entry; equality of the input bytes, never a tolerance).
_GAINS_MEMO: list = []  # [key, (gains, s)]


def solve_riccati(problem: LqProblem) -> tuple[FloatArray, FloatArray]:
    """Solve Problem 2 by the Riccati sweep (compiled); returns states (N+1, 4, 3), snap (N+1, 3).

    ``snap[N]`` is 0 (it moves nothing). See the module docstring for the equations.
    """
    a, b = discretize(problem.h_s)
    b1 = np.ascontiguousarray(b[:, 0])
    w_diag, w_lin = problem.scaled_penalties()
    h = problem.h_s
    c = np.zeros((N_STATE, N_STATE))
    c[0, 0] = 1.0
    p_n = problem.q_axis + w_diag[-1] * c + problem.terminal_weight / h
    eta_n = -(problem.terminal_weight / h) @ problem.terminal_target
    eta_n[0, :] -= w_lin[-1]
    if problem.n_steps == 0:
        x = problem.x0[None, :, :].copy()
        return x, np.zeros((1, 3))
    if problem.accel_weights is not None:
        c_acc, a_ref = problem.accel_terms()
        p_n = p_n.copy()
        p_n[2, 2] += c_acc[-1]
        eta_n = eta_n.copy()
        eta_n[2, :] -= c_acc[-1] * a_ref[-1]
        q = np.ascontiguousarray(problem.q_axis)
        key = (h, float(problem.r), q.tobytes(), w_diag.tobytes(), c_acc.tobytes(), p_n.tobytes())
        if _GAINS_MEMO and _GAINS_MEMO[0] == key:
            gains, s_arr = _GAINS_MEMO[1]
        else:
            gains, s_arr = _backward_gains_tv(a, b1, q, float(problem.r), p_n, w_diag, c_acc)
            _GAINS_MEMO[:] = [key, (gains, s_arr)]
        return _eta_and_rollout_tv(
            a,
            b1,
            gains,
            s_arr,
            np.ascontiguousarray(eta_n),
            w_lin,
            c_acc[:, None] * a_ref,
            np.ascontiguousarray(problem.x0),
        )
    gains, s_arr = _backward_gains(a, b1, problem.q_axis, float(problem.r), p_n, w_diag)
    return _eta_and_rollout(
        a, b1, gains, s_arr, np.ascontiguousarray(eta_n), w_lin, np.ascontiguousarray(problem.x0)
    )


def solve_riccati_numpy_12(problem: LqProblem) -> tuple[FloatArray, FloatArray]:
    """Plain-numpy Riccati in the paper's literal 12-state form (eqs. 15-21), for benchmarks.

    Builds ``A_d`` (12x12), ``B_d`` (12x3), ``Q`` (12x12), ``R`` (3x3), ``S`` (3x3) with the
    paper's state order ``[b, v, a, z]`` and runs the recursion step by step in Python with
    ``numpy`` matrix products. Same cost convention as :func:`solve_riccati` (``P_N`` keeps Q).
    """
    a4, b4 = discretize(problem.h_s)
    eye3 = np.eye(3)
    a = np.kron(a4, eye3)
    b = np.kron(b4, eye3)
    q = np.kron(problem.q_axis, eye3)
    r = problem.r * eye3
    c = np.kron(np.eye(4)[:1], eye3)  # (3, 12)
    h = problem.h_s
    n = problem.n_steps
    w_diag, w_lin = problem.scaled_penalties()
    s_t = np.kron(problem.terminal_weight, eye3) / h
    x_t = problem.terminal_target.reshape(-1)  # [p(3), v(3), a(3), j(3)] order
    p = q + w_diag[n] * (c.T @ c) + s_t
    eta = -(s_t @ x_t) - c.T @ w_lin[n]
    gains: list[FloatArray] = [np.empty(0)] * n
    ks: list[FloatArray] = [np.empty(0)] * n
    etas: list[FloatArray] = [np.empty(0)] * (n + 1)
    etas[n] = eta
    for i in range(n - 1, -1, -1):
        k_i = np.linalg.solve(r + b.T @ p @ b, b.T)  # Remark 2: K_i = [R + B'PB]^-1 B'
        m_i = b @ k_i  # eq. 15
        pa = p @ a
        gains[i] = k_i @ pa
        ks[i] = k_i
        eta = a.T @ (eta - p @ (m_i @ eta))  # eq. 17
        p = a.T @ pa + q - a.T @ p @ m_i @ pa  # eq. 16
        if w_diag[i] != 0.0:
            p = p + w_diag[i] * (c.T @ c)  # eq. 18
            eta = eta - c.T @ w_lin[i]
        p = 0.5 * (p + p.T)
        etas[i] = eta
    x = np.empty((n + 1, 12))
    u = np.zeros((n + 1, 3))
    x[0] = problem.x0.reshape(-1)
    for i in range(n):
        u[i] = -(gains[i] @ x[i] + ks[i] @ etas[i + 1])  # Remark 2 / eq. 21
        x[i + 1] = a @ x[i] + b @ u[i]
    return x.reshape(n + 1, 4, 3), u
