"""Arming and flight-mode state machine of the simulated vehicle (PX4 ``commander`` semantics).

The transition rules are data: ``MODE_REQUIREMENTS`` says what each mode needs before it may be
entered, ``ARM_CHECKS`` what arming needs, and ``REQUIREMENT_TEXT`` the reason PX4-style
STATUSTEXT gives when a request is refused. ``Commander`` applies them, runs the auto-disarm
timers (``COM_DISARM_LAND``, ``COM_DISARM_PRFLT``) and the failsafes (offboard setpoint loss per
``COM_OF_LOSS_T`` / ``COM_FAIL_ACT_T`` / ``COM_OBL_RC_ACT``; the battery failsafe below) and the
geofence action (``GF_ACTION``, on a breach that ``sim.geofence`` detects).

Battery failsafe (PX4 ``Failsafe::checkStateAndMode`` / ``fromBatteryWarningActParam`` and the
failsafe framework's delay): the warning level (``sim.battery.battery_warning``) only rises while
armed. Each rise is announced in STATUSTEXT and takes the action COM_LOW_BAT_ACT gives it: LOW
always only warns; CRITICAL returns with 1 (deprecated) or 3, lands with 2; EMERGENCY returns
with 1, lands with 2 or 3; 0 only warns. A level no worse than the one at arming only warns. An
action first holds for COM_FAIL_ACT_T (> 0.1 s; "Failsafe activated: entering Hold for N
seconds"), unless a failsafe action already flies; a mode change by the user during or after it
takes over, until the next level. Already landing, or already returning, is not turned into a
return.

It is pure logic on the vehicle's clock: no I/O, no threads. Each call returns its outcome; side
effects other rooms must see (STATUSTEXT, "mode entered") are queued as :class:`Event` s, and
every *entry* into a mode bumps :attr:`Commander.mode_epoch`. Re-selecting the current mode is
accepted and changes nothing (no epoch bump), so a mission is never restarted by it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from links.codec import mavlink
from links.messages import FlightMode
from links.vocab import MavResult
from sim.battery import BatteryWarning, battery_warning
from sim.mailbox import Mailbox
from sim.params import ParamTable

#: MAV_CMD_COMPONENT_ARM_DISARM param2 magic that forces (kill / in-air disarm).
FORCE_MAGIC = 21196


#: MAV_RESULT of a request (``links.vocab``: pymavlink's numbers).
Result = MavResult


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE (pymavlink's numbers)."""

    UNDEFINED = mavlink.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink.MAV_LANDED_STATE_LANDING


class Severity(enum.IntEnum):
    """MAV_SEVERITY of a STATUSTEXT (pymavlink's numbers)."""

    EMERGENCY = mavlink.MAV_SEVERITY_EMERGENCY
    ALERT = mavlink.MAV_SEVERITY_ALERT
    CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
    ERROR = mavlink.MAV_SEVERITY_ERROR
    WARNING = mavlink.MAV_SEVERITY_WARNING
    NOTICE = mavlink.MAV_SEVERITY_NOTICE
    INFO = mavlink.MAV_SEVERITY_INFO
    DEBUG = mavlink.MAV_SEVERITY_DEBUG


class Requirement(enum.Enum):
    """A condition a transition may need."""

    LANDED = "landed"
    HOME = "home"
    GLOBAL_POSITION = "global_position"
    MISSION = "mission"
    OFFBOARD_SIGNAL = "offboard_signal"
    BATTERY = "battery"
    MODE_ARMABLE = "mode_armable"


