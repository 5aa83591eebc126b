"""Command handlers: COMMAND_LONG / COMMAND_INT, one method per MAV_CMD, one ACK per message.

Each handler gets the command (both message forms in one shape, :class:`Command`), the
:class:`sim.context.Context` of the message (its link, sender and the vehicle clock) and a list
for messages that must follow the ACK (MESSAGE_INTERVAL, the message REQUEST_MESSAGE asked for);
it returns the MAV_RESULT. ACK at acceptance (PX4): a mode change is acknowledged when accepted,
not when the vehicle gets there. Unknown commands are UNSUPPORTED; a handler that meets a value
it cannot use (overflow, NaN arithmetic) answers DENIED. Behaviour per command follows
``shared/VEHICLE_PROTOCOL.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from links.codec import mavlink
from links.geo import geodetic_to_ned, ned_to_geodetic
from links.messages import FlightMode
from links.vocab import RELATIVE_ALT_FRAMES, MavCmd, MavFrame
from sim.commander import FORCE_MAGIC, Conditions, Result, Severity
from sim.context import Context
from sim.counters import Counters
from sim.emitters import build
from sim.flight_core import FlightCore
from sim.mailbox import Mailbox
from sim.runner import PhysicsRunner
from sim.streams import DEFAULT_RATES_HZ, MSG_NAMES, StreamScheduler


@dataclass(frozen=True, slots=True)
class Command:
    """COMMAND_LONG and COMMAND_INT in one shape (x/y as degrees for both)."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float
    p6: float
    p7: float
    frame: int
    is_int: bool
    confirmation: int = 0

    @classmethod
    def from_long(cls, msg: Any) -> Command:
        """A COMMAND_LONG (its frame counts as MAV_FRAME_GLOBAL)."""
        return cls(
            int(msg.command),
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
            int(MavFrame.GLOBAL),
            False,
            int(msg.confirmation),
        )

    @classmethod
    def from_int(cls, msg: Any) -> Command:
        """A COMMAND_INT (x/y degE7 -> degrees)."""
        return cls(
            int(msg.command),
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.x * 1e-7,
            msg.y * 1e-7,
            msg.z,
            int(msg.frame),
            True,
        )


def _finite(x: float, default: float) -> float:
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else default


#: PX4 custom main modes (px4_custom_mode.h) this vehicle has no flight mode for.
_UNSUPPORTED_MAIN = {5: "ACRO", 7: "STABILIZED", 8: "RATTITUDE"}


def px4_mode_request(base_mode: int, main: int, sub: int) -> tuple[FlightMode | None, str]:
    """The flight mode a DO_SET_MODE(base_mode, main, sub) / SET_MODE asks for, PX4's way.

    PX4 commander ``handle_command(VEHICLE_CMD_DO_SET_MODE)``: with the base mode's
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED the custom main mode decides (AUTO with sub mode 0 is
    AUTO_MISSION, an unknown AUTO sub mode is refused); without it the base mode does:
    AUTO_ENABLED → AUTO_MISSION, MANUAL_INPUT with GUIDED → POSCTL, with STABILIZE → STABILIZED,
    else MANUAL. Returns ``(None, reason)`` for a
    request this vehicle refuses (PX4 acknowledges a request it cannot map as "not changed";
    here it is DENIED with the reason, so a ground station learns why nothing happened).
    """
    flags = mavlink
    if base_mode & flags.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if main == 4 and sub == 0:
            return FlightMode.MISSION, ""
        if main in _UNSUPPORTED_MAIN:
            return None, f"Mode {_UNSUPPORTED_MAIN[main]} not supported"
        mode = FlightMode.from_main_sub(main, sub)
        if mode is FlightMode.UNKNOWN or mode is FlightMode.READY:
            if main == 4:
                return None, f"Unsupported auto mode {sub}"
            return None, f"Unsupported custom mode {main}.{sub}"
        return mode, ""
    if base_mode & flags.MAV_MODE_FLAG_AUTO_ENABLED:
        return FlightMode.MISSION, ""
    if base_mode & flags.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
        if base_mode & flags.MAV_MODE_FLAG_GUIDED_ENABLED:
            return FlightMode.POSCTL, ""
        if base_mode & flags.MAV_MODE_FLAG_STABILIZE_ENABLED:
            return None, "Mode STABILIZED not supported"
        return FlightMode.MANUAL, ""
    return None, f"Mode change denied: base mode {base_mode:#x} selects no mode"


