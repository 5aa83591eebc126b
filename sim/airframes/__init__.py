"""Airframes: ``AirframeParams`` presets (``x500`` default, ``lee2010``, ``hummingbird``) and a
TOML loader for user airframes.

A TOML airframe names every field of ``AirframeParams`` (units in the key names), or starts from
a preset with ``base = "x500"`` and overrides some::

    name = "heavy-x500"
    base = "x500"
    mass_kg = 2.4
    inertia_kg_m2 = [0.026, 0.026, 0.048]     # diagonal, or a full 3x3 list of rows

Anything missing, unknown or non-physical raises ``sim.errors.AirframeError`` (one line).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

from sim.airframes.hummingbird import HUMMINGBIRD
from sim.airframes.lee2010 import LEE2010
from sim.airframes.params import AirframeParams
from sim.airframes.x500 import X500
from sim.errors import AirframeError

__all__ = ["DEFAULT_AIRFRAME", "PRESETS", "AirframeParams", "airframe_from_dict", "load_airframe"]

PRESETS: dict[str, AirframeParams] = {a.name: a for a in (X500, LEE2010, HUMMINGBIRD)}
DEFAULT_AIRFRAME = "x500"

_FIELDS = {f.name for f in dataclasses.fields(AirframeParams)}
_REQUIRED = {
    f.name
    for f in dataclasses.fields(AirframeParams)
    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
}


def _inertia(value: Any) -> tuple[tuple[float, float, float], ...]:
    try:
        if len(value) == 3 and all(isinstance(v, (int, float)) for v in value):
            d = [float(v) for v in value]
            return ((d[0], 0.0, 0.0), (0.0, d[1], 0.0), (0.0, 0.0, d[2]))
        rows = tuple(tuple(float(x) for x in row) for row in value)
    except (TypeError, ValueError):
        raise AirframeError(
            "airframe inertia_kg_m2 must be 3 diagonal values or a 3x3 list of rows [kg m^2]"
        ) from None
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise AirframeError(
            "airframe inertia_kg_m2 must be 3 diagonal values or a 3x3 list of rows"
        )
    return rows  # type: ignore[return-value]


def airframe_from_dict(data: dict[str, Any], origin: str = "airframe") -> AirframeParams:
    """Build validated ``AirframeParams`` from a TOML-like mapping (``base`` = preset to extend)."""
    data = dict(data)
    base_name = data.pop("base", None)
    unknown = sorted(set(data) - _FIELDS)
    if unknown:
        raise AirframeError(f"{origin}: unknown airframe keys {unknown}; valid: {sorted(_FIELDS)}")
    values: dict[str, Any] = {}
    if base_name is not None:
        if base_name not in PRESETS:
            raise AirframeError(f"{origin}: base {base_name!r} is not a preset ({sorted(PRESETS)})")
        values = {f: getattr(PRESETS[base_name], f) for f in _FIELDS}
    values.update(data)
    missing = sorted(_REQUIRED - set(values))
    if missing:
        raise AirframeError(f'{origin}: missing airframe keys {missing} (or give base = "x500")')
    for key, val in values.items():
        if key in ("name", "source"):
            if not isinstance(val, str):
                raise AirframeError(f"{origin}: {key} must be a string")
        elif key == "inertia_kg_m2":
            values[key] = _inertia(val)
        elif key == "rotor_positions_frd_m":
            try:
                values[key] = tuple((float(p[0]), float(p[1])) for p in val)
            except (TypeError, ValueError, IndexError):
                raise AirframeError(
                    f"{origin}: rotor_positions_frd_m must be 4 [x, y] pairs"
                ) from None
        elif key == "rotor_directions":
            try:
                values[key] = tuple(int(d) for d in val)
            except (TypeError, ValueError):
                raise AirframeError(f"{origin}: rotor_directions must be four of +1/-1") from None
        else:
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise AirframeError(f"{origin}: {key} must be a number, got {val!r}")
            if not math.isfinite(float(val)):
                raise AirframeError(f"{origin}: {key} must be finite, got {val!r}")
            values[key] = float(val)
    try:
        return AirframeParams(**values)
    except AirframeError as err:
        raise AirframeError(f"{origin}: {err}") from None


def load_airframe(name_or_path: str | Path) -> AirframeParams:
    """A preset by name (``x500``, ``lee2010``, ``hummingbird``) or a user TOML file by path."""
    key = str(name_or_path)
    if key in PRESETS:
        return PRESETS[key]
    path = Path(key)
    if not path.suffix == ".toml" or not path.is_file():
        raise AirframeError(
            f"unknown airframe {key!r}: use a preset ({', '.join(sorted(PRESETS))}) "
            "or the path of an existing .toml file"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise AirframeError(f"{path}: not valid TOML ({err})") from None
    data.setdefault("name", path.stem)
    return airframe_from_dict(data, origin=str(path))
