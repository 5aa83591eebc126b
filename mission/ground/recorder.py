"""The flight record: what the vehicle did against the plan, measured on the vehicle's clock.

Three threads meet here, so everything is behind one lock: the rx thread calls
:meth:`FlightRecorder.on_state` for each LOCAL_POSITION_NED (tracking error, flown points, armed
time, energy, peak thrust) and logs the state; the setpoint streamer asks
:meth:`FlightRecorder.next_setpoint`; the session's thread sets the phase, the playback start and
the mission range, and reads :meth:`view` (status line) and :meth:`summary` (the end figures).

Tracking error (offboard): each sample is compared with the plan at that sample's own
``time_boot_ms`` minus the playback start, so link latency does not count as error. Mission: the
distance to the planned path (the trajectory's polyline), and the closest approach per waypoint.

Every figure is folded in as the samples come (counts, sums of squares, maxima, minima), so a
one-hour flight holds no more than a one-minute one (no list grows with the flight).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from links.log import McapLogger
from mission.ground.dialect import dialect_for
from mission.ground.metrics import PolylineDistance, path_deviation_m
from mission.ground.plansource import PlanTrajectory, as_plan_trajectory
from mission.ground.types import FlightSummary
from mission.types import Trajectory

if TYPE_CHECKING:
    from mission.ground.link import Telemetry

FloatArray = NDArray[np.float64]
Setpoint = tuple[FloatArray, FloatArray, FloatArray, float]

__all__ = ["FlightRecorder", "RecorderView"]


@dataclass(frozen=True, slots=True)
class RecorderView:
    """What the status line shows of the record."""

    phase: str
    t0_vehicle_s: float | None
    last_error_m: float


#: Farthest the stream runs past the latest vehicle time heard when nothing more is heard
#: [vehicle s]: the clock estimate's own extrapolation (``link.EXTRAPOLATE_MAX_S``) plus the
#: largest sampling lead (``link.LEAD_MAX_S``), as far as a normal setpoint ever goes.
FALLBACK_AHEAD_MAX_S = 0.5
#: A vehicle heard more than this past the newest instant streamed re-times the plan
#: (``FlightRecorder.sample_instant``) [vehicle s].
RETIME_AFTER_S = 0.25


class FlightRecorder:
    """The record of one flight (thread-safe; see the module docstring)."""

    def __init__(self, trajectory: Trajectory | PlanTrajectory, waypoints_ned_m: FloatArray,
                 mode: str, logger: McapLogger) -> None:  # fmt: skip
        self._lock = threading.Lock()
        self.mode = mode
        self.logger = logger
        self._phase = "connecting"
        self._traj = as_plan_trajectory(trajectory)
        self._waypoints = np.asarray(waypoints_ned_m, dtype=np.float64)
        self._t0: float | None = None  # playback start on the vehicle's clock
        self._mission_range: tuple[int, int] | None = None
        self._setpoint: Setpoint | None = None
        self._last_instant = -math.inf
        self._last_sent_wall_s = -math.inf
        # Folded figures: (count, sum of squares, max) of the errors; the first and last
        # tracking sample's vehicle time; the largest distance to the waypoint legs; the
        # closest approach to each waypoint.
        self._err_n, self._err_sq, self._err_max = 0, 0.0, math.nan
        self._track_first_s: float | None = None
        self._track_last_s: float | None = None
        self._flight_n = 0
        self._legs_max = math.nan
        self._miss = np.full(self._waypoints.shape[0], math.inf)
        self._armed_n = 0
        self._path_distance: PolylineDistance | None = None
        self._armed_since_s: float | None = None
        self._armed_time_s = 0.0
        self._energy_j = 0.0
        self._energy_last_s: float | None = None
        self._peak_thrust = math.nan
        self._last_error_m = math.nan

    # ---- the session's thread ------------------------------------------------------------
    @property
    def phase(self) -> str:
        with self._lock:
            return self._phase

    @phase.setter
    def phase(self, value: str) -> None:
        with self._lock:
            self._phase = value

    @property
    def trajectory(self) -> PlanTrajectory:
        with self._lock:
            return self._traj

    @property
    def waypoints_ned_m(self) -> FloatArray:
        with self._lock:
            return self._waypoints

    def move_plan(self, trajectory: PlanTrajectory, waypoints_ned_m: FloatArray) -> None:
        """The plan expressed in the vehicle's frame (before anything is flown)."""
        with self._lock:
            self._traj = trajectory
            self._waypoints = np.asarray(waypoints_ned_m, dtype=np.float64)
            self._miss = np.full(self._waypoints.shape[0], math.inf)
            self._path_distance = None

    def start_playback(self, t0_vehicle_s: float) -> float:
        """The trajectory (or the mission) starts now on the vehicle's clock; returns the start
        used.

        Offboard, the start is never before the last instant already streamed: those instants
        were sampled one lead ahead and carry the held setpoint. Started at the clock estimate
        itself, the first lead of the trajectory (0.3-0.5 s at --speed 100) was flown as a hold
        at the first waypoint, and the vehicle, applying each setpoint at its instant, lagged
        the plan by up to 31 mm there (75 mm RMS over the first eighth).
        """
        # The mission's path index is built here, on the session's thread, not by the rx
        # thread at the first sample (a 360 000-sample path takes ~0.1 s).
        index = None
        if self.mode == "mission" and self._path_distance is None:
            index = PolylineDistance(self.trajectory.path_ned_m())
        with self._lock:
            t0 = t0_vehicle_s
            if self.mode == "offboard" and math.isfinite(self._last_instant):
                t0 = max(t0, self._last_instant)
            self._t0 = t0
            if index is not None and self._path_distance is None:
                self._path_distance = index
        return t0

    def set_mission_range(self, first: int, end: int) -> None:
        """Mission seqs [first, end) during which the path deviation is measured."""
        with self._lock:
            self._mission_range = (first, end)

    def hold_setpoint(self, setpoint: Setpoint) -> None:
        """The setpoint streamed until the playback starts."""
        with self._lock:
            self._setpoint = setpoint

    def view(self) -> RecorderView:
        with self._lock:
            return RecorderView(self._phase, self._t0, self._last_error_m)

    def tracking_span_s(self) -> float | None:
        """Vehicle seconds between the first and the last tracking sample (None: no sample)."""
        with self._lock:
            a, b = self._track_first_s, self._track_last_s
        return None if a is None or b is None else b - a

    # ---- the streamer's thread -----------------------------------------------------------
    def sample_instant(
        self,
        t_vehicle_s: float,
        period_s: float,
        now_wall_s: float,
        max_gap_wall_s: float,
        heard_vehicle_s: float = math.nan,
    ) -> float:
        """The vehicle-clock instant the next setpoint samples, on a grid of ``period_s``.

        The stream is at ``1 / period_s`` of vehicle time exactly: the first instant is
        ``t_vehicle_s``, then each one ``period_s`` after the previous (several periods at once
        when the clock estimate jumped a little, never backwards); NaN when none is due yet, so
        the streamer, ticking faster on the wall clock, sends nothing. The stream never pauses
        for more than ``max_gap_wall_s`` of wall time: a clock estimate that stopped (nothing
        heard from the vehicle for a moment) must not stop the setpoints, or the vehicle's
        offboard-loss failsafe would act on a downlink gap; the next instant is then sent
        anyway, but never more than ``FALLBACK_AHEAD_MAX_S`` past ``heard_vehicle_s`` (the
        latest vehicle time heard): past that the newest instant is sent again (the same
        stamp and content, as MAVSDK's offboard plugin repeats its last setpoint). A vehicle
        that is silent because it stopped (a simulator frozen for seconds at a speed factor)
        must not find the plan played seconds ahead of its clock when it runs again: PX4
        dates setpoints at arrival, and in issue 12's hour the built-in vehicle did the same
        with setpoints 1.35 s ahead, 9 m of reference error.

        Offboard, during the trajectory, a vehicle heard more than ``RETIME_AFTER_S`` past the
        newest instant streamed (the stream was held while the vehicle flew on: a downlink gap
        ended, or this process stalled at 1x; at a speed factor the built-in vehicle waits for
        the stream instead, ``sim.runner``) re-times the plan instead of skipping it: the
        playback start moves by the instants not streamed, so the stream goes on from the
        instant it had reached. Judged on the vehicle time heard, not the estimate: right after
        a stall of this process the estimate is extrapolated 0.25 s ahead of what was heard,
        and re-timing on it moved the plan under a vehicle that had waited. The vehicle held
        the newest setpoint meanwhile (PX4 holds its last setpoint; so does the
        built-in vehicle past its extrapolation cap); jumping to the current instant would
        command a step of the whole gap's path (at 10x a 0.3 s gap of 7 m/s is 20 m), which
        the vehicle would chase at full tilt, outside the plan's MPC_* limits. The flight
        takes that much longer; the tracking figures follow the re-timed plan. NaN while the
        clock is not known.
        """
        retimed = 0.0
        with self._lock:
            last = self._last_instant
            if not math.isfinite(last):
                if not math.isfinite(t_vehicle_s):
                    return math.nan
                due = 1
                self._last_instant = t_vehicle_s - period_s
            elif math.isfinite(t_vehicle_s):
                due = math.floor((t_vehicle_s - last) / period_s + 1e-9)
            else:
                due = 0
            if due < 1:
                if now_wall_s - self._last_sent_wall_s <= max_gap_wall_s:
                    return math.nan
                due = 1
                if math.isfinite(heard_vehicle_s) and (
                    self._last_instant + period_s > heard_vehicle_s + FALLBACK_AHEAD_MAX_S
                ):
                    due = 0  # the newest instant again: the stream lives, the plan waits
            elif (
                heard_vehicle_s - self._last_instant > RETIME_AFTER_S
                and self._playing(self._last_instant)
            ):
                assert self._t0 is not None
                # The stamp goes to the vehicle's instant (due periods on); the plan's clock
                # only one period: the content continues where the stream was.
                retimed = (due - 1) * period_s
                self._t0 += retimed
            self._last_instant += due * period_s
            self._last_sent_wall_s = now_wall_s
            out = self._last_instant
        if retimed:
            self.logger.log_text(
                None,
                f"setpoint stream held {retimed:.2f} s of vehicle time (the vehicle was heard "
                "past it): the plan is re-timed and goes on from the instant it had reached",
                "warning",
            )
        return out

    def _playing(self, t_vehicle_s: float) -> bool:
        """Offboard, inside the trajectory at ``t_vehicle_s`` (lock held)."""
        t0 = self._t0
        return (
            self.mode == "offboard"
            and t0 is not None
            and 0.0 <= t_vehicle_s - t0 < self._traj.duration_s
        )

    @property
    def playback_start_s(self) -> float | None:
        """The playback start on the vehicle's clock (moved by re-timing), None before it."""
        with self._lock:
            return self._t0

    def next_setpoint(self, t_vehicle_s: float) -> Setpoint | None:
        """The setpoint for vehicle time ``t_vehicle_s``: the plan once playing (zero velocity
        and acceleration after its end), else the held one."""
        with self._lock:
            t0, traj = self._t0, self._traj
            if self.mode == "offboard" and t0 is not None and math.isfinite(t_vehicle_s):
                sample = traj.at(t_vehicle_s - t0)
                if sample is not None:
                    p, v, a, yaw = sample
                    if t_vehicle_s - t0 > traj.duration_s:
                        v = a = np.zeros(3)
                    self._setpoint = (p, v, a, yaw)
            return self._setpoint

    # ---- the rx thread -------------------------------------------------------------------
    def on_state(self, tel: Telemetry, msg: Any) -> None:
        """Fold one LOCAL_POSITION_NED in and log the state (rx thread; it owns ``tel``)."""
        t_s = msg.time_boot_ms * 1e-3
        p = np.array([msg.x, msg.y, msg.z])
        err: float | None = None
        sp_pos = None
        with self._lock:
            phase, traj = self._phase, self._traj
            if self._t0 is not None and self.mode == "offboard":
                tt = t_s - self._t0
                sample = traj.at(tt) if 0.0 <= tt <= traj.duration_s else None
                if sample is not None:
                    ref = sample[0]
                    err = float(np.linalg.norm(p - ref))
                    self._fold_error(err)
                    if self._track_first_s is None:
                        self._track_first_s = t_s
                    self._track_last_s = t_s
                    sp_pos = ref
            rng = self._mission_range
            in_mission = (
                phase == "mission" and rng is not None and rng[0] <= tel.mission_seq < rng[1]
            )
            if (phase in ("trajectory", "hold") or in_mission) and tel.armed:
                self._flight_n += 1
                if self._waypoints.shape[0]:
                    legs = float(path_deviation_m(p[None, :], self._waypoints)[0])
                    self._legs_max = legs if not legs <= self._legs_max else self._legs_max
                if self.mode == "mission":
                    if self._path_distance is None:
                        self._path_distance = PolylineDistance(traj.path_ned_m())
                    err = self._path_distance(p)
                    self._fold_error(err)
            if tel.armed and phase in ("trajectory", "hold", "mission", "landing"):
                self._armed_n += 1
                if self._miss.size:
                    np.minimum(
                        self._miss, np.linalg.norm(self._waypoints - p, axis=1), out=self._miss
                    )
            if err is not None:
                self._last_error_m = err
            self._fold_armed_time_and_energy(tel, t_s)
            if math.isfinite(tel.thrust_newton):
                self._peak_thrust = (
                    tel.thrust_newton
                    if math.isnan(self._peak_thrust)
                    else max(self._peak_thrust, tel.thrust_newton)
                )
            if self._setpoint is not None and sp_pos is None:
                sp_pos = self._setpoint[0]
        self.logger.log_state(
            int(msg.time_boot_ms) * 1_000_000,
            position_ned_m=p,
            velocity_ned_m_s=(msg.vx, msg.vy, msg.vz),
            attitude_q_wxyz=tel.attitude_q_wxyz,
            mode=dialect_for(tel.autopilot).mode_name(tel),
            armed=tel.armed,
            thrust_newton=tel.thrust_newton if math.isfinite(tel.thrust_newton) else None,
            battery_remaining_pct=tel.battery_pct if math.isfinite(tel.battery_pct) else None,
            setpoint_position_ned_m=sp_pos,
            tracking_error_m=err,
        )

    def _fold_error(self, err: float) -> None:
        self._err_n += 1
        self._err_sq += err * err
        self._err_max = err if not err <= self._err_max else self._err_max

    def _fold_armed_time_and_energy(self, tel: Telemetry, t_s: float) -> None:
        # Armed time and battery energy, on the vehicle's clock.
        if tel.armed:
            if self._armed_since_s is None:
                self._armed_since_s = t_s
            if self._energy_last_s is not None and math.isfinite(tel.voltage_v * tel.current_a):
                self._energy_j += (
                    tel.voltage_v * tel.current_a * max(0.0, t_s - self._energy_last_s)
                )
            self._energy_last_s = t_s
        elif self._armed_since_s is not None:
            self._armed_time_s += t_s - self._armed_since_s
            self._armed_since_s = None
            self._energy_last_s = None

    # ---- the end -------------------------------------------------------------------------
    def summary(
        self,
        outcome: str,
        tel: Telemetry,
        *,
        planned_trajectory: Trajectory | PlanTrajectory,
        autopilot: str,
        streamer_stats: tuple[int, float, float],
        log_path: str,
        mission_items: int | None,
    ) -> FlightSummary:
        """The end-of-flight figures from the record and a telemetry snapshot."""
        with self._lock:
            armed_since, armed_time = self._armed_since_s, self._armed_time_s
            n, sq, mx = self._err_n, self._err_sq, self._err_max
            legs = self._legs_max if self._flight_n else math.nan
            miss = tuple(float(m) for m in self._miss) if self._armed_n else ()
            peak, energy = self._peak_thrust, self._energy_j
        if armed_since is not None and math.isfinite(tel.position_time_s):
            flight_time = armed_time + tel.position_time_s - armed_since
        else:
            flight_time = armed_time
        # Offboard: against the trajectory at each sample's time (it was commanded); mission:
        # the distance to the planned path; both folded in by on_state.
        if math.isfinite(peak):
            thrust, source = peak, "reported by the vehicle"
        else:
            thrust = as_plan_trajectory(planned_trajectory).peak_thrust_newton
            source = "planned; the vehicle reports no thrust"
        sent, rate, p99 = streamer_stats
        return FlightSummary(
            mode=self.mode,
            autopilot=autopilot,
            outcome=outcome,
            flight_time_s=float(flight_time),
            rms_tracking_error_m=math.sqrt(sq / n) if n else math.nan,
            max_tracking_error_m=float(mx) if n else math.nan,
            max_path_deviation_m=float(legs),
            waypoint_miss_m=miss,
            tracking_samples=int(n),
            peak_thrust_newton=float(thrust),
            peak_thrust_source=source,
            energy_j=float(energy) if energy > 0 else math.nan,
            setpoints_sent=sent,
            setpoint_rate_hz=rate,
            setpoint_period_p99_error_ms=p99,
            log_path=log_path,
            statustext=tuple(t for _m, _s, t in tel.statustext),
            peak_throttle_pct=tel.peak_throttle_pct,
            mission_items_reached=None
            if mission_items is None
            else (len(tel.reached), mission_items),
        )
