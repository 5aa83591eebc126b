"""What a flight is given and what it gives back: the plan, the options, the summary, Ctrl-C.

Pure data (no threads, no I/O); ``mission.ground.flight.fly`` takes a :class:`FlightPlan` and
:class:`FlightOptions` and returns a :class:`FlightSummary`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from links.geo import GeoOrigin
from links.scene import Scene
from mission.errors import FlightError, InputError
from mission.types import Trajectory

if TYPE_CHECKING:
    from mission.ground.plansource import PlanTrajectory

FloatArray = NDArray[np.float64]

__all__ = [
    "FlightInterrupted",
    "FlightOptions",
    "FlightPlan",
    "FlightSummary",
    "flight_trajectory",
]


def flight_trajectory(traj: Trajectory) -> Trajectory:
    """What a flight needs of ``traj``, in the least memory: a copy to fly, not to analyse.

    Kept: the sample times (float64), position, velocity, acceleration and yaw as float32 (the
    precision plan.json stores them in by default, and that of the SET_POSITION_TARGET_* fields
    that carry them: 0.06 mm at 1 km), and the peak thrust as a one-sample thrust series (the
    summary's planned peak). Left out (empty): jerk, snap and the thrust direction, which
    ``fly`` never reads. A one-hour plan (364 000 samples) drops from 61 MB to 19 MB.
    """
    empty = np.zeros((0, 3), dtype=np.float32)
    thrust = np.asarray(traj.thrust_newton, dtype=np.float64)
    return Trajectory(
        t_s=np.asarray(traj.t_s, dtype=np.float64),
        position_ned_m=np.asarray(traj.position_ned_m, dtype=np.float32),
        velocity_ned_m_s=np.asarray(traj.velocity_ned_m_s, dtype=np.float32),
        acceleration_ned_m_s2=np.asarray(traj.acceleration_ned_m_s2, dtype=np.float32),
        jerk_ned_m_s3=empty,
        snap_ned_m_s4=empty,
        thrust_newton=np.array([float(np.max(thrust))]) if thrust.size else thrust,
        thrust_direction_ned=empty,
        waypoint_indices=np.asarray(traj.waypoint_indices, dtype=np.int64),
        mass_kg=traj.mass_kg,
        gravity_m_s2=traj.gravity_m_s2,
        yaw_rad=np.asarray(traj.yaw_rad, dtype=np.float32),
    )


class FlightInterrupted(FlightError):
    """The user pressed Ctrl-C; the vehicle was told to hold and land."""

    exit_code = 130


@dataclass(frozen=True, slots=True)
class FlightPlan:
    """What to fly: the trajectory (local NED of the plan) and its waypoints.

    ``origin`` anchors the plan's local frame on WGS-84 (None: the plan's frame is taken to be
    the vehicle's local NED frame). ``trajectory`` is a Trajectory held whole or a
    :class:`mission.ground.plansource.PlanTrajectory` (a plan.json version 3 streamed).

    The log's ``plan.json`` attachment: ``plan_json_bytes`` as given, or else the file at
    ``plan_json_path``, read when the log is opened, attached and released (the MCAP writer
    takes bytes: a plan file, at most ~10 MB for an hour, is held for that moment only).
    ``scene`` is what the log draws (None: built from the attached bytes).
    """

    trajectory: Trajectory | PlanTrajectory
    waypoints_ned_m: FloatArray
    origin: GeoOrigin | None = None
    plan_json_bytes: bytes | None = None
    name: str = "plan"
    cruise_speed_m_s: float | None = None
    plan_json_path: Path | None = None
    scene: Scene | None = None


@dataclass(frozen=True, slots=True)
class FlightOptions:
    """How to fly. Times are wall-clock seconds unless the name says ``vehicle``.

    Attributes
    ----------
    mode : "offboard" (stream the trajectory) or "mission" (upload waypoints as a mission).
    setpoint_rate_hz : setpoint rate on the vehicle's clock (>= 50 Hz; at a vehicle clock rate
        k the stream runs at k times that in wall time, capped at 400 Hz).
    clock_rate : how fast the vehicle's clock runs relative to the wall clock (the built-in
        vehicle's ``--speed``); None = measure it from ``time_boot_ms`` while the health checks
        run (a SITL may run faster than real time). Used between two timed messages and for
        the wall-clock setpoint rate.
    connect_timeout_s : how long to wait for the first HEARTBEAT.
    link_timeout_s : silence from the vehicle that counts as a lost link (MAVSDK: 3 s); it is
        logged and shown, and ``fly`` keeps waiting for the link to return.
    link_wait_s : how long ``fly`` waits in all for a lost link to return before it gives up
        (QGC waits forever; 10 s covers PX4's COM_OF_LOSS_T 1 s + COM_FAIL_ACT_T 5 s, so the
        vehicle's failsafe action is seen when the link returns). At least ``link_timeout_s``.
    health_timeout_s : how long the health checks may take.
    acceptance_radius_m : the offboard approach to the first waypoint, and the mission's
        NAV_WAYPOINT acceptance radius (param2).
    final_hold_s : vehicle seconds to hold the last setpoint before landing.
    mission_speed_m_s : DO_CHANGE_SPEED of the mission; None = the plan's cruise speed (the
        speed its time allocation used), else its peak speed.
    log_sent : also log what the ground sends (``/mavlink_tx/*``).
    status : show the live status line (rich) on stderr.
    live_port : serve the log's channels live to the Foxglove app (WebSocket on 127.0.0.1;
        0 = any free port); None = off.
    signing_key : MAVLink 2 signing key (32 bytes): sign everything sent, accept only frames
        signed with it (``links.codec``); None = unsigned.
    """

    mode: Literal["offboard", "mission"] = "offboard"
    setpoint_rate_hz: float = 50.0
    clock_rate: float | None = None
    connect_timeout_s: float = 15.0
    link_timeout_s: float = 3.0
    link_wait_s: float = 10.0
    health_timeout_s: float = 20.0
    acceptance_radius_m: float = 0.3
    final_hold_s: float = 1.0
    mission_speed_m_s: float | None = None
    log_sent: bool = True
    status: bool = True
    live_port: int | None = None
    signing_key: bytes | None = field(default=None, repr=False)

    def validate(self) -> None:
        """Raise InputError on values that cannot work."""
        if self.mode not in ("offboard", "mission"):
            raise InputError(f"unknown flight mode {self.mode!r}: use offboard or mission")
        if not (self.setpoint_rate_hz >= 50.0 and math.isfinite(self.setpoint_rate_hz)):
            raise InputError("the setpoint rate must be at least 50 Hz")
        if self.clock_rate is not None and not (0.1 <= self.clock_rate <= 100.0):
            raise InputError("the vehicle clock rate (--speed) must be within 0.1..100")
        for name in ("connect_timeout_s", "link_timeout_s", "link_wait_s", "health_timeout_s"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be > 0")


@dataclass(frozen=True, slots=True)
class FlightSummary:
    """The end-of-flight figures (also printed by the CLI)."""

    mode: str
    autopilot: str
    outcome: str
    flight_time_s: float
    rms_tracking_error_m: float
    max_tracking_error_m: float
    max_path_deviation_m: float
    waypoint_miss_m: tuple[float, ...]
    tracking_samples: int
    peak_thrust_newton: float
    peak_thrust_source: str
    energy_j: float
    setpoints_sent: int
    setpoint_rate_hz: float
    setpoint_period_p99_error_ms: float
    log_path: str
    statustext: tuple[str, ...] = ()
    peak_throttle_pct: float = math.nan
    mission_items_reached: tuple[int, int] | None = None

    def lines(self) -> list[str]:
        """Human-readable summary, one figure per line."""
        if self.tracking_samples == 0 and self.flight_time_s == 0.0:
            return [f"outcome: {self.outcome}", f"log: {self.log_path}"]
        if self.tracking_samples == 0:
            # No sample in the trajectory's time window (the flight ended before it): say so,
            # rather than print NaN figures.
            err = (
                "tracking error: no samples (the flight ended before the trajectory was flown)"
                if self.mode == "offboard"
                else "path deviation: no samples (the flight ended before the mission legs)"
            )
        elif self.mode == "offboard":
            err = (
                f"tracking error (vs plan, vehicle clock): RMS {self.rms_tracking_error_m:.3f} m, "
                f"max {self.max_tracking_error_m:.3f} m over {self.tracking_samples} samples"
            )
        else:
            err = (
                f"path deviation (vs the planned trajectory's path): RMS "
                f"{self.rms_tracking_error_m:.3f} m, max {self.max_tracking_error_m:.3f} m over "
                f"{self.tracking_samples} samples; vs the straight waypoint legs: max "
                f"{self.max_path_deviation_m:.3f} m"
            )
        out = [
            f"outcome: {self.outcome} ({self.mode}, {self.autopilot})",
            err,
            "closest approach to each waypoint: "
            + ", ".join(f"{m:.2f}" for m in self.waypoint_miss_m)
            + " m",
            f"flight time: {self.flight_time_s:.1f} s (armed, vehicle clock)",
            f"peak thrust: {self.peak_thrust_newton:.2f} N ({self.peak_thrust_source})"
            + (
                f"; peak throttle {self.peak_throttle_pct:.0f} % (VFR_HUD)"
                if math.isfinite(self.peak_throttle_pct)
                else ""
            ),
            "energy: "
            + (f"{self.energy_j:.0f} J (battery V*I)" if math.isfinite(self.energy_j) else "n/a"),
        ]
        if self.mission_items_reached is not None:
            got, total = self.mission_items_reached
            out.append(f"mission items reached (MISSION_ITEM_REACHED): {got} of {total}")
        if self.setpoints_sent:
            out.append(
                f"setpoints: {self.setpoints_sent} at {self.setpoint_rate_hz:.1f} Hz (wall), "
                f"p99 period error {self.setpoint_period_p99_error_ms:.2f} ms"
            )
        out.append(f"log: {self.log_path}")
        return out
