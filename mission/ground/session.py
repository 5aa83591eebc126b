"""The session: the steps every flight shares, on the session's own thread.

Connect (first HEARTBEAT of compid 1), health (SYS_STATUS sensor/pre-arm bits, a local position,
HOME_POSITION requested with REQUEST_MESSAGE 242, on the ground), the vehicle's clock rate, the
plan in the vehicle's frame, mode changes, arming, takeoff, landing, Ctrl-C (HOLD then LAND) and
the summary. What differs between PX4 and ArduPilot is asked of the link's dialect
(``mission.ground.dialect``); offboard and mission flying are ``mission.ground.offboard`` and
``mission.ground.mission``.

Threads: this thread reads the vehicle only through ``VehicleLink.telemetry()`` snapshots and
the record only through ``FlightRecorder`` (both locked); it never touches state another thread
writes.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from links.codec import mavlink
from links.geo import GeoOrigin, geodetic_to_ned, ned_to_geodetic
from links.log import McapLogger
from links.vocab import MavCmd, MavResult, enum_name
from mission.errors import FlightError
from mission.ground.dialect import autopilot_name
from mission.ground.link import Telemetry, VehicleLink
from mission.ground.recorder import FlightRecorder
from mission.ground.status import StatusLine, status_text
from mission.ground.streamer import SetpointStreamer
from mission.ground.types import FlightOptions, FlightPlan, FlightSummary

#: The shortest wait for a vehicle report [wall s]: a few heartbeats even at a high speed factor.
MIN_WAIT_WALL_S = 3.0
#: PX4's offboard-loss failsafe: loss timeout, action (3 RTL, 4 land, 5 hold), hold before it.
FAILSAFE_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_FAIL_ACT_T")

__all__ = ["LinkFailsafe", "Session", "result_name"]


def result_name(res: int) -> str:
    """MAV_RESULT name of an ACK's result (e.g. MAV_RESULT_DENIED)."""
    return enum_name("MAV_RESULT", res) if res in mavlink.enums["MAV_RESULT"] else str(res)


class LinkFailsafe(FlightError):
    """The link was lost and the vehicle's failsafe changed its mode meanwhile."""


