"""The review room: what a flight log means, against its plan.

``links`` reads, writes and re-streams logs and knows nothing of plans, maps or plots; this
package holds what needs them: the streamed track extraction (:mod:`.track`), the plan
comparison (:mod:`.compare`), the summary (:mod:`.summary`), the plots (:mod:`.plots`) and the
scene the logger draws for a plan and its map (:mod:`.scene`). Conventions: ``docs/logs.md``.
"""

from __future__ import annotations

from mission.review.compare import (
    align_to_plan,
    distance_to_polyline,
    planned_path_from_plan_json,
    planned_trajectory,
    planned_trajectory_from_plan_json,
)
from mission.review.summary import Summary, summarize, summary_text
from mission.review.track import TRACKING_MODES, Track, extract_track, tracking_mask

__all__ = [
    "TRACKING_MODES",
    "Summary",
    "Track",
    "align_to_plan",
    "distance_to_polyline",
    "extract_track",
    "planned_path_from_plan_json",
    "planned_trajectory",
    "planned_trajectory_from_plan_json",
    "summarize",
    "summary_text",
    "tracking_mask",
]
