"""What goes into and comes out of ``sim.vehicle.Vehicle``: disturbances, the true state after
a step, and a recorded offline tracking run (plain frozen records, no simulation code)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from sim.errors import SimError
from sim.so3 import exp_so3, quat_from_rotation

FloatArray = NDArray[np.float64]

__all__ = ["Disturbances", "TrackResult", "TrueState"]


@dataclass(frozen=True, slots=True)
class Disturbances:
    """Optional, seeded disturbances (all off by default; ``Vehicle(disturbances=None)`` is the
    paper's ideal model with no aerodynamics at all).

    Attributes
    ----------
    wind_ned_m_s : constant wind velocity [m/s, NED] (acts through the drag terms).
    gust_std_m_s : standard deviation of the gust velocity per axis [m/s] (first-order
        Gauss-Markov process around the constant wind).
    gust_time_constant_s : correlation time of the gusts [s].
    rotor_drag : in-plane rotor drag ``-c_rd (f / m g) (v_rel - r3 r3^T v_rel)`` using the
        airframe's ``rotor_drag_coefficient_n_s_m``.
    body_drag : isotropic body drag ``-c_bd v_rel`` using ``body_drag_coefficient_n_s_m``.
    position_noise_std_m, velocity_noise_std_m_s, attitude_noise_std_rad, gyro_noise_std_rad_s :
        white Gaussian noise added to ``TrueState.reported()`` only (the truth is untouched).
    """

    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0
    rotor_drag: bool = True
    body_drag: bool = True
    position_noise_std_m: float = 0.0
    velocity_noise_std_m_s: float = 0.0
    attitude_noise_std_rad: float = 0.0
    gyro_noise_std_rad_s: float = 0.0

    def __post_init__(self) -> None:
        w = np.asarray(self.wind_ned_m_s, dtype=np.float64)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise SimError(
                f"wind must be three finite numbers N,E,D [m/s], got {self.wind_ned_m_s}"
            )
        for name in (
            "gust_std_m_s",
            "position_noise_std_m",
            "velocity_noise_std_m_s",
            "attitude_noise_std_rad",
            "gyro_noise_std_rad_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise SimError(f"disturbance {name} must be finite and >= 0, got {v}")
        if not (math.isfinite(self.gust_time_constant_s) and self.gust_time_constant_s > 0.0):
            raise SimError("gust_time_constant_s must be > 0")

    @property
    def has_sensor_noise(self) -> bool:
        """True if any reported-state noise is on."""
        return (
            self.position_noise_std_m
            + self.velocity_noise_std_m_s
            + self.attitude_noise_std_rad
            + self.gyro_noise_std_rad_s
        ) > 0.0


@dataclass(frozen=True, slots=True)
class TrueState:
    """The simulated truth after a step (arrays are fresh copies the caller may keep).

    Attributes
    ----------
    t_s : simulation time [s] (0 at construction / reset).
    position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2 : (3,) NED; acceleration is the
        kinematic ``(v_{k+1} - v_k) / h`` (an accelerometer reads ``R^T (a - g e3)``).
    attitude_q_wxyz : (4,) body-to-NED unit quaternion, w >= 0.
    rotation_matrix : (3, 3) body (FRD) to NED.
    angular_velocity_frd_rad_s : (3,) body rate.
    thrust_newton : collective thrust f the rotors produced over the last step [N].
    rotor_thrust_newton : (4,) per-rotor thrust after the motor lag [N].
    landed : resting on the floor with vertical thrust below the weight.
    """

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray
    attitude_q_wxyz: FloatArray
    rotation_matrix: FloatArray
    angular_velocity_frd_rad_s: FloatArray
    thrust_newton: float
    rotor_thrust_newton: FloatArray
    landed: bool
    _noise: FloatArray | None = field(default=None, repr=False, compare=False)

    def reported(self) -> TrueState:
        """What sensors report: the truth plus this step's seeded noise (the truth if none)."""
        if self._noise is None:
            return self
        n = self._noise
        R = self.rotation_matrix @ exp_so3(n[6:9])
        return replace(
            self,
            position_ned_m=self.position_ned_m + n[0:3],
            velocity_ned_m_s=self.velocity_ned_m_s + n[3:6],
            attitude_q_wxyz=quat_from_rotation(R),
            rotation_matrix=R,
            angular_velocity_frd_rad_s=self.angular_velocity_frd_rad_s + n[9:12],
            _noise=None,
        )


@dataclass(frozen=True, slots=True)
class TrackResult:
    """Recorded offline tracking run; row k is the state after step k (time ``t_s[k]``).

    Attributes
    ----------
    t_s : (N,) [s]; position_ned_m, velocity_ned_m_s : (N, 3) flown;
    desired_position_ned_m, desired_velocity_ned_m_s : (N, 3) reference at ``t_s``;
    rotation : (N, 3, 3); angular_velocity_frd_rad_s : (N, 3);
    thrust_newton : (N,) collective produced; rotor_thrust_newton : (N, 4);
    attitude_error_rad : (N,) angle of ``R_d^T R`` at the start of each step.
    """

    t_s: FloatArray
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    desired_position_ned_m: FloatArray
    desired_velocity_ned_m_s: FloatArray
    rotation: FloatArray
    angular_velocity_frd_rad_s: FloatArray
    thrust_newton: FloatArray
    rotor_thrust_newton: FloatArray
    attitude_error_rad: FloatArray

    @property
    def position_error_m(self) -> FloatArray:
        """(N,) Euclidean position error [m]."""
        return np.linalg.norm(self.position_ned_m - self.desired_position_ned_m, axis=1)

    def metrics(self) -> dict[str, float]:
        """RMS / max position error, thrust peak / mean, control effort, attitude error."""
        e = self.position_error_m
        f = self.thrust_newton
        dt = np.diff(self.t_s, prepend=self.t_s[0] - (self.t_s[1] - self.t_s[0]))
        return {
            "rms_position_error_m": float(np.sqrt(np.mean(e**2))),
            "max_position_error_m": float(np.max(e)),
            "final_position_error_m": float(e[-1]),
            "peak_thrust_newton": float(np.max(f)),
            "mean_thrust_newton": float(np.mean(f)),
            "thrust_energy_n2_s": float(np.sum(f**2 * dt)),
            "thrust_impulse_n_s": float(np.sum(f * dt)),
            "rms_attitude_error_rad": float(np.sqrt(np.mean(self.attitude_error_rad**2))),
            "max_attitude_error_rad": float(np.max(self.attitude_error_rad)),
            "duration_s": float(self.t_s[-1] - self.t_s[0] + dt[0]),
        }
