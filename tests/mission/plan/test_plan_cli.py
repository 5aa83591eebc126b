"""CLI: train / evaluate / plan on maps, and bad input as one line with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mission.cli import app
from mission.files.planjson import read_plan
from mission.maps import indoor_map, map_to_dict


def _run(args: list[str]):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(app, args)


def _one_line_error(result, fragment: str) -> None:  # type: ignore[no-untyped-def]
    assert result.exit_code == 2, result.output
    text = result.stderr if hasattr(result, "stderr") else result.output
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), text
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in result.output


def test_plan_indoor_with_the_dqn(tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    r = _run(["plan", "--scenario", "indoor", "--out", str(out), "--plot", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "planner " in r.output and "F =" in r.output  # dqn, or astar after a fallback
    doc = read_plan(out)
    assert doc.map is not None and doc.map["name"] == "indoor"
    assert doc.planner is not None and doc.planner["used"] in ("dqn", "astar")
    assert doc.planner["F_ratio_to_exact"] > 0
    assert (tmp_path / "map_3d.png").stat().st_size > 10_000


def test_plan_random_map_with_astar(tmp_path: Path) -> None:
    out = tmp_path / "p.json"
    r = _run(["plan", "--random-map", "7", "--planner", "astar", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert read_plan(out).planner["used"] == "astar"  # type: ignore[index]


def test_plan_map_file_with_start_goal(tmp_path: Path) -> None:
    mp = tmp_path / "room.json"
    mp.write_text(json.dumps(map_to_dict(indoor_map())))
    out = tmp_path / "p.json"
    r = _run(
        ["plan", "--map", str(mp), "--start", "1,1,-1.5", "--goal", "7,5,-2", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert read_plan(out).planner["goal_ned_m"] == [7.0, 5.0, -2.0]  # type: ignore[index]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--start", "3.5,2.5,-1"], "inside an obstacle"),
        (["--goal", "9,2,-1"], "outside the map"),
        (["--goal", "1,2"], "three"),
        (["--planner", "rrt"], "--planner"),
    ],
)
def test_plan_bad_points(tmp_path: Path, args: list[str], fragment: str) -> None:
    r = _run(["plan", "--scenario", "indoor", "--out", str(tmp_path / "p.json"), *args])
    _one_line_error(r, fragment)


def test_plan_unreachable_malformed_map_and_bad_model(tmp_path: Path) -> None:
    doc = map_to_dict(indoor_map())
    doc["obstacles"].append({"type": "box", "min_ned_m": [3.9, 0, -3], "max_ned_m": [4.1, 6, 0]})
    closed = tmp_path / "closed.json"
    closed.write_text(json.dumps(doc))
    _one_line_error(
        _run(["plan", "--map", str(closed), "--out", str(tmp_path / "p.json")]), "unreachable"
    )
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "uavmission.map", "bounds_ned_m": {"min": [0, 0]}}')
    _one_line_error(_run(["plan", "--map", str(bad)]), "bounds_ned_m")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"garbage" * 100)
    _one_line_error(_run(["plan", "--scenario", "indoor", "--model", str(junk)]), "corrupt")


def test_train_and_evaluate_tiny(tmp_path: Path) -> None:
    model = tmp_path / "m.pt"
    r = _run(
        [
            "train",
            "--steps",
            "300",
            "--learning-starts",
            "200",
            "--eval-every",
            "300",
            "--eval-maps",
            "3",
            "--out",
            str(model),
        ]
    )
    assert r.exit_code == 0, r.output
    assert "validation success" in r.output and model.is_file()
    from mission.plan.dqn import load_model

    command = load_model(model)[2]["command"]  # the model file names the command that made it
    assert command.startswith("uavmission train --size 16 ") and "--steps 300 " in command
    r = _run(["evaluate", "--maps", "3", "--model", str(model), "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(res) >= {"dqn", "greedy", "pipeline"}
    assert res["pipeline"]["success_rate"] == 1.0 and res["pipeline"]["collisions"] == 0
    _one_line_error(_run(["train", "--density", "0.5-0.1"]), "--density")
    _one_line_error(_run(["evaluate", "--maps", "0"]), "--maps")
    _one_line_error(_run(["train", "--epsilon", "1.5-0.1"]), "--epsilon")
    _one_line_error(_run(["train", "--init-from", str(tmp_path / "none.pt")]), "does not exist")
    _one_line_error(
        _run(["train", "--steps", "10", "--resume", "--out", str(tmp_path / "x.pt")]), "resume"
    )