@dataclass(frozen=True, slots=True)
class Conditions:
    """What the commander needs to know about the vehicle, sampled at each call."""

    landed: bool
    home_valid: bool = True
    global_position_valid: bool = True
    mission_valid: bool = False
    offboard_signal: bool = False
    battery_fraction: float = 1.0

    def holds(self, req: Requirement, mode: FlightMode, params: ParamTable) -> bool:
        """Whether requirement ``req`` is met now (``mode``: the mode arming would happen in)."""
        if req is Requirement.LANDED:
            return self.landed
        if req is Requirement.HOME:
            return self.home_valid
        if req is Requirement.GLOBAL_POSITION:
            return self.global_position_valid or int(params.get("COM_ARM_WO_GPS")) == 1
        if req is Requirement.MISSION:
            return self.mission_valid
        if req is Requirement.OFFBOARD_SIGNAL:
            return self.offboard_signal
        if req is Requirement.BATTERY:
            return battery_level(self.battery_fraction, params) < BatteryWarning.CRITICAL
        if req is Requirement.MODE_ARMABLE:
            needs = MODE_REQUIREMENTS.get(mode)
            return needs is not None and all(
                self.holds(r, mode, params) for r in needs if r is not Requirement.LANDED
            )
        raise AssertionError(req)


def battery_level(remaining: float, params: ParamTable) -> BatteryWarning:
    """The warning level of ``remaining`` under BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR."""
    return battery_warning(
        remaining,
        params.real("BAT_LOW_THR"),
        params.real("BAT_CRIT_THR"),
        params.real("BAT_EMERGEN_THR"),
    )


def battery_action(com_low_bat_act: int, level: BatteryWarning) -> FlightMode | None:
    """The mode PX4's ``fromBatteryWarningActParam`` selects (None: warning only)."""
    if level is BatteryWarning.CRITICAL:
        return {1: FlightMode.RTL, 2: FlightMode.LAND, 3: FlightMode.RTL}.get(com_low_bat_act)
    if level is BatteryWarning.EMERGENCY:
        return {1: FlightMode.RTL, 2: FlightMode.LAND, 3: FlightMode.LAND}.get(com_low_bat_act)
    return None


#: What PX4 says when a battery level only warns, and its severity.
BATTERY_WARNING_TEXT: dict[BatteryWarning, tuple[str, Severity]] = {
    BatteryWarning.LOW: ("Low battery level, return advised", Severity.WARNING),
    BatteryWarning.CRITICAL: ("Critical battery level, land now", Severity.CRITICAL),
    BatteryWarning.EMERGENCY: ("Emergency battery level, land immediately", Severity.EMERGENCY),
}
#: The failsafe cause of each level, as PX4 names it.
BATTERY_CAUSE: dict[BatteryWarning, str] = {
    BatteryWarning.LOW: "Low battery level",
    BatteryWarning.CRITICAL: "Critical battery level",
    BatteryWarning.EMERGENCY: "Emergency battery level",
}
#: PX4's names of failsafe actions (failsafe_action_t).
ACTION_NAME: dict[FlightMode, str] = {
    FlightMode.HOLD: "Hold",
    FlightMode.RTL: "Return",
    FlightMode.LAND: "Land",
}


#: Modes a client may select, and what each needs (PX4 commander's mode requirements).
#: POSCTL, ALTCTL and MANUAL have no sticks here; they behave as position hold.
MODE_REQUIREMENTS: dict[FlightMode, frozenset[Requirement]] = {
    FlightMode.HOLD: frozenset(),
    FlightMode.POSCTL: frozenset(),
    FlightMode.ALTCTL: frozenset(),
    FlightMode.MANUAL: frozenset(),
    FlightMode.TAKEOFF: frozenset({Requirement.HOME}),
    FlightMode.LAND: frozenset(),
    FlightMode.RTL: frozenset({Requirement.HOME}),
    FlightMode.MISSION: frozenset({Requirement.MISSION}),
    FlightMode.OFFBOARD: frozenset({Requirement.OFFBOARD_SIGNAL}),
}

#: What arming needs (PX4 pre-arm checks that make sense for a simulated vehicle).
ARM_CHECKS: tuple[Requirement, ...] = (
    Requirement.LANDED,
    Requirement.GLOBAL_POSITION,
    Requirement.HOME,
    Requirement.BATTERY,
    Requirement.MODE_ARMABLE,
)

