"""Offboard flight: stream the trajectory as SET_POSITION_TARGET_LOCAL_NED on the vehicle's clock.

Streams position, velocity, acceleration feed-forward and yaw (type_mask 0x0800) at >= 50 Hz
*before* any switch (PX4 needs fresh setpoints to enter OFFBOARD), arms, takes off to the first
waypoint's altitude, switches to OFFBOARD (ArduPilot: GUIDED), moves onto the first waypoint,
plays the trajectory on the vehicle's ``time_boot_ms`` (a vehicle running faster than real time is
followed exactly), holds the end point, lands and waits for the auto-disarm.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from links.vocab import MavFrame
from mission.errors import InputError
from mission.ground.session import Session
from mission.ground.streamer import SetpointStreamer

__all__ = ["TYPE_MASK_PVA_YAW", "fly_offboard", "setpoint_message"]

#: Offboard type_mask: use position, velocity, acceleration and yaw; ignore yaw rate (bit 11).
TYPE_MASK_PVA_YAW = 0x0800


def setpoint_message(session: Session) -> Any:
    """The setpoint to send now (streamer thread): the plan at the vehicle's time, else the
    held one; None before any."""
    link = session.link
    # Sampled one uplink delay ahead: it is the plan at the instant it reaches the vehicle.
    sp = session.record.next_setpoint(link.vehicle_time_s() + link.one_way_lead_s())
    if sp is None:
        return None
    target = link.target
    assert target is not None
    p, v, a, yaw = sp
    return link.codec.mav.set_position_target_local_ned_encode(
        link.gcs_time_ms(),
        *target,
        MavFrame.LOCAL_NED,
        TYPE_MASK_PVA_YAW,
        float(p[0]),
        float(p[1]),
        float(p[2]),
        float(v[0]),
        float(v[1]),
        float(v[2]),
        float(a[0]),
        float(a[1]),
        float(a[2]),
        float(yaw),
        0.0,
    )


def fly_offboard(session: Session) -> None:
    """Fly the trajectory offboard (see the module docstring); raises FlightError on failure."""
    link = session.link
    traj = session.record.trajectory
    p0 = traj.position_ned_m[0]
    yaw0 = float(traj.yaw_rad[0]) if traj.yaw_rad.size else 0.0
    zero = np.zeros(3)
    tel = session.tel()
    home_d = float(tel.home_ned_m[2]) if tel.home_ned_m is not None else 0.0
    height = home_d - float(p0[2])
    if height < 0.3:
        raise InputError(
            f"the plan starts {height:.2f} m above home; the first waypoint must be at least "
            "0.3 m above the ground"
        )
    # Stream first (PX4 needs fresh setpoints before OFFBOARD), then arm and take off.
    rate = min(400.0, session.opts.setpoint_rate_hz * link.clock_rate)
    session.record.hold_setpoint((np.array(p0, dtype=float), zero, zero, yaw0))
    session.streamer = SetpointStreamer(rate, link.send, lambda: setpoint_message(session))
    session.streamer.start()
    session.phase = "arming"
    session.prepare_arming()
    session.arm()
    session.takeoff(height)
    # The setpoint is the first waypoint; OFFBOARD takes the vehicle there.
    session.phase = "approach"
    session.set_mode("OFFBOARD")
    radius = session.opts.acceptance_radius_m

    def on_first_waypoint() -> bool:
        t = session.tel()
        return bool(
            np.linalg.norm(t.position_ned_m - p0) < radius
            and np.linalg.norm(t.velocity_ned_m_s) < 0.2
        )

    start_pos = session.tel().position_ned_m
    session.wait_until(
        on_first_waypoint,
        30.0 + 3.0 * float(np.linalg.norm(start_pos - p0)),
        "the vehicle to reach the first waypoint",
        check=session.check_mode("OFFBOARD"),
    )
    # Play the trajectory on the vehicle's clock.
    session.phase = "trajectory"
    start = link.vehicle_time_s()
    session.record.start_playback(start)
    session.logger.log_text(
        None,
        f"trajectory start ({traj.duration_s:.1f} s; setpoints sampled "
        f"{link.one_way_lead_s() * 1e3:.0f} ms ahead of the vehicle clock estimate)",
    )
    end_s = start + traj.duration_s
    session.wait_until(
        lambda: link.vehicle_time_s() >= end_s,
        traj.duration_s + 30.0,
        "the end of the trajectory",
        check=session.check_mode("OFFBOARD"),
    )
    session.phase = "hold"
    hold_end = end_s + session.opts.final_hold_s
    session.wait_until(
        lambda: link.vehicle_time_s() >= hold_end,
        session.opts.final_hold_s + 30.0,
        "the final hold",
        check=session.check_mode("OFFBOARD"),
    )
    session.logger.log_text(None, "trajectory done")
    session.land_and_wait()
    session.streamer.stop()
