"""The ground side's public names under their first address (``from mission.fly import fly``).

The code lives in the package ``mission.ground`` (types, link, dialect, streamer, recorder,
status, session, offboard, mission, flight); this module only re-exports it.
"""

from mission.ground import (
    ARDUPILOT_COPTER_MODES,
    FlightInterrupted,
    FlightOptions,
    FlightPlan,
    FlightSummary,
    SetpointStreamer,
    VehicleLink,
    fly,
    path_deviation_m,
    period_error_stats,
)

__all__ = [
    "ARDUPILOT_COPTER_MODES",
    "FlightInterrupted",
    "FlightOptions",
    "FlightPlan",
    "FlightSummary",
    "SetpointStreamer",
    "VehicleLink",
    "fly",
    "path_deviation_m",
    "period_error_stats",
]
