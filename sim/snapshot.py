"""What the emitters and the log see of the vehicle: immutable samples of its state.

The physics thread publishes a :class:`Snapshot` at the navigator rate; every stream emitter
(``sim.emitters``) is a pure function of one. :class:`TruthSample` is the ground truth that
``--log`` records (``/uav/state``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from links.geo import GeoOrigin
from links.messages import FlightMode
from sim.commander import LandedState
from sim.mission_exec import MissionState

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The vehicle as the emitters see it (published by the physics thread, immutable)."""

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray
    attitude_q_wxyz: FloatArray
    angular_velocity_frd_rad_s: FloatArray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_newton: float
    thrust_fraction: float
    landed: bool
    landed_state: LandedState
    armed: bool
    mode: FlightMode
    failsafe: bool
    battery_voltage_v: float
    battery_cell_v: float
    battery_cells: int
    battery_current_a: float
    battery_consumed_mah: float
    battery_fraction: float
    battery_time_remaining_s: float
    #: PX4 battery_status.warning of the pack now (``sim.battery.BatteryWarning``).
    battery_warning: int
    home_ned_m: FloatArray
    setpoint_position_ned_m: FloatArray | None
    mission_seq: int
    mission_total: int
    mission_state: MissionState
    prearm_ok: bool
    #: Where local NED (0, 0, 0) is (WGS-84, AMSL), for the global-position emitters.
    origin: GeoOrigin
    system_id: int


@dataclass(frozen=True, slots=True)
class TruthSample:
    """One ground-truth sample for ``--log`` (``/uav/state``)."""

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    attitude_q_wxyz: FloatArray
    mode: str
    armed: bool
    thrust_newton: float
    battery_remaining_pct: float
    setpoint_position_ned_m: FloatArray | None
    geodetic: tuple[float, float, float]


def euler_from_q(q: FloatArray) -> tuple[float, float, float]:
    """ZYX roll, pitch, yaw of a unit quaternion wxyz (FRD body in NED)."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else (float(c) for c in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw
