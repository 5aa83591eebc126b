"""Errors the CLI turns into one line on stderr and a non-zero exit code.

Every error a user can cause (bad file, bad value, unreachable goal, ...) is a ``MissionError``
subclass with a message that says what is wrong and how to fix it. The CLI catches these and only
these; anything else is a bug and is allowed to show a traceback.
"""

from __future__ import annotations


class MissionError(Exception):
    """Base class of user-facing errors in ``mission``; ``exit_code`` is what the CLI returns."""

    exit_code: int = 2


class InputError(MissionError):
    """Malformed or out-of-range input: a file, an array, a parameter."""


class PlanningError(MissionError):
    """No valid plan exists (unreachable goal, start in an obstacle, infeasible trajectory)."""


class ModelError(MissionError):
    """A trained model file is missing, corrupt or incompatible with the map or action set."""


class FlightError(MissionError):
    """A flight could not be completed (no vehicle, arming refused, link lost)."""

    exit_code = 1
