"""The navigator: turns the commander's mode into a setpoint for the vehicle, every step.

Like PX4's ``navigator`` + ``flight_mode_manager``: on each *entry* into a mode (the commander's
``mode_epoch`` changes) it builds that mode's flight task; it follows the task until done, then
makes the PX4 follow-up transition (takeoff → HOLD). Modes:

* HOLD / POSCTL / ALTCTL / MANUAL: brake to the stopping point and hold it (idle on the ground);
  DO_REPOSITION flies to a point first.
* TAKEOFF: climb vertically at MPC_TKO_SPEED to MIS_TAKEOFF_ALT above home (or the commanded
  AMSL altitude), then HOLD. Landed state TAKEOFF during the climb.
* LAND: descend at the PX4 speed schedule, touchdown, idle (the commander disarms).
* RTL: climb to RTL_RETURN_ALT if lower, fly home at cruise speed, descend and land.
* MISSION: :class:`sim.mission_exec.MissionExecutor`.
* OFFBOARD: the latest SET_POSITION_TARGET_* setpoint (NaN = not commanded), extrapolated over
  its age along its own feed-forward (see :func:`extrapolate_setpoint`).

Why the offboard setpoint is extrapolated: a client streams samples of a trajectory at 20-100 Hz
while the controller runs at the physics rate (500 Hz) and differences R_d for Omega_d and
Omegadot_d. Held (zero-order hold), the position lags the moving reference by up to one period
and jumps at each arrival; each jump is a step in R_d, i.e. a rate spike the finite-time attitude
law chases. PX4's position controller uses the setpoint as given, but its attitude loop has no
Omega_d feed-forward to spike; here the continuous reference the sender sampled is
reconstructed instead, in two parts:

1. this navigator (and, between navigator ticks, its :class:`SetpointTrack`, with the same
   :func:`extrapolate_pva`) carries the latest setpoint over its age along its own velocity and
   acceleration, plus, on position axes, the jerk estimated from the last two setpoints'
   accelerations for ``OFFBOARD_JERK_PERIODS`` stream periods (a second-order hold: the
   acceleration no longer steps by ``jerk x period`` at each arrival, only by ~``snap x
   period^2``);
2. the vehicle is told the stream's period (``Vehicle.reference_period_s``, the median interval)
   and takes Omega_d, Omegadot_d through a second-order filter at ``1 / period`` instead of raw
   one-step differences (the small steps left in R_d no longer spike the rate).

Measured (x500 at 500 Hz, in-process autopilot, exact timing; ``Vehicle.track`` offline in
brackets): indoor plan 50 Hz held 276 mm RMS, (1) without jerk 37 mm, (1)+(2) 1.3 mm, 20 Hz
2.0 mm [6 mm]; figure-8 of tests/sim 50 Hz held 255 mm, (1) without jerk 54 mm, (1) with
jerk 37 mm, (1) without jerk + (2) 34 mm, both 1.6 mm, 20 Hz 5.2 mm [1.1 mm]. Send-time
jitter costs accuracy (the jerk estimate divides by arrival intervals): 10 / 20 ms of uniform
jitter give 13 / 18 mm at 50 Hz.

Semantics kept: a pure position setpoint (zero or NaN velocity/acceleration, hence no jerk) is
left unchanged (go there and hold); a velocity setpoint only moves along its acceleration; an
acceleration-only axis is not extrapolated; nothing moves past ``OFFBOARD_EXTRAPOLATION_MAX_S``
after arrival (a stalled stream then holds the last extrapolated point until the unchanged
COM_OF_LOSS_T failsafe).

Yaw in the auto modes is slewed at MPC_YAWRAUTO_MAX toward its target.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from links.geo import GeoOrigin
from links.messages import FlightMode, Setpoint
from sim.commander import Commander, LandedState
from sim.flight_tasks import (
    FlightTask,
    HoldTask,
    IdleTask,
    LandTask,
    NavContext,
    PathTask,
    TakeoffTask,
    make_path,
)
from sim.mission_exec import MissionEvents, MissionExecutor
from sim.pathgen import PathGenerator, PathLimits, straight_line_path

FloatArray = NDArray[np.float64]
HOLD_LIKE = frozenset({FlightMode.HOLD, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.MANUAL})
# Longest age over which an offboard setpoint is extrapolated along its feed-forward: two periods
# of a 20 Hz stream (a slower or stalled stream then holds; COM_OF_LOSS_T still ends OFFBOARD).
OFFBOARD_EXTRAPOLATION_MAX_S = 0.1
# The jerk estimate acts for this many stream periods after a setpoint arrives, so a late next
# sample still finds the acceleration moving (figure-8 at 50 Hz with 0-20 ms send jitter: 23 mm
# RMS with 1 period, 18 mm with 1.5; past that no gain), never past the cap above.
OFFBOARD_JERK_PERIODS = 1.5


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def median_of(values: Iterable[float]) -> float:
    """The median of a few floats (0.0 for none): ``np.median``'s value (the mean of the two
    middle ones for an even count, computed as ``(a + b) / 2``) without its per-call cost."""
    xs = sorted(values)
    n = len(xs)
    if n == 0:
        return 0.0
    mid = n // 2
    return float(xs[mid]) if n % 2 else (xs[mid - 1] + xs[mid]) / 2.0


def extrapolate_pva(
    pos: FloatArray,
    vel: FloatArray,
    acc: FloatArray,
    jerk: FloatArray,
    tau_s: float,
    jerk_tau_s: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Carry a (position, velocity, acceleration) setpoint ``tau_s`` forward, per axis.

    The first ``min(tau_s, jerk_tau_s)`` seconds with constant ``jerk``, the rest with the
    acceleration reached: ``p + v t + a t^2/2 + j t^3/6``, ``v + a t + j t^2/2``, ``a + j t``.
    Position moves only where position and velocity are finite, velocity only where velocity
    is finite, acceleration only where it is finite; NaN acceleration/jerk count as 0 and NaN
    (not commanded) components stay NaN. Returns fresh arrays; composes exactly in time.
    """
    a = np.where(np.isfinite(acc), acc, 0.0)
    j = np.where(np.isfinite(jerk) & np.isfinite(acc), jerk, 0.0)
    move = np.isfinite(pos) & np.isfinite(vel)
    v0 = np.where(np.isfinite(vel), vel, 0.0)
    t1 = min(max(tau_s, 0.0), max(jerk_tau_s, 0.0))
    t2 = max(tau_s, 0.0) - t1
    dp = v0 * t1 + a * (t1 * t1 / 2.0) + j * (t1 * t1 * t1 / 6.0)
    dv = a * t1 + j * (t1 * t1 / 2.0)
    a1 = a + j * t1
    dp += (v0 + dv) * t2 + a1 * (t2 * t2 / 2.0)
    dv += a1 * t2
    return np.where(move, pos + dp, pos), vel + dv, acc + j * t1


