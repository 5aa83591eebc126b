"""The ``uavmission`` command line: the composition root that joins the rooms.

Each command lives in ``mission/commands/<name>.py`` and registers itself here. User errors
(``MissionError``, ``SimError``, ``LinkError``) become one line on stderr and a non-zero exit
code; nothing a user can cause ends in a traceback.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

import click
import typer
from typer.core import TyperGroup

from links.errors import LinkError
from mission.errors import MissionError
from sim.errors import SimError

USER_ERRORS = (MissionError, SimError, LinkError)

#: Command modules, in the order ``--help`` lists them. A module missing here is simply skipped
#: at import time only if it does not exist yet (so the CLI works while rooms are being built).
COMMAND_MODULES = (
    "plan", "train", "evaluate", "simulate", "sim", "fly", "files", "replay", "relay"
)


class _UserErrorGroup(TyperGroup):
    """Turns user errors raised anywhere below into one stderr line and their exit code."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except USER_ERRORS as err:
            click.echo(f"error: {err}", err=True)
            raise typer.Exit(getattr(err, "exit_code", 2)) from None
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            raise typer.Exit(130) from None


app = typer.Typer(
    name="uavmission",
    cls=_UserErrorGroup,
    help="Plan, generate and fly thrust-optimal multirotor missions.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def _root() -> None:
    """Plan waypoints (DQN), generate the optimal trajectory, fly it over MAVLink, log to MCAP."""


def _register_commands() -> None:
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"mission.commands.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"mission.commands.{name}":
                continue
            raise
        module.register(app)


_register_commands()


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except USER_ERRORS as err:  # raised outside a command (e.g. during parsing callbacks)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(getattr(err, "exit_code", 2))
