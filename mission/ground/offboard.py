"""Offboard flight: stream the trajectory as SET_POSITION_TARGET_LOCAL_NED on the vehicle's clock.

Streams position, velocity, acceleration feed-forward and yaw (type_mask 0x0800) at >= 50 Hz
*before* any switch (PX4 needs fresh setpoints to enter OFFBOARD), arms, takes off to the first
waypoint's altitude, switches to OFFBOARD (ArduPilot: GUIDED), moves onto the first waypoint,
plays the trajectory on the vehicle's ``time_boot_ms`` (a vehicle running faster than real time is
followed exactly), holds the end point, lands and waits for the auto-disarm.

Everything about the stream is on the vehicle's clock, as a companion computer on a simulator's
clock (ROS ``use_sim_time`` with PX4 lockstep SITL) would have it: the setpoints sample the plan
on a grid of ``1 / setpoint_rate_hz`` of vehicle time (the streamer ticks on the wall clock at
``TICKS_PER_SETPOINT`` times the rate the vehicle really keeps, at most ``MAX_WALL_RATE_HZ``, and
sends each grid instant when it is due; when the clock estimate stops, the next instant still
goes after ``STALL_VEHICLE_S``, up to 0.5 s past the vehicle time last heard, then the newest
one again), and each setpoint's ``time_boot_ms`` is the vehicle-clock instant it samples the
plan at. A vehicle heard running more than a quarter second past the stream (a downlink gap
ended, a stall of this process at 1x) re-times the plan rather than jumping to the current
instant (``FlightRecorder.sample_instant``). A ground stall, a late clock estimate or a vehicle
that cannot keep its speed factor then misplaces no setpoint: the content and its stamp agree, and a
vehicle that dates setpoints by their stamp (the built-in one, ``sim.offboard.SenderClock``) puts
each where it belongs. PX4 ignores the field (it dates at arrival), so nothing changes there.
"""

from __future__ import annotations

import contextlib
import math
import time
from typing import Any

import numpy as np

from links.vocab import MavFrame
from mission.errors import FlightError, InputError
from mission.ground.session import Session
from mission.ground.streamer import SetpointStreamer

__all__ = ["MAX_WALL_RATE_HZ", "TYPE_MASK_PVA_YAW", "fly_offboard", "setpoint_message"]

#: Offboard type_mask: use position, velocity, acceleration and yaw; ignore yaw rate (bit 11).
TYPE_MASK_PVA_YAW = 0x0800
#: Highest wall-clock tick rate of the streamer (50 Hz of vehicle time at a speed factor of 20).
MAX_WALL_RATE_HZ = 1000.0
#: Streamer ticks per setpoint period: a grid instant leaves within a quarter period of it.
TICKS_PER_SETPOINT = 4
#: Vehicle seconds without a grid instant due after which the next one is sent anyway.
STALL_VEHICLE_S = 0.25


class _PlanBroken(FlightError):
    """The streamed plan could not be read further (``PlanTrajectory.error``)."""


def setpoint_message(session: Session) -> Any:
    """The setpoint to send now (streamer thread): the plan at the vehicle's time, else the
    held one; None before any, or while the vehicle's clock is not known."""
    link = session.link
    # Sampled one uplink delay ahead: it is the plan at the instant it reaches the vehicle;
    # on a grid of the setpoint period in vehicle time (None between two of its instants).
    now = link.vehicle_time_s() + link.one_way_lead_s()
    period = 1.0 / session.opts.setpoint_rate_hz
    # No grid instant for STALL_VEHICLE_S (the clock estimate stopped: nothing heard): send
    # the next anyway, well before the vehicle's offboard-loss timeout (COM_OF_LOSS_T, 1 s).
    max_gap = STALL_VEHICLE_S / max(link.vehicle_rate(), 1e-3)
    t = session.record.sample_instant(
        now, period, time.monotonic(), max_gap, link.heard_vehicle_s()
    )
    if not math.isfinite(t):
        return None
    sp = session.record.next_setpoint(t)
    if sp is None:
        return None
    target = link.target
    assert target is not None
    p, v, a, yaw = sp
    return link.codec.mav.set_position_target_local_ned_encode(
        round(t * 1e3) & 0xFFFFFFFF,  # the vehicle-clock instant sampled, not our own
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
    p0, yaw0 = traj.start
    zero = np.zeros(3)
    tel = session.tel()
    home_d = float(tel.home_ned_m[2]) if tel.home_ned_m is not None else 0.0
    height = home_d - float(p0[2])
    if height < 0.3:
        raise InputError(
            f"the plan starts {height:.2f} m above home; the first waypoint must be at least "
            "0.3 m above the ground"
        )

    def wall_rate_hz() -> float:
        # The streamer ticks TICKS_PER_SETPOINT times per setpoint period of vehicle time (at
        # the rate the vehicle's clock really runs), so each grid instant leaves on time.
        hz = TICKS_PER_SETPOINT * session.opts.setpoint_rate_hz * link.vehicle_rate()
        return min(MAX_WALL_RATE_HZ, hz)

    # Stream first (PX4 needs fresh setpoints before OFFBOARD), then arm and take off.
    session.record.hold_setpoint((np.array(p0, dtype=float), zero, zero, yaw0))
    session.streamer = SetpointStreamer(wall_rate_hz, link.send, lambda: setpoint_message(session))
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
    # Play the trajectory on the vehicle's clock. A streamed plan that breaks on the way (a
    # block unreadable: the file truncated or damaged after its header) is held at its last
    # sample by the source; here the vehicle is then put in HOLD and landed (one line).
    in_offboard = session.check_mode("OFFBOARD")

    def check() -> None:
        in_offboard()
        broken = traj.error
        if broken is not None:
            raise _PlanBroken(broken)

    try:
        session.phase = "trajectory"
        start = session.record.start_playback(link.vehicle_time_s())
        session.logger.log_text(
            None,
            f"trajectory start ({traj.duration_s:.1f} s; setpoints sampled "
            f"{link.one_way_lead_s() * 1e3:.0f} ms ahead of the vehicle clock estimate)",
        )

        def end_s() -> float:
            # The playback start moves when the stream was held and the plan re-timed.
            t0 = session.record.playback_start_s
            return (start if t0 is None else t0) + traj.duration_s

        session.wait_until(
            lambda: link.vehicle_time_s() >= end_s(),
            traj.duration_s + 30.0,
            "the end of the trajectory",
            check=check,
        )
        covered = session.record.tracking_span_s()
        if covered is None:
            # Never a success over nothing: no position reported inside the trajectory.
            raise FlightError(
                f"no position report from the vehicle during the {traj.duration_s:.1f} s "
                "trajectory (LOCAL_POSITION_NED); nothing was measured, check the vehicle's "
                "streams and the link"
            )
        session.phase = "hold"
        hold_end = end_s() + session.opts.final_hold_s
        session.wait_until(
            lambda: link.vehicle_time_s() >= hold_end,
            session.opts.final_hold_s + 30.0,
            "the final hold",
            check=check,
        )
    except _PlanBroken as err:
        session.logger.log_text(None, f"plan unreadable mid-flight: {err}", "error")
        with contextlib.suppress(FlightError):
            session.set_mode("HOLD")
        session.land_and_wait()
        raise FlightError(
            f"{err} (the vehicle held at the last sample read, landed and disarmed)"
        ) from None
    session.logger.log_text(None, "trajectory done")
    session.land_and_wait()
    session.streamer.stop()