def extrapolate_setpoint(
    sp: Setpoint,
    age_s: float,
    t_s: float | None = None,
    jerk_ned_m_s3: FloatArray | None = None,
    jerk_horizon_s: float = 0.0,
    max_age_s: float = OFFBOARD_EXTRAPOLATION_MAX_S,
) -> Setpoint:
    """``sp`` carried ``age_s`` seconds forward along its own feed-forward (``extrapolate_pva``).

    ``age_s`` is clipped to ``[-max_age_s, max_age_s]``; the optional jerk (estimated from
    consecutive setpoints) acts only for the first ``jerk_horizon_s``. A negative age (a
    setpoint stamped for an instant still to come, ``sim.offboard.SenderClock``) is carried
    back along its velocity and acceleration (``p + v tau + a tau^2 / 2``, ``v + a tau``, the
    same per-axis rules, no jerk). Yaw is kept.
    """
    tau = min(max(age_s, -max_age_s), max_age_s)
    # Plain floats, not numpy on 3-element arrays: this runs on every navigator tick of every
    # vehicle in OFFBOARD (10 % of a flying fleet's CPU as arrays). The same float operations
    # in the same order as ``extrapolate_pva`` (bit-identical, tests/sim/test_sim_setpoint_track).
    pos = np.asarray(sp.position_ned_m, dtype=np.float64).tolist()
    vel = np.asarray(sp.velocity_ned_m_s, dtype=np.float64).tolist()
    acc = np.asarray(sp.acceleration_ned_m_s2, dtype=np.float64).tolist()
    t_out = sp.t_s if t_s is None else t_s
    if tau < 0.0:
        back_p, back_v = [], []
        half = tau * tau / 2.0
        for p, v, a in zip(pos, vel, acc, strict=True):
            a0 = a if math.isfinite(a) else 0.0
            v0 = v if math.isfinite(v) else 0.0
            back_p.append(p + v0 * tau + a0 * half if math.isfinite(p) and math.isfinite(v) else p)
            back_v.append(v + a0 * tau)
        return Setpoint(
            t_out, np.array(back_p), np.array(back_v), np.array(acc), sp.yaw_rad, sp.yaw_rate_rad_s
        )
    if jerk_ned_m_s3 is None:
        jerk = [0.0, 0.0, 0.0]
    else:
        jerk = np.asarray(jerk_ned_m_s3, dtype=np.float64).tolist()
    p1, v1, a1 = _carry(pos, vel, acc, jerk, tau, jerk_horizon_s)
    return Setpoint(t_out, np.array(p1), np.array(v1), np.array(a1), sp.yaw_rad, sp.yaw_rate_rad_s)


