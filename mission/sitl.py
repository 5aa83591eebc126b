"""What the built-in vehicle (``uavmission sim``) gets from the planner side.

``sim`` never imports ``mission``; this module joins them for the composition root
(``mission/commands/sim.py``): the auto modes fly between mission items along the project's
optimal trajectories through ``sim``'s narrow ``PathGenerator`` interface, and the vehicle's
ground-truth samples go to an MCAP log through a sink.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from links.geo import GeoOrigin

__all__ = [
    "MAX_INSTANCES",
    "SPAWN_SPACING_M",
    "Px4Instance",
    "optimal_path_generator",
    "truth_log_sink",
]


def optimal_path_generator(mass_kg: float, accel_m_s2: float = 2.5) -> Any:
    """An adapter from ``mission.traj.generate`` to ``sim.pathgen.PathGenerator``.

    The optimal trajectory (paper Problem 2) through the waypoints, with times allocated for
    ``cruise_speed_m_s``, starting from the vehicle's current position and velocity and ending at
    rest on the last waypoint, sampled at 20 ms.
    """
    import numpy as np

    from mission.errors import MissionError
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints
    from sim.pathgen import SampledPath

    def generator(
        waypoints_ned_m: Any, cruise_speed_m_s: float, start_velocity_ned_m_s: Any
    ) -> SampledPath:
        w = np.asarray(waypoints_ned_m, dtype=np.float64).reshape(-1, 3)
        v0 = np.asarray(start_velocity_ned_m_s, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(v0)):
            v0 = np.zeros(3)
        zero = (0.0, 0.0, 0.0)
        x0 = (
            (float(w[0, 0]), float(w[0, 1]), float(w[0, 2])),
            (float(v0[0]), float(v0[1]), float(v0[2])),
            zero,
            zero,
        )
        cfg = TrajConfig(
            h_s=0.02,
            mass_kg=mass_kg,
            speed_m_s=float(cruise_speed_m_s),
            accel_m_s2=accel_m_s2,
            terminal_rest=True,
            initial_state_ned=x0,
        )
        try:
            res = generate(Waypoints(w), cfg)
        except MissionError as err:
            raise ValueError(str(err)) from None
        tr = res.trajectory
        t = tr.t_s - tr.t_s[0]
        return SampledPath(t, tr.position_ned_m, tr.velocity_ned_m_s, tr.acceleration_ned_m_s2)

    # Compile and warm the solver now, not in the middle of the first mission leg.
    generator(np.array([[0.0, 0.0, -5.0], [10.0, 0.0, -5.0], [10.0, 10.0, -5.0]]), 5.0, np.zeros(3))
    return generator


def truth_log_sink(logger: Any) -> Any:
    """A ``truth_sink`` for ``sim.autopilot.Autopilot`` writing each sample to ``logger``
    (a ``links.log.McapLogger``) as ``/uav/state``."""

    def sink(sample: Any) -> None:
        logger.log_state(
            round(sample.t_s * 1e9),
            position_ned_m=sample.position_ned_m,
            velocity_ned_m_s=sample.velocity_ned_m_s,
            attitude_q_wxyz=sample.attitude_q_wxyz,
            mode=sample.mode,
            armed=sample.armed,
            thrust_newton=sample.thrust_newton,
            battery_remaining_pct=sample.battery_remaining_pct,
            setpoint_position_ned_m=sample.setpoint_position_ned_m,
            geodetic=sample.geodetic,
        )

    return sink


# ---------------------------------------------------------------------------------------------
# Fleets: PX4's multi-instance conventions (ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink,
# Tools/simulation/sitl_multiple_run.sh, gazebo-classic/sitl_multiple_run.sh).

#: Most instances ``sim --count`` starts (PX4 allows 255 system ids; ports stay far apart).
MAX_INSTANCES = 64
#: Spawn spacing [m]: PX4's gazebo-classic multi-vehicle script puts instance N at y = 3 N in
#: Gazebo's ENU world, i.e. 3 m apart towards north.
SPAWN_SPACING_M = 3.0


@dataclass(frozen=True, slots=True)
class Px4Instance:
    """The ports and identity PX4 SITL gives instance ``index`` (``px4 -i index``).

    * ``system_id`` = 1 + index (``MAV_SYS_ID``, set by PX4's rcS from ``px4_instance``);
    * API/offboard link (MAVSDK, ``uavmission fly``): local port 14580 + i, sends to
      14540 + i (every instance above 9 shares 14549, as PX4 does "to avoid port overlaps");
    * GCS link: local port 18570 + i, sends to QGroundControl's 14550 (shared: one ground
      station sees every system on one port);
    * spawn: 3 m apart towards north; each vehicle's home (and local NED origin, as PX4's EKF
      puts it where the vehicle starts) is its own spawn point.
    """

    index: int

    def __post_init__(self) -> None:
        if not 0 <= self.index < MAX_INSTANCES:
            raise ValueError(f"instance must be within 0..{MAX_INSTANCES - 1}, got {self.index}")

    @property
    def system_id(self) -> int:
        return 1 + self.index

    @property
    def api_remote_port(self) -> int:
        return 14540 + self.index if self.index <= 9 else 14549

    @property
    def api_local_port(self) -> int:
        return 14580 + self.index

    @property
    def gcs_remote_port(self) -> int:
        return 14550

    @property
    def gcs_local_port(self) -> int:
        return 18570 + self.index

    @property
    def spawn_offset_ned_m(self) -> tuple[float, float, float]:
        return (SPAWN_SPACING_M * self.index, 0.0, 0.0)

    def home(self, fleet_home: GeoOrigin) -> GeoOrigin:
        """This instance's home: ``fleet_home`` moved by the spawn offset (WGS-84, pymap3d)."""
        from links.geo import ned_to_geodetic

        lat, lon, alt = (float(v) for v in ned_to_geodetic(fleet_home, self.spawn_offset_ned_m))
        return GeoOrigin(lat, lon, alt)