class Session:
    """One flight's shared steps (see the module docstring)."""

    def __init__(
        self, link: VehicleLink, plan: FlightPlan, opts: FlightOptions, logger: McapLogger
    ) -> None:
        self.link = link
        self.plan = plan
        self.opts = opts
        self.logger = logger
        self.status = StatusLine(opts.status)
        self.on_phase: Callable[[str], None] | None = None
        self.record = FlightRecorder(plan.trajectory, plan.waypoints_ned_m, opts.mode, logger)
        self.streamer: SetpointStreamer | None = None
        self.watchdog: Callable[[], None] | None = None
        #: Number of uploaded mission items that fly to a position (mission mode).
        self.mission_items: int | None = None
        self.startup_allowance_s = 0.0
        #: Set by ``fly``'s SIGINT handler; turned into KeyboardInterrupt by ``poll_interrupt``
        #: in this thread's waiting loops, where no lock is held (see ``poll_interrupt``).
        self.interrupt = threading.Event()
        self._outage_since: float | None = None
        #: The last link outage that ended: (start, length) in wall seconds (time.monotonic())
        #: and the phase it began in.
        self.last_outage: tuple[float, float, str] | None = None
        self._outage_phase = ""
        link.on_state = self.record.on_state

    # ---- views --------------------------------------------------------------------------
    def tel(self) -> Telemetry:
        """A snapshot of the vehicle's telemetry."""
        return self.link.telemetry()

    @property
    def phase(self) -> str:
        """What the session is doing: connecting, health, arming, takeoff, approach,
        trajectory, hold, upload, mission, landing."""
        return self.record.phase

    @phase.setter
    def phase(self, value: str) -> None:
        self.record.phase = value
        if self.on_phase is not None:
            self.on_phase(value)
        # Without a terminal the status is a plain line every 2 s, and one at each phase.
        self.status.show(self._status_text(), force=True)

    @property
    def autopilot_name(self) -> str:
        return autopilot_name(self.tel().autopilot)

    def _status_text(self) -> str:
        link = self.link
        return status_text(
            self.record.view(),
            link.telemetry(),
            link.mode_name(),
            link.vehicle_time_s(),
            self.opts.mode == "mission",
        )

    # ---- waiting ------------------------------------------------------------------------
    def poll_interrupt(self) -> None:
        """Raise KeyboardInterrupt here if Ctrl-C was pressed since the last poll.

        Why not Python's own KeyboardInterrupt: it is raised at whatever bytecode the main
        thread runs, also between a lock's acquire and its ``with`` block (bpo-29988), and the
        recorder's or the plan window's lock left held hangs the streamer and the landing that
        Ctrl-C asks for (seen in long bench flights). Every waiting loop of a flight polls this
        at least every 50 ms, so a Ctrl-C still acts at once.
        """
        if self.interrupt.is_set():
            self.interrupt.clear()
            raise KeyboardInterrupt

    def check_link(self) -> None:
        """Raise if Ctrl-C was pressed, the watchdog fails, the link is silent too long or the
        streamer died."""
        self.poll_interrupt()
        if self.watchdog is not None:
            self.watchdog()
        s = self.link.silence_s()
        if not math.isfinite(s):
            pass
        elif s > self.opts.link_timeout_s and self._outage_since is None:
            # Declared lost (MAVSDK's 3 s), and waited for: the vehicle's failsafe acts.
            self._outage_since = time.monotonic() - s
            self._outage_phase = self.phase
            self.logger.log_text(
                None, f"link lost: nothing from the vehicle for {s:.1f} s; waiting", "warning"
            )
        elif s < 0.5 and self._outage_since is not None:
            gap = time.monotonic() - s - self._outage_since
            self.last_outage = (self._outage_since, gap, self._outage_phase)
            self._outage_since = None
            self.logger.log_text(None, f"link back after {gap:.1f} s of silence", "warning")
        if s > max(self.opts.link_wait_s, self.opts.link_timeout_s) and math.isfinite(s):
            raise FlightError(
                f"link lost: nothing from the vehicle for {s:.1f} s during {self.phase}; "
                f"the vehicle's failsafe takes over; log kept at {self.logger.path}"
            )
        if self.streamer is not None and self.streamer.errors:
            raise FlightError(f"setpoint stream failed: {self.streamer.errors[0]!r}")

    def wait_until(
        self,
        cond: Callable[[], bool],
        timeout_vehicle_s: float,
        what: str,
        *,
        check: Callable[[], None] | None = None,
    ) -> None:
        """Wait (refreshing the status) until ``cond()``, for at most ``timeout`` vehicle s.

        The timeout runs on the vehicle's clock (its ``time_boot_ms``, as estimated by the
        link): a vehicle at a speed factor that cannot keep up (an overloaded simulator) gets
        the vehicle seconds it was promised, not the wall seconds the nominal rate would give.
        It also lasts at least ``MIN_WAIT_WALL_S`` of wall time (a few of the vehicle's
        1 s-at-the-least heartbeats). A silent vehicle's clock stops: ``check_link`` ends that.
        """
        link = self.link
        start_wall = time.monotonic()
        start_v = link.vehicle_time_s()
        min_wall = max(MIN_WAIT_WALL_S, timeout_vehicle_s / max(link.clock_rate, 1.0))
        while not cond():
            self.check_link()
            if check is not None:
                check()
            now_v = link.vehicle_time_s()
            waited_wall = time.monotonic() - start_wall
            if math.isfinite(start_v) and math.isfinite(now_v):
                over = now_v - start_v > timeout_vehicle_s and waited_wall > min_wall
            else:
                over = waited_wall > timeout_vehicle_s / link.clock_rate
            if over:
                raise FlightError(f"timed out after {timeout_vehicle_s:.0f} s waiting for {what}")
            self.status.show(self._status_text())
            time.sleep(0.02)
        self.status.show(self._status_text())

    # ---- connection and health ----------------------------------------------------------
    def connect(self) -> None:
        link = self.link
        deadline = time.monotonic() + self.opts.connect_timeout_s + self.startup_allowance_s
        rejected_since: float | None = None
        while link.target is None or self.tel().heartbeat_count == 0:
            self.poll_interrupt()
            if self.watchdog is not None:
                self.watchdog()
            st = link.codec.stats
            if rejected_since is None and (st.bad_signature or st.unsigned_rejected):
                rejected_since = time.monotonic()
            # A vehicle is talking but every frame fails the signature check: say so after 3 s.
            signing_mismatch = rejected_since is not None and time.monotonic() - rejected_since > 3
            if time.monotonic() > deadline or signing_mismatch:
                where = link.endpoint.description
                if st.bad_signature or st.unsigned_rejected:
                    raise FlightError(
                        f"no vehicle: frames arrived on {where} but {st.bad_signature} had a "
                        f"wrong signature and {st.unsigned_rejected} none; use the vehicle's "
                        "--signing-key"
                    )
                raise FlightError(
                    f"no vehicle: no HEARTBEAT on {where} within "
                    f"{self.opts.connect_timeout_s:.0f} s; start one "
                    "(uavmission sim --udp 127.0.0.1:14540) or check the address"
                )
            time.sleep(0.02)
        self.phase = "health"
        target = link.target
        assert target is not None
        self.logger.log_text(None, f"vehicle {target[0]} connected ({self.autopilot_name})")

    def check_health(self) -> None:
        link = self.link
        target = link.target
        assert target is not None
        need = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS
        )
        last_req = -10.0

        def missing(tel: Telemetry) -> list[str]:
            out = []
            if tel.position_ned_m is None:
                out.append("no LOCAL_POSITION_NED")
            if tel.home_lla is None:
                out.append("no HOME_POSITION")
            if not tel.sys_status_seen:
                out.append("no SYS_STATUS")
            else:
                bad = need & tel.sensors_present & ~tel.sensors_health
                if bad:
                    out.append(f"unhealthy sensors 0x{bad:x}")
                pre = mavlink.MAV_SYS_STATUS_PREARM_CHECK
                if tel.sensors_present & pre and not tel.sensors_health & pre:
                    out.append("pre-arm checks failing")
            if tel.landed_state not in (0, mavlink.MAV_LANDED_STATE_ON_GROUND):
                out.append("vehicle is not on the ground")
            if tel.armed:
                out.append("vehicle is already armed")
            return out

        # The offboard-loss failsafe's parameters, to name them if it acts (answers are folded
        # in by the rx thread; none is waited for).
        for name in FAILSAFE_PARAMS:
            link.send(link.codec.mav.param_request_read_encode(*target, name.encode(), -1))
        deadline = time.monotonic() + self.opts.health_timeout_s
        while m := missing(tel := self.tel()):
            self.check_link()
            if time.monotonic() - last_req > 2.0 and tel.home_lla is None:
                last_req = time.monotonic()
                # Fire and forget: the answer is the HOME_POSITION message itself.
                link.send(
                    link.codec.mav.command_long_encode(
                        *target,
                        MavCmd.REQUEST_MESSAGE,
                        0,
                        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                        *([math.nan] * 6),
                    )
                )
            if time.monotonic() > deadline:
                texts = link.recent_statustext(0.0)[-3:]
                raise FlightError(
                    "vehicle not ready after "
                    f"{self.opts.health_timeout_s:.0f} s: {', '.join(m)}"
                    + (f" (vehicle says: {' | '.join(texts)})" if texts else "")
                )
            self.status.show(self._status_text())
            time.sleep(0.05)

    def settle_clock_rate(self) -> None:
        """With ``clock_rate=None``: measure the vehicle's clock rate over >= 1.5 s."""
        if self.opts.clock_rate is not None:
            return
        self.wait_until(
            lambda: self.link.clock_span_s() >= 1.5,
            30.0,
            "the vehicle's clock (time_boot_ms)",
        )
        rate = self.link.measured_clock_rate()
        assert rate is not None
        # Round to 1 %: the estimate only bridges the gaps between timed messages.
        self.link.clock_rate = max(0.1, round(rate, 2))
        self.logger.log_text(None, f"vehicle clock runs at {self.link.clock_rate:g}x wall time")

    # ---- frames -------------------------------------------------------------------------
    def align_frames(self) -> None:
        """Express the plan in the vehicle's local NED frame.

        With a plan origin and the vehicle's home, the plan goes through WGS-84 (pymap3d) into
        the vehicle's frame; without a plan origin the plan's frame is the vehicle's frame.
        """
        if self.plan.origin is None:
            return
        vehicle_origin = self.vehicle_origin()
        t = self.record.trajectory
        p0 = t.start[0]
        lla = ned_to_geodetic(self.plan.origin, p0[None, :])
        shift = geodetic_to_ned(vehicle_origin, lla[:1])[0] - p0
        # A pure translation (the two tangent planes are parallel to < 1e-6 rad over a room or a
        # field): shift every trajectory quantity that is a position.
        self.record.move_plan(t.shifted(shift), self.plan.waypoints_ned_m + shift)

    def vehicle_origin(self) -> GeoOrigin:
        """The WGS-84 origin of the vehicle's local NED frame (from HOME_POSITION)."""
        tel = self.tel()
        assert tel.home_lla is not None and tel.home_ned_m is not None
        home = GeoOrigin(*tel.home_lla)
        # The local origin is home shifted back by home's own local position.
        o = ned_to_geodetic(home, -np.asarray(tel.home_ned_m))
        return GeoOrigin(float(o[0]), float(o[1]), float(o[2]))

    # ---- modes, arming, takeoff, landing ----------------------------------------------------
    def set_mode(self, name: str) -> None:
        """Switch to the session's mode ``name`` (in the vehicle family's spelling)."""
        link = self.link
        since = time.monotonic()
        req = link.dialect.mode_request(name, self.tel().armed)
        res = link.command_long(MavCmd.DO_SET_MODE, req.params)
        if res != MavResult.ACCEPTED:
            raise FlightError(
                f"the vehicle refused mode {req.shown} ({result_name(res)})" + self.reason(since)
            )
        self.wait_until(
            lambda: req.reached(self.tel()), 5.0, f"the vehicle to report mode {req.shown}"
        )
        self.logger.log_text(None, f"mode {req.shown}")

    def reason(self, since: float) -> str:
        """``": <STATUSTEXT | ...>"`` received since ``since`` (or ""), after a short wait."""
        time.sleep(0.1)  # the STATUSTEXT often follows the ACK
        texts = self.link.recent_statustext(since - 0.5)
        return f": {' | '.join(texts)}" if texts else ""

    def arm(self) -> None:
        since = time.monotonic()
        res = self.link.command_long(MavCmd.COMPONENT_ARM_DISARM, (1,))
        if res != MavResult.ACCEPTED:
            reason = self.reason(since)
            raise FlightError(
                f"arming refused by the vehicle ({result_name(res)})"
                + (reason or ": no reason given (no STATUSTEXT)")
            )
        self.wait_until(lambda: self.tel().armed, 5.0, "the vehicle to report armed")
        self.logger.log_text(None, "armed")

    def prepare_arming(self) -> None:
        """What the family needs before arming (ArduCopter: GUIDED, it takes off only there)."""
        if self.link.dialect.arm_in_offboard_mode:
            self.set_mode("OFFBOARD")

    def takeoff(self, height_m: float) -> None:
        """NAV_TAKEOFF to ``height_m`` above home; wait until the altitude is reached."""
        tel = self.tel()
        assert tel.home_lla is not None and tel.home_ned_m is not None
        home_d = float(tel.home_ned_m[2])
        since = time.monotonic()
        params = self.link.dialect.takeoff_params(height_m, tel.home_lla[2])
        res = self.link.command_long(MavCmd.NAV_TAKEOFF, params)
        if res != MavResult.ACCEPTED:
            raise FlightError(f"takeoff refused ({result_name(res)})" + self.reason(since))
        target_d = home_d - height_m

        def reached() -> bool:
            t = self.tel()
            return (
                t.position_ned_m is not None
                and abs(float(t.position_ned_m[2]) - target_d) < 0.25
                and abs(float(t.velocity_ned_m_s[2])) < 0.3
            )

        self.phase = "takeoff"
        self.wait_until(
            reached,
            max(30.0, 4.0 * height_m + 20.0),
            f"takeoff to {height_m:.2f} m",
            check=self.check_armed,
        )
        self.logger.log_text(None, f"takeoff reached {height_m:.2f} m")

    def check_armed(self) -> None:
        if not self.tel().armed:
            raise FlightError(
                "the vehicle disarmed during the flight" + self.reason(time.monotonic() - 5)
            )

    def check_mode(self, expected: str) -> Callable[[], None]:
        """A check for wait loops: still armed and still in the session's mode ``expected``."""

        def check() -> None:
            self.check_armed()
            now = self.link.mode_name()
            if not self.link.dialect.accepts(expected, now):
                outage = self._recent_outage()
                if outage is not None:
                    raise LinkFailsafe(
                        f"link lost for {outage[1]:.1f} s during {outage[2]}; the vehicle's "
                        f"failsafe took over (now {now}" + self._failsafe_params() + ")"
                    )
                raise FlightError(
                    f"the vehicle left {expected} (now {now}) during {self.phase}"
                    + self.reason(time.monotonic() - 3)
                )

        return check

    def _recent_outage(self) -> tuple[float, float, str] | None:
        """The link outage (start, length s, phase) that ended in the last 5 s, if any.

        Either the one ``check_link`` declared (silence over ``link_timeout_s`` seen by a
        poll), or a gap measured at the arrival that ended it that was long enough for the
        vehicle's own offboard-loss timeout (its COM_OF_LOSS_T when it said it, else
        ``link_timeout_s``): a blackout about as long as the timeout can end between two
        polls, and the vehicle's failsafe is then still the link's doing.
        """
        now = time.monotonic()
        outage = self.last_outage
        if outage is not None and now - (outage[0] + outage[1]) < 5.0:
            return outage
        gap = self.link.last_gap()
        if gap is None or now - (gap[0] + gap[1]) >= 5.0:
            return None
        threshold = self.link.params_seen().get("COM_OF_LOSS_T", self.opts.link_timeout_s)
        if gap[1] < min(threshold, self.opts.link_timeout_s):
            return None
        phase = self._outage_phase if self._outage_since is not None else self.phase
        return (gap[0], gap[1], phase)

    def _failsafe_params(self) -> str:
        """``"; COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 4"``: the vehicle's own, when it said them."""
        got = self.link.params_seen()
        shown = [f"{k} {got[k]:g}" for k in FAILSAFE_PARAMS if k in got]
        return "; " + ", ".join(shown) if shown else ""

    def land_and_wait(self, timeout_vehicle_s: float = 90.0) -> None:
        self.phase = "landing"
        if self.link.dialect.lands_by_mode:
            self.set_mode("LAND")
        else:
            since = time.monotonic()
            res = self.link.command_long(MavCmd.NAV_LAND, ())
            if res != MavResult.ACCEPTED:
                raise FlightError(f"landing refused ({result_name(res)})" + self.reason(since))
        self.logger.log_text(None, "landing")
        self.wait_until(lambda: not self.tel().armed, timeout_vehicle_s, "landing and disarm")
        self.logger.log_text(None, "landed and disarmed")

    # ---- Ctrl-C -------------------------------------------------------------------------
    def abort_hold_and_land(self) -> str:
        """After Ctrl-C: HOLD, then LAND and wait for the disarm (a second Ctrl-C skips it)."""
        self.logger.log_text(None, "interrupted by the user: hold and land", "warning")
        if self.streamer is not None:
            self.streamer.stop()
        if self.link.target is None or not self.tel().armed:
            return "interrupted before takeoff"
        try:
            with contextlib.suppress(FlightError):
                self.set_mode("HOLD")
            self.land_and_wait(timeout_vehicle_s=60.0)
            return "interrupted: held, landed and disarmed"
        except KeyboardInterrupt:
            return "interrupted twice: landing commanded, not waited for"
        except FlightError as err:
            return f"interrupted; landing failed: {err}"

    # ---- summary ------------------------------------------------------------------------
    def summary(self, outcome: str) -> FlightSummary:
        stats = self.streamer.stats() if self.streamer is not None else (0, math.nan, math.nan)
        return self.record.summary(
            outcome,
            self.tel(),
            planned_trajectory=self.plan.trajectory,
            autopilot=self.autopilot_name,
            streamer_stats=stats,
            log_path=str(self.logger.path),
            mission_items=self.mission_items,
        )
