"""``AirframeParams``: the typed, validated physical description of a quadrotor.

Every field carries its unit in its name; every preset cites its source. Validation happens in
``__post_init__`` so no non-physical airframe can exist (raises ``sim.errors.AirframeError``).
Rotor ``i`` sits at ``rotor_positions_frd_m[i]`` (x forward, y right, in the plane of the rotors);
it pushes along body ``-b3`` (up) with thrust ``f_i >= 0`` and adds a yaw moment
``rotor_directions[i] * yaw_moment_coefficient_m * f_i`` (+1 = rotor spinning counter-clockwise
seen from above, whose reaction torque yaws the body clockwise = positive NED yaw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.errors import AirframeError

FloatArray = NDArray[np.float64]

#: Standard gravity [m/s^2], used for thrust-to-weight checks (the Vehicle takes its own g).
STANDARD_GRAVITY_M_S2 = 9.81


@dataclass(frozen=True, slots=True)
class AirframeParams:
    """Physical parameters of a four-rotor vehicle (SI units, FRD body frame).

    Parameters
    ----------
    name : str
        Short identifier (``x500``, ``lee2010``, or the TOML file's ``name``).
    mass_kg : float
        Total mass m [kg] (> 0).
    inertia_kg_m2 : tuple of 3 tuples of 3 floats
        Inertia matrix J about the centre of mass in FRD [kg m^2]; symmetric positive definite
        and physical (triangle inequality of principal moments).
    rotor_positions_frd_m : tuple of 4 (x, y) pairs
        Rotor hub positions in the body x-y plane [m].
    rotor_directions : tuple of 4 ints
        +1 counter-clockwise (seen from above), -1 clockwise; two of each.
    yaw_moment_coefficient_m : float
        Reaction yaw moment per unit thrust c [N m / N] (> 0).
    rotor_thrust_max_newton : float
        Maximum thrust of one rotor [N]; four of them must lift at least the weight.
    motor_time_constant_up_s, motor_time_constant_down_s : float
        First-order rotor-thrust lag when spinning up / down [s] (0 = instantaneous).
    thrust_coefficient_n_s2 : float
        k_f in f = k_f w^2 [N/(rad/s)^2], informational (0 if unknown).
    rotor_drag_coefficient_n_s_m : float
        Rotor (induced) drag at hover thrust: force per unit in-plane airspeed [N/(m/s)],
        scaled by thrust/weight; used only when the ``rotor_drag`` disturbance is on.
    body_drag_coefficient_n_s_m : float
        Isotropic linear body drag [N/(m/s)], used only when drag disturbances are on.
    source : str
        Where the numbers come from.
    """

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[tuple[float, float, float], ...]
    rotor_positions_frd_m: tuple[tuple[float, float], ...]
    rotor_directions: tuple[int, ...]
    yaw_moment_coefficient_m: float
    rotor_thrust_max_newton: float
    motor_time_constant_up_s: float = 0.0
    motor_time_constant_down_s: float = 0.0
    thrust_coefficient_n_s2: float = 0.0
    rotor_drag_coefficient_n_s_m: float = 0.0
    body_drag_coefficient_n_s_m: float = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def inertia(self) -> FloatArray:
        """J as a (3, 3) array [kg m^2]."""
        return np.array(self.inertia_kg_m2, dtype=np.float64)

    @property
    def weight_newton(self) -> float:
        """m g with standard gravity [N]."""
        return self.mass_kg * STANDARD_GRAVITY_M_S2

    @property
    def thrust_to_weight(self) -> float:
        """4 f_max / (m g)."""
        return 4.0 * self.rotor_thrust_max_newton / self.weight_newton

    @property
    def allocation(self) -> FloatArray:
        """The (4, 4) matrix A with [f, M1, M2, M3] = A @ rotor_thrusts (FRD moments).

        A rotor at (x, y) pushing with -f b3 exerts r x (-f e3) = (-y f, x f, 0).
        """
        A = np.empty((4, 4))
        for i, ((x, y), d) in enumerate(
            zip(self.rotor_positions_frd_m, self.rotor_directions, strict=True)
        ):
            A[:, i] = (1.0, -y, x, d * self.yaw_moment_coefficient_m)
        return A

    @property
    def max_yaw_moment_nm(self) -> float:
        """Largest yaw moment at hover thrust with both rotor pairs used fully [N m]."""
        hover = self.weight_newton / 4.0
        room = min(hover, self.rotor_thrust_max_newton - hover)
        return 4.0 * self.yaw_moment_coefficient_m * room


def _finite_positive(name: str, value: float, allow_zero: bool = False) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise AirframeError(f"airframe field {name} must be a finite number, got {value!r}")
    if value < 0.0 or (value == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise AirframeError(f"airframe field {name} must be {bound}, got {value!r}")


def _validate(a: AirframeParams) -> None:
    if not a.name or not isinstance(a.name, str):
        raise AirframeError("airframe field name must be a non-empty string")
    _finite_positive("mass_kg", a.mass_kg)
    for fname in ("yaw_moment_coefficient_m", "rotor_thrust_max_newton"):
        _finite_positive(fname, getattr(a, fname))
    for fname in (
        "motor_time_constant_up_s",
        "motor_time_constant_down_s",
        "thrust_coefficient_n_s2",
        "rotor_drag_coefficient_n_s_m",
        "body_drag_coefficient_n_s_m",
    ):
        _finite_positive(fname, getattr(a, fname), allow_zero=True)
    try:
        J = np.array(a.inertia_kg_m2, dtype=np.float64)
    except (TypeError, ValueError):
        raise AirframeError("airframe inertia_kg_m2 must be a 3x3 matrix of numbers") from None
    if J.shape != (3, 3) or not np.all(np.isfinite(J)):
        raise AirframeError(
            f"airframe inertia_kg_m2 must be a finite 3x3 matrix, got shape {J.shape}"
        )
    if not np.allclose(J, J.T, rtol=1e-9, atol=1e-12):
        raise AirframeError("airframe inertia_kg_m2 must be symmetric")
    eig = np.linalg.eigvalsh(J)
    if eig[0] <= 0.0:
        raise AirframeError(
            f"airframe inertia_kg_m2 must be positive definite (smallest eigenvalue {eig[0]:.3g})"
        )
    if eig[0] + eig[1] < eig[2] * (1.0 - 1e-9):
        raise AirframeError(
            "airframe inertia_kg_m2 violates the triangle inequality of principal moments "
            f"({eig[0]:.3g} + {eig[1]:.3g} < {eig[2]:.3g}): not a physical body"
        )
    pos = np.array(a.rotor_positions_frd_m, dtype=np.float64)
    if pos.shape != (4, 2) or not np.all(np.isfinite(pos)):
        raise AirframeError("airframe rotor_positions_frd_m must be four finite (x, y) pairs [m]")
    dirs = tuple(a.rotor_directions)
    if len(dirs) != 4 or any(d not in (1, -1) for d in dirs) or sum(dirs) != 0:
        raise AirframeError(
            f"airframe rotor_directions must be four values of +1/-1, two of each, got {list(dirs)}"
        )
    if abs(np.linalg.det(a.allocation)) < 1e-12:
        raise AirframeError(
            "airframe rotor geometry cannot produce independent roll, pitch and yaw moments"
        )
    if 4.0 * a.rotor_thrust_max_newton <= a.weight_newton:
        raise AirframeError(
            f"airframe max thrust 4 x {a.rotor_thrust_max_newton:g} N is not above the weight "
            f"{a.weight_newton:.4g} N: the vehicle cannot hover; raise rotor_thrust_max_newton"
        )