def _carry(
    pos: list[float],
    vel: list[float],
    acc: list[float],
    jerk: list[float],
    tau_s: float,
    jerk_tau_s: float,
) -> tuple[list[float], list[float], list[float]]:
    """:func:`extrapolate_pva` on plain floats: the same operations, in the same order."""
    tau = max(tau_s, 0.0)
    t1 = min(tau, max(jerk_tau_s, 0.0))
    t2 = tau - t1
    h1 = t1 * t1 / 2.0
    c1 = t1 * t1 * t1 / 6.0
    h2 = t2 * t2 / 2.0
    out_p, out_v, out_a = [], [], []
    for p, v, a, jk in zip(pos, vel, acc, jerk, strict=True):
        a_fin = math.isfinite(a)
        a0 = a if a_fin else 0.0
        j = jk if (a_fin and math.isfinite(jk)) else 0.0
        v0 = v if math.isfinite(v) else 0.0
        dp = v0 * t1 + a0 * h1 + j * c1
        dv = a0 * t1 + j * h1
        a1 = a0 + j * t1
        dp += (v0 + dv) * t2 + a1 * h2
        dv += a1 * t2
        out_p.append(p + dp if math.isfinite(p) and math.isfinite(v) else p)
        out_v.append(v + dv)
        out_a.append(a + j * t1)
    return out_p, out_v, out_a


class SetpointTrack:
    """The vehicle's setpoint vector between navigator ticks, carried along its feed-forward.

    The vector is ``Vehicle.setpoint_vector``'s 11 entries (p, v, a, yaw, yaw rate). Between
    navigator updates the physics steps read :meth:`at`: ``p + v tau + a tau^2 / 2``,
    ``v + a tau`` (:func:`extrapolate_pva`), plus the offboard jerk estimate for its horizon and
    nothing past the age cap, because a held setpoint makes R_d jump at every update and the
    differenced Omega_d spike (module docstring). ``vector`` None = motors off.
    """

    __slots__ = (
        "_axes",
        "_off",
        "_tail",
        "base_t_s",
        "jerk",
        "jerk_s",
        "max_s",
        "moving",
        "vector",
    )

    def __init__(
        self,
        vector: FloatArray | None,
        base_t_s: float = 0.0,
        jerk: FloatArray | None = None,
        jerk_s: float = 0.0,
        max_s: float = math.inf,
    ) -> None:
        self.vector = vector
        self.base_t_s = base_t_s
        self.jerk = np.zeros(3) if jerk is None else jerk
        self.jerk_s = jerk_s
        self.max_s = max_s
        self._off = np.full(11, math.nan)
        self._axes: tuple[tuple[float, float, float, float, float, float, bool], ...] = ()
        self._tail: list[float] = []
        moving = False
        if vector is not None:
            # :meth:`at` runs on every physics step (500 Hz per vehicle): numpy's per-call cost
            # on 3-element arrays was 16 % of a flying fleet's CPU, so the per-axis rules of
            # :func:`extrapolate_pva` are resolved here once, into plain floats, and ``at``
            # does the same float operations in the same order (bit-identical results, pinned
            # against ``extrapolate_pva`` in tests/sim/test_sim_setpoint_track.py).
            vals = vector.tolist()
            jerk_vals = self.jerk.tolist()
            axes = []
            for i in range(3):
                p, v, a = vals[i], vals[3 + i], vals[6 + i]
                v_fin, a_fin = math.isfinite(v), math.isfinite(a)
                moving = moving or (v_fin and (v != 0.0 or (a_fin and a != 0.0)))
                a0 = a if a_fin else 0.0
                j = jerk_vals[i] if (math.isfinite(jerk_vals[i]) and a_fin) else 0.0
                v0 = v if v_fin else 0.0
                axes.append((p, v, a, a0, j, v0, math.isfinite(p) and v_fin))
            self._axes = tuple(axes)
            self._tail = vals[9:11]
            # NaN counts as moving, as numpy's ``any`` counts it.
            moving = moving or any(x != 0.0 for x in jerk_vals)
        self.moving = moving

    @property
    def motors_on(self) -> bool:
        """Whether the vehicle is commanded at all (False: idle, motors off)."""
        return self.vector is not None

    def at(self, t_s: float) -> FloatArray:
        """The setpoint vector for vehicle time ``t_s`` (NaN everywhere when motors are off).

        Equals ``extrapolate_pva`` of the vector's (p, v, a) with the track's jerk over
        ``min(t_s - base_t_s, max_s)`` (``jerk_s`` of it with the jerk); yaw and yaw rate kept.
        """
        vec = self.vector
        if vec is None:
            return self._off
        if not self.moving:
            return vec
        tau = max(min(t_s - self.base_t_s, self.max_s), 0.0)
        t1 = min(tau, max(self.jerk_s, 0.0))
        t2 = tau - t1
        h1 = t1 * t1 / 2.0
        c1 = t1 * t1 * t1 / 6.0
        h2 = t2 * t2 / 2.0
        pos: list[float] = []
        vel: list[float] = []
        acc: list[float] = []
        for p, v, a, a0, j, v0, move in self._axes:
            dp = v0 * t1 + a0 * h1 + j * c1
            dv = a0 * t1 + j * h1
            a1 = a0 + j * t1
            dp += (v0 + dv) * t2 + a1 * h2
            dv += a1 * t2
            pos.append(p + dp if move else p)
            vel.append(v + dv)
            acc.append(a + j * t1)
        return np.array(pos + vel + acc + self._tail)


