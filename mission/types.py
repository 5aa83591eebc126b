"""Small typed data that crosses room boundaries inside ``mission``.

Conventions (one place for all of them): local frame NED (x north, y east, z down) in metres,
time in seconds, SI units inside, degrees only in mission files and at the CLI. Arrays are
float64 and read-only once the dataclass is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from links.geo import PX4_SITL_HOME, GeoOrigin

__all__ = ["PX4_SITL_HOME", "GeoOrigin", "Trajectory", "Waypoints"]

FloatArray = NDArray[np.float64]


def _frozen(
    a: object, shape_tail: tuple[int, ...] | None = None, name: str = "array"
) -> FloatArray:
    arr = np.array(a, dtype=np.float64)
    if shape_tail is not None and arr.shape[1:] != shape_tail:
        raise ValueError(
            f"{name} must have shape (N, {', '.join(map(str, shape_tail))}), got {arr.shape}"
        )
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True)
class Waypoints:
    """An ordered list of waypoints in local NED.

    Attributes
    ----------
    position_ned_m : (N, 3) positions, N >= 1.
    times_s : (N,) arrival times, strictly increasing, or ``None`` to let the generator allocate.
    yaw_rad : (N,) heading at each waypoint, or ``None`` (don't care).
    """

    position_ned_m: FloatArray
    times_s: FloatArray | None = None
    yaw_rad: FloatArray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_ned_m", _frozen(self.position_ned_m, (3,), "waypoints"))
        if self.times_s is not None:
            object.__setattr__(self, "times_s", _frozen(self.times_s, None, "times"))
        if self.yaw_rad is not None:
            object.__setattr__(self, "yaw_rad", _frozen(self.yaw_rad, None, "yaw"))

    def __len__(self) -> int:
        return int(self.position_ned_m.shape[0])


@dataclass(frozen=True, slots=True)
class Trajectory:
    """A trajectory sampled at a fixed step ``h`` (paper eq. 8), all in local NED.

    Attributes
    ----------
    t_s : (K,) sample times, t_s[n] = n h.
    position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2, jerk_ned_m_s3, snap_ned_m_s4 : (K, 3).
    thrust_newton : (K,) thrust magnitude f = m ||a - g e3|| (eq. 22).
    thrust_direction_ned : (K, 3) unit vector of the thrust force m (a - g e3) / ||.||, i.e. -r3.
    waypoint_indices : (k,) sample indices m_j at which the waypoints are due.
    yaw_rad : (K,) heading reference (0 unless waypoints carry yaw).
    mass_kg, gravity_m_s2 : the values the thrust was computed with.
    """

    t_s: FloatArray
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray
    jerk_ned_m_s3: FloatArray
    snap_ned_m_s4: FloatArray
    thrust_newton: FloatArray
    thrust_direction_ned: FloatArray
    waypoint_indices: NDArray[np.int64]
    mass_kg: float
    gravity_m_s2: float
    yaw_rad: FloatArray = field(default_factory=lambda: np.zeros(0))

    @property
    def h_s(self) -> float:
        """Sample step in seconds."""
        return float(self.t_s[1] - self.t_s[0]) if self.t_s.size > 1 else 0.0

    @property
    def duration_s(self) -> float:
        """Final time T = m_k h."""
        return float(self.t_s[-1])

    def at(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Position, velocity, acceleration and yaw at ``t_s`` (linear interpolation, clamped)."""
        t = float(np.clip(t_s, self.t_s[0], self.t_s[-1]))
        i = int(np.searchsorted(self.t_s, t, side="right") - 1)
        i = min(max(i, 0), self.t_s.size - 2) if self.t_s.size > 1 else 0
        if self.t_s.size == 1:
            w = 0.0
        else:
            w = (t - self.t_s[i]) / (self.t_s[i + 1] - self.t_s[i])
        j = min(i + 1, self.t_s.size - 1)

        def lerp(a: FloatArray) -> FloatArray:
            return np.asarray((1.0 - w) * a[i] + w * a[j], dtype=np.float64)

        yaw = float(self.yaw_rad[i]) if self.yaw_rad.size == self.t_s.size else 0.0
        return (
            lerp(self.position_ned_m),
            lerp(self.velocity_ned_m_s),
            lerp(self.acceleration_ned_m_s2),
            yaw,
        )
