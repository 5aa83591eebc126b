"""Airframes: presets are physical, TOML files load, bad values give one-line AirframeErrors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.airframes import PRESETS, AirframeParams, load_airframe
from sim.errors import AirframeError


def test_presets() -> None:
    assert load_airframe("x500").mass_kg == 2.0
    lee = load_airframe("lee2010")
    assert lee.mass_kg == 4.34 and np.allclose(np.diag(lee.inertia), [0.0820, 0.0845, 0.1377])
    for a in PRESETS.values():
        assert a.thrust_to_weight > 1.0
        assert a.source
        assert abs(np.linalg.det(a.allocation)) > 0


def test_toml_full_and_with_base(tmp_path) -> None:
    p = tmp_path / "quad.toml"
    p.write_text(
        """
name = "mine"
mass_kg = 1.2
inertia_kg_m2 = [0.01, 0.011, 0.02]
rotor_positions_frd_m = [[0.15, 0.15], [-0.15, -0.15], [0.15, -0.15], [-0.15, 0.15]]
rotor_directions = [1, 1, -1, -1]
yaw_moment_coefficient_m = 0.015
rotor_thrust_max_newton = 6.0
motor_time_constant_up_s = 0.02
""",
        encoding="utf-8",
    )
    a = load_airframe(p)
    assert a.name == "mine" and a.mass_kg == 1.2 and a.inertia[1, 1] == 0.011
    q = tmp_path / "heavy.toml"
    q.write_text('base = "x500"\nmass_kg = 2.4\n', encoding="utf-8")
    b = load_airframe(q)
    assert b.name == "heavy" and b.mass_kg == 2.4  # name defaults to the file stem
    assert b.rotor_positions_frd_m == PRESETS["x500"].rotor_positions_frd_m


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ('base = "x500"\nmass_kg = -1.0\n', "mass_kg must be > 0"),
        ('base = "x500"\ninertia_kg_m2 = [0.02, -0.01, 0.04]\n', "positive definite"),
        ('base = "x500"\ninertia_kg_m2 = [0.01, 0.01, 0.05]\n', "triangle inequality"),
        (
            'base = "x500"\ninertia_kg_m2 = [[0.02, 0.01, 0], [0, 0.02, 0], [0, 0, 0.04]]\n',
            "symmetric",
        ),
        ('base = "x500"\nrotor_thrust_max_newton = 4.0\n', "cannot hover"),
        ('base = "x500"\nrotor_directions = [1, 1, 1, -1]\n', "two of each"),
        ('base = "x500"\nmass_kg = "heavy"\n', "must be a number"),
        ('base = "x500"\nwingspan_m = 3\n', "unknown airframe keys"),
        ('base = "f450"\n', "not a preset"),
        ("mass_kg = 1.0\n", "missing airframe keys"),
        ("mass_kg = = 1\n", "not valid TOML"),
        ('base = "x500"\nmass_kg = nan\n', "finite"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, body, needle) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(body, encoding="utf-8")
    with pytest.raises(AirframeError) as err:
        load_airframe(p)
    msg = str(err.value)
    assert needle in msg and "\n" not in msg


def test_unknown_name_or_missing_file() -> None:
    with pytest.raises(AirframeError, match="unknown airframe"):
        load_airframe("f450")
    with pytest.raises(AirframeError, match="unknown airframe"):
        load_airframe("/nonexistent/quad.toml")


@settings(max_examples=40, deadline=None)
@given(
    mass=st.floats(allow_nan=True, allow_infinity=True).filter(lambda m: not (m > 0 and m < 1e300))
)
def test_any_nonpositive_or_nonfinite_mass_is_rejected(mass) -> None:
    with pytest.raises(AirframeError):
        dataclasses.replace(PRESETS["x500"], mass_kg=mass)


def test_params_are_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        PRESETS["x500"].mass_kg = 3.0  # type: ignore[misc]
    assert isinstance(PRESETS["x500"], AirframeParams)
