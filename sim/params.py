"""The vehicle's parameter table: PX4 names, types, defaults, units and ranges, as data.

Each entry mirrors a PX4 parameter (``src/modules/*/module.yaml`` / ``*_params.c``) with the
default PX4 v1.15 ships for a multicopter, unless noted. ``ParamTable`` is what the MAVLink
parameter protocol (PARAM_REQUEST_LIST / READ / SET) reads and writes; the commander, the
navigator and the mission executor read their settings from it every time they need one, so a
PARAM_SET takes effect at once, as in PX4.

INT32 values travel bytewise on the wire (``links.codec.encode_param_value``); this module only
holds Python values.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

#: MAVLink MAV_PARAM_TYPE values used here (kept numeric so ``sim`` needs no pymavlink).
REAL32 = 9
INT32 = 6


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: its PX4 name (≤ 16 chars), MAVLink type, default, range and unit."""

    name: str
    param_type: int
    default: float
    min_value: float
    max_value: float
    unit: str
    description: str

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r} must have 1..16 characters")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(f"default of {self.name} is outside its range")


#: The table, in PARAM_REQUEST_LIST order (param_index = position here).
DEFAULT_PARAMS: tuple[ParamSpec, ...] = (
    # --- mission and navigation (PX4 navigator)
    ParamSpec("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.0, 80.0, "m", "takeoff height above home"),
    ParamSpec("NAV_ACC_RAD", REAL32, 2.0, 0.05, 200.0, "m", "default waypoint acceptance radius"),
    ParamSpec("NAV_MC_ALT_RAD", REAL32, 0.8, 0.05, 200.0, "m", "vertical acceptance radius"),
    ParamSpec("MIS_DIST_1WP", REAL32, 900.0, 0.0, 10000.0, "m", "max distance home to 1st wp"),
    # --- return to launch
    ParamSpec("RTL_RETURN_ALT", REAL32, 60.0, 0.0, 150.0, "m", "return altitude above home"),
    ParamSpec("RTL_DESCEND_ALT", REAL32, 30.0, 0.0, 150.0, "m", "loiter altitude before land"),
    ParamSpec("RTL_LAND_DELAY", REAL32, 0.0, -1.0, 300.0, "s", "hover time before landing"),
    # --- multicopter position control (PX4 mc_pos_control)
    ParamSpec("MPC_XY_CRUISE", REAL32, 5.0, 0.5, 20.0, "m/s", "cruise speed of auto modes"),
    ParamSpec("MPC_XY_VEL_MAX", REAL32, 12.0, 0.5, 20.0, "m/s", "max horizontal speed"),
    ParamSpec("MPC_Z_VEL_MAX_UP", REAL32, 3.0, 0.5, 8.0, "m/s", "max climb rate"),
    ParamSpec("MPC_Z_VEL_MAX_DN", REAL32, 1.5, 0.5, 4.0, "m/s", "max descent rate"),
    ParamSpec("MPC_TKO_SPEED", REAL32, 1.5, 1.0, 5.0, "m/s", "takeoff climb rate"),
    ParamSpec("MPC_LAND_SPEED", REAL32, 0.7, 0.6, 4.0, "m/s", "final landing descent rate"),
    ParamSpec("MPC_LAND_ALT1", REAL32, 10.0, 0.0, 122.0, "m", "slow-down starts below this"),
    ParamSpec("MPC_LAND_ALT2", REAL32, 5.0, 0.0, 122.0, "m", "land speed below this"),
    ParamSpec("MPC_ACC_HOR", REAL32, 3.0, 2.0, 15.0, "m/s^2", "horizontal acceleration"),
    ParamSpec("MPC_ACC_UP_MAX", REAL32, 4.0, 2.0, 15.0, "m/s^2", "max upward acceleration"),
    ParamSpec("MPC_ACC_DOWN_MAX", REAL32, 3.0, 2.0, 15.0, "m/s^2", "max downward accel."),
    ParamSpec("MPC_JERK_AUTO", REAL32, 4.0, 1.0, 80.0, "m/s^3", "jerk limit of auto modes"),
    ParamSpec("MPC_YAWRAUTO_MAX", REAL32, 45.0, 0.0, 360.0, "deg/s", "auto yaw rate limit"),
    # --- position-controller gains of the simulated vehicle (eq. 25: P b~ + L_v v~), scaled
    # by the airframe mass like Lee et al. 2010 (P = 16 m, L_v = 5.6 m).
    ParamSpec("SIM_POS_P", REAL32, 16.0, 0.1, 100.0, "1/s^2", "position gain per kg (eq. 25 P)"),
    ParamSpec("SIM_VEL_P", REAL32, 5.6, 0.1, 50.0, "1/s", "velocity gain per kg (eq. 25 L_v)"),
    # --- commander (arming, failsafes)
    ParamSpec("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "s", "auto-disarm after landing"),
    ParamSpec("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 20.0, "s", "auto-disarm if no takeoff"),
    ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "s", "offboard setpoint loss timeout"),
    ParamSpec("COM_OBL_RC_ACT", INT32, 4, 0, 7, "", "offboard-loss action: 3 RTL, 4 land, 5 hold"),
    ParamSpec("COM_FAIL_ACT_T", REAL32, 5.0, 0.0, 25.0, "s", "hold time before failsafe action"),
    ParamSpec("COM_LOW_BAT_ACT", INT32, 0, 0, 3, "", "battery: 0 warn, 2 land, 3 RTL/land"),
    ParamSpec("COM_ARM_WO_GPS", INT32, 0, 0, 1, "", "allow arming without global position"),
    # --- geofence (PX4 navigator geofence)
    ParamSpec("GF_ACTION", INT32, 2, 0, 5, "", "breach: 1 warn, 2 hold, 3 RTL, 4 kill, 5 land"),
    ParamSpec("GF_MAX_HOR_DIST", REAL32, 0.0, 0.0, 10000.0, "m", "max distance to home (0 off)"),
    ParamSpec("GF_MAX_VER_DIST", REAL32, 0.0, 0.0, 10000.0, "m", "max height over home (0 off)"),
    # --- battery (PX4 battery_status)
    ParamSpec("BAT1_N_CELLS", INT32, 4, 1, 16, "", "cells in series"),
    ParamSpec("BAT1_CAPACITY", REAL32, 5000.0, 100.0, 100000.0, "mAh", "battery capacity"),
    ParamSpec("BAT1_V_CHARGED", REAL32, 4.05, 3.0, 5.0, "V", "cell voltage when full"),
    ParamSpec("BAT1_V_EMPTY", REAL32, 3.6, 2.5, 4.0, "V", "cell voltage when empty"),
    ParamSpec("BAT_LOW_THR", REAL32, 0.15, 0.12, 0.5, "", "low battery fraction"),
    ParamSpec("BAT_CRIT_THR", REAL32, 0.07, 0.05, 0.5, "", "critical battery fraction"),
    ParamSpec("BAT_EMERGEN_THR", REAL32, 0.05, 0.03, 0.5, "", "emergency battery fraction"),
    # --- identity
    ParamSpec("MAV_SYS_ID", INT32, 1, 1, 250, "", "MAVLink system id (read at start)"),
    ParamSpec("MAV_TYPE", INT32, 2, 0, 30, "", "MAV_TYPE (2 = quadrotor)"),
    ParamSpec("SYS_AUTOSTART", INT32, 4001, 0, 9999999, "", "airframe id (4001 = x500)"),
)


class ParamTable:
    """Current values of a parameter table, by name and by index (PARAM_REQUEST_LIST order)."""

    def __init__(self, specs: tuple[ParamSpec, ...] = DEFAULT_PARAMS) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        self._specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values: list[float | int] = [
            int(s.default) if s.param_type == INT32 else float(s.default) for s in specs
        ]

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[ParamSpec]:
        return iter(self._specs)

    def index_of(self, name: str) -> int:
        """Index of ``name``; KeyError if unknown."""
        return self._index[name]

    def spec(self, name_or_index: str | int) -> ParamSpec:
        """The spec of a parameter, by name or index; KeyError/IndexError if unknown."""
        if isinstance(name_or_index, str):
            return self._specs[self._index[name_or_index]]
        if not 0 <= name_or_index < len(self._specs):
            raise IndexError(name_or_index)
        return self._specs[name_or_index]

    def get(self, name: str) -> float | int:
        """Current value of ``name``."""
        return self._values[self._index[name]]

    def real(self, name: str) -> float:
        """The value the vehicle uses, as float: clamped to the documented range.

        The wire keeps the raw value (PX4 accepts out-of-range values and only warns), but no
        consumer ever computes with, say, a cruise speed of 1e-40 m/s.
        """
        i = self._index[name]
        spec = self._specs[i]
        return min(max(float(self._values[i]), spec.min_value), spec.max_value)

    def set(self, name: str, value: float) -> bool:
        """Set ``name`` to ``value``; returns False (value unchanged) if it is not acceptable.

        REAL32 values must be finite; INT32 values must be integral. Values are accepted even
        outside the documented range, as PX4 does (it only warns), so a client's echo check
        sees exactly what it sent.
        """
        i = self._index[name]
        spec = self._specs[i]
        if spec.param_type == INT32:
            if not math.isfinite(value) or float(value) != int(value):
                return False
            if not -(2**31) <= int(value) < 2**31:
                return False
            self._values[i] = int(value)
        else:
            if not math.isfinite(value):
                return False
            self._values[i] = float(value)
        return True
