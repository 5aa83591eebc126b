"""Typed errors of the MAVLink links and the logs."""

from __future__ import annotations


class LinkError(Exception):
    """Base class of user-facing link and log errors; the CLI maps it to one line."""

    exit_code: int = 1


class LinkTimeout(LinkError):
    """Nothing arrived within the deadline (no vehicle, link lost)."""


class CommandDenied(LinkError):
    """The vehicle answered a command with DENIED, FAILED, UNSUPPORTED or TEMPORARILY_REJECTED."""


class AddressError(LinkError):
    """A connection URL or address is malformed."""

    exit_code = 2


class LogFormatError(LinkError):
    """A log file is unreadable, truncated beyond recovery, or not a log of a known kind."""

    exit_code = 2
