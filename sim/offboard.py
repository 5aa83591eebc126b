"""Offboard setpoints: SET_POSITION_TARGET_* and SET_ATTITUDE_TARGET decoded into typed setpoints.

The decoders are pure: a message plus what they need of the vehicle (where it is, its heading,
home, the airframe) gives a :class:`links.messages.Setpoint` in local NED, or None when PX4 would
ignore the message (unsupported frame, no usable axis, a bad quaternion). ``type_mask`` bits
follow the MAVLink definition (POSITION_TARGET_TYPEMASK / ATTITUDE_TARGET_TYPEMASK): a set bit
means "ignore this field", and an ignored field becomes NaN (not commanded). Absurd values a
fuzzer (or a bug) may send are bounded: 10 km, 50 m/s, 50 m/s², 6 rad/s.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from links.codec import mavlink
from links.geo import GeoOrigin, geodetic_to_ned
from links.messages import Setpoint
from links.vocab import MavFrame
from sim.context import Context
from sim.flight_core import FlightCore
from sim.runner import PhysicsRunner

FloatArray = NDArray[np.float64]
M = mavlink

# POSITION_TARGET_TYPEMASK bits, per axis.
IGNORE_POS = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE,
    M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    M.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
IGNORE_VEL = (
    M.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)
IGNORE_ACC = (
    M.POSITION_TARGET_TYPEMASK_AX_IGNORE,
    M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
    M.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
)
FORCE_SETPOINT = M.POSITION_TARGET_TYPEMASK_FORCE_SET
IGNORE_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# ATTITUDE_TARGET_TYPEMASK bits.
IGNORE_THRUST = M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
IGNORE_ATTITUDE = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

LOCAL_FRAMES = frozenset(
    {MavFrame.LOCAL_NED, MavFrame.LOCAL_OFFSET_NED, MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED}
)
GLOBAL_TARGET_FRAMES = frozenset(
    {
        MavFrame.GLOBAL_INT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
        MavFrame.GLOBAL_TERRAIN_ALT_INT,
        MavFrame.GLOBAL,
        MavFrame.GLOBAL_RELATIVE_ALT,
    }
)
G_M_S2 = 9.81


def masked_setpoint(
    pos: FloatArray,
    vel: FloatArray,
    acc: FloatArray,
    mask: int,
    yaw: float,
    yaw_rate: float,
    t_s: float,
) -> Setpoint | None:
    """Apply ``type_mask`` and the bounds; None if some axis is left with nothing commanded.

    ``pos``, ``vel``, ``acc`` are local NED and modified in place.
    """
    for i in range(3):
        if mask & IGNORE_POS[i]:
            pos[i] = math.nan
        if mask & IGNORE_VEL[i]:
            vel[i] = math.nan
        if mask & IGNORE_ACC[i] or mask & FORCE_SETPOINT:
            acc[i] = math.nan
    for arr in (pos, vel, acc):
        arr[~np.isfinite(arr)] = math.nan
    pos[np.abs(pos) > 1e4] = math.nan
    vel = np.clip(vel, -50.0, 50.0)
    acc = np.clip(acc, -50.0, 50.0)
    yaw_sp = float(yaw) if not mask & IGNORE_YAW and math.isfinite(yaw) else math.nan
    rate_sp = (
        float(yaw_rate) if not mask & IGNORE_YAW_RATE and math.isfinite(yaw_rate) else math.nan
    )
    if math.isfinite(rate_sp):
        rate_sp = max(-6.0, min(6.0, rate_sp))
    axes_ok = all(
        math.isfinite(pos[i]) or math.isfinite(vel[i]) or math.isfinite(acc[i]) for i in range(3)
    )
    if not axes_ok:
        return None  # commands nothing on some axis: not a usable setpoint (PX4 ignores it)
    return Setpoint(t_s, pos, vel, acc, yaw_sp, rate_sp)


def local_ned_setpoint(
    msg: Any, here_ned_m: FloatArray, yaw_rad: float, t_s: float
) -> Setpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED in its frame (local, local offset, body) -> local NED."""
    frame = int(msg.coordinate_frame)
    pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
    vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
    acc = np.array([msg.afx, msg.afy, msg.afz], dtype=np.float64)
    if frame not in LOCAL_FRAMES:
        return None  # unsupported frame: ignored, as PX4 does
    if frame == MavFrame.LOCAL_OFFSET_NED:
        pos = here_ned_m + pos
    elif frame in (MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED):
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        with np.errstate(invalid="ignore", over="ignore"):
            pos = here_ned_m + rot @ pos
            vel = rot @ vel
            acc = rot @ acc
    return masked_setpoint(pos, vel, acc, int(msg.type_mask), msg.yaw, msg.yaw_rate, t_s)


