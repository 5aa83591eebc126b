"""Campaign files: the grid, the mission -> condition mapping, one-line errors naming the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mission.campaign import CampaignError, load_campaign, parse_campaign
from mission.campaign.runner import condition_of
from mission.cli import app

EXAMPLE = Path(__file__).resolve().parents[3] / "mission/data/campaigns/indoor_wind.toml"


def test_example_campaign_grid() -> None:
    c = load_campaign(EXAMPLE)
    doc = tomllib.loads(EXAMPLE.read_text())
    axes = (
        len(doc["planner"]["kind"]),
        len(doc["wind"]["speed_m_s"]),
        len(doc["wind"]["gust_std_m_s"]),
    )
    assert len(c.conditions) == axes[0] * axes[1] * axes[2]
    assert c.n_missions == len(c.conditions) * doc["repetitions"]
    labels = {cond.label() for cond in c.conditions}
    assert len(labels) == len(c.conditions)  # every condition is distinguishable by its label


def test_missions_interleave_conditions() -> None:
    c = parse_campaign({"seed": 1, "repetitions": 3, "wind": {"speed_m_s": [0.0, 1.0]}})
    pairs = [(condition_of(c, i)[0].index, condition_of(c, i)[1]) for i in range(c.n_missions)]
    assert pairs == [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2), (1, 2)]


def test_fingerprint_ignores_name_but_not_settings() -> None:
    a = parse_campaign({"seed": 1, "name": "a"})
    b = parse_campaign({"seed": 1, "name": "b"})
    c = parse_campaign({"seed": 2, "name": "a"})
    assert a.fingerprint() == b.fingerprint() != c.fingerprint()


BAD = [
    ({"repetitions": 3}, "seed"),
    ({"seed": 1, "bogus": 1}, "bogus"),
    ({"seed": -1}, "seed"),
    ({"seed": 1, "repetitions": 0}, "repetitions"),
    ({"seed": 1, "mode": "hardware"}, "mode"),
    ({"seed": 1, "sitl": {"loss": 0.9}}, "sitl.loss"),
    (
        {"seed": 1, "mode": "sitl", "sensors": {"position_noise_std_m": 0.01}},
        "sensors.position_noise_std_m",
    ),
    ({"seed": 1, "maps": [{"scenario": "mars"}]}, "maps[0].scenario"),
    ({"seed": 1, "maps": [{"scenario": "indoor", "file": "x.json"}]}, "maps[0]"),
    ({"seed": 1, "maps": [{"file": "no/such/map.json"}]}, "maps[0].file"),
    ({"seed": 1, "maps": [{"random": {"size": 3}}]}, "maps[0].random.size"),
    ({"seed": 1, "maps": [{"random": {"density": 0.9}}]}, "maps[0].random.density"),
    ({"seed": 1, "planner": {"kind": "rrt"}}, "planner.kind"),
    ({"seed": 1, "planner": {"kind": "waypoints"}}, "planner.waypoints"),
    ({"seed": 1, "planner": {"kind": "waypoints", "waypoints": [[0, 0]]}}, "planner.waypoints"),
    ({"seed": 1, "wind": {"speed_m_s": [0.0, "strong"]}}, "wind.speed_m_s[1]"),
    ({"seed": 1, "wind": {"speed_m_s": [1.0, 1.0]}}, "wind.speed_m_s"),
    ({"seed": 1, "wind": {"gust": 1.0}}, "wind.gust"),
    ({"seed": 1, "wind": {"gust_std_m_s": -0.5}}, "wind.gust_std_m_s"),
    ({"seed": 1, "vehicle": {"airframe": "zeppelin"}}, "vehicle.airframe[0]"),
    ({"seed": 1, "sensors": {"position_noise_std_m": 5.0}}, "sensors.position_noise_std_m"),
    ({"seed": 1, "start_goal": {"draw": "anywhere"}}, "start_goal.draw"),
    ({"seed": 1, "trajectory": {"speed_m_s": 0}}, "trajectory.speed_m_s"),
    ({"seed": 1, "success": {"max_tracking_error_m": True}}, "success.max_tracking_error_m"),
    ({"seed": 1, "sitl": "fast"}, "sitl"),
]


@pytest.mark.parametrize(("doc", "key"), BAD, ids=[k for _, k in BAD])
def test_bad_campaign_names_the_key(doc: dict, key: str) -> None:
    with pytest.raises(CampaignError) as err:
        parse_campaign(doc)
    msg = str(err.value)
    assert f"'{key}'" in msg
    assert "\n" not in msg


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("seed = 1\nrepetitions = 'many'\n", "'repetitions'"),
        ("seed = 1\n[wind]\nspeed_m_s = [0, -3]\n", "'wind.speed_m_s[1]'"),
        ("seed = \n", "not valid TOML"),
    ],
)
def test_cli_bad_campaign_is_one_line(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    result = CliRunner().invoke(app, ["campaign", "run", str(f), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert needle in lines[0]
    assert not (tmp_path / "o").exists()  # nothing written for an invalid campaign


def test_cli_missing_file_and_report_of_nothing(tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["campaign", "run", str(tmp_path / "none.toml")])
    assert r.exit_code == 2 and "does not exist" in r.output
    r = CliRunner().invoke(app, ["campaign", "report", str(tmp_path)])
    assert r.exit_code == 2 and "not a campaign results directory" in r.output


def test_objective_passes_through_only_if_the_generator_has_one() -> None:
    import dataclasses
    import inspect

    from mission.traj import TrajConfig, generate

    supported = "objective" in inspect.signature(generate).parameters or "objective" in {
        f.name for f in dataclasses.fields(TrajConfig)
    }
    doc = {"seed": 1, "trajectory": {"objective": ["peak", "snap"]}}
    if supported:
        assert [c.objective for c in parse_campaign(doc).conditions] == ["peak", "snap"]
        with pytest.raises(CampaignError, match=r"'trajectory\.objective\[1\]'"):
            parse_campaign({"seed": 1, "trajectory": {"objective": ["peak", "fastest"]}})
    else:
        with pytest.raises(CampaignError, match=r"'trajectory\.objective'"):
            parse_campaign(doc)


def test_fingerprint_follows_map_file_contents(tmp_path: Path) -> None:
    from mission.maps import indoor_map, save_map

    save_map(tmp_path / "room.json", indoor_map())
    doc = {"seed": 1, "maps": [{"file": "room.json"}]}
    before = parse_campaign(doc, base=tmp_path).fingerprint()
    text = (tmp_path / "room.json").read_text().replace('"margin_m": 0.05', '"margin_m": 0.1')
    (tmp_path / "room.json").write_text(text)
    assert parse_campaign(doc, base=tmp_path).fingerprint() != before
