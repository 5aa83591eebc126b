"""The ``uavmission`` command line: the composition root that joins the rooms.

Each command lives in ``mission/commands/<name>.py`` and registers itself here; the option
parsers they share are in ``mission/commands/options.py``. User errors (``MissionError``,
``SimError``, ``LinkError``) become one line on stderr and a non-zero exit code; nothing a user
can cause ends in a traceback. The conventions of a CLI: ``--help`` on every level,
``--version`` (from the installed package's metadata) and shell completion
(``--install-completion`` / ``--show-completion``, Typer's, for bash, zsh, fish, PowerShell).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import sys
from collections.abc import Sequence
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from links.errors import LinkError
from mission.errors import MissionError
from sim.errors import SimError

USER_ERRORS = (MissionError, SimError, LinkError)

#: Command modules, in the order ``--help`` lists them. A module missing here is simply skipped
#: at import time only if it does not exist yet (so the CLI works while rooms are being built).
COMMAND_MODULES = (
    "plan", "train", "evaluate", "simulate", "sim", "fly", "files", "replay", "relay",
    "campaign",
)


# Typer may bundle its own copy of Click (0.29 does), so the exception classes are taken from
# the module of a public Typer name rather than from ``import click``.
_CLICK_ERRORS = sys.modules[typer.BadParameter.__module__]
_NO_ARGS = getattr(_CLICK_ERRORS, "NoArgsIsHelpError", None)


class _UserErrorGroup(TyperGroup):
    """Turns user errors raised anywhere below into one stderr line and their exit code.

    That holds for the errors of the command line itself too (an unknown command or option, a
    value of the wrong type, a missing argument): Click's usage errors become one ``error:``
    line with a pointer to ``--help`` instead of Typer's multi-line box.
    """

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        def run() -> Any:
            return super(_UserErrorGroup, self).main(
                args=args,
                prog_name=prog_name,
                complete_var=complete_var,
                standalone_mode=False,
                windows_expand_args=windows_expand_args,
                **extra,
            )

        if not standalone_mode:
            return run()
        try:
            rv = run()
        except _CLICK_ERRORS.ClickException as err:
            if _NO_ARGS is not None and isinstance(err, _NO_ARGS):
                err.show()  # no arguments at all: the help text, as no_args_is_help promises
                sys.exit(err.exit_code)
            hint = ""
            ctx = getattr(err, "ctx", None)
            if isinstance(err, _CLICK_ERRORS.UsageError) and ctx is not None:
                hint = f" (see '{ctx.command_path} --help')"
            message = " ".join(err.format_message().split())  # one line, whatever Click wrapped
            typer.echo(f"error: {message}{hint}", err=True)
            sys.exit(err.exit_code)
        except typer.Abort:
            typer.echo("aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: Any) -> Any:  # Any: Typer may bundle its own Click's Context
        try:
            return super().invoke(ctx)
        except USER_ERRORS as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(getattr(err, "exit_code", 2)) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None


app = typer.Typer(
    name="uavmission",
    cls=_UserErrorGroup,
    help="Plan, generate and fly thrust-optimal multirotor missions.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,
)


def package_version() -> str:
    """The installed distribution's version (``pip show uavmission``)."""
    try:
        return importlib.metadata.version("uavmission")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree, not installed
        from mission import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"uavmission {package_version()}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_print_version,
            is_eager=True,
            help="Print the version and exit.",
        ),
    ] = False,
) -> None:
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