def global_int_setpoint(
    msg: Any, origin: GeoOrigin, home_amsl_m: float, t_s: float
) -> Setpoint | None:
    """SET_POSITION_TARGET_GLOBAL_INT (AMSL, or relative to ``home_amsl_m``) -> local NED."""
    frame = int(msg.coordinate_frame)
    mask = int(msg.type_mask)
    if frame not in GLOBAL_TARGET_FRAMES:
        return None
    pos = np.full(3, math.nan)
    if not all(mask & b for b in IGNORE_POS):
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        alt = float(msg.alt)
        if frame not in (MavFrame.GLOBAL_INT, MavFrame.GLOBAL):
            alt += home_amsl_m
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            return None
        pos = np.asarray(geodetic_to_ned(origin, (lat, lon, alt)), dtype=np.float64)
    vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
    acc = np.array([msg.afx, msg.afy, msg.afz], dtype=np.float64)
    return masked_setpoint(pos, vel, acc, mask, msg.yaw, msg.yaw_rate, t_s)


def attitude_target_setpoint(msg: Any, airframe: Any, t_s: float) -> Setpoint | None:
    """Attitude + collective thrust, as the acceleration setpoint it commands.

    The vehicle's controller takes trajectory setpoints (eq. 25), so an attitude target becomes
    the acceleration it commands, a = g e3 - (T / m) R_d e3 with T = thrust × the airframe's
    maximum thrust, and the target's yaw. Tilt, heading and thrust are honoured; body-rate
    targets (attitude ignored) are not supported and ignored.
    """
    mask = int(msg.type_mask)
    if mask & IGNORE_ATTITUDE:
        return None
    q = np.asarray(msg.q, dtype=np.float64)
    n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else 0.0
    if not 0.5 < n < 2.0:
        return None
    w, x, y, z = q / n
    r3 = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    t_max = float(airframe.rotor_thrust_max_newton) * len(airframe.rotor_positions_frd_m)
    m = float(airframe.mass_kg)
    hover = m * G_M_S2 / t_max
    thrust = float(msg.thrust) if not mask & IGNORE_THRUST and math.isfinite(msg.thrust) else hover
    thrust = min(max(thrust, 0.0), 1.0)
    acc = np.array([0.0, 0.0, G_M_S2]) - (thrust * t_max / m) * r3
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    nan3 = np.full(3, math.nan)
    return Setpoint(t_s, nan3, nan3.copy(), acc, yaw, math.nan)


#: A sender's ``time_boot_ms`` this far behind its newest setpoint means it restarted [ms].
SENDER_RESTART_MS = 10_000


class SetpointOrder:
    """Drops offboard setpoints sent before the newest one applied from the same sender.

    Every SET_POSITION_TARGET_* / SET_ATTITUDE_TARGET carries the sender's ``time_boot_ms``. On
    a link that reorders (UDP through routers, the impairment relay), a late setpoint applied as
    new pulls the vehicle back along the trajectory by the reordering delay (issue 12: 12 mm ->
    104 mm RMS at 30 +- 20 ms). A setpoint older than the newest applied one, or equal to it
    (a duplicate) unless the sender does not stamp at all (0), is dropped; one more than
    ``SENDER_RESTART_MS`` behind is a restarted sender and taken. PX4's mavlink_receiver applies
    every setpoint as it comes (a serial radio never reorders); this is a deliberate extension.
    The newest time is kept per (sysid, compid) of the sender, across the three messages.
    """

    def __init__(self) -> None:
        self._newest: dict[tuple[int, int], int] = {}
        #: Setpoints dropped as reordered or duplicated.
        self.dropped = 0

    def fresh(self, msg: Any) -> bool:
        """True if ``msg`` is newer than every setpoint applied from its sender."""
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        t = int(msg.time_boot_ms)
        newest = self._newest.get(src)
        if newest is not None and (t < newest or t == newest != 0):
            if newest - t <= SENDER_RESTART_MS:
                self.dropped += 1
                return False
        self._newest[src] = t
        return True


