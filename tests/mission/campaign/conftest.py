"""A small campaign (24 offline missions, two maps, wind, gusts, noise) and its serial rows."""

from __future__ import annotations

from pathlib import Path

import pytest
from campaign_helpers import SMALL

from mission.campaign import load_campaign, load_results, run_campaign


@pytest.fixture(scope="session")
def small_campaign_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("campaign") / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.fixture(scope="session")
def serial_rows(small_campaign_file: Path, tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    """The reference: every mission run in this process, in index order."""
    out = tmp_path_factory.mktemp("serial")
    run_campaign(load_campaign(small_campaign_file), out, executor="serial", progress=False)
    return load_results(out).to_pylist()
