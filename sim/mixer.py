"""Mixer: collective thrust and body torques -> four rotor thrusts, with priorities and lag.

``[f, M1, M2, M3] = A f_rotor`` (``AirframeParams.allocation``). Saturation is prioritised
(SIM_NOTES pitfall 9: plain ``A^-1`` then clipping lets the yaw demand of a small-yaw-authority
vehicle saturate every rotor and it flies away):

1. collective ``f`` clipped to what the rotors can give;
2. the largest fraction ``alpha in [0, 1]`` of the roll/pitch rotor pattern that keeps every
   rotor in ``[0, f_max]``;
3. then the largest fraction ``beta in [0, 1]`` of the yaw pattern on top of that;
4. a final clip (round-off only).

Rotors follow their command through a first-order lag (``motor_lag``), with separate spin-up
and spin-down time constants (PX4 gz ``timeConstantUp/Down``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@njit(cache=True)
def _max_fraction(base: FloatArray, d: FloatArray, fmax: float) -> float:
    """Largest t in [0, 1] with 0 <= base + t d <= fmax elementwise (base already inside)."""
    t = 1.0
    for i in range(4):
        if d[i] > 1e-15:
            t = min(t, (fmax - base[i]) / d[i])
        elif d[i] < -1e-15:
            t = min(t, -base[i] / d[i])
    return max(t, 0.0)


@njit(cache=True)
def mix(f: float, M: FloatArray, Ainv: FloatArray, fmax: float) -> FloatArray:
    """Rotor thrust commands [N] for collective ``f`` [N] and torque ``M`` [N m, FRD]."""
    col = Ainv[:, 0].copy()
    cmax = 0.0
    for i in range(4):
        cmax = max(cmax, col[i])
    fc = min(max(f, 0.0), fmax / cmax)
    base = fc * col
    rp = M[0] * Ainv[:, 1] + M[1] * Ainv[:, 2]
    base = base + _max_fraction(base, rp, fmax) * rp
    yw = M[2] * Ainv[:, 3]
    base = base + _max_fraction(base, yw, fmax) * yw
    out = np.empty(4)
    for i in range(4):
        out[i] = min(max(base[i], 0.0), fmax)
    return out


@njit(cache=True)
def motor_lag(actual: FloatArray, command: FloatArray, a_up: float, a_down: float) -> FloatArray:
    """One step of the first-order lag: ``actual += a (command - actual)``, ``a = 1 - e^(-h/tau)``
    (``a = 1`` when tau = 0), with the spin-up or spin-down constant per rotor."""
    out = np.empty(4)
    for i in range(4):
        a = a_up if command[i] > actual[i] else a_down
        out[i] = actual[i] + a * (command[i] - actual[i])
    return out


def lag_coefficient(time_constant_s: float, h_s: float) -> float:
    """``1 - exp(-h/tau)`` (exact discretisation of the lag), 1 for tau = 0."""
    if time_constant_s <= 0.0:
        return 1.0
    return 1.0 - math.exp(-h_s / time_constant_s)
