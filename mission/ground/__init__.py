"""The ground side: fly a planned trajectory (offboard) or its waypoints (mission) over MAVLink.

``fly(url, plan, log_path, options)`` is the entry point (``mission.ground.flight``); the rooms
are listed in that module's docstring. ``mission.fly`` re-exports the same names.
"""

from mission.ground.dialect import ARDUPILOT_COPTER_MODES, ArduPilotDialect, Px4Dialect
from mission.ground.flight import fly
from mission.ground.link import Telemetry, VehicleLink
from mission.ground.metrics import path_deviation_m
from mission.ground.session import Session
from mission.ground.streamer import SetpointStreamer, period_error_stats
from mission.ground.types import FlightInterrupted, FlightOptions, FlightPlan, FlightSummary

__all__ = [
    "ARDUPILOT_COPTER_MODES",
    "ArduPilotDialect",
    "FlightInterrupted",
    "FlightOptions",
    "FlightPlan",
    "FlightSummary",
    "Px4Dialect",
    "Session",
    "SetpointStreamer",
    "Telemetry",
    "VehicleLink",
    "fly",
    "path_deviation_m",
    "period_error_stats",
]
