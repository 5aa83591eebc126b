"""Configuration of the trajectory generator: weights, limits, timing (a docstring per field)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from mission.errors import InputError

FloatArray = NDArray[np.float64]

Solver = Literal["auto", "riccati", "banded"]


def _q_default() -> tuple[float, float, float, float]:
    # Acceleration and jerk weights chosen on a tuning set (seed 99, 200 random cases, see
    # bench/trajectory.py): with R = 1 they set the time scales sqrt(q_j/q_a) = 2 s (below
    # it the path rounds acceleration peaks like a min-jerk path) and sqrt(R/q_j) = 0.02 s
    # (snap smoothing). Pure snap (Q = 0) reproduces the min-snap polynomial's peak thrust.
    return (0.0, 0.0, 500.0, 2000.0)


@dataclass(frozen=True, slots=True)
class TrajWeights:
    """Weights of Problem 2 in per-axis form (the same on N, E and D, so the cost is separable).

    The paper's 12x12 ``Q`` is ``kron(Q_axis, I_3)`` in its state order ``[b, v, a, z]``; its
    ``R`` is ``r I_3`` and its ``S`` is ``s I_3``.

    Attributes
    ----------
    q_diag : diagonal of ``Q_axis`` on ``(p, v, a, j)``; used when ``q_axis`` is None. The
        position weight is 0 by default: penalising ``p`` pulls the path towards the origin of
        the local frame, which has no physical meaning.
    r : snap weight ``R`` (> 0).
    s : waypoint penalty ``S`` (>= 0), applied at every waypoint index m_j. ``inf`` makes the
        waypoints hard constraints (``C x_{m_j} = y_j`` exactly, the paper's eq. 10 for all j),
        solved by the banded KKT; their penalty terms are then left out of the cost.
    s_terminal : terminal-rest penalty on ``(v, a, j)`` at the last waypoint (>= 0, ``inf``:
        hard rest); used when ``TrajConfig.terminal_rest`` is on.
    q_axis : optional full symmetric PSD 4x4 ``Q_axis`` (row-major nested tuples).
    """

    q_diag: tuple[float, float, float, float] = field(default_factory=_q_default)
    r: float = 1.0
    s: float = 1e8
    s_terminal: float = 1e8
    q_axis: tuple[tuple[float, ...], ...] | None = None

    def q_matrix(self) -> FloatArray:
        """``Q_axis`` (4, 4) as an array."""
        if self.q_axis is not None:
            return np.array(self.q_axis, dtype=np.float64)
        return np.diag(np.asarray(self.q_diag, dtype=np.float64))

    def validate(self) -> None:
        """Raise :class:`InputError` unless Q is symmetric PSD, R > 0, S >= 0 (all finite)."""
        try:
            q = self.q_matrix()
        except (TypeError, ValueError) as err:
            raise InputError(f"weight Q must be 4 numbers or a 4x4 matrix: {err}") from None
        if q.shape != (4, 4):
            raise InputError(f"weight Q must be 4x4 per axis (p, v, a, j), got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise InputError("weight Q contains NaN or inf; use finite numbers")
        if not np.allclose(q, q.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(q).max()))):
            raise InputError("weight Q must be symmetric")
        lam_min = float(np.linalg.eigvalsh(q).min())
        if lam_min < -1e-12 * max(1.0, float(np.abs(q).max())):
            raise InputError(
                f"weight Q must be positive semi-definite (smallest eigenvalue {lam_min:.3g})"
            )
        if not np.isfinite(self.r) or self.r <= 0.0:
            raise InputError(f"weight R must be finite and > 0, got {self.r!r}")
        for name, val in (("S", self.s), ("terminal weight", self.s_terminal)):
            # +inf is allowed: the hard constraint of eq. 10 (banded KKT solver)
            if np.isnan(val) or val < 0.0:
                raise InputError(f"{name} must be >= 0 (inf: hard constraint), got {val!r}")
            if np.isfinite(val) and val / self.r > 1e14:
                raise InputError(f"{name}/R above 1e14 loses all digits; use <= 1e12 or inf")


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """Limits the feasibility check compares the trajectory with.

    Attributes
    ----------
    max_thrust_newton : maximum total thrust; ``None`` means ``thrust_to_weight * m g``.
    thrust_to_weight : used when ``max_thrust_newton`` is None (2.0: a typical quadrotor).
    min_thrust_newton : minimum total thrust (rotors cannot pull; 0 by default).
    max_tilt_deg : maximum angle between the thrust direction and straight up.
    max_speed_m_s : maximum speed.
    """

    max_thrust_newton: float | None = None
    thrust_to_weight: float = 2.0
    min_thrust_newton: float = 0.0
    max_tilt_deg: float = 45.0
    max_speed_m_s: float = 12.0


@dataclass(frozen=True, slots=True)
class TrajConfig:
    """Everything the optimal trajectory generator needs besides the waypoints.

    Attributes
    ----------
    h_s : sample step h of eq. 8 (s).
    mass_kg : vehicle mass m for the thrust of eq. 22.
    gravity_m_s2 : g.
    speed_m_s : cruise speed of the time allocation (used only when waypoints carry no times).
    accel_m_s2 : acceleration of the trapezoidal time allocation (``inf``: constant speed).
    min_segment_time_s : lower bound of an allocated segment time (repeated waypoints).
    weights : Q, R, S and the terminal-rest weight.
    terminal_rest : drive v = a = j = 0 at the last waypoint (landing/hover); False is the
        paper's free end.
    initial_state_ned : (4, 3) rows ``p, v, a, j`` at t = 0 (NED, SI); None = at rest on the
        first waypoint.
    limits : vehicle limits for the feasibility check.
    stretch_to_feasible : scale all waypoint times up until the feasibility check passes.
    max_stretch : largest time-scale factor the stretch may use.
    solver : ``"riccati"`` (the paper's sweep, compiled), ``"banded"`` (banded KKT by LAPACK,
        accurate for any S), or ``"auto"`` (Riccati while S/R <= ``riccati_max_s_over_r``).
    riccati_max_s_over_r : threshold of ``"auto"``.
    miss_tolerance_m : with ``adapt_penalties``, a waypoint missed by more than this gets its
        own S raised (by about 2 miss / tolerance) and the problem is solved again.
    rest_tolerance_m_s : the same for the terminal-rest weight and the final speed.
    adapt_penalties : raise S per waypoint (and S_T) until the tolerances hold (<= 4 rounds,
        S/R <= ``max_penalty_over_r``). Short segments need a far larger S than long ones (the
        miss scales like 1/(S T^7) for pure snap), so one fixed S cannot serve both.
    max_penalty_over_r : cap of the adapted S/R.
    """

    h_s: float = 0.01
    mass_kg: float = 1.5
    gravity_m_s2: float = 9.81
    speed_m_s: float = 2.0
    accel_m_s2: float = 2.0
    min_segment_time_s: float = 0.5
    weights: TrajWeights = field(default_factory=TrajWeights)
    terminal_rest: bool = True
    initial_state_ned: tuple[tuple[float, float, float], ...] | None = None
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    stretch_to_feasible: bool = False
    max_stretch: float = 10.0
    solver: Solver = "auto"
    riccati_max_s_over_r: float = 1e10
    miss_tolerance_m: float = 1e-3
    rest_tolerance_m_s: float = 1e-3
    adapt_penalties: bool = True
    max_penalty_over_r: float = 1e12

    def validate(self) -> None:
        """Raise :class:`InputError` on any out-of-range field (one line, says how to fix)."""
        for name in ("h_s", "mass_kg", "gravity_m_s2", "speed_m_s", "min_segment_time_s"):
            val = getattr(self, name)
            if not isinstance(val, int | float) or not np.isfinite(val) or val <= 0.0:
                raise InputError(f"{name} must be a positive finite number, got {val!r}")
        if not (self.accel_m_s2 > 0.0):
            raise InputError(f"accel_m_s2 must be > 0 (inf allowed), got {self.accel_m_s2!r}")
        if self.h_s > 1.0:
            raise InputError(f"h_s = {self.h_s} s is too coarse; use a step <= 1 s (e.g. 0.01)")
        if self.solver not in ("auto", "riccati", "banded"):
            raise InputError(f"solver must be auto, riccati or banded, got {self.solver!r}")
        for name in ("miss_tolerance_m", "rest_tolerance_m_s", "max_penalty_over_r"):
            val = getattr(self, name)
            if not isinstance(val, int | float) or not np.isfinite(val) or val <= 0.0:
                raise InputError(f"{name} must be a positive finite number, got {val!r}")
        if not np.isfinite(self.max_stretch) or self.max_stretch < 1.0:
            raise InputError(f"max_stretch must be >= 1, got {self.max_stretch!r}")
        self.weights.validate()
        if self.initial_state_ned is not None:
            x0 = np.asarray(self.initial_state_ned, dtype=np.float64)
            if x0.shape != (4, 3) or not np.all(np.isfinite(x0)):
                raise InputError("initial_state_ned must be 4 finite rows (p, v, a, j) of 3 (NED)")

    def resolved_solver(self, max_penalty: float | None = None) -> Literal["riccati", "banded"]:
        """The solver ``"auto"`` resolves to for the largest penalty (default: the weights')."""
        if self.solver != "auto":
            return self.solver
        w = self.weights
        if max_penalty is None:
            max_penalty = max(w.s, w.s_terminal if self.terminal_rest else 0.0)
        return "riccati" if max_penalty / w.r <= self.riccati_max_s_over_r else "banded"
