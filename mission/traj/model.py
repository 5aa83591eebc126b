"""Per-axis translational model: a chain of four integrators with snap as the input.

The paper's eq. 7 writes ``v_dot = -a/m`` with a gravity offset, which contradicts its own
kinematics (eq. 6: ``v_dot = a``). We use the consistent model the kinematics describe: per NED
axis the state is ``x = [p, v, a, j]`` (position, velocity, *total* acceleration, jerk) and the
input is snap ``u = j_dot``::

    x_dot = A x + B u,   A = shift matrix (nilpotent, A^4 = 0),   B = e_4.

Gravity does not enter the kinematics; it appears only in the thrust (paper eq. 22), written in
NED with ``e3`` pointing down: the thrust force is ``m (a - g e3)`` and its magnitude
``f = m ||a - g e3||`` (hover: ``a = 0`` gives ``f = m g``). The three axes share ``A`` and ``B``,
so the 12-state system of the paper is ``kron(I_3, A)`` after reordering.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: State dimension of one axis: position, velocity, acceleration, jerk.
N_STATE = 4


def continuous_model() -> tuple[FloatArray, FloatArray]:
    """Continuous-time per-axis ``(A, B)`` of the integrator chain (consistent form of eq. 7)."""
    a = np.diag(np.ones(N_STATE - 1), k=1)
    b = np.zeros((N_STATE, 1))
    b[-1, 0] = 1.0
    return a, b


def discretize(h_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH discretisation ``A_d = e^{A h}``, ``B_d = int_0^h e^{A s} B ds`` (eq. 8).

    ``A`` is nilpotent (``A^4 = 0``), so the exponential series ends after four terms and both
    matrices are polynomials in ``h``::

        A_d = [[1, h, h^2/2, h^3/6], [0, 1, h, h^2/2], [0, 0, 1, h], [0, 0, 0, 1]]
        B_d = [h^4/24, h^3/6, h^2/2, h]^T

    Parameters
    ----------
    h_s : sample step in seconds, > 0.

    Returns
    -------
    (A_d (4, 4), B_d (4, 1))
    """
    h = float(h_s)
    if not np.isfinite(h) or h <= 0.0:
        raise ValueError(f"h must be a positive finite number of seconds, got {h_s!r}")
    a_d = np.array(
        [
            [1.0, h, h**2 / 2.0, h**3 / 6.0],
            [0.0, 1.0, h, h**2 / 2.0],
            [0.0, 0.0, 1.0, h],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    b_d = np.array([[h**4 / 24.0], [h**3 / 6.0], [h**2 / 2.0], [h]])
    return a_d, b_d


def thrust_from_acceleration(
    acceleration_ned_m_s2: FloatArray, mass_kg: float, gravity_m_s2: float
) -> tuple[FloatArray, FloatArray]:
    """Thrust magnitude and direction for a sampled acceleration (paper eq. 22, NED).

    ``f = m ||a - g e3||``; the direction is the unit thrust force ``(a - g e3)/||a - g e3||``,
    i.e. ``-r3`` (minus the body down axis). A zero vector (free fall) gets direction ``-e3``.

    Returns
    -------
    (thrust_newton (K,), thrust_direction_ned (K, 3))
    """
    acc = np.asarray(acceleration_ned_m_s2, dtype=np.float64)
    force_per_mass = acc.copy()
    force_per_mass[:, 2] -= gravity_m_s2
    norm = np.linalg.norm(force_per_mass, axis=1)
    direction = np.empty_like(force_per_mass)
    ok = norm > 1e-12
    direction[ok] = force_per_mass[ok] / norm[ok, None]
    direction[~ok] = (0.0, 0.0, -1.0)
    return mass_kg * norm, direction