@dataclass(frozen=True, slots=True)
class NavOutput:
    """One navigator step: the setpoint (None = motors off), landed state, mission progress."""

    setpoint: Setpoint | None
    landed_state: LandedState
    mission: MissionEvents


class _RtlTask(FlightTask):
    """AUTO.RTL: climb to the return altitude, fly home, (delay), land."""

    def __init__(
        self,
        ctx: NavContext,
        home_ned_m: FloatArray,
        cruise_m_s: float,
        generator: PathGenerator | None,
    ) -> None:
        p = ctx.params
        self.home = home_ned_m.copy()
        self.generator = generator
        self.cruise = cruise_m_s
        return_z = float(home_ned_m[2]) - p.real("RTL_RETURN_ALT")
        self.return_z = min(return_z, float(ctx.position_ned_m[2]))  # never descend to return
        self.phase = "climb"
        self.sub: FlightTask | None = None
        self.delay_until_s: float | None = None
        self.yaw = ctx.yaw_rad
        horizontal = float(np.hypot(*(home_ned_m[:2] - ctx.position_ned_m[:2])))
        if horizontal < max(p.real("NAV_ACC_RAD"), 1.0):
            self.phase = "land"
            self.sub = LandTask(np.array([home_ned_m[0], home_ned_m[1], 0.0]), self.yaw)
        self.landed_state = None

    def update(self, ctx: NavContext) -> Setpoint | None:
        for _ in range(4):
            if self.sub is None:
                self._start_phase(ctx)
            assert self.sub is not None
            sp = self.sub.update(ctx)
            if self.phase == "delay":
                if self.delay_until_s is not None and ctx.t_s >= self.delay_until_s:
                    self.phase, self.sub = "land", None
                    continue
                return sp
            if self.sub.done and self.phase != "land":
                self.phase = {"climb": "return", "return": "delay"}[self.phase]
                self.sub = None
                continue
            self.landed_state = self.sub.landed_state
            return sp
        return None

    def _start_phase(self, ctx: NavContext) -> None:
        p = ctx.params
        here = ctx.position_ned_m.copy()
        if self.phase == "climb":
            target = here.copy()
            target[2] = self.return_z
            if here[2] - self.return_z < 0.5:  # already high enough
                self.phase = "return"
                self._start_phase(ctx)
                return
            path = straight_line_path(
                np.vstack([here, target]),
                p.real("MPC_Z_VEL_MAX_UP"),
                None,
                limits=PathLimits.from_params(p),
            )
            self.sub = PathTask(path, ctx.t_s, self.yaw)
        elif self.phase == "return":
            target = np.array([self.home[0], self.home[1], self.return_z])
            d = target[:2] - here[:2]
            if float(np.hypot(d[0], d[1])) > 2.0:
                self.yaw = math.atan2(float(d[1]), float(d[0]))
            path = make_path(self.generator, np.vstack([here, target]), self.cruise, ctx)
            self.sub = PathTask(path, ctx.t_s, self.yaw)
        elif self.phase == "delay":
            self.sub = HoldTask(np.array([self.home[0], self.home[1], here[2]]), self.yaw)
            self.delay_until_s = ctx.t_s + max(0.0, p.real("RTL_LAND_DELAY"))
        else:
            self.sub = LandTask(np.array([self.home[0], self.home[1], 0.0]), self.yaw)

    @property
    def done(self) -> bool:
        return self.phase == "land" and self.sub is not None and self.sub.done


