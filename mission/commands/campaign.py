"""``uavmission campaign run|report``: Monte-Carlo campaigns (code in ``mission.campaign``)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the ``campaign`` command group to the root app."""
    from mission.campaign.cli import campaign_app

    app.add_typer(campaign_app, name="campaign")
