"""Mission flight: upload the plan's waypoints as a MAVLink mission, fly it in AUTO.MISSION.

The items are takeoff, a DO_CHANGE_SPEED (the plan's speed), the first waypoint, the rest of the
waypoints and a land, built by ``mission.files.convert`` (the same plan -> mission conversion as
``uavmission export``) in the vehicle's frame. The upload is the MAVLink mission protocol (INT
variant only, as MAVSDK): MISSION_COUNT, then one MISSION_ITEM_INT (``links.vocab``'s
``WireMissionItem``) per MISSION_REQUEST_INT, until MISSION_ACK. Then arm, switch to the mission
mode (ArduPilot also needs MISSION_START) and follow MISSION_CURRENT / MISSION_ITEM_REACHED until
the vehicle has landed and disarmed.
"""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Sequence
from dataclasses import replace

from links.geo import GeoOrigin
from links.vocab import MavCmd, MavFrame, MavMissionResult, MavResult, enum_name
from mission.errors import FlightError, InputError
from mission.files.convert import mission_from_waypoints, waypoint_heights_m
from mission.files.mission_items import MissionItem, upload_items
from mission.ground.session import Session, result_name

__all__ = ["build_mission_items", "fly_mission", "upload_mission"]


def build_mission_items(session: Session) -> list[MissionItem]:
    """The items to upload, in the vehicle's frame, and the seq range measured in flight."""
    tel = session.tel()
    assert tel.home_lla is not None and tel.home_ned_m is not None
    home = GeoOrigin(*tel.home_lla)
    m = mission_from_waypoints(
        session.record.waypoints_ned_m,
        home,
        frame_origin=session.vehicle_origin(),
        end="land",
        firmware_type=tel.autopilot,
    )
    if min(waypoint_heights_m(m)) < 0.3:
        raise InputError("every waypoint must be at least 0.3 m above home to fly a mission")
    items = list(m.items)
    speed = session.opts.mission_speed_m_s or session.plan.cruise_speed_m_s
    if speed is None:
        speed = max(0.5, session.record.trajectory.max_speed_m_s)
    radius = session.opts.acceptance_radius_m
    items = [
        replace(it, param2=radius) if it.command == MavCmd.NAV_WAYPOINT else it for it in items
    ]
    # Fly at the plan's speed, not the autopilot's cruise (PX4 5 m/s): right after takeoff,
    # then the first waypoint itself (a multicopter's NAV_TAKEOFF climbs vertically where
    # it stands, which need not be above the plan's first waypoint).
    t = items[0]
    first = MissionItem(
        MavCmd.NAV_WAYPOINT,
        t.frame,
        0.0,
        radius,
        0.0,
        math.nan,
        t.x_lat_deg,
        t.y_lon_deg,
        t.z_alt_m,
    )
    speed_item = MissionItem(
        MavCmd.DO_CHANGE_SPEED, MavFrame.MISSION, 1.0, float(speed), -1.0, 0.0, 0.0, 0.0, math.nan
    )
    items[1:1] = [speed_item, first]
    m = replace(m, items=tuple(items))
    out = list(upload_items(m, session.link.dialect.upload_rule))
    offset = len(out) - len(items)  # ArduPilot's home row
    # Measure from the first waypoint reached (its successor current) until the land item
    # becomes current: the legs of the plan, not the climb or the way to its start.
    session.record.set_mission_range(offset + 3, offset + len(items) - 1)
    return out


def upload_mission(session: Session, items: Sequence[MissionItem]) -> None:
    """The MAVLink mission upload (INT protocol); raises FlightError if the vehicle refuses."""
    link = session.link
    target = link.target
    assert target is not None
    mav = link.codec.mav
    q = link.expect("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
    try:
        sent_count_at = -1.0
        tries = 0
        last_activity = time.monotonic()
        started = False
        sent: set[int] = set()
        while True:
            session.check_link()
            if not started and time.monotonic() - sent_count_at > 1.0:
                tries += 1
                if tries > 5:
                    raise FlightError("mission upload: the vehicle never requested item 0")
                link.send(mav.mission_count_encode(*target, len(items), 0))
                sent_count_at = time.monotonic()
            try:
                msg = q.get(timeout=0.1)
            except queue.Empty:
                if started and time.monotonic() - last_activity > 5.0:
                    raise FlightError("mission upload stalled: no request for 5 s") from None
                continue
            last_activity = time.monotonic()
            kind = msg.get_type()
            if kind == "MISSION_ACK":
                if msg.mission_type != 0:
                    continue
                if msg.type == MavMissionResult.ACCEPTED:
                    if len(sent) < len(items):
                        # MAVSDK's PROTOCOL_ERROR: accepted before it had every item.
                        raise FlightError(
                            f"the vehicle accepted the mission after {len(sent)} of "
                            f"{len(items)} items (protocol error)"
                        )
                    break
                name = enum_name("MAV_MISSION_RESULT", msg.type)
                raise FlightError(f"mission upload refused by the vehicle: {name}")
            if kind == "MISSION_REQUEST":
                # MAVSDK's rule: the INT protocol only.
                raise FlightError(
                    "the vehicle asked for MISSION_REQUEST (float items); only the INT "
                    "protocol (MISSION_REQUEST_INT) is supported"
                )
            seq = int(msg.seq)
            if not 0 <= seq < len(items):
                continue
            started = True
            sent.add(seq)
            wire = items[seq].to_wire(seq, current=seq == 0)
            link.send(wire.encode(mav, *target))
    finally:
        link.done(q)
    session.logger.log_text(None, f"mission uploaded ({len(items)} items)")


def fly_mission(session: Session) -> None:
    """Upload, arm, start and follow the mission until landed and disarmed."""
    link = session.link
    items = build_mission_items(session)
    session.mission_items = sum(1 for it in items if it.flies_to_position)
    session.phase = "upload"
    upload_mission(session, items)
    session.phase = "arming"
    session.prepare_arming()  # ArduPilot: GUIDED, arm there, then AUTO + MISSION_START
    session.arm()
    session.phase = "mission"
    session.set_mode("MISSION")
    if link.dialect.needs_mission_start:
        # ArduCopter waits on the ground in AUTO until MISSION_START (or throttle).
        since = time.monotonic()
        res = link.command_long(MavCmd.MISSION_START, (0, 0))
        if res != MavResult.ACCEPTED:
            raise FlightError(f"mission start refused ({result_name(res)})" + session.reason(since))
    n = len(items)
    session.record.start_playback(link.vehicle_time_s())
    # Done when the vehicle has landed (NAV_LAND) and disarmed; it must stay in MISSION.
    total = session.record.trajectory.duration_s * 4.0 + 120.0
    session.wait_until(
        lambda: not session.tel().armed,
        total,
        f"the mission ({n} items) to finish",
        check=lambda: _mission_check(session),
    )
    session.logger.log_text(None, "mission finished, landed and disarmed")


def _mission_check(session: Session) -> None:
    if not session.tel().armed:
        return
    now = session.link.mode_name()
    # LAND: a mission's land item may show as a LAND mode on some autopilots.
    if not (session.link.dialect.accepts("MISSION", now) or now == "LAND"):
        raise FlightError(
            f"the vehicle left MISSION (now {now})" + session.reason(time.monotonic() - 3)
        )