class Navigator:
    """Mode → flight task → setpoint; owns home, the offboard setpoint and the mission executor.

    Parameters
    ----------
    commander
        The live commander (its params are the vehicle's parameter table).
    origin
        WGS-84 origin of the local NED frame (the EKF origin; home starts there).
    path_generator
        Injected smooth-path generator for the auto modes (None: built-in profile).
    """

    def __init__(
        self, commander: Commander, origin: GeoOrigin, path_generator: PathGenerator | None = None
    ) -> None:
        self.commander = commander
        self.params = commander.params
        self.origin = origin
        self.path_generator = path_generator
        self.home_ned_m = np.zeros(3)
        self.home_valid = True
        self.executor = MissionExecutor(origin, lambda: self.home_ned_m, path_generator)
        self.takeoff_target_amsl_m: float | None = None
        self._task: FlightTask = IdleTask()
        self._mode_epoch = -1
        self._arm_epoch = commander.arm_epoch
        self._mode = commander.mode
        self._yaw_sp: float | None = None
        self._last_t_s: float | None = None
        self._offboard: Setpoint | None = None
        self._offboard_times: deque[float] = deque(maxlen=3)
        self._offboard_arrivals: deque[float] = deque(maxlen=3)
        # Setpoints dated after their arrival (meant for an instant still to come), applied
        # when it comes: (dated s, arrival s, setpoint), in dated order.
        # Up to 20 s of a 50 Hz stream: a simulator frozen for a few wall seconds at a speed
        # factor finds seconds of setpoints stamped ahead (sim.offboard.OWN_CLOCK_AHEAD_MAX_S).
        self._offboard_pending: deque[tuple[float, float, Setpoint]] = deque(maxlen=1024)
        # Arrivals of every setpoint received, applied or pending (the offboard-signal check).
        self._offboard_rx: deque[float] = deque(maxlen=2)
        #: Longest age an offboard setpoint is extrapolated over [vehicle s] (the simulator
        #: raises it at a speed factor, ``sim.offboard.OffboardHandlers``).
        self.offboard_age_max_s = OFFBOARD_EXTRAPOLATION_MAX_S
        self._offboard_intervals: deque[float] = deque(maxlen=9)
        # The median of those intervals, kept with them: it is read on every navigator tick
        # (an ``np.median`` there was 9 % of a flying fleet's CPU) but changes only on arrival.
        self._offboard_period = 0.0
        self._offboard_jerk = np.zeros(3)
        self._reposition: tuple[FloatArray, float, float] | None = None

    # ------------------------------------------------------------------ inputs
    def set_home(self, position_ned_m: FloatArray) -> None:
        """Home = here (PX4 sets it at arming)."""
        self.home_ned_m = np.asarray(position_ned_m, dtype=np.float64).copy()
        self.home_valid = True

    def offboard_setpoint(self, sp: Setpoint, now_s: float, arrival_s: float | None = None) -> None:
        """A SET_POSITION_TARGET_* arrived (already converted to local NED).

        ``now_s`` is the instant the setpoint is dated at (its arrival, or when it was meant
        for, ``sim.offboard.SenderClock``); ``arrival_s`` when it arrived (default ``now_s``),
        which is what the offboard-signal check judges, as PX4 does.

        A setpoint dated after its arrival (a sender on the vehicle's clock that sampled its
        plan ahead) waits and takes over at the first navigator tick at or after its instant
        (:meth:`_promote_offboard`): until then the one for now stays in use. Applied at once,
        it was carried back to now along its velocity and acceleration, clipped at the age
        cap; at a speed factor, where the ground's clock estimate can run 0.2 s ahead, that
        put the reference up to 155 mm off the plan.
        """
        arrival = now_s if arrival_s is None else arrival_s
        self._offboard_rx.append(arrival)
        pending = self._offboard_pending
        while pending and pending[-1][0] >= now_s:
            pending.pop()  # a restarted or re-dated sender: its newer word counts
        if now_s > arrival:
            pending.append((now_s, arrival, sp))
            return
        pending.clear()
        self._apply_offboard(sp, now_s, arrival)

    def _promote_offboard(self, now_s: float) -> None:
        """Apply the waiting setpoints whose instant has come; also the next one when the
        current one is older than the age cap (it would be held: the next is nearer)."""
        pending = self._offboard_pending
        while pending:
            dated, arrival, sp = pending[0]
            current = self._offboard_times[-1] if self._offboard_times else -math.inf
            if dated > now_s and now_s - current <= self.offboard_age_max_s:
                break
            pending.popleft()
            self._apply_offboard(sp, dated, arrival)

    def _apply_offboard(self, sp: Setpoint, now_s: float, arrival_s: float) -> None:
        """Make ``sp`` (dated ``now_s``, arrived ``arrival_s``) the current offboard setpoint.

        Also estimates the stream's period (median of the last intervals) and, on axes where
        this and the previous setpoint both give a position and an acceleration, the jerk
        ``(a_k - a_{k-1}) / interval`` that extrapolates the acceleration for
        ``OFFBOARD_JERK_PERIODS`` periods.
        """
        prev = self._offboard
        jerk = np.zeros(3)
        if self._offboard_times and now_s - self._offboard_times[-1] <= 0.0:
            # Same instant as the previous one (a burst): keep its jerk estimate.
            keep = np.isfinite(sp.position_ned_m) & np.isfinite(sp.acceleration_ned_m_s2)
            jerk = np.where(keep, self._offboard_jerk, 0.0)
        elif self._offboard_times:
            gap = now_s - self._offboard_times[-1]
            if 0.0 < gap <= 0.5:
                self._offboard_intervals.append(gap)
                self._offboard_period = median_of(self._offboard_intervals)
                if prev is not None:
                    # Floor at half the period: two setpoints bunched by the link are not a
                    # sample apart in the sender's time.
                    dt = max(gap, 0.5 * self.offboard_period_s)
                    vel = np.asarray(sp.velocity_ned_m_s)
                    acc = np.asarray(sp.acceleration_ned_m_s2)
                    # Not on a hold (zero/NaN feed-forward): "go there and hold" stays exact.
                    moving = np.isfinite(vel) & ((vel != 0.0) | (acc != 0.0))
                    both = (
                        moving
                        & np.isfinite(sp.position_ned_m)
                        & np.isfinite(acc)
                        & np.isfinite(prev.position_ned_m)
                        & np.isfinite(prev.acceleration_ned_m_s2)
                    )
                    da = acc - prev.acceleration_ned_m_s2
                    jerk = np.where(both, da / dt, 0.0)
            elif gap > 0.5:
                self._offboard_intervals.clear()
                self._offboard_period = 0.0
        self._offboard = sp
        self._offboard_jerk = jerk
        self._offboard_times.append(now_s)
        self._offboard_arrivals.append(arrival_s)

    def offboard_heard(self, arrival_s: float) -> None:
        """A setpoint arrived and was not used (a repeat or a reordered one): the sender is
        alive, which is all the offboard-signal check asks (PX4 counts every arrival)."""
        self._offboard_rx.append(arrival_s)

    @property
    def offboard_last_arrival_s(self) -> float | None:
        """Vehicle time the newest offboard setpoint arrived at (None: none yet)."""
        arrivals = self._offboard_rx
        return arrivals[-1] if arrivals else None

    @property
    def offboard_last_dated_s(self) -> float | None:
        """The latest instant an offboard setpoint received so far is dated at (a waiting one
        included; None: none yet)."""
        if self._offboard_pending:
            return self._offboard_pending[-1][0]
        times = self._offboard_times
        return times[-1] if times else None

    @property
    def offboard_period_s(self) -> float:
        """Median interval of the recent offboard setpoints [s] (0 = unknown)."""
        return self._offboard_period

    @property
    def offboard_jerk_horizon_s(self) -> float:
        """How long after its dated instant the current setpoint's jerk estimate acts: until
        ``OFFBOARD_JERK_PERIODS`` stream periods after it *arrived* (a late next sample then
        still finds a moving acceleration), within the cap.

        Counted from the arrival, not the dated instant: a sender on the vehicle's clock whose
        stream runs late (at a speed factor its setpoints come 20-60 ms of vehicle time after
        the instant they sample) had spent the horizon before its setpoint arrived, and the
        acceleration feed-forward stayed frozen until the next one: 6-8 mm of tracking error
        at 10x on the indoor plan where the reference position itself was exact (1x: 1-3 mm).
        """
        late = 0.0
        if self._offboard_times:
            late = max(0.0, self._offboard_arrivals[-1] - self._offboard_times[-1])
        return min(late + OFFBOARD_JERK_PERIODS * self.offboard_period_s, self.offboard_age_max_s)

    def offboard_extrapolation(self, now_s: float) -> tuple[FloatArray, float, float]:
        """``(jerk, jerk_left_s, left_s)``: the current offboard setpoint's jerk estimate, how
        much longer it may act (one period from arrival) and how much longer the setpoint may be
        extrapolated at all (``OFFBOARD_EXTRAPOLATION_MAX_S`` from arrival)."""
        if not self._offboard_times:
            return np.zeros(3), 0.0, 0.0
        age = now_s - self._offboard_times[-1]
        left = max(0.0, self.offboard_age_max_s - age)
        jerk_left = max(0.0, self.offboard_jerk_horizon_s - age)
        return self._offboard_jerk, jerk_left, left

    def setpoint_track(self, vector: FloatArray, t_s: float) -> SetpointTrack:
        """The track the physics follows until the next tick, from this tick's setpoint vector.

        In OFFBOARD it carries the stream's jerk estimate for ``offboard_jerk_horizon_s`` and
        nothing past the age cap; in the other modes the setpoint's own feed-forward, unbounded
        (the next tick replaces it).
        """
        if self.commander.mode is not FlightMode.OFFBOARD:
            return SetpointTrack(vector, t_s)
        jerk, jerk_s, max_s = self.offboard_extrapolation(t_s)
        acc = vector[6:9].tolist()
        jerk = np.array(
            [j if math.isfinite(a) else 0.0 for j, a in zip(jerk.tolist(), acc, strict=True)]
        )
        return SetpointTrack(vector, t_s, jerk, jerk_s, max_s)

    def offboard_signal(self, now_s: float) -> bool:
        """PX4's offboard-signal check: the last setpoint *arrived* less than COM_OF_LOSS_T ago
        and they come at >= 2 Hz (the last interval between arrivals is below 0.5 s)."""
        arrivals = self._offboard_rx
        if not arrivals:
            return False
        timeout = max(self.params.real("COM_OF_LOSS_T"), 0.05)
        if now_s - arrivals[-1] > timeout:
            return False
        if len(arrivals) >= 2:
            gap = arrivals[-1] - arrivals[-2]
            return gap <= max(0.5, timeout)
        return True

    def reposition(
        self, target_ned_m: FloatArray, speed_m_s: float | None, yaw_rad: float = math.nan
    ) -> None:
        """DO_REPOSITION: fly to ``target`` and hold there (applied in HOLD); ``yaw_rad`` NaN =
        head for the target."""
        self._reposition = (
            np.asarray(target_ned_m, dtype=np.float64).copy(),
            speed_m_s if speed_m_s and speed_m_s > 0 else self.params.real("MPC_XY_CRUISE"),
            yaw_rad,
        )
        self._mode_epoch = -1  # rebuild the HOLD task at the next update

    @property
    def task(self) -> FlightTask:
        """The flight task the current mode runs (rebuilt on every mode entry)."""
        return self._task

    def reset_mode_task(self) -> None:
        """Rebuild the current mode's task at the next update (a new takeoff target, ...)."""
        self._mode_epoch = -1

    # ------------------------------------------------------------------ stepping
    def _takeoff_target(self, ctx: NavContext) -> FloatArray:
        target = ctx.position_ned_m.copy()
        if self.takeoff_target_amsl_m is not None and math.isfinite(self.takeoff_target_amsl_m):
            target[2] = self.origin.alt_amsl_m - self.takeoff_target_amsl_m
        else:
            target[2] = float(self.home_ned_m[2]) - self.params.real("MIS_TAKEOFF_ALT")
        return target

    def _build_task(self, mode: FlightMode, ctx: NavContext) -> FlightTask:
        if mode in HOLD_LIKE:
            if self._reposition is not None and not ctx.landed:
                target, speed, yaw = self._reposition
                self._reposition = None
                path = make_path(
                    self.path_generator, np.vstack([ctx.position_ned_m, target]), speed, ctx
                )
                d = target[:2] - ctx.position_ned_m[:2]
                if not math.isfinite(yaw):
                    yaw = (
                        math.atan2(float(d[1]), float(d[0]))
                        if float(np.hypot(*d)) > 2.0
                        else ctx.yaw_rad
                    )
                return PathTask(path, ctx.t_s, yaw)
            self._reposition = None
            if ctx.landed:
                return IdleTask()
            return HoldTask(HoldTask.stopping_point(ctx), ctx.yaw_rad)
        if mode is FlightMode.TAKEOFF:
            if not ctx.armed:
                return IdleTask()
            target = self._takeoff_target(ctx)
            if not ctx.landed and ctx.position_ned_m[2] <= target[2] + 0.3:
                return HoldTask(ctx.position_ned_m, ctx.yaw_rad)  # already high enough
            return TakeoffTask(ctx, target, ctx.yaw_rad)
        if mode is FlightMode.LAND:
            if ctx.landed:
                return IdleTask()
            return LandTask(ctx.position_ned_m, ctx.yaw_rad)
        if mode is FlightMode.RTL:
            if ctx.landed:
                return IdleTask()
            cruise = self.executor.speed_override_m_s or self.params.real("MPC_XY_CRUISE")
            return _RtlTask(ctx, self.home_ned_m, cruise, self.path_generator)
        return IdleTask()

    def update(self, ctx: NavContext) -> NavOutput:
        """One navigator step at ``ctx.t_s``."""
        cmd = self.commander
        dt = 0.0 if self._last_t_s is None else max(0.0, ctx.t_s - self._last_t_s)
        self._last_t_s = ctx.t_s
        self._promote_offboard(ctx.t_s)
        mode = cmd.mode
        entered = cmd.mode_epoch != self._mode_epoch
        rearmed = cmd.arm_epoch != self._arm_epoch
        if entered or rearmed:
            if self._mode is FlightMode.MISSION and mode is not FlightMode.MISSION:
                self.executor.pause()
            if mode is FlightMode.MISSION and (entered or rearmed):
                self.executor.on_enter()
            self._mode_epoch = cmd.mode_epoch
            self._arm_epoch = cmd.arm_epoch
            self._mode = mode
            if mode is not FlightMode.MISSION and mode is not FlightMode.OFFBOARD:
                self._task = self._build_task(mode, ctx)
            self._yaw_sp = ctx.yaw_rad
        events = MissionEvents()
        if not ctx.armed:
            self._yaw_sp = ctx.yaw_rad
            if mode is FlightMode.MISSION:
                _, events = self.executor.update(ctx)
            state = LandedState.ON_GROUND if ctx.landed else LandedState.IN_AIR
            return NavOutput(None, state, events)
        if mode is FlightMode.OFFBOARD:
            return NavOutput(self._offboard_output(ctx, dt), self._landed_state(None, ctx), events)
        if mode is FlightMode.MISSION:
            self._task, events = self.executor.update(ctx)
            if events.request_rtl:
                cmd.force_mode(FlightMode.RTL, ctx.t_s)
        # A landed vehicle whose task is idle (e.g. after LAND) gets a fresh task if re-armed.
        sp = self._task.update(ctx)
        if mode is FlightMode.TAKEOFF and self._task.done:
            cmd.force_mode(FlightMode.HOLD, ctx.t_s)
        if mode in HOLD_LIKE and isinstance(self._task, PathTask) and self._task.done:
            self._task = HoldTask(self._task.end_ned_m, self._task.yaw_rad)
        return NavOutput(self._slew_yaw(sp, ctx, dt), self._landed_state(self._task, ctx), events)

    def _landed_state(self, task: FlightTask | None, ctx: NavContext) -> LandedState:
        hint = task.landed_state if task is not None else None
        if hint is LandedState.TAKEOFF and ctx.landed:
            return LandedState.TAKEOFF
        if hint is not None:
            return hint
        return LandedState.ON_GROUND if ctx.landed else LandedState.IN_AIR

    def _slew_yaw(self, sp: Setpoint | None, ctx: NavContext, dt: float) -> Setpoint | None:
        if sp is None:
            self._yaw_sp = ctx.yaw_rad
            return None
        target = sp.yaw_rad if math.isfinite(sp.yaw_rad) else ctx.yaw_rad
        if self._yaw_sp is None:
            self._yaw_sp = ctx.yaw_rad
        max_step = math.radians(self.params.real("MPC_YAWRAUTO_MAX")) * dt
        err = wrap_pi(target - self._yaw_sp)
        self._yaw_sp = wrap_pi(self._yaw_sp + max(-max_step, min(max_step, err)))
        return Setpoint(
            sp.t_s,
            sp.position_ned_m,
            sp.velocity_ned_m_s,
            sp.acceleration_ned_m_s2,
            self._yaw_sp,
            math.nan,
        )

    def _offboard_output(self, ctx: NavContext, dt: float) -> Setpoint | None:
        sp = self._offboard
        if sp is None:
            return HoldTask(ctx.position_ned_m, ctx.yaw_rad).update(ctx)
        yaw = sp.yaw_rad
        if not math.isfinite(yaw):
            if self._yaw_sp is None:
                self._yaw_sp = ctx.yaw_rad
            if math.isfinite(sp.yaw_rate_rad_s):
                self._yaw_sp = wrap_pi(self._yaw_sp + sp.yaw_rate_rad_s * dt)
            yaw = self._yaw_sp
        else:
            self._yaw_sp = yaw
        age = ctx.t_s - self._offboard_times[-1] if self._offboard_times else 0.0
        out = extrapolate_setpoint(
            sp,
            age,
            ctx.t_s,
            self._offboard_jerk,
            self.offboard_jerk_horizon_s,
            self.offboard_age_max_s,
        )
        return Setpoint(
            ctx.t_s,
            out.position_ned_m,
            out.velocity_ned_m_s,
            out.acceleration_ned_m_s2,
            yaw,
            sp.yaw_rate_rad_s,
        )
