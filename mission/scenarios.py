"""Built-in scenarios: named waypoint sets shipped as package data (``mission/data``).

``indoor`` is the paper's Fig. 3 room (geometry in ``mission/data/indoor.json``, owned by the
map code); its hand-made reference waypoints live in ``mission/data/indoor_waypoints.json``.
"""

from __future__ import annotations

import json
from importlib import resources

import numpy as np

from mission.errors import InputError
from mission.types import Waypoints

#: Scenario name -> package-data file with its reference waypoints.
SCENARIO_WAYPOINT_FILES = {"indoor": "indoor_waypoints.json"}


def scenario_names() -> list[str]:
    """Names accepted by :func:`scenario_waypoints` (and ``plan --scenario``)."""
    return sorted(SCENARIO_WAYPOINT_FILES)


def scenario_waypoints(name: str) -> Waypoints:
    """The reference waypoints of a built-in scenario (NED metres, times absent)."""
    if name not in SCENARIO_WAYPOINT_FILES:
        raise InputError(f"unknown scenario {name!r}; choose one of {', '.join(scenario_names())}")
    text = (resources.files("mission") / "data" / SCENARIO_WAYPOINT_FILES[name]).read_text(
        encoding="utf-8"
    )
    obj = json.loads(text)
    times = obj.get("times")
    return Waypoints(
        np.asarray(obj["waypoints"], dtype=np.float64),
        None if times is None else np.asarray(times, dtype=np.float64),
    )
