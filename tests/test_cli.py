"""The CLI as a user meets it: it lists its commands, knows its version, completes, and answers
a wrong command line with one line.

The expected commands and the version are written down independently of the code that
registers them (the README's tour of the CLI, the version in pyproject.toml), so a command module
that silently fails to register, a command the tour does not show, or a version that drifts from
the package is caught.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from mission.cli import app

REPO = Path(__file__).resolve().parents[1]
#: The console script pip installed beside the interpreter (README: .venv/bin/uavmission).
SCRIPT = Path(sys.executable).with_name("uavmission")


def _tour_commands() -> tuple[str, ...]:
    """The commands the README's "A tour of the CLI" shows, in order of first appearance."""
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    tour = readme.split("## A tour of the CLI", 1)[1].split("\n## ", 1)[0]
    block = tour.split("```bash", 1)[1].split("```", 1)[0]
    names = re.findall(r"(?m)^uavmission ([a-z][\w-]*)", block)
    return tuple(dict.fromkeys(names))


COMMANDS = _tour_commands()


def _flat(text: str) -> str:
    """Help text without rich's box drawing and line wrapping."""
    for ch in "│╭╮╰╯─":
        text = text.replace(ch, " ")
    return " ".join(text.split())


def _registered() -> dict[str, str]:
    group = typer.main.get_command(app)
    ctx = typer.Context(group)
    return {
        name: group.get_command(ctx, name).get_short_help_str(limit=300)
        for name in group.list_commands(ctx)
    }


def test_help_lists_every_command_with_its_help_line() -> None:
    result = CliRunner().invoke(app, ["--help"], env={"COLUMNS": "100"})
    assert result.exit_code == 0
    flat = _flat(result.stdout)
    registered = _registered()
    assert sorted(registered) == sorted(COMMANDS), "the CLI and the README's tour differ"
    positions = []
    for name, short_help in registered.items():
        assert short_help, f"command {name} has no help line"
        line = f"{name} {_flat(short_help)}"
        assert line in flat, f"--help does not list {line!r}"
        positions.append(flat.index(line))
    assert positions == sorted(positions)
    for option in ("--version", "--install-completion", "--show-completion", "--help"):
        assert option in flat


def test_version_is_the_package_version() -> None:
    with open(REPO / "pyproject.toml", "rb") as f:
        version = tomllib.load(f)["project"]["version"]
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"uavmission {version}"


@pytest.mark.parametrize("name", COMMANDS)
def test_each_command_help_exits_zero(name: str) -> None:
    result = CliRunner().invoke(app, [name, "--help"], env={"COLUMNS": "100"})
    assert result.exit_code == 0, result.output
    assert f"Usage: uavmission {name} [OPTIONS]" in _flat(result.stdout)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["nosuch"], "No such command 'nosuch'"),
        (["plan", "--no-such-option"], "No such option: --no-such-option"),
        (["simulate"], "Missing argument"),
        (["simulate", "plan.json", "--rate", "fast"], "--rate"),
    ],
)
def test_a_wrong_command_line_is_one_line_and_exit_2(argv: list[str], expected: str) -> None:
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 2
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and expected in lines[0]
    assert "--help" in lines[0]  # and says where to look


def test_the_installed_script_answers_an_unknown_command_with_one_line() -> None:
    """The console script itself (not the test runner): no traceback, exit 2, one line."""
    res = subprocess.run(
        [str(SCRIPT), "nosuch"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert res.returncode == 2
    assert res.stdout == ""
    assert res.stderr == "error: No such command 'nosuch'. (see 'uavmission --help')\n"


def test_shell_completion_completes_commands_and_options() -> None:
    shown = CliRunner().invoke(app, ["--show-completion", "bash"])
    assert shown.exit_code == 0 and "complete" in shown.stdout and "uavmission" in shown.stdout

    def complete(words: str, cword: int) -> list[str]:
        env = dict(
            os.environ,
            _UAVMISSION_COMPLETE="complete_bash",
            COMP_WORDS=words,
            COMP_CWORD=str(cword),
        )
        res = subprocess.run(
            [str(SCRIPT)],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            cwd=REPO,
        )
        assert res.returncode == 0, res.stderr
        return sorted(res.stdout.split())

    assert complete("uavmission si", 1) == ["sim", "simulate"]
    assert complete("uavmission sim --gc", 2) == ["--gcs", "--gcs-bind"]
