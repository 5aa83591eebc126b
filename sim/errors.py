"""Typed errors of the simulator: bad airframe files, bad setpoints, non-finite states."""

from __future__ import annotations


class SimError(Exception):
    """Base class of user-facing simulator errors; the CLI maps it to one line and exit 2."""

    exit_code: int = 2


class AirframeError(SimError):
    """An airframe file has missing or non-physical values."""


class SetpointError(SimError):
    """A setpoint is malformed (wrong shape) or would make the vehicle produce NaN."""


class NumericalError(SimError):
    """The integrator or a controller produced a non-finite value (never silently)."""
