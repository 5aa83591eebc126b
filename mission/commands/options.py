"""The option parsers the commands share: one spelling, one valid range, one error per option.

Every parser takes the option's text (or value) and returns what the command passes on, or raises
:class:`~mission.errors.InputError` with one line that names the option, says what is wrong and
shows a valid value, so the CLI prints ``error: ...`` and exits 2 (never a traceback).

``--speed`` means two different quantities, each with one range:

* In ``sim``, ``fly`` and ``replay`` it is a **time scale**: simulated (or logged) seconds per
  wall-clock second. One range for all three, :data:`TIME_SCALE_RANGE` = 0.1..100 (``replay``
  also takes ``max``: no pacing). 100 is the upper bound the ground side already accepted for a
  vehicle's clock (``FlightOptions``) and covers the vehicle's measured sweep (it keeps up to
  about 48x while hovering, ``bench/mavlink.py``); below 0.1 a 50 Hz setpoint stream would be
  5 Hz of wall time, slower than a MAVLink offboard timeout is tolerant of.
  Before this module the three commands accepted 0.1..20 (``fly``), 0.01..100 (``sim``, through
  the vehicle's own check) and any positive number (``replay``).
* In ``plan`` and ``import`` it is the **cruise speed** in m/s of the time allocation:
  :func:`cruise_speed`, any finite number > 0 (the trajectory's feasibility check judges it).
"""

from __future__ import annotations

import math

from mission.errors import InputError
from mission.types import GeoOrigin

__all__ = [
    "TIME_SCALE_RANGE",
    "cruise_speed",
    "density_range",
    "home",
    "link_url",
    "ned_point",
    "playback_speed",
    "time_scale",
    "triple",
    "wind",
]

#: Valid ``--speed`` time scale of ``sim``, ``fly`` and ``replay`` (inclusive).
TIME_SCALE_RANGE = (0.1, 100.0)
#: Valid ``--density`` (blocked fraction of a random map) of ``train`` and ``evaluate``.
DENSITY_RANGE = (0.0, 0.6)


def triple(text: str, option: str, example: str, what: str = "") -> tuple[float, float, float]:
    """``"a,b,c"`` -> three finite floats; ``what`` names them in the error (e.g. "N,E,D in m")."""
    parts = text.split(",")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        kind = f" {what}" if what else ""
        raise InputError(
            f"{option} must be three comma-separated finite numbers{kind} (e.g. {example}), "
            f"got {text!r}"
        )
    return vals[0], vals[1], vals[2]


def ned_point(text: str | None, option: str) -> tuple[float, float, float] | None:
    """A local position ``N,E,D`` in metres (``--start``, ``--goal``); None stays None."""
    if text is None:
        return None
    return triple(text, option, "2,3,-1.5", "N,E,D in metres")


def wind(text: str | None) -> tuple[float, float, float] | None:
    """``--wind N,E,D`` in m/s (a constant wind); None stays None."""
    if text is None:
        return None
    return triple(text, "--wind", "3,0,0", "N,E,D in m/s")


def home(text: str, option: str = "--home") -> GeoOrigin:
    """``LAT,LON,ALT_AMSL`` in degrees, degrees, metres -> :class:`GeoOrigin`."""
    lat, lon, alt = triple(text, option, "47.397742,8.545594,488", "LAT,LON,ALT_AMSL")
    try:
        return GeoOrigin(lat, lon, alt)
    except ValueError as err:
        raise InputError(f"{option} {text!r}: {err}") from None


def time_scale(value: float, option: str = "--speed") -> float:
    """A time scale (sim seconds per wall second) within :data:`TIME_SCALE_RANGE`."""
    lo, hi = TIME_SCALE_RANGE
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(
            f"{option} must be within {lo:g}..{hi:g} (times real time, 1 = real time), "
            f"got {value:g}"
        )
    return float(value)


def playback_speed(text: str, option: str = "--speed") -> float | None:
    """``replay --speed``: a time scale (:func:`time_scale`) or ``max`` (None: no pacing)."""
    if text.strip().lower() == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        lo, hi = TIME_SCALE_RANGE
        raise InputError(
            f"{option} {text!r}: use a factor within {lo:g}..{hi:g} (e.g. 4) or max"
        ) from None
    return time_scale(value, option)


def cruise_speed(value: float, option: str = "--speed") -> float:
    """A cruise speed in m/s: finite and > 0."""
    if not (math.isfinite(value) and value > 0.0):
        raise InputError(f"{option} must be a cruise speed > 0 m/s (e.g. 2), got {value:g}")
    return float(value)


def density_range(text: str, option: str = "--density") -> tuple[float, float]:
    """``"0.1-0.25"`` -> (0.1, 0.25); ``"0.2"`` -> (0.2, 0.2); within :data:`DENSITY_RANGE`."""
    try:
        parts = [float(x) for x in text.split("-")] if "-" in text.strip("-") else [float(text)]
    except ValueError:
        raise InputError(
            f"{option} must be a number or a range like 0.1-0.25, got {text!r}"
        ) from None
    lo, hi = parts[0], parts[-1]
    d_lo, d_hi = DENSITY_RANGE
    if len(parts) > 2 or not d_lo <= lo <= hi <= d_hi:
        raise InputError(
            f"{option} must be within {d_lo:g}..{d_hi:g} with low <= high, got {text!r}"
        )
    return lo, hi


def link_url(text: str, option: str) -> str:
    """A MAVLink UDP address (``HOST:PORT``, ``udpin://``, ``udpout://``), checked by the one
    URL parser of ``links``; returned unchanged for the endpoint to open."""
    from links.errors import AddressError
    from links.transport import parse_url

    try:
        parse_url(text)
    except AddressError as err:
        raise InputError(f"{option}: {err}") from None
    return text