#: How long after a command a retransmission of it (higher confirmation) is recognised [s].
RETRY_WINDOW_S = 5.0


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    # NaN parameters ("use default") compare equal to NaN.
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


CommandHandler = Callable[[Command, Context, list[Any]], Result]


class CommandHandlers:
    """The vehicle's MAV_CMD handlers over the flight core, the runner and the streams.

    ``urgent`` receives the names of messages to send to every link at once (HOME_POSITION
    after a new home, ...).
    """

    def __init__(
        self,
        core: FlightCore,
        runner: PhysicsRunner,
        streams: StreamScheduler,
        urgent: Mailbox[str],
        counters: Counters,
    ) -> None:
        self.core = core
        self.runner = runner
        self.streams = streams
        self.urgent = urgent
        self.counters = counters
        #: The last command per sender: (key, confirmation, result, vehicle time), for retries.
        self._last: dict[tuple[int, int], tuple[tuple[float, ...], int, Result, float]] = {}
        self.table: dict[int, CommandHandler] = {
            MavCmd.COMPONENT_ARM_DISARM: self.arm_disarm,
            MavCmd.DO_FLIGHTTERMINATION: self.flight_termination,
            MavCmd.NAV_TAKEOFF: self.takeoff,
            MavCmd.NAV_LAND: self.land,
            MavCmd.NAV_RETURN_TO_LAUNCH: self.rtl,
            MavCmd.DO_SET_MODE: self.set_mode,
            MavCmd.DO_REPOSITION: self.reposition,
            MavCmd.MISSION_START: self.mission_start,
            MavCmd.DO_CHANGE_SPEED: self.change_speed,
            MavCmd.DO_SET_HOME: self.set_home,
            MavCmd.SET_MESSAGE_INTERVAL: self.set_message_interval,
            MavCmd.GET_MESSAGE_INTERVAL: self.get_message_interval,
            MavCmd.REQUEST_MESSAGE: self.request_message,
            MavCmd.REQUEST_AUTOPILOT_CAPABILITIES: self.request_capabilities,
        }

    # ------------------------------------------------------------------ dispatch
    def on_command_long(self, msg: Any, ctx: Context) -> None:
        """COMMAND_LONG handler."""
        self.dispatch(Command.from_long(msg), ctx)

    def on_command_int(self, msg: Any, ctx: Context) -> None:
        """COMMAND_INT handler."""
        self.dispatch(Command.from_int(msg), ctx)

    def dispatch(self, cmd: Command, ctx: Context) -> None:
        """Run the handler of ``cmd`` and queue exactly one ACK, from compid 1, to the sender.

        A retransmission (MAVLink command protocol: the same command and parameters re-sent
        with a higher ``confirmation`` because the ACK was lost) is answered again with the
        first answer's result and not acted on a second time; a repeat with confirmation 0 is
        a new request (the protocol has no other way to ask twice).
        """
        self.counters.inc("commands")
        key = (float(cmd.command), cmd.p1, cmd.p2, cmd.p3, cmd.p4, cmd.p5, cmd.p6, cmd.p7)
        prev = self._last.get(ctx.peer)
        after: list[Any] = []
        if (
            prev is not None
            and cmd.confirmation > prev[1]
            and _same(prev[0], key)
            and ctx.now_s - prev[3] <= RETRY_WINDOW_S
        ):
            result = prev[2]
            self.counters.inc("command_retries")
            self._last[ctx.peer] = (prev[0], cmd.confirmation, result, prev[3])
        else:
            handler = self.table.get(cmd.command)
            if handler is None:
                result = Result.UNSUPPORTED
            else:
                try:
                    result = handler(cmd, ctx, after)
                except (ValueError, OverflowError, ArithmeticError):
                    result = Result.DENIED
            self._last[ctx.peer] = (key, cmd.confirmation, result, ctx.now_s)
        sysid, compid = ctx.peer
        ctx.reply(ctx.mav.command_ack_encode(cmd.command, int(result), 0, 0, sysid, compid))
        self.counters.inc("acks")
        for msg in after:
            ctx.reply(msg)

    def _cond(self, ctx: Context) -> Conditions:
        return self.core.conditions(self.runner.state, ctx.now_s)

    # ------------------------------------------------------------------ handlers
    def arm_disarm(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        force = _finite(cmd.p2, 0.0) == FORCE_MAGIC
        cond = self._cond(ctx)
        if _finite(cmd.p1, 0.0) >= 0.5:
            was = self.core.commander.armed
            res = self.core.commander.request_arm(cond, ctx.now_s, force=force)
            if res is Result.ACCEPTED and not was:
                # PX4 sets home at arming and announces it.
                self.core.navigator.set_home(self.runner.state.position_ned_m)
                self.runner.refresh()
                self.urgent.append("HOME_POSITION")
            return res
        return self.core.commander.request_disarm(cond, ctx.now_s, force=force)

    def flight_termination(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        if _finite(cmd.p1, 0.0) >= 0.5:
            return self.core.commander.request_disarm(self._cond(ctx), ctx.now_s, force=True)
        return Result.ACCEPTED

    def takeoff(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        alt = cmd.p7
        if math.isfinite(alt):
            home_amsl = self.core.origin.alt_amsl_m - float(self.core.navigator.home_ned_m[2])
            if not 0.5 <= alt - home_amsl <= 1000.0:
                self.core.statustext.append((Severity.WARNING, "Takeoff denied: bad altitude"))
                return Result.DENIED
        nav = self.core.navigator
        target = float(alt) if math.isfinite(alt) else None
        same = (
            self.core.commander.mode is FlightMode.TAKEOFF and nav.takeoff_target_amsl_m == target
        )
        nav.takeoff_target_amsl_m = target
        res = self.core.commander.request_mode(FlightMode.TAKEOFF, self._cond(ctx), ctx.now_s)
        if res is Result.ACCEPTED and not same:
            # A repeated takeoff to the same altitude (PX4: ACCEPTED) must not restart the climb.
            nav.reset_mode_task()
        return res

    def land(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        return self.core.commander.request_mode(FlightMode.LAND, self._cond(ctx), ctx.now_s)

    def rtl(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        return self.core.commander.request_mode(FlightMode.RTL, self._cond(ctx), ctx.now_s)

    def set_mode(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        mode, reason = px4_mode_request(
            int(_finite(cmd.p1, 0.0)), int(_finite(cmd.p2, 0.0)), int(_finite(cmd.p3, 0.0))
        )
        if mode is None:
            self.core.statustext.append((Severity.WARNING, reason))
            return Result.DENIED
        return self.core.commander.request_mode(mode, self._cond(ctx), ctx.now_s)

    def on_set_mode(self, msg: Any, ctx: Context) -> None:
        """SET_MODE (MAVProxy, older ground stations): PX4's mavlink receiver turns it into
        DO_SET_MODE(base_mode, main, sub) and the commander answers it with a COMMAND_ACK."""
        custom = int(msg.custom_mode)
        cmd = Command(
            int(MavCmd.DO_SET_MODE),
            float(msg.base_mode),
            float((custom >> 16) & 0xFF),
            float((custom >> 24) & 0xFF),
            0.0,
            0.0,
            0.0,
            0.0,
            int(MavFrame.GLOBAL),
            False,
        )
        self.dispatch(cmd, ctx)

    def reposition(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        if self.runner.state.landed:
            self.core.statustext.append((Severity.WARNING, "Reposition denied: landed"))
            return Result.TEMPORARILY_REJECTED
        here = self.runner.state.position_ned_m
        lla_here = ned_to_geodetic(self.core.origin, here)
        lat = (
            cmd.p5
            if math.isfinite(cmd.p5) and not (cmd.is_int and cmd.p5 == 0.0)
            else float(lla_here[0])
        )
        lon = (
            cmd.p6
            if math.isfinite(cmd.p6) and not (cmd.is_int and cmd.p6 == 0.0)
            else float(lla_here[1])
        )
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return Result.DENIED
        if math.isfinite(cmd.p7):
            alt = float(cmd.p7)
            if cmd.frame in RELATIVE_ALT_FRAMES:
                alt += self.core.origin.alt_amsl_m - float(self.core.navigator.home_ned_m[2])
        else:
            alt = float(lla_here[2])
        target = geodetic_to_ned(self.core.origin, (lat, lon, alt))
        if not np.all(np.isfinite(target)) or float(np.linalg.norm(target - here)) > 10000.0:
            return Result.DENIED
        speed = cmd.p1 if math.isfinite(cmd.p1) and cmd.p1 > 0 else None
        res = self.core.commander.request_mode(FlightMode.HOLD, self._cond(ctx), ctx.now_s)
        if res is Result.ACCEPTED:
            yaw = (
                float(cmd.p4) if math.isfinite(cmd.p4) and abs(cmd.p4) <= 2 * math.pi else math.nan
            )
            self.core.navigator.reposition(target, speed, yaw)
        return res

    def mission_start(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        ex = self.core.navigator.executor
        if not ex.valid:
            self.core.statustext.append((Severity.CRITICAL, "Mission start denied: no mission"))
            return Result.DENIED
        first = cmd.p1
        if math.isfinite(first) and 0 <= first < len(ex.items):
            ex.set_current(int(first))
        return self.core.commander.request_mode(FlightMode.MISSION, self._cond(ctx), ctx.now_s)

    def change_speed(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        speed = cmd.p2
        ex = self.core.navigator.executor
        if math.isfinite(speed) and speed > 0:
            ex.speed_override_m_s = min(
                max(float(speed), 0.5), self.core.params.real("MPC_XY_VEL_MAX")
            )
        elif math.isfinite(speed) and speed == -1:
            ex.speed_override_m_s = None
        elif not (math.isfinite(speed) and speed == -2):
            return Result.DENIED
        return Result.ACCEPTED

    def set_home(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        if _finite(cmd.p1, 0.0) >= 0.5:
            self.core.navigator.set_home(self.runner.state.position_ned_m)
        else:
            if not (math.isfinite(cmd.p5) and math.isfinite(cmd.p6) and math.isfinite(cmd.p7)):
                return Result.DENIED
            if not (-90 <= cmd.p5 <= 90 and -180 <= cmd.p6 <= 180):
                return Result.DENIED
            self.core.navigator.set_home(
                geodetic_to_ned(self.core.origin, (cmd.p5, cmd.p6, cmd.p7))
            )
        self.runner.refresh()
        self.urgent.append("HOME_POSITION")
        return Result.ACCEPTED

    def set_message_interval(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        name = MSG_NAMES.get(int(_finite(cmd.p1, -1.0)))
        if name is None or name not in DEFAULT_RATES_HZ:
            return Result.UNSUPPORTED
        # PX4 applies it to the link it came on.
        self.streams.set_interval(ctx.link, name, _finite(cmd.p2, 0.0), ctx.now_s)
        return Result.ACCEPTED

    def get_message_interval(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        msg_id = int(_finite(cmd.p1, -1.0))
        name = MSG_NAMES.get(msg_id)
        if name is None or name not in DEFAULT_RATES_HZ:
            return Result.UNSUPPORTED
        interval = self.streams.interval_s(ctx.link, name)
        us = -1 if not math.isfinite(interval) else round(interval * 1e6)
        after.append(ctx.mav.message_interval_encode(msg_id, us))
        return Result.ACCEPTED

    def request_message(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        name = MSG_NAMES.get(int(_finite(cmd.p1, -1.0)))
        if name is None:
            return Result.UNSUPPORTED
        msg = build(name, ctx.mav, self.runner.snap)
        if msg is not None:
            after.append(msg)
        return Result.ACCEPTED

    def request_capabilities(self, cmd: Command, ctx: Context, after: list[Any]) -> Result:
        after.append(build("AUTOPILOT_VERSION", ctx.mav, self.runner.snap))
        return Result.ACCEPTED
