"""The CLI is a switchboard: --help works and user errors are one line with exit 2."""

from __future__ import annotations

from typer.testing import CliRunner

from mission.cli import app


def test_help_lists_commands() -> None:
    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "uavmission" in result.output or "Usage" in result.output
