"""Controller gains, scaled from the airframe so one set works across vehicles."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.airframes.params import AirframeParams
from sim.errors import SimError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ControllerGains:
    """Gains of eq. 25 and of the finite-time attitude law (SIM_NOTES §1.2-1.3).

    Attributes
    ----------
    position_gain_n_m : (3,) P diagonal [N/m] (default 16 m, Lee 2010's k_x).
    velocity_gain_n_s_m : (3,) L_v diagonal [N s/m] (default 5.6 m, Lee 2010's k_v).
    p : Hoelder exponent, 1 < p < 2 (finite time needs 1 - 1/p > 0).
    kappa : sliding-surface gain kappa [1/s].
    k_p : Morse-function gain [N m].
    L_nm : (3, 3) Hoelder damping matrix L (``20^p Jbar^(p-1) J``).
    morse_weights : (3,) distinct a_i of K = diag(a_i) (the code's 1.2, 1.1, 1.0).
    eps_s : regulariser added to s^T s (required: kappa J zdot ~ |omega|/|s|^(2-2/p)). Below
        |s| ~ sqrt(eps_s) the law is exponential, not finite-time (docs/attitude.md).
    eps_psi : regulariser added to Psi^T L Psi [N m rad/s]. The Hoelder damping
        L Psi/(Psi^T L Psi)^(1-1/p) has unbounded gain as Psi -> 0; sampled, and behind motor
        lag, that gain chatters (x500 hover drifted 2.4 cm from the asymmetric motor lag
        rectifying the chatter). The default, mean(diag L) psi0^2, caps it: the law is
        finite-time down to |Psi| ~ psi0 and exponential below (psi0 = 1e-3 rad/s, 1e-2 for
        airframes with motor time constants above 10 ms; see ``for_airframe``).
    tilt_max_rad : limit on the thrust direction's tilt (safety, PX4-like; not in eq. 25).
    position_error_max_m : the horizontal position error fed to eq. 25 is clipped to this norm.
    vertical_error_max_m : the vertical position error is clipped to this magnitude (safety;
        with the down-thrust floor below, a fast climb must still be able to brake).
    min_vertical_thrust_fraction : F_d's down component is kept >= this times m g, so the
        commanded direction never points the rotors down and, with thrust priority in the
        mixer, the rotors keep some differential thrust for roll/pitch (0.1 let an x500
        braking a 5.7 m/s climb in 2 m/s gusts tilt to the 45 degree limit and flip).
    collective_max_fraction : the commanded collective is capped at this fraction of the rotors'
        total so roll/pitch keep authority at full throttle (the mixer gives thrust priority;
        at 100 % it would have no differential thrust left; PX4 caps with MPC_THR_MAX).
    collective_min_fraction : the commanded collective is kept >= this fraction of the rotors'
        total (PX4 MPC_THR_MIN, default 0.12), at most half the weight. The collective of
        eq. 25 is F_d's projection on the body axis: tilted more than 90 degrees from F_d it is
        0, the mixer (thrust priority, rotors >= 0) then has no differential thrust either, and
        the vehicle tumbles with no torque to right itself (an x500 started at 100 degrees of
        pitch fell 28 m from 30 m). The floor binds only then (level, F_d's down part is
        >= ``min_vertical_thrust_fraction`` m g, above it).
    desired_rate_max_rad_s, desired_rate_dot_max_rad_s2 : norms that clip the differenced
        Omega_d and its derivative (setpoint jumps would otherwise spike them).
    """

    position_gain_n_m: tuple[float, float, float]
    velocity_gain_n_s_m: tuple[float, float, float]
    p: float
    kappa: float
    k_p: float
    L_nm: tuple[tuple[float, float, float], ...]
    morse_weights: tuple[float, float, float] = (1.2, 1.1, 1.0)
    eps_s: float = 1e-8
    eps_psi: float = 0.0
    tilt_max_rad: float = math.radians(45.0)
    position_error_max_m: float = 2.0
    vertical_error_max_m: float = 1.0
    min_vertical_thrust_fraction: float = 0.3
    collective_max_fraction: float = 0.9
    collective_min_fraction: float = 0.12
    desired_rate_max_rad_s: float = 20.0
    desired_rate_dot_max_rad_s2: float = 400.0

    def __post_init__(self) -> None:
        if not 1.0 < self.p < 2.0:
            raise SimError(f"attitude gain p must satisfy 1 < p < 2 for finite time, got {self.p}")
        a = self.morse_weights
        if len(set(a)) != 3 or min(a) <= 0:
            raise SimError(f"morse_weights must be three distinct positive numbers, got {a}")
        if min(self.position_gain_n_m) <= 0 or min(self.velocity_gain_n_s_m) <= 0:
            raise SimError("position and velocity gains must be positive")
        if not 0.0 < self.collective_max_fraction <= 1.0:
            raise SimError("collective_max_fraction must be in (0, 1]")
        if not 0.0 <= self.collective_min_fraction < self.collective_max_fraction:
            raise SimError("collective_min_fraction must be in [0, collective_max_fraction)")
        if self.kappa <= 0 or self.k_p <= 0 or self.eps_s <= 0:
            raise SimError("kappa, k_p and eps_s must be positive")

    @staticmethod
    def for_airframe(
        airframe: AirframeParams, p: float = 1.2, kappa: float = 3.0
    ) -> ControllerGains:
        """Default gains: P = 16 m, L_v = 5.6 m; p = 1.2, kappa = 3, k_p = 2 Jbar,
        L = 20^p Jbar^(p-1) J (J-scaled, SIM_NOTES §1.3)."""
        m = airframe.mass_kg
        J = airframe.inertia
        # Regulariser scales |s| ~ s0 and |Psi| ~ psi0 below which the Hoelder gains stop
        # growing. A slow motor (x500: 12.5/25 ms) cannot follow the growing gain: measured on
        # the 1 m helix at 200 Hz, s0 = 1e-4 chattered to 14.7 mm steady error, s0 = 1e-3,
        # psi0 = 1e-2 gives 2.1 mm; vehicles without slow motors keep the tiny values.
        slow_motor = max(airframe.motor_time_constant_up_s, airframe.motor_time_constant_down_s)
        s0, psi0 = (1e-3, 1e-2) if slow_motor > 0.01 else (1e-4, 1e-3)
        jbar = float(np.mean(np.diag(J)))
        L = (20.0**p) * jbar ** (p - 1.0) * J
        return ControllerGains(
            position_gain_n_m=(16.0 * m,) * 3,
            velocity_gain_n_s_m=(5.6 * m,) * 3,
            p=p,
            kappa=kappa,
            k_p=2.0 * jbar,
            L_nm=tuple((float(r[0]), float(r[1]), float(r[2])) for r in L),
            eps_s=s0**2,
            eps_psi=float(np.mean(np.diag(L))) * psi0**2,
        )
