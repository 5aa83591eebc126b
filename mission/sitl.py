"""What the built-in vehicle (``uavmission sim``) gets from the planner side.

``sim`` never imports ``mission``; this module joins them for the composition root
(``mission/commands/sim.py``): the auto modes fly between mission items along the project's
optimal trajectories through ``sim``'s narrow ``PathGenerator`` interface, and the vehicle's
ground-truth samples go to an MCAP log through a sink.
"""

from __future__ import annotations

from typing import Any

__all__ = ["optimal_path_generator", "truth_log_sink"]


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
