"""Shared by tests/mission/campaign: the small campaign file and the row comparison."""

from __future__ import annotations

from typing import Any

from mission.campaign import NONDETERMINISTIC_COLUMNS

SMALL = """
name = "small"
seed = 11
repetitions = 3

[[maps]]
scenario = "indoor"

[[maps]]
random = { size = 8, density = 0.1 }

[start_goal]
draw = "random"
min_separation_m = 2.0

[planner]
kind = "astar"

[trajectory]
speed_m_s = 1.5

[wind]
speed_m_s = [0.0, 4.0]
gust_std_m_s = [0.0, 1.0]

[sensors]
position_noise_std_m = 0.01
velocity_noise_std_m_s = 0.02
"""


def deterministic(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without the timing / placement columns."""
    return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC_COLUMNS} for r in rows]
