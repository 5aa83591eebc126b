"""Configuration of the trajectory generator: weights, limits, timing (a docstring per field)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from mission.errors import InputError

FloatArray = NDArray[np.float64]

Solver = Literal["auto", "riccati", "banded"]

#: ``"peak"``: the peak-thrust objective (default); ``"snap"``: the paper's Problem 2 as stated.
Objective = Literal["peak", "snap"]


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
class PeakSettings:
    """Constants of the peak objective (:mod:`mission.traj.peak`), chosen on a validation set.

    How they were chosen is in docs/trajectory.md (seeds 5 and 6, never the bench's).

    Attributes
    ----------
    alpha : first thrust level ``tau = F_0 - alpha X_0`` (fraction of the snap objective's
        excess over hover to remove).
    deepen : when a level settles with energy to spare (``E < spare E_0``), the next level
        removes this fraction of the remaining excess ``peak - m g``.
    spare : see ``deepen``.
    overshoot : an unsettled level whose energy exceeds ``overshoot E_0`` is judged at once
        (backed off) instead of waiting for it to settle.
    t_c_s : time scale of the penalty, ``c = R / t_c^4`` on active samples.
    max_iterations : solves after the snap objective's (each one Riccati sweep).
    tol : the peak has "stopped falling" when it changes by less than ``tol X_0``.
    energy_budget : snap energy allowed, as a multiple of the snap objective's ``E_0``.
    """

    alpha: float = 0.4
    deepen: float = 0.3
    spare: float = 0.7
    overshoot: float = 3.0
    t_c_s: float = 0.05
    max_iterations: int = 6
    tol: float = 2e-3
    energy_budget: float = 1.0

    def validate(self) -> None:
        """Raise :class:`InputError` on an out-of-range constant."""
        for name in ("alpha", "deepen", "spare", "tol"):
            val = getattr(self, name)
            if not np.isfinite(val) or not 0.0 < val < 1.0:
                raise InputError(f"peak.{name} must be in (0, 1), got {val!r}")
        if not np.isfinite(self.overshoot) or self.overshoot < 1.0:
            raise InputError(f"peak.overshoot must be >= 1, got {self.overshoot!r}")
        if not np.isfinite(self.t_c_s) or self.t_c_s <= 0.0:
            raise InputError(f"peak.t_c_s must be > 0 s, got {self.t_c_s!r}")
        if not np.isfinite(self.energy_budget) or self.energy_budget <= 0.0:
            raise InputError(f"peak.energy_budget must be > 0, got {self.energy_budget!r}")
        if int(self.max_iterations) < 0:
            raise InputError(f"peak.max_iterations must be >= 0, got {self.max_iterations!r}")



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
    objective : ``"peak"`` (default): the peak-thrust objective of :mod:`mission.traj.peak`,
        which starts from Problem 2 with these weights and re-weights it per problem (time-
        varying acceleration weights) to lower the peak thrust without more snap energy;
        ``"snap"``: the paper's Problem 2 exactly as stated, with the constant ``Q`` above.
    peak : constants of the peak objective.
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
    objective: Objective = "peak"
    peak: PeakSettings = field(default_factory=PeakSettings)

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
        if self.objective not in ("peak", "snap"):
            raise InputError(f"objective must be peak or snap, got {self.objective!r}")
        self.peak.validate()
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
