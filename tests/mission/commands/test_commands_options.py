"""The shared option parsers, and that every command with a time-scale ``--speed`` accepts the
same range and says it in one line."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from mission.cli import app
from mission.commands import options
from mission.errors import InputError

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(st.tuples(finite, finite, finite))
def test_triple_reads_back_what_repr_wrote(vals: tuple[float, float, float]) -> None:
    text = ",".join(repr(v) for v in vals)
    assert options.triple(text, "--x", "1,2,3") == vals


@pytest.mark.parametrize("text", ["1,2", "1,2,3,4", "a,b,c", "1,nan,3", "1,inf,2", "", "1;2;3"])
def test_triple_rejects_with_the_option_name(text: str) -> None:
    with pytest.raises(InputError, match=r"^--wind must be three comma-separated finite numbers"):
        options.triple(text, "--wind", "3,0,0")


def test_none_stays_none_and_home_is_checked() -> None:
    assert options.ned_point(None, "--start") is None and options.wind(None) is None
    h = options.home("47.397742,8.545594,488")
    assert (h.lat_deg, h.lon_deg, h.alt_amsl_m) == (47.397742, 8.545594, 488.0)
    with pytest.raises(InputError, match="LAT,LON,ALT_AMSL"):
        options.home("47.3,8.5")
    with pytest.raises(InputError, match=r"^--home '95,8.5,100': .*latitude"):
        options.home("95,8.5,100")


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_time_scale_is_exactly_the_documented_range(value: float) -> None:
    lo, hi = options.TIME_SCALE_RANGE
    if math.isfinite(value) and lo <= value <= hi:
        assert options.time_scale(value) == value
        assert options.playback_speed(repr(value)) == value
    else:
        with pytest.raises(InputError, match=r"^--speed must be within 0\.1\.\.100"):
            options.time_scale(value)


def test_playback_speed_max_and_garbage() -> None:
    assert options.playback_speed("max") is None and options.playback_speed(" MAX ") is None
    with pytest.raises(InputError, match=r"--speed 'fast': use a factor within 0\.1\.\.100"):
        options.playback_speed("fast")


@pytest.mark.parametrize(
    ("text", "expected"), [("0.2", (0.2, 0.2)), ("0.1-0.25", (0.1, 0.25)), ("0-0.6", (0.0, 0.6))]
)
def test_density_range(text: str, expected: tuple[float, float]) -> None:
    assert options.density_range(text) == expected


@pytest.mark.parametrize("text", ["0.5-0.1", "0.7", "x", "0.1-0.2-0.3"])
def test_density_range_rejects(text: str) -> None:
    with pytest.raises(InputError, match=r"^--density"):
        options.density_range(text)


def test_link_url_delegates_to_the_links_parser() -> None:
    assert options.link_url("udpin://127.0.0.1:14540", "--udp") == "udpin://127.0.0.1:14540"
    assert options.link_url("127.0.0.1:14550", "--gcs") == "127.0.0.1:14550"
    for bad in ("localhost", "tcp://127.0.0.1:5760", "127.0.0.1:99999"):
        with pytest.raises(InputError, match=r"^--udp: "):
            options.link_url(bad, "--udp")


@pytest.mark.parametrize("speed", ["0.05", "100.5"])
@pytest.mark.parametrize(
    "argv",
    [["sim", "--duration", "1"], ["fly", "--udp"], ["replay", "missing.mcap"]],
    ids=["sim", "fly", "replay"],
)
def test_one_time_scale_range_for_sim_fly_and_replay(argv: list[str], speed: str) -> None:
    result = CliRunner().invoke(app, [*argv, "--speed", speed])
    assert result.exit_code == 2
    lines = result.stderr.splitlines()
    assert lines == [
        f"error: --speed must be within 0.1..100 (times real time, 1 = real time), "
        f"got {float(speed):g}"
    ]
