"""What differs between autopilot families on the wire, one object per family (PX4, ArduPilot).

The session speaks in PX4's mode names (OFFBOARD, MISSION, HOLD, LAND); a dialect says how a
family spells them (custom_mode numbers), how a mode change, a takeoff and a landing are
commanded, what must happen before arming and whether a mission needs MISSION_START. The
differences are those of ``VEHICLE_PROTOCOL.md`` (PX4) and ArduCopter's GCS_MAVLink / mode.h:

============  =========================================  ==========================================
step          PX4                                        ArduPilot Copter
============  =========================================  ==========================================
mode change   DO_SET_MODE (base, main, sub)              DO_SET_MODE (custom flag, mode number)
takeoff       NAV_TAKEOFF param7 = AMSL altitude         NAV_TAKEOFF param7 = height above home,
                                                         in GUIDED
arming        in any mode (offboard streams first)       in GUIDED (takes off only there)
mission       AUTO.MISSION starts it                     AUTO, then MISSION_START
land          NAV_LAND                                   mode LAND
upload        no home row                                home row at seq 0
============  =========================================  ==========================================
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

from links.codec import mavlink
from links.messages import FlightMode
from links.vocab import MavAutopilot

if TYPE_CHECKING:
    from mission.ground.link import Telemetry

__all__ = [
    "ARDUPILOT_COPTER_MODES",
    "ArduPilotDialect",
    "Dialect",
    "ModeRequest",
    "Px4Dialect",
    "autopilot_name",
    "dialect_for",
]

#: ArduPilot Copter custom modes (``ArduCopter/mode.h``).
ARDUPILOT_COPTER_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
_ARDU_NAMES = {v: k for k, v in ARDUPILOT_COPTER_MODES.items()}
#: The session's (PX4) mode names in ArduCopter's spelling.
_ARDU_ALIASES = {"OFFBOARD": "GUIDED", "HOLD": "LOITER", "MISSION": "AUTO"}


class ModeRequest:
    """How to ask for one mode: the DO_SET_MODE params, its name as the vehicle shows it, and
    a test of a telemetry snapshot that says the vehicle is in it."""

    __slots__ = ("params", "reached", "shown")

    def __init__(
        self, params: tuple[float, ...], shown: str, reached: Callable[[Telemetry], bool]
    ) -> None:
        self.params = params
        self.shown = shown
        self.reached = reached


class Dialect(ABC):
    """One autopilot family's way of flying the session's steps."""

    #: "px4" or "ardupilot": the ``upload_items`` rule of ``mission.files.mission_items``.
    upload_rule: Literal["px4", "ardupilot"]
    #: Set GUIDED (the session's OFFBOARD) before arming: the family arms and takes off there.
    arm_in_offboard_mode: bool
    #: Send MISSION_START after switching to the mission mode.
    needs_mission_start: bool

    @abstractmethod
    def mode_name(self, tel: Telemetry) -> str:
        """The vehicle's current mode, in the family's own spelling."""

    @abstractmethod
    def mode_request(self, name: str, armed: bool) -> ModeRequest:
        """DO_SET_MODE for the session's mode ``name`` (OFFBOARD, MISSION, HOLD, LAND)."""

    @abstractmethod
    def takeoff_params(self, height_m: float, home_amsl_m: float) -> tuple[float, ...]:
        """NAV_TAKEOFF params for a climb to ``height_m`` above home."""

    @abstractmethod
    def native(self, name: str) -> str:
        """The session's mode name as this family reports it (OFFBOARD -> GUIDED, ...)."""

    @property
    @abstractmethod
    def lands_by_mode(self) -> bool:
        """True: land by switching to LAND; False: by the NAV_LAND command."""

    def accepts(self, expected: str, now: str) -> bool:
        """Whether the reported mode ``now`` is the session's ``expected`` one."""
        return now in (expected, self.native(expected))


class Px4Dialect(Dialect):
    """PX4 (and the built-in vehicle, which behaves like PX4 on the wire)."""

    upload_rule: Literal["px4", "ardupilot"] = "px4"
    arm_in_offboard_mode = False
    needs_mission_start = False

    def mode_name(self, tel: Telemetry) -> str:
        if not tel.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN"
        return FlightMode.from_custom_mode(tel.custom_mode).name

    def mode_request(self, name: str, armed: bool) -> ModeRequest:
        mode = FlightMode[name]
        main, sub = mode.value
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        )
        return ModeRequest(
            (base, main, sub),
            name,
            lambda tel: FlightMode.from_custom_mode(tel.custom_mode) == mode,
        )

    def takeoff_params(self, height_m: float, home_amsl_m: float) -> tuple[float, ...]:
        # PX4: a finite param7 is the AMSL altitude to climb to.
        nan = math.nan
        return (nan, nan, nan, nan, nan, nan, home_amsl_m + height_m)

    def native(self, name: str) -> str:
        return name

    @property
    def lands_by_mode(self) -> bool:
        return False


class ArduPilotDialect(Dialect):
    """ArduPilot Copter."""

    upload_rule: Literal["px4", "ardupilot"] = "ardupilot"
    arm_in_offboard_mode = True
    needs_mission_start = True

    def mode_name(self, tel: Telemetry) -> str:
        return _ARDU_NAMES.get(tel.custom_mode, f"MODE{tel.custom_mode}")

    def mode_request(self, name: str, armed: bool) -> ModeRequest:
        ap_name = self.native(name)
        custom = ARDUPILOT_COPTER_MODES[ap_name]
        return ModeRequest(
            (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom),
            ap_name,
            lambda tel: tel.custom_mode == custom,
        )

    def takeoff_params(self, height_m: float, home_amsl_m: float) -> tuple[float, ...]:
        return (0, 0, 0, math.nan, 0, 0, height_m)

    def native(self, name: str) -> str:
        return _ARDU_ALIASES.get(name, name)

    @property
    def lands_by_mode(self) -> bool:
        return True


_PX4 = Px4Dialect()
_ARDUPILOT = ArduPilotDialect()


def dialect_for(autopilot: int) -> Dialect:
    """The dialect of a HEARTBEAT's ``autopilot`` (ArduPilot's, else PX4's: what MAVSDK assumes)."""
    return _ARDUPILOT if autopilot == MavAutopilot.ARDUPILOTMEGA else _PX4


def autopilot_name(autopilot: int) -> str:
    """PX4, ArduPilot, or ``autopilot N``."""
    names: dict[int, str] = {MavAutopilot.PX4: "PX4", MavAutopilot.ARDUPILOTMEGA: "ArduPilot"}
    return names.get(autopilot, f"autopilot {autopilot}")