#: Vehicle seconds of setpoint arrivals the least delayed one is picked from (SenderClock).
SENDER_CLOCK_WINDOW_S = 0.5
#: Largest delay beyond the least one that is taken for jitter and compensated [vehicle s].
SENDER_JITTER_MAX_S = 0.1
#: A sender is on the vehicle's own clock when the two clocks' ratio is within this of 1 ...
OWN_CLOCK_RATIO_TOL = 0.1
#: ... and its least delayed setpoint arrives within this of its stamp [wall s; times the
#: speed factor in vehicle s: a ground station's scheduling jitter is wall time].
OWN_CLOCK_OFFSET_MAX_S = 0.1
#: How far ahead of its arrival a recognised own-clock sender's stamp may be (fly samples at most
#: 0.25 s ahead, LEAD_MAX_S; its clock estimate can overshoot after a stall) [vehicle s].
OWN_CLOCK_EARLY_MAX_S = 1.0
#: How far ahead of its arrival a recognised own-clock sender's stamp may run *within one
#: continuing stream* (consecutive stamps at most 0.5 s apart) [vehicle s]. A simulator frozen
#: for a few wall seconds (its own log flush blocked on the disk, a SIGSTOP) while the ground
#: station streamed on receives, when it runs again, a queue of setpoints stamped up to a few
#: seconds ahead of its clock: each is meant for its instant and waits for it. Dated at their
#: arrival instead, the newest (1.35 s ahead) moved the reference 9 m ahead of the plan
#: (issue 12's one-hour flight at 10x, two episodes).
OWN_CLOCK_AHEAD_MAX_S = 10.0
#: Sender seconds of stream after which a sender whose stamps kept pace with the vehicle's
#: clock is taken to be on it, before the clocks' ratio is measured (SenderClock.sent_at).
OWN_CLOCK_EARLY_SPAN_S = 0.5


