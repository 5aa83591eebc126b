"""The physics runner: steps the vehicle model at ``rate_hz``, paced to wall clock × ``speed``.

It owns the model (``sim.vehicle.Vehicle``, built with the gains of the parameter table) and the
vehicle clock. Every ``rate_hz / nav_rate_hz`` steps it ticks the flight core and publishes a
:class:`sim.snapshot.Snapshot` (kept in a short ring, so a late stream slot is still sent with the
sample of its own time); between ticks each step follows the core's setpoint track. A failure of
the model (``SimError``) rebuilds it on the ground and forces a disarm; a navigator error holds
where the vehicle is. Everything is counted; the runner never touches a socket.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from links.messages import FlightMode, Setpoint
from sim.counters import Counters
from sim.errors import SimError
from sim.flight_core import FlightCore
from sim.mailbox import Mailbox
from sim.params import ParamTable
from sim.snapshot import Snapshot, TruthSample, euler_from_q

Position = tuple[float, float, float]
VehicleFactory = Callable[[Position, float], Any]

#: Vehicle seconds the physics may run past the io thread's last pass: further, and it waits
#: for the io thread (a CPU-starved process otherwise flies on messages nobody handled).
IO_LAG_MAX_S = 0.1

#: At a speed factor, in OFFBOARD, the physics waits for the next setpoint once the newest is
#: this old [vehicle s], or half the navigator's extrapolation cap if that is less (the wait
#: must begin while the setpoint is still extrapolated, not after it froze) ...
STREAM_WAIT_AFTER_S = 0.25
#: ... for at most this long [wall s]; then it runs on (a sender that stopped meets the
#: offboard-loss failsafe, COM_OF_LOSS_T, as it would at 1x).
STREAM_WAIT_MAX_WALL_S = 2.0

#: How often a waiting physics pass looks again [wall s].
LOCKSTEP_POLL_S = 0.0005

#: Thrust of the x500 (4 × 8.55 N), for a model that does not say its own.
DEFAULT_THRUST_MAX_N = 4.0 * 8.55


def default_vehicle_factory(
    params: ParamTable,
    *,
    airframe: str,
    rate_hz: float,
    wind_ned_m_s: tuple[float, float, float],
    gust_std_m_s: float,
    seed: int,
) -> VehicleFactory:
    """Builds ``sim.vehicle.Vehicle`` with the position/velocity gains SIM_POS_P / SIM_VEL_P.

    The gains are read when the model is built (the runner rebuilds it after a PARAM_SET of
    either, at the next disarmed rest), clamped to their documented range (PX4 accepts any value
    on the wire). A table without them is a configuration error, raised as :class:`SimError`.
    """
    from sim.airframes import load_airframe
    from sim.control.gains import ControllerGains
    from sim.vehicle import Vehicle
    from sim.vehicle_types import Disturbances

    frame = load_airframe(airframe)
    dist = None
    if any(w != 0.0 for w in wind_ned_m_s) or gust_std_m_s > 0.0:
        dist = Disturbances(wind_ned_m_s=wind_ned_m_s, gust_std_m_s=gust_std_m_s)

    def build(position_ned_m: Position, yaw_rad: float) -> Any:
        g0 = ControllerGains.for_airframe(frame)
        m = frame.mass_kg
        try:
            sp, sv = params.spec("SIM_POS_P"), params.spec("SIM_VEL_P")
            kp = min(max(params.real("SIM_POS_P"), sp.min_value), sp.max_value) * m
            kv = min(max(params.real("SIM_VEL_P"), sv.min_value), sv.max_value) * m
        except KeyError as err:
            raise SimError(
                f"parameter {err} is missing from the table: the controller gains cannot be set"
            ) from None
        gains = replace(g0, position_gain_n_m=(kp,) * 3, velocity_gain_n_s_m=(kv,) * 3)
        return Vehicle(
            frame,
            rate_hz=rate_hz,
            disturbances=dist,
            seed=seed,
            position_ned_m=position_ned_m,
            yaw_rad=yaw_rad,
            gains=gains,
        )

    return build


class PhysicsRunner:
    """The physics thread's state and loop.

    Parameters
    ----------
    core
        The flight core ticked at the navigator rate.
    factory
        Builds the model at a position and heading.
    lock
        The vehicle lock, held for each step (handlers hold it too).
    counters
        Where ``physics_*`` and ``nav_errors`` are counted.
    """

    def __init__(
        self,
        core: FlightCore,
        factory: VehicleFactory,
        *,
        start_ned_m: Position,
        start_yaw_rad: float,
        rate_hz: float,
        nav_rate_hz: float,
        truth_rate_hz: float,
        speed: float,
        lock: threading.RLock,
        counters: Counters,
        record_truth: bool,
    ) -> None:
        self.core = core
        self._factory = factory
        self._lock = lock
        self.counters = counters
        self.speed = speed
        # Compile (or load from numba's cache) the physics kernel before anything is timed.
        warm = factory((0.0, 0.0, -5.0), 0.0)
        warm.step(Setpoint.hold(np.array([0.0, 0.0, -5.0]), 0.0))
        self.vehicle: Any = factory(start_ned_m, start_yaw_rad)
        self.thrust_max_newton = self._thrust_max(self.vehicle)
        self.dt_s = float(self.vehicle.dt_s)
        self._nav_every = max(1, round(rate_hz / nav_rate_hz))
        self._truth_every = max(1, round(rate_hz / truth_rate_hz))
        self._record_truth = record_truth
        self._step_count = 0
        self.state = self.vehicle.state
        self.sim_t_s = float(self.state.t_s)
        self._wall0 = time.monotonic()
        #: Ground truth for ``--log``, drained by the io thread (overflow counted).
        self.truth: Mailbox[TruthSample] = Mailbox(1024)
        self.last_error = ""
        #: Vehicle time of the io thread's last pass (None: no io thread, the physics runs free).
        self.io_t_s: float | None = None
        # The offboard setpoint arrival already waited for, and since when (wall s).
        self._waited_arrival: float | None = None
        self._wait_since = 0.0
        self.snap = core.snapshot(self.state, self.thrust_max_newton)
        self._ring: deque[Snapshot] = deque([self.snap], maxlen=64)

    # ------------------------------------------------------------------ model
    def _build(self, position_ned_m: Position, yaw_rad: float) -> None:
        self.vehicle = self._factory(position_ned_m, yaw_rad)
        self.thrust_max_newton = self._thrust_max(self.vehicle)

    def _thrust_max(self, vehicle: Any) -> float:
        airframe = getattr(vehicle, "airframe", None)
        if airframe is None:
            # A model that does not describe itself: the throttle in VFR_HUD uses the x500's.
            self.counters.inc("model_without_airframe")
            return DEFAULT_THRUST_MAX_N
        return float(airframe.rotor_thrust_max_newton) * len(airframe.rotor_positions_frd_m)

    def publish(self) -> None:
        """Publish a snapshot of now (call with the lock held)."""
        self.snap = self.core.snapshot(self.state, self.thrust_max_newton)
        self._ring.append(self.snap)

    @property
    def steps(self) -> int:
        """Physics steps run (written by the stepping thread under the lock, read anywhere)."""
        return self._step_count

    def refresh(self) -> None:
        """Rebuild the current snapshot between ticks (a new home, a new mission; lock held)."""
        self.snap = self.core.snapshot(self.state, self.thrust_max_newton)

    def recent(self) -> tuple[Snapshot, ...]:
        """The recent navigator-rate snapshots, oldest first."""
        with self._lock:
            return tuple(self._ring)

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """One physics step (and, every ``nav_every`` steps, the flight core's tick)."""
        with self._lock:
            core = self.core
            if self._step_count % self._nav_every == 0:
                # The full state (fresh arrays) only at the navigator rate: reading it every
                # step made garbage whose collection stalled the loop.
                s = self.state = self.vehicle.state
                self.sim_t_s = s.t_s
                try:
                    if core.tick(s, self.vehicle, self.dt_s * self._nav_every):
                        p = s.position_ned_m
                        _, _, yaw = euler_from_q(s.attitude_q_wxyz)
                        self._build((float(p[0]), float(p[1]), float(p[2])), yaw)
                    self.publish()
                except (ValueError, ArithmeticError, IndexError) as err:
                    # A bug or an unforeseen input must not stop the physics: hold here.
                    self.counters.inc("nav_errors")
                    self.last_error = f"navigator: {type(err).__name__}: {err}"
                    core.fallback_hold(s, self.vehicle)
            track = core.track
            try:
                self.vehicle.step_vector(track.at(self.sim_t_s), track.motors_on)
                self.sim_t_s += self.dt_s
            except SimError as err:
                self._failure(err)
            self._step_count += 1
            if self._record_truth and self._step_count % self._truth_every == 0:
                self.state = self.vehicle.state
                self.truth.append(core.truth_sample(self.state))

    def _failure(self, err: SimError) -> None:
        self.counters.inc("physics_errors")
        s = self.state
        self._build((float(s.position_ned_m[0]), float(s.position_ned_m[1]), 0.0), 0.0)
        self.core.physics_failure(err, s.t_s)
        self.state = self.vehicle.state
        self.sim_t_s = self.state.t_s

    # ------------------------------------------------------------------ pacing
    def restart_clock(self) -> None:
        """Align the wall clock with the vehicle clock (before the loop starts)."""
        self._wall0 = time.monotonic() - self.sim_t_s / self.speed

    def _waiting_for_stream(self) -> bool:
        """At a speed factor, in OFFBOARD: hold the clock for the offboard sender.

        A lockstep simulation waits for the slowest participant of the loop; in OFFBOARD the
        ground station streaming setpoints is one. At ``--speed K`` a ground-station stall of
        ``d`` wall seconds is ``K d`` seconds without setpoints for the vehicle: 0.1 s of OS
        scheduling on a loaded machine at 10x meets COM_OF_LOSS_T (1 s), and the survey flight
        failed with "offboard signal lost" while its ground station had streamed without a
        gap of its own clock. So once the newest setpoint is ``STREAM_WAIT_AFTER_S`` old (or
        half the extrapolation cap) the physics waits for the next one, at most
        ``STREAM_WAIT_MAX_WALL_S`` per setpoint (a sender that really stopped still meets the
        failsafe). Not at 1x or slower: there
        the vehicle keeps real time, as a real one does.
        """
        if self.speed <= 1.0:
            return False
        core = self.core
        # The newest setpoint's dated instant, not its arrival: a setpoint stamped 0.1 s before
        # it arrived (a ground station that stalled) is as stale as if it had come then.
        last = core.navigator.offboard_last_dated_s
        fresh = (
            last is None
            or core.commander.mode is not FlightMode.OFFBOARD
            or self.sim_t_s - last
            <= min(STREAM_WAIT_AFTER_S, 0.5 * core.navigator.offboard_age_max_s)
            or self._waited_arrival == last
        )
        now = time.monotonic()
        if not fresh:
            if self._wait_since == 0.0:
                self._wait_since = now
            if now - self._wait_since < STREAM_WAIT_MAX_WALL_S:
                return True
            self._waited_arrival = last  # waited long enough for this one: run on
        if self._wait_since != 0.0:
            self._wait_since = 0.0
            self.restart_clock()  # the wait is not a debt to catch up
        return False

    def loop(self, stop: threading.Event) -> None:
        """The physics thread: step to wall time × speed until ``stop``; never dies silently."""
        while not stop.is_set():
            delay = self.lockstep_pass()
            if delay > 0:
                stop.wait(min(delay, 0.01))
            else:
                time.sleep(0)  # behind: still let the io thread in (it waits on the GIL)

    def lockstep_pass(self) -> float:
        """One pass of the physics thread, lockstep included; the wall seconds until the next
        pass is due (0: behind, run again after yielding the interpreter).

        Waits (returns ``LOCKSTEP_POLL_S`` without stepping) while the physics is more than
        ``IO_LAG_MAX_S`` past the io side's last pass or waits for the offboard stream
        (:meth:`_waiting_for_stream`); otherwise steps at most one navigator tick
        (:meth:`advance`). The vehicle's own thread (:meth:`loop`) and the fleet's shared one
        (``sim.fleet``) both run this, so a fleet vehicle keeps the same lockstep.
        """
        io_t = self.io_t_s
        if io_t is not None and self.sim_t_s - io_t > IO_LAG_MAX_S:
            # Lockstep with the io thread, as a lockstep simulator waits for its autopilot:
            # at a speed factor on a loaded machine the OS may run this thread alone for
            # many ticks, and setpoints would go unhandled (the offboard signal "lost").
            return LOCKSTEP_POLL_S
        if self._waiting_for_stream():
            return LOCKSTEP_POLL_S
        # One navigator tick per pass: between passes the io thread gets the interpreter, so
        # a simulator that cannot keep its speed factor still handles every message within a
        # tick of vehicle time instead of a 200-step burst (0.4 s).
        return self.advance(self._nav_every)

    def advance(self, max_steps: int = 200) -> float:
        """Step to wall time × speed now (at most ``max_steps`` steps); the wall seconds until
        the next step is due. No lockstep: :meth:`lockstep_pass` adds it."""
        h = self.dt_s
        target_t = (time.monotonic() - self._wall0) * self.speed
        n = 0
        pause = 0.0
        while self.sim_t_s + 0.5 * h < target_t and n < max_steps:
            try:
                self.step()
            except Exception as err:  # counted and reported: the loop must go on
                self.counters.inc("physics_errors")
                self.last_error = f"physics: {type(err).__name__}: {err}"
                pause = 0.01
                break
            n += 1
        behind_s = target_t - self.sim_t_s
        if behind_s > 2.0 * h:
            self.counters.inc("physics_late_steps")
        if behind_s > 0.25 * self.speed:
            # Cannot keep up: drop the debt instead of running faster than real time later.
            self.counters.inc("physics_resyncs")
            self.restart_clock()
        delay = self._wall0 + (self.sim_t_s + h) / self.speed - time.monotonic()
        return max(delay, pause)