#: Reason texts, phrased as PX4 phrases them.
REQUIREMENT_TEXT: dict[Requirement, str] = {
    Requirement.LANDED: "vehicle is in the air",
    Requirement.HOME: "home position not set",
    Requirement.GLOBAL_POSITION: "no global position estimate",
    Requirement.MISSION: "no valid mission available",
    Requirement.OFFBOARD_SIGNAL: "no offboard setpoints received (stream at >= 2 Hz first)",
    Requirement.BATTERY: "battery level below critical",
    Requirement.MODE_ARMABLE: "current mode is not ready",
}


class EventKind(enum.Enum):
    """What happened (consumers: the autopilot's emitters and the navigator)."""

    STATUSTEXT = "statustext"
    MODE_ENTERED = "mode_entered"
    ARMED = "armed"
    DISARMED = "disarmed"


@dataclass(frozen=True, slots=True)
class Event:
    """One event; ``text`` and ``severity`` are set for STATUSTEXT."""

    kind: EventKind
    t_s: float
    text: str = ""
    severity: Severity = Severity.INFO
    mode: FlightMode = FlightMode.UNKNOWN


class Commander:
    """Arming state, flight mode, auto-disarm timers and failsafes.

    Parameters
    ----------
    params
        The live parameter table (read at each decision).
    initial_mode
        PX4 SITL boots a multicopter without RC into HOLD (AUTO.LOITER).
    """

    def __init__(self, params: ParamTable, initial_mode: FlightMode = FlightMode.HOLD) -> None:
        self.params = params
        self.armed = False
        self.mode = initial_mode
        #: Bumped on every entry into a mode (not on re-selection of the current one).
        self.mode_epoch = 0
        #: Bumped on every arming.
        self.arm_epoch = 0
        self.events: Mailbox[Event] = Mailbox(256)
        #: Geofence excursions that ran GF_ACTION (one per excursion).
        self.geofence_breaches = 0
        self._fence_breached = False
        self._armed_at_s = 0.0
        self._flew_since_arming = False
        self._landed_since_s: float | None = None
        self._failsafe_hold_since_s: float | None = None
        self._failsafe_action: FlightMode | None = None
        #: The battery warning the failsafe acts on (only rises while armed, as in PX4).
        self.battery_warning = BatteryWarning.NONE
        self._battery_warning_at_arming = BatteryWarning.NONE
        #: The mode a failsafe action put the vehicle in (None once the user takes over).
        self._failsafe_mode: FlightMode | None = None

    # ------------------------------------------------------------------ helpers
    def _say(self, now_s: float, text: str, severity: Severity = Severity.INFO) -> None:
        self.events.append(Event(EventKind.STATUSTEXT, now_s, text[:50], severity))

    def _enter(self, mode: FlightMode, now_s: float) -> None:
        self.mode = mode
        self.mode_epoch += 1
        self.events.append(Event(EventKind.MODE_ENTERED, now_s, mode=mode))

    def _unmet(
        self,
        needs: frozenset[Requirement] | tuple[Requirement, ...],
        mode: FlightMode,
        cond: Conditions,
    ) -> Requirement | None:
        for req in needs:
            if not cond.holds(req, mode, self.params):
                return req
        return None

    @property
    def flew_since_arming(self) -> bool:
        """True once the vehicle has left the ground since it was armed."""
        return self._flew_since_arming

    @property
    def in_failsafe(self) -> bool:
        """True while a failsafe hold is counting down to its action."""
        return self._failsafe_hold_since_s is not None

    # ------------------------------------------------------------------ requests
    def request_mode(self, mode: FlightMode, cond: Conditions, now_s: float) -> Result:
        """A client asks for ``mode`` (DO_SET_MODE). Re-selection is a no-op ACCEPTED."""
        needs = MODE_REQUIREMENTS.get(mode)
        if needs is None:
            self._say(now_s, f"Mode {mode.name} not supported", Severity.WARNING)
            return Result.DENIED
        if mode is self.mode:
            return Result.ACCEPTED
        unmet = self._unmet(needs, mode, cond)
        if unmet is not None:
            self._say(
                now_s,
                f"Switching to {mode.name} denied: {REQUIREMENT_TEXT[unmet]}",
                Severity.CRITICAL,
            )
            return Result.TEMPORARILY_REJECTED
        self._clear_failsafe()
        self._failsafe_mode = None
        self._enter(mode, now_s)
        return Result.ACCEPTED

    def force_mode(self, mode: FlightMode, now_s: float) -> None:
        """Internal transition (takeoff done → HOLD, mission RTL item → RTL, ...)."""
        if mode is not self.mode:
            self._enter(mode, now_s)

    def request_arm(self, cond: Conditions, now_s: float, *, force: bool = False) -> Result:
        """Arm, after the pre-arm checks (skipped with ``force``). Already armed → ACCEPTED."""
        if self.armed:
            return Result.ACCEPTED
        if not force:
            for req in ARM_CHECKS:
                if not cond.holds(req, self.mode, self.params):
                    self._say(now_s, f"Arming denied: {REQUIREMENT_TEXT[req]}", Severity.CRITICAL)
                    return Result.TEMPORARILY_REJECTED
        self.armed = True
        self.arm_epoch += 1
        self.battery_warning = battery_level(cond.battery_fraction, self.params)
        self._battery_warning_at_arming = self.battery_warning
        self._armed_at_s = now_s
        self._flew_since_arming = not cond.landed
        self._landed_since_s = now_s if cond.landed else None
        self.events.append(Event(EventKind.ARMED, now_s))
        self._say(now_s, "Armed by external command")
        return Result.ACCEPTED

    def request_disarm(self, cond: Conditions, now_s: float, *, force: bool = False) -> Result:
        """Disarm; in the air only with ``force`` (kill). Already disarmed → ACCEPTED."""
        if not self.armed:
            return Result.ACCEPTED
        if not cond.landed and not force:
            self._say(now_s, "Disarming denied: not landed", Severity.CRITICAL)
            return Result.DENIED
        self._disarm(now_s, "Disarmed by external command" if not force else "Killed")
        return Result.ACCEPTED

    def _disarm(self, now_s: float, why: str) -> None:
        self.armed = False
        self._clear_failsafe()
        self._failsafe_mode = None
        self.events.append(Event(EventKind.DISARMED, now_s))
        self._say(now_s, why)

    def _clear_failsafe(self) -> None:
        self._failsafe_hold_since_s = None
        self._failsafe_action = None

    def geofence(self, breach: str | None, landed: bool, now_s: float) -> bool:
        """PX4's geofence action: on a breach (once per excursion) warn and run GF_ACTION.

        ``breach`` is the reason ``sim.geofence.breached`` gives, or None when inside. Actions:
        2 HOLD, 3 RTL, 4 terminate (forced disarm), 5 LAND; others only warn. Returns True when
        the action re-selects the current mode, whose task the navigator must then restart (a
        reposition in HOLD stops where it is).
        """
        if not self.armed or landed or breach is None:
            self._fence_breached = False
            return False
        if self._fence_breached:
            return False
        self._fence_breached = True
        self.geofence_breaches += 1
        self._say(now_s, f"Geofence breached: {breach}", Severity.CRITICAL)
        action = int(self.params.get("GF_ACTION"))
        target = {2: FlightMode.HOLD, 3: FlightMode.RTL, 5: FlightMode.LAND}.get(action)
        if target is not None:
            restart = target is self.mode
            self.force_mode(target, now_s)
            return restart
        if action == 4:
            self.request_disarm(Conditions(landed=False), now_s, force=True)
        return False

    def reset_geofence(self) -> None:
        """A new fence was loaded: the next breach is a new excursion."""
        self._fence_breached = False

    # ------------------------------------------------------------------ periodic
    def update(self, cond: Conditions, now_s: float) -> None:
        """Run the timers and failsafes; call at a steady rate on the vehicle's clock."""
        p = self.params
        if not self.armed:
            self._landed_since_s = None
            self.battery_warning = battery_level(cond.battery_fraction, p)
            return
        # -- takeoff / touchdown bookkeeping
        if not cond.landed:
            self._flew_since_arming = True
            self._landed_since_s = None
        elif self._landed_since_s is None:
            self._landed_since_s = now_s
        # -- auto-disarm (PX4 COM_DISARM_LAND after a flight, COM_DISARM_PRFLT before one)
        if cond.landed and self._landed_since_s is not None:
            landed_for = now_s - self._landed_since_s
            if self._flew_since_arming:
                limit = p.real("COM_DISARM_LAND")
                if limit > 0.0 and landed_for >= limit:
                    self._disarm(now_s, "Disarmed by landing")
                    return
            else:
                limit = p.real("COM_DISARM_PRFLT")
                if limit > 0.0 and now_s - self._armed_at_s >= limit:
                    self._disarm(now_s, "Disarmed: no takeoff after arming")
                    return
        # -- offboard setpoint loss: HOLD now, the COM_OBL_RC_ACT action after COM_FAIL_ACT_T
        if self.mode is FlightMode.OFFBOARD and not cond.offboard_signal:
            self._say(now_s, "Failsafe: offboard signal lost, holding", Severity.CRITICAL)
            action = {3: FlightMode.RTL, 4: FlightMode.LAND, 5: FlightMode.HOLD}.get(
                int(p.get("COM_OBL_RC_ACT")), FlightMode.LAND
            )
            self._enter(FlightMode.HOLD, now_s)
            self._failsafe_hold_since_s = now_s
            self._failsafe_action = action
        if self._failsafe_hold_since_s is not None:
            if self.mode is not FlightMode.HOLD:
                self._clear_failsafe()
            elif now_s - self._failsafe_hold_since_s >= p.real("COM_FAIL_ACT_T"):
                action = self._failsafe_action or FlightMode.LAND
                self._clear_failsafe()
                if action is not FlightMode.HOLD and not cond.landed:
                    self._say(now_s, f"Failsafe: {action.name}", Severity.CRITICAL)
                    self._enter(action, now_s)
                    self._failsafe_mode = action
        # -- battery (the level only rises while armed: PX4 batteryCheck)
        level = battery_level(cond.battery_fraction, p)
        if level > self.battery_warning:
            self.battery_warning = level
            self._battery_failsafe(level, cond, now_s)

    def _battery_failsafe(self, level: BatteryWarning, cond: Conditions, now_s: float) -> None:
        """The battery warning rose to ``level``: warn, or take COM_LOW_BAT_ACT's action."""
        act = int(self.params.get("COM_LOW_BAT_ACT"))
        if level <= self._battery_warning_at_arming:
            act = 0  # armed at this level already (PX4: warning_worse_than_at_arming)
        action = battery_action(act, level)
        if action is FlightMode.RTL and self.mode in (FlightMode.LAND, FlightMode.RTL):
            action = None  # already landing or returning: PX4 keeps it
        if action is self.mode or cond.landed:
            action = None
        if action is None:
            text, severity = BATTERY_WARNING_TEXT[level]
            self._say(now_s, text, severity)
            return
        cause, name = BATTERY_CAUSE[level], ACTION_NAME[action]
        delay_s = self.params.real("COM_FAIL_ACT_T")
        if self._failsafe_hold_since_s is not None:
            # Already holding before a failsafe action: the worse action replaces it, and the
            # delay runs on (PX4 keeps the running delay).
            self._failsafe_action = action
            self._say(now_s, f"{cause}: switching to {name}", Severity.CRITICAL)
            return
        in_action = self._failsafe_mode is not None and self._failsafe_mode is self.mode
        if delay_s > 0.1 and not in_action:
            n = round(delay_s)
            self._say(now_s, f"{cause}: switching to {name} in {n} s", Severity.CRITICAL)
            hold_text = f"Failsafe activated: entering Hold for {n} seconds"
            self._say(now_s, hold_text, Severity.CRITICAL)
            if self.mode is not FlightMode.HOLD:
                self._enter(FlightMode.HOLD, now_s)
            self._failsafe_hold_since_s = now_s
            self._failsafe_action = action
            return
        self._say(now_s, f"{cause}: switching to {name}", Severity.CRITICAL)
        self._say(now_s, "Failsafe activated", Severity.CRITICAL)
        self._clear_failsafe()
        self._enter(action, now_s)
        self._failsafe_mode = action