class SenderClock:
    """When each setpoint left its sender, on the vehicle's clock, from its ``time_boot_ms``.

    A setpoint is applied from its arrival and extrapolated along its own feed-forward over its
    age (the navigator). On a link with jitter the arrival is late by a varying delay, so every
    setpoint is a varying distance behind the trajectory it samples (issue 12: 30 +- 20 ms).
    The sender's stamps are evenly spaced in its own clock: with the ratio of the two clocks
    (vehicle seconds per sender second, from the arrivals since the stream began; a vehicle at a
    speed factor runs faster than its ground station) the least delayed arrival of the last
    ``SENDER_CLOCK_WINDOW_S`` fixes the offset, and every other setpoint is dated as if it had
    come with the mean delay (``arrival - (excess - mean excess)``, the excess at most
    ``SENDER_JITTER_MAX_S``). The mean delay itself is the ground's to compensate (it samples
    ahead by it, as it must for a PX4 that dates at arrival). A sender that does not stamp
    (constant ``time_boot_ms``) keeps the arrival time. PX4 dates setpoints at arrival; this is
    the simulator's extension, within its jitter bound identical on a clean link.

    A sender that stamps on the *vehicle's* clock (``fly`` does: each stamp is the vehicle-clock
    instant the setpoint samples its plan at, as a companion on a simulator's clock would) is
    recognised by a clock ratio within ``OWN_CLOCK_RATIO_TOL`` of 1 and a least delay within
    ``OWN_CLOCK_OFFSET_MAX_S`` (times the speed factor, at most 1 s) of its stamps; its setpoints
    are then dated at their stamps, exactly: neither the link's delay nor a ground station's
    stall nor the simulator's own handling lag (all of them wall time, multiplied by the speed
    factor) moves them. A wall-clock sender at a speed factor has a ratio of that factor and is
    never taken for one; at speed 1 only one whose clock started within 0.1 s of the vehicle's
    could. Once recognised it stays so while each stamp is at most that bound behind its
    arrival, or at most ``OWN_CLOCK_EARLY_MAX_S`` ahead (a sender sampling ahead; the navigator
    applies such a setpoint at its instant), or, within one continuing stream, at most
    ``OWN_CLOCK_AHEAD_MAX_S`` ahead: a vehicle frozen for a few wall seconds while its ground
    station streamed on finds the setpoints for its next instants queued, and flies each at its
    instant (PX4 in lockstep SITL could not: it dates at arrival; ``fly`` therefore never
    streams more than 0.5 s past the vehicle time it last heard, ``mission.ground.recorder``).
    """

    def __init__(self, speed: float = 1.0) -> None:
        self._speed = max(float(speed), 1.0)
        #: Whether the sender is judged to stamp on the vehicle's clock (dated at its stamps).
        self.own_clock = False
        self._first: tuple[float, float] | None = None  # (arrival s, sender s)
        self._last: tuple[float, float] | None = None
        self._window: deque[tuple[float, float, float]] = deque()  # (offset, sender s, arrival s)
        self._mean_excess = math.nan
        self._anchor: tuple[float, float] | None = None  # a least delayed (arrival s, sender s)
        self._ratio = math.nan

    def sent_at(self, sender_ms: int, arrival_s: float) -> float:
        """The vehicle time the setpoint stamped ``sender_ms`` would have arrived at, least
        delayed (``arrival_s`` when not known)."""
        snd = sender_ms * 1e-3
        last = self._last
        bound = min(OWN_CLOCK_OFFSET_MAX_S * self._speed, 1.0)
        if last is None or arrival_s - last[0] > 0.5 or snd < last[1] or snd - last[1] > 0.5:
            # A new stream (or a gap, or a restarted sender): start over. A sender on the
            # vehicle's clock whose stream merely paused (a stalled ground station) is still
            # on it if its stamp still matches: it stays dated at its stamps through the gap
            # (re-judged once the ratio is measured again).
            keep = (
                self.own_clock
                and last is not None
                and -OWN_CLOCK_EARLY_MAX_S <= arrival_s - snd <= bound
            )
            self._first = (arrival_s, snd)
            self._anchor = None
            self._ratio = math.nan
            self._window.clear()
            self._mean_excess = math.nan
            self.own_clock = keep
        continuing = self._first != (arrival_s, snd)
        self._last = (arrival_s, snd)
        first = self._first
        assert first is not None
        # Ahead of the arrival: within a continuing stream by up to OWN_CLOCK_AHEAD_MAX_S (a
        # frozen vehicle catching up with a sender that streamed on), else OWN_CLOCK_EARLY_MAX_S.
        ahead_max = OWN_CLOCK_AHEAD_MAX_S if continuing else OWN_CLOCK_EARLY_MAX_S
        if self.own_clock and not -ahead_max <= arrival_s - snd <= bound:
            self.own_clock = False  # its stamps left this clock (a restarted sender)
        span = snd - first[1]
        if span < 1.0:
            # Too short to know the ratio of the clocks; but a sender whose stamps have kept
            # pace with this clock for OWN_CLOCK_EARLY_SPAN_S, and are within the bound of the
            # arrivals, is on it (a wall-clock sender at a factor K drifts (K - 1) x span away:
            # more than the bound for K >= 1.25). fly streams about 1.7 s before a trajectory
            # starts; recognised only after 2 s, the first 0.3-0.7 s of it were dated at arrival
            # (15 mm of reference error at 10x).
            if not self.own_clock and span >= OWN_CLOCK_EARLY_SPAN_S:
                drift = (arrival_s - first[0]) - span
                self.own_clock = abs(arrival_s - snd) <= bound and abs(drift) <= bound
            return snd if self.own_clock else arrival_s
        # The ratio of the clocks between two least delayed arrivals (the jitter cancels), the
        # crude first-to-now ratio until they are 1 s apart.
        ratio = self._ratio if math.isfinite(self._ratio) else (arrival_s - first[0]) / span
        offset = arrival_s - ratio * snd
        win = self._window
        while win and win[-1][0] >= offset:
            win.pop()
        win.append((offset, snd, arrival_s))
        while win[0][2] < arrival_s - SENDER_CLOCK_WINDOW_S:
            win.popleft()
        _o, best_snd, best_arr = win[0]
        if self._anchor is None:
            self._anchor = (best_arr, best_snd)
        elif best_snd - self._anchor[1] > 1.0:
            self._ratio = (best_arr - self._anchor[0]) / (best_snd - self._anchor[1])
            ratio = self._ratio
        if math.isfinite(self._ratio) and not self.own_clock:
            # Once recognised, a sender stays on the vehicle's clock while each stamp is at most
            # the bound behind its arrival, or up to OWN_CLOCK_EARLY_MAX_S ahead of it (checked
            # above): after a stall, fly's clock estimate ran 0.14 s ahead at 1x under load and
            # the dating flipped to arrival and back mid-trajectory (230 mm of reference error).
            self.own_clock = (
                abs(self._ratio - 1.0) < OWN_CLOCK_RATIO_TOL
                and abs(best_arr - best_snd) <= bound
            )
        if self.own_clock:
            return snd  # the instant it was meant for, on this very clock
        excess = (arrival_s - ratio * snd) - (best_arr - ratio * best_snd)
        excess = min(max(excess, 0.0), SENDER_JITTER_MAX_S)
        mean = self._mean_excess
        mean = excess if not math.isfinite(mean) else mean + 0.02 * (excess - mean)
        self._mean_excess = mean
        # Dated at the mean delay, not the least: the jitter goes, the mean delay stays (which is
        # what a ground station sampling ahead for a vehicle dating at arrival compensates).
        return arrival_s - (excess - mean)


