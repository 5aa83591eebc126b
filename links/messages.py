"""The small typed contract that crosses the wire between vehicle and ground.

Frames: local NED (world) and FRD (body), as in MAVLink and PX4. Quaternions are ``wxyz``
(MAVLink's order). Units are SI; the name of every field carries its frame and unit.
``links.codec`` is the only place these become MAVLink bytes.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class FlightMode(enum.Enum):
    """PX4 flight modes as encoded in HEARTBEAT.custom_mode (main << 16 | sub << 24)."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    READY = (4, 1)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)
    UNKNOWN = (0, 0)

    @property
    def custom_mode(self) -> int:
        """The PX4 custom_mode integer of HEARTBEAT."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode:
        """Decode a PX4 custom_mode; anything unknown is ``UNKNOWN``."""
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        # PX4 reports AUTO with sub 0 for some transient states; treat as unknown.
        return cls.UNKNOWN

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode:
        """Decode the (main, sub) pair of DO_SET_MODE params 2 and 3."""
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        return cls.UNKNOWN


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A trajectory setpoint, as PX4's TrajectorySetpoint / SET_POSITION_TARGET_LOCAL_NED carry it.

    Any component may be NaN, meaning "not commanded" (PX4 semantics): a NaN position with a
    finite velocity is a velocity setpoint. ``t_s`` is the sender's clock in seconds.
    """

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan

    @staticmethod
    def hold(position_ned_m: FloatArray, yaw_rad: float = math.nan, t_s: float = 0.0) -> Setpoint:
        """A pure position setpoint with zero velocity and acceleration feed-forward."""
        z = np.zeros(3)
        return Setpoint(t_s, np.asarray(position_ned_m, dtype=np.float64), z, z, yaw_rad)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the vehicle reports about itself, in the local NED frame of its home."""

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    attitude_q_wxyz: FloatArray
    angular_velocity_frd_rad_s: FloatArray
    thrust_newton: float = 0.0
    armed: bool = False
    mode: FlightMode = FlightMode.UNKNOWN
    landed: bool = True
