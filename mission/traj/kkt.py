"""Two direct (non-recursive) solvers of Problem 2: the sparse KKT oracle and the banded KKT.

Both solve exactly the cost stated in :mod:`mission.traj.riccati` -- not the Riccati sweep --
so they serve as an independent check of it.

``solve_sparse_oracle``
    The literal 12-state problem (paper state order ``[b, v, a, z]``, 12x12 ``Q``, 3x3 ``R``,
    ``S``) as one sparse equality-constrained QP: unknowns ``x_1..x_N`` and ``u_0..u_{N-1}``, the
    Hessian of ``J`` and the dynamics constraints (eq. 9) in one symmetric KKT matrix, solved by
    SuperLU. It shares no code with the Riccati sweep beyond :func:`discretize`.

``solve_banded``
    The same optimality conditions per axis, ordered in time so the KKT matrix is banded
    (bandwidth 9), solved by LAPACK ``gbsv`` (``scipy.linalg.solve_banded``) with the three axes as
    three right-hand sides. The waypoint penalties are written in *regularised constraint* form:
    with ``mu_j = (S/h)(p_{m_j} - y_j)`` as an extra unknown, the row
    ``p_{m_j} - (h/S) mu_j = y_j`` replaces the large ``S/h`` Hessian entry, so the matrix entries
    stay O(1) as ``S`` grows and ``S -> inf`` is the hard constraint. This is the formulation that
    stays accurate for very large ``S`` where the Riccati sweep loses digits.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
from numpy.typing import NDArray

from mission.traj.model import discretize
from mission.traj.riccati import LqProblem

FloatArray = NDArray[np.float64]

_BLOCK = 10  # per step: u_i, lambda_{i+1} (4), x_{i+1} (4), mu_{i+1}
_BW = 9  # lower = upper bandwidth of that ordering


def solve_sparse_oracle(
    problem: LqProblem, regularised: bool = False
) -> tuple[FloatArray, FloatArray]:
    """Solve Problem 2 as one sparse KKT system in the paper's 12-state form.

    With ``regularised`` the waypoint penalties enter as extra multipliers
    (``C x - (1/S) mu = y``) instead of ``S C'C`` Hessian blocks: the same optimum, but the
    matrix stays well scaled for large ``S`` (the literal form loses about ``log10(S/R)``
    digits). Returns states (N+1, 4, 3) and snap (N+1, 3) (``snap[N] = 0``).
    """
    h = problem.h_s
    n = problem.n_steps
    a4, b4 = discretize(h)
    eye3 = np.eye(3)
    a = np.kron(a4, eye3)
    b = np.kron(b4, eye3)
    q = np.kron(problem.q_axis, eye3)
    r = problem.r * eye3
    c = np.kron(np.eye(4)[:1], eye3)
    x0 = problem.x0.reshape(-1)
    nx, nu = 12 * n, 3 * n
    # Hessian of J: h Q on every x_i (i = 1..N), h R on every u_i, S C'C at waypoints, S_T at N.
    hx = scipy.sparse.kron(scipy.sparse.eye(n), h * q).tolil()
    gx = np.zeros(nx)
    reg_rows: list[scipy.sparse.csr_matrix] = []
    reg_diag: list[float] = []
    reg_rhs: list[FloatArray] = []
    for m_j, s_j, y_j in zip(
        problem.waypoint_indices, problem.waypoint_weights, problem.waypoint_positions, strict=True
    ):
        if m_j == 0 or s_j == 0.0:
            continue
        sl = slice(12 * (m_j - 1), 12 * m_j)
        if regularised:
            sel = scipy.sparse.lil_matrix((3, nx + 3 * n))
            sel[:, sl] = c
            reg_rows.append(sel.tocsr())
            reg_diag += [-1.0 / s_j] * 3
            reg_rhs.append(np.asarray(y_j, dtype=np.float64))
        else:
            hx[sl, sl] = hx[sl, sl] + s_j * (c.T @ c)
            gx[sl] -= s_j * (c.T @ y_j)
    if problem.accel_weights is not None:
        # h/2 c_i ||a_i - a_ref||^2 on x_1..x_N (x_0 is fixed: its term is a constant)
        c_all, a_all = problem.accel_terms()
        c_acc, a_ref = c_all[1:], a_all[1:]
        acc_idx = (12 * np.arange(n)[:, None] + 6 + np.arange(3)[None, :]).ravel()
        extra = np.zeros(nx)
        extra[acc_idx] = h * np.repeat(c_acc, 3)
        hx = (hx.tocsr() + scipy.sparse.diags(extra)).tolil()
        gx[acc_idx] -= h * (c_acc[:, None] * a_ref).ravel()
    s_t = np.kron(problem.terminal_weight, eye3)
    sl = slice(12 * (n - 1), 12 * n)
    hx[sl, sl] = hx[sl, sl] + s_t
    gx[sl] -= s_t @ problem.terminal_target.reshape(-1)
    hu = scipy.sparse.kron(scipy.sparse.eye(n), h * r)
    hess = scipy.sparse.csr_matrix(scipy.sparse.block_diag((hx.tocsr(), hu), format="csr"))
    # Dynamics: x_{i+1} - A x_i - B u_i = 0, x_0 known.
    ex = scipy.sparse.csr_matrix(
        scipy.sparse.eye(nx) - scipy.sparse.kron(scipy.sparse.eye(n, k=-1), a)
    )
    eu = scipy.sparse.csr_matrix(-scipy.sparse.kron(scipy.sparse.eye(n), b))
    eq = scipy.sparse.csr_matrix(scipy.sparse.hstack((ex, eu)))
    rhs_eq = np.zeros(nx)
    rhs_eq[:12] = a @ x0
    if reg_rows:
        g_rows = scipy.sparse.vstack(reg_rows)
        reg = scipy.sparse.diags(reg_diag)
        blocks: list[list[scipy.sparse.spmatrix | None]] = [
            [hess, eq.T, g_rows.T],
            [eq, None, None],
            [g_rows, None, reg],
        ]
        kkt = scipy.sparse.bmat(blocks, format="csc")
        rhs = np.concatenate((-gx, np.zeros(nu), rhs_eq, *reg_rhs))
    else:
        blocks = [[hess, eq.T], [eq, None]]
        kkt = scipy.sparse.bmat(blocks, format="csc")
        rhs = np.concatenate((-gx, np.zeros(nu), rhs_eq))
    sol = scipy.sparse.linalg.spsolve(kkt, rhs)
    xs = np.vstack((x0, sol[:nx].reshape(n, 12)))
    us = np.vstack((sol[nx : nx + nu].reshape(n, 3), np.zeros((1, 3))))
    return xs.reshape(n + 1, 4, 3), us


def _merged_waypoints(problem: LqProblem) -> tuple[FloatArray, FloatArray]:
    """Per-index total S and S-weighted mean target (equal penalties up to a constant)."""
    n = problem.n_steps
    idx, wts, pos = problem.waypoint_indices, problem.waypoint_weights, problem.waypoint_positions
    soft = np.isfinite(wts)
    s_sum = np.zeros(n + 1)
    sy = np.zeros((n + 1, 3))
    np.add.at(s_sum, idx[soft], wts[soft])
    np.add.at(sy, idx[soft], wts[soft, None] * pos[soft])
    y = np.divide(sy, s_sum[:, None], out=np.zeros_like(sy), where=s_sum[:, None] > 0)
    # a hard waypoint (S = inf) fixes its sample whatever soft penalties share the index
    s_sum[idx[~soft]] = np.inf
    y[idx[~soft]] = pos[~soft]
    return s_sum, y


def solve_banded(problem: LqProblem) -> tuple[FloatArray, FloatArray]:
    """Solve Problem 2 per axis as a banded KKT system with LAPACK (see module docstring).

    Unknowns per step ``i``: ``[u_i, lambda_{i+1}(4), x_{i+1}(4), mu_{i+1}]``, then one
    multiplier per non-zero diagonal entry of the terminal weight. Rows (cost divided by h)::

        u_i:          R u_i + B' lambda_{i+1}                          = 0
        lambda_{i+1}: A x_i + B u_i - x_{i+1}                          = 0   (x_0 to the RHS)
        x_{i+1}:      Q x_{i+1} - lambda_{i+1} + A' lambda_{i+2} + e1 mu_{i+1} + ... = 0
        mu_{i+1}:     e1' x_{i+1} - (h/S) mu_{i+1}                     = y   (or mu = 0)
        nu_d:         e_d' x_N - (h/S_T,dd) nu_d                       = x_T,d

    Returns states (N+1, 4, 3) and snap (N+1, 3).
    """
    h = problem.h_s
    n = problem.n_steps
    a, b = discretize(h)
    b1 = b[:, 0]
    q = problem.q_axis
    s_t = problem.terminal_weight
    if not np.allclose(s_t, np.diag(np.diag(s_t))):
        raise ValueError("solve_banded needs a diagonal terminal weight")
    term_d = [d for d in range(4) if s_t[d, d] > 0.0]
    n_unk = _BLOCK * n + len(term_d)
    rows: list[NDArray[np.int64]] = []
    cols: list[NDArray[np.int64]] = []
    vals: list[FloatArray] = []
    base = _BLOCK * np.arange(n, dtype=np.int64)

    def put(r_off: int, c_off: int, val: float | FloatArray, steps: NDArray[np.int64]) -> None:
        bb = base[steps]
        rows.append(bb + r_off)
        cols.append(bb + c_off)
        vals.append(np.broadcast_to(np.asarray(val, dtype=np.float64), bb.shape).copy())

    has_acc = problem.accel_weights is not None
    every = np.arange(n, dtype=np.int64)
    not_first = every[1:]
    not_last = every[:-1]
    put(0, 0, problem.r, every)
    for r_ in range(4):
        put(0, 1 + r_, b1[r_], every)  # u row: B' lambda
        put(1 + r_, 0, b1[r_], every)  # lambda row: B u
        put(1 + r_, 5 + r_, -1.0, every)  # lambda row: -x_{i+1}
        put(5 + r_, 1 + r_, -1.0, every)  # x row: -lambda_{i+1}
        for c_ in range(4):
            if a[r_, c_] != 0.0:
                put(1 + r_, c_ - 5, a[r_, c_], not_first)  # lambda row: A x_i
            if a[c_, r_] != 0.0:
                put(5 + r_, 11 + c_, a[c_, r_], not_last)  # x row: A' lambda_{i+2}
            if q[r_, c_] != 0.0 and not (has_acc and r_ == 2 and c_ == 2):
                put(5 + r_, 5 + c_, q[r_, c_], every)
    s_sum, y = _merged_waypoints(problem)
    s_next = s_sum[1:]  # weight at x_{i+1}
    has_wp = s_next > 0.0
    reg = np.where(has_wp, -h / np.where(has_wp, s_next, 1.0), -1.0)  # S = inf: -0 (hard)
    put(5, 9, np.where(has_wp, 1.0, 0.0), every)
    put(9, 5, np.where(has_wp, 1.0, 0.0), every)
    put(9, 9, reg, every)
    rhs = np.zeros((n_unk, 3))
    if problem.accel_weights is not None:
        # the x row of a_{i+1} carries c_{i+1} (a - a_ref): c on the diagonal, c a_ref on the RHS
        c_acc, a_ref = problem.accel_terms()
        put(7, 7, q[2, 2] + c_acc[1:], every)  # one entry: the band is assigned, not summed
        rhs[base + 7] = c_acc[1:, None] * a_ref[1:]
    rhs[1:5] = -(a @ problem.x0)
    rhs[base + 9] = np.where(has_wp[:, None], y[1:], 0.0)
    for t_idx, d in enumerate(term_d):
        col = _BLOCK * n + t_idx
        rows += [np.array([col]), np.array([base[-1] + 5 + d]), np.array([col])]
        cols += [np.array([base[-1] + 5 + d]), np.array([col]), np.array([col])]
        vals += [np.ones(1), np.ones(1), np.array([-h / s_t[d, d]])]
        rhs[col] = problem.terminal_target[d]
    r_all = np.concatenate(rows)
    c_all = np.concatenate(cols)
    v_all = np.concatenate(vals)
    keep = v_all != 0.0
    r_all, c_all, v_all = r_all[keep], c_all[keep], v_all[keep]
    bw = max(_BW, int(np.max(np.abs(r_all - c_all))))
    ab = np.zeros((2 * bw + 1, n_unk))
    ab[bw + r_all - c_all, c_all] = v_all
    sol = scipy.linalg.solve_banded(
        (bw, bw), ab, rhs, overwrite_ab=True, overwrite_b=True, check_finite=False
    )
    xs = np.empty((n + 1, 4, 3))
    xs[0] = problem.x0
    idx = base[:, None] + 5 + np.arange(4)[None, :]
    xs[1:] = sol[idx]
    us = np.zeros((n + 1, 3))
    us[:n] = sol[base]
    return xs, us