class OffboardHandlers:
    """The three offboard messages, decoded and handed to the navigator (in sender order)."""

    def __init__(self, core: FlightCore, runner: PhysicsRunner) -> None:
        self.core = core
        self.runner = runner
        self.order = SetpointOrder()
        self._clocks: dict[tuple[int, int], SenderClock] = {}
        # The extrapolation cap stays 0.1 s at every speed factor: raised to 25 ms of wall time
        # (0.25 s at 10x) it made the survey's 7-9 m/s legs fall 10-20 m (RMS 4.2 m against
        # 0.5 m); the physics waits for the stream instead (sim.runner).

    def _use(self, sp: Setpoint | None, ctx: Context, msg: Any) -> None:
        if sp is None:
            return
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        clock = self._clocks.get(src)
        if clock is None:
            clock = self._clocks[src] = SenderClock(self.runner.speed)
        at = clock.sent_at(int(msg.time_boot_ms), ctx.now_s)
        self.core.navigator.offboard_setpoint(sp, at, ctx.now_s)

    def _stale(self, msg: Any, ctx: Context) -> bool:
        """True (and dropped) if ``msg`` is older than, or repeats, the newest setpoint from its
        sender; its arrival still counts for the offboard-signal check, as every arrival does in
        PX4 (a sender repeating its last setpoint while it hears nothing from the vehicle keeps
        the stream alive without moving the reference)."""
        if self.order.fresh(msg):
            return False
        self.core.navigator.offboard_heard(ctx.now_s)
        return True

    def on_local_ned(self, msg: Any, ctx: Context) -> None:
        """SET_POSITION_TARGET_LOCAL_NED."""
        if self._stale(msg, ctx):
            return
        here = self.runner.state.position_ned_m
        self._use(local_ned_setpoint(msg, here, self.runner.snap.yaw_rad, ctx.now_s), ctx, msg)

    def on_global_int(self, msg: Any, ctx: Context) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT."""
        if self._stale(msg, ctx):
            return
        core = self.core
        home_amsl = core.origin.alt_amsl_m - float(core.navigator.home_ned_m[2])
        self._use(global_int_setpoint(msg, core.origin, home_amsl, ctx.now_s), ctx, msg)

    def on_attitude_target(self, msg: Any, ctx: Context) -> None:
        """SET_ATTITUDE_TARGET."""
        if self._stale(msg, ctx):
            return
        airframe = self.runner.vehicle.airframe
        self._use(attitude_target_setpoint(msg, airframe, ctx.now_s), ctx, msg)
