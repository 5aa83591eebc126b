"""``fly``: one flight session end to end, over any endpoint, logged to MCAP.

The ground side of ``VEHICLE_PROTOCOL.md``, written against the PX4 behaviour MAVSDK relies on
(sections 2-8). Rooms: ``types`` (plan, options, summary), ``link`` (rx thread, telemetry,
commands, clock), ``dialect`` (PX4 vs ArduPilot), ``streamer`` (setpoints), ``recorder`` (the
flight record, thread-safe), ``status`` (the live line), ``session`` (connect, health, modes,
takeoff, landing, Ctrl-C, summary), ``offboard`` and ``mission`` (the two ways to fly).

Failures raise ``FlightError`` (exit 1) with one line saying what happened: no vehicle (with the
address listened on), health checks not passing, arming or mode change refused (with the
vehicle's STATUSTEXT reason), link lost mid-flight (the log is kept), the vehicle leaving the
commanded mode. Ctrl-C commands HOLD then LAND, waits for the disarm and raises
``FlightInterrupted`` (exit 130); the log is always closed.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from links.log import McapLogger
from links.transport import Endpoint, open_endpoint
from mission.errors import FlightError, InputError
from mission.ground.link import VehicleLink
from mission.ground.mission import fly_mission
from mission.ground.offboard import fly_offboard
from mission.ground.plansource import as_plan_trajectory
from mission.ground.session import LinkFailsafe, Session
from mission.ground.types import FlightInterrupted, FlightOptions, FlightPlan, FlightSummary
from mission.review.scene import scene_from_plan_json

__all__ = ["fly"]


def fly(
    url: str,
    plan: FlightPlan,
    log_path: str | Path,
    options: FlightOptions | None = None,
    *,
    endpoint: Endpoint | None = None,
    vehicle_description: str = "",
    on_summary: Callable[[FlightSummary], None] | None = None,
    watchdog: Callable[[], None] | None = None,
    startup_allowance_s: float = 0.0,
    on_phase: Callable[[str], None] | None = None,
) -> FlightSummary:
    """Fly ``plan`` against the vehicle at ``url`` (MAVSDK-style URL), logging to ``log_path``.

    ``endpoint`` may be an already bound endpoint (the CLI binds first, then starts the
    built-in vehicle pointing at it). ``watchdog`` is called in every wait loop and may raise
    (the CLI uses it to notice a child vehicle that died); ``startup_allowance_s`` extends the
    wait for the first HEARTBEAT (a child process needs time to import and compile). Returns
    the summary of a completed flight; raises ``FlightError`` (or ``FlightInterrupted``)
    otherwise, after calling ``on_summary`` with what was measured up to the failure. The log
    is closed in every case. ``on_phase`` is called with each new phase name.
    """
    opts = options or FlightOptions()
    opts.validate()
    if as_plan_trajectory(plan.trajectory).samples < 2:
        raise InputError("the plan's trajectory has fewer than 2 samples; re-run uavmission plan")
    attached = plan.plan_json_bytes
    if attached is None and plan.plan_json_path is not None:
        # Read for the attachment only and released once the logger has written it.
        try:
            attached = plan.plan_json_path.read_bytes()
        except OSError as err:
            raise InputError(f"cannot read plan file {plan.plan_json_path}: {err}") from None
    scene = plan.scene
    if scene is None and attached:
        scene = scene_from_plan_json(attached)
    ep = endpoint if endpoint is not None else open_endpoint(url)
    logger = McapLogger(
        log_path,
        "ground",
        attached,
        vehicle=vehicle_description or url,
        metadata={"mode": opts.mode, "url": url},
        live_port=opts.live_port,
        scene=scene,
    )
    del attached
    if logger.live_url is not None:
        print(
            f"note: Foxglove live view at {logger.live_url} (Open connection > Foxglove WebSocket)",
            file=sys.stderr,
            flush=True,
        )
    link = VehicleLink(
        ep,
        logger,
        clock_rate=opts.clock_rate or 1.0,
        log_sent=opts.log_sent,
        signing_key=opts.signing_key,
    )
    session = Session(link, plan, opts, logger)
    session.watchdog = watchdog
    session.on_phase = on_phase
    session.startup_allowance_s = startup_allowance_s
    link.start()
    outcome = "completed"
    previous_sigint = _latch_sigint(session.interrupt)
    try:
        try:
            session.connect()
            session.check_health()
            session.settle_clock_rate()
            session.align_frames()
            if opts.mode == "offboard":
                fly_offboard(session)
            else:
                fly_mission(session)
        except KeyboardInterrupt:
            outcome = session.abort_hold_and_land()
            summary = session.summary(outcome)
            if on_summary is not None:
                on_summary(summary)
            raise FlightInterrupted(f"{outcome}; log at {logger.path}") from None
        except LinkFailsafe as failsafe:
            # The vehicle's failsafe flies now (PX4: HOLD, then COM_OBL_RC_ACT): not fought.
            # fly stops streaming and waits for its landing, then reports in one line.
            if session.streamer is not None:
                session.streamer.stop()
            end = "; the vehicle landed and disarmed"
            try:
                session.phase = "failsafe"
                session.wait_until(lambda: not session.tel().armed, 120.0, "the failsafe's landing")
            except FlightError as err:
                end = f"; not seen landing ({err})"
            err = FlightError(f"{failsafe}{end}")
            logger.log_text(None, f"flight failed: {err}", "error")
            summary = session.summary(f"failed: {err}")
            if on_summary is not None:
                on_summary(summary)
            raise err from None
        except FlightError as err:
            logger.log_text(None, f"flight failed: {err}", "error")
            if session.streamer is not None:
                session.streamer.stop()
            summary = session.summary(f"failed: {err}")
            if on_summary is not None:
                on_summary(summary)
            raise
        summary = session.summary(outcome)
        if on_summary is not None:
            on_summary(summary)
        return summary
    finally:
        if previous_sigint is not None:
            signal.signal(signal.SIGINT, previous_sigint)
        if session.streamer is not None:
            session.streamer.stop()
        close_plan = getattr(plan.trajectory, "close", None)
        if close_plan is not None:
            close_plan()  # a streamed plan: its loader thread and file
            logger.log_text(None, plan.trajectory.stats_line())  # type: ignore[union-attr]
        session.status.close()
        link.close()
        logger.close()


def _latch_sigint(event: threading.Event) -> Any:
    """In the main thread: SIGINT sets ``event`` (the session turns it into KeyboardInterrupt at
    a safe point, ``Session.poll_interrupt``) instead of raising wherever the thread is; returns
    the handler to restore. Elsewhere (a fleet's flight threads) nothing changes: None."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def on_sigint(_signum: int, _frame: object) -> None:
        event.set()

    return signal.signal(signal.SIGINT, on_sigint)

