"""Campaigns: Monte-Carlo missions over a grid of conditions, on a process pool or Ray.

``load_campaign`` reads a TOML campaign file, ``run_campaign`` runs (or resumes) it into a
results directory of Parquet part-files, ``load_results`` reads the rows back. See
``docs/campaigns.md``.
"""

from mission.campaign.config import (
    Campaign,
    CampaignError,
    Condition,
    load_campaign,
    parse_campaign,
)
from mission.campaign.run import RunSummary, run_campaign
from mission.campaign.runner import NONDETERMINISTIC_COLUMNS, run_mission
from mission.campaign.store import COLUMNS, load_results, read_manifest

__all__ = [
    "COLUMNS",
    "NONDETERMINISTIC_COLUMNS",
    "Campaign",
    "CampaignError",
    "Condition",
    "RunSummary",
    "load_campaign",
    "load_results",
    "parse_campaign",
    "read_manifest",
    "run_campaign",
    "run_mission",
]
