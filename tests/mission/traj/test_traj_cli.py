"""``uavmission plan`` through typer's CliRunner: outputs, inputs, and bad-input exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mission.cli import app
from mission.files.planjson import read_plan

runner = CliRunner()


def _run(args: list[str]):
    return runner.invoke(app, ["plan", *args])


def test_plan_indoor_scenario_writes_plan_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    # --planner none: the scenario's hand-made reference waypoints (no DQN)
    res = _run(
        [
            "--scenario",
            "indoor",
            "--planner",
            "none",
            "--out",
            str(out),
            "--plot",
            str(tmp_path / "fig"),
            "--baselines",
        ]
    )
    assert res.exit_code == 0, res.output
    for label in ("optimal", "spline not-a-knot", "spline clamped", "min-snap poly"):
        assert label in res.stdout
    doc = read_plan(out)
    assert len(doc.waypoints_ned_m) == 5
    assert "cubic_spline_not_a_knot" in doc.baselines
    assert doc.metrics["max_miss_m"] < 1e-2
    for name in ("paths_3d.png", "thrust.png"):
        png = tmp_path / "fig" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_json_with_times_and_csv(tmp_path: Path) -> None:
    wp = tmp_path / "w.json"
    wp.write_text(
        json.dumps({"waypoints": [[0, 0, -1], [2, 0, -1], [2, 2, -2]], "times": [0, 2, 4]})
    )
    out = tmp_path / "a.json"
    res = _run(["--waypoints", str(wp), "--out", str(out), "--h", "0.02", "--mass", "2.0"])
    assert res.exit_code == 0, res.output
    doc = read_plan(out)
    assert doc.h_s == 0.02 and doc.mass_kg == 2.0
    assert list(doc.waypoint_times_s) == [0.0, 2.0, 4.0]
    assert doc.baselines == {} and "spline" not in res.stdout  # baselines only on request
    csv = tmp_path / "w.csv"
    csv.write_text("n,e,d\n0,0,-1\n3,0,-1\n3,3,-1.5\n")
    res = _run(["--waypoints", str(csv), "--out", str(tmp_path / "b.json"), "--speed", "1.0"])
    assert res.exit_code == 0, res.output
    doc = read_plan(tmp_path / "b.json")
    assert doc.generator["time_allocation"] == "trapezoidal"
    assert doc.waypoint_times_s[-1] > 6.0  # 6 m at <= 1 m/s


def _bad(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    ("setup", "extra", "match"),
    [
        (lambda d: str(d / "missing.json"), [], "not found"),
        (lambda d: _bad(d, "x.json", "{not json"), [], "not valid JSON"),
        (lambda d: _bad(d, "x.txt", "hello world\nfoo bar\n"), [], "neither JSON nor numeric CSV"),
        (lambda d: _bad(d, "x.json", '{"points": [[0,0,0]]}'), [], '"waypoints" key'),
        (lambda d: _bad(d, "x.json", '{"waypoints": []}'), [], "non-empty"),
        (lambda d: _bad(d, "x.json", '{"waypoints": [1, 2, 3]}'), [], "shape"),
        (lambda d: _bad(d, "x.json", '{"waypoints": [[0, 0, NaN]]}'), [], "NaN"),
        (
            lambda d: _bad(d, "x.json", '{"waypoints": [[0,0,0],[1,0,0]], "times": [1, 1]}'),
            [],
            "increasing",
        ),
        (lambda d: _bad(d, "x.csv", "0,0,0\n1,2\n"), [], "columns"),
        (lambda d: _bad(d, "x.json", '{"waypoints": [[0,0,0],[1,0,0]]}'), ["--h", "0"], "h_s"),
        (lambda d: _bad(d, "x.json", '{"waypoints": [[0,0,0],[1,0,0]]}'), ["--h", "-1"], "h_s"),
        (
            lambda d: _bad(d, "x.json", '{"waypoints": [[0,0,0],[1,0,0]]}'),
            ["--q", "0,-1,0,0"],
            "semi-definite",
        ),
        (lambda d: _bad(d, "x.json", '{"waypoints": [[0,0,0],[1,0,0]]}'), ["--q", "1,2"], "--q"),
        (lambda d: _bad(d, "x.json", '{"waypoints": [[0,0,0],[1,0,0]]}'), ["--r", "0"], "R"),
        (
            lambda d: _bad(d, "x.json", '{"waypoints": [[0,0,0]]}'),
            ["--scenario", "indoor"],
            "or a map",
        ),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path: Path, setup, extra: list[str], match: str) -> None:
    res = _run(["--waypoints", setup(tmp_path), "--out", str(tmp_path / "o.json"), *extra])
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert match in lines[0]
    assert "Traceback" not in res.output
    assert not (tmp_path / "o.json").exists()


def test_unknown_scenario_and_nothing_given(tmp_path: Path) -> None:
    res = _run(["--scenario", "moon", "--planner", "none"])
    assert res.exit_code == 2 and "unknown scenario" in res.stderr
    res = _run([])
    assert res.exit_code == 2 and "--waypoints" in res.stderr


def test_plan_stretch_and_free_end_flags(tmp_path: Path) -> None:
    wp = tmp_path / "fast.json"
    wp.write_text(
        json.dumps({"waypoints": [[0, 0, -1], [6, 0, -3], [0, 4, -1]], "times": [0, 1.2, 2.4]})
    )
    res = _run(["--waypoints", str(wp), "--out", str(tmp_path / "a.json")])
    assert res.exit_code == 0 and "feasibility:" in res.stdout  # violations are reported
    res = _run(
        ["--waypoints", str(wp), "--out", str(tmp_path / "b.json"), "--stretch", "--free-end"]
    )
    assert res.exit_code == 0, res.output
    doc = read_plan(tmp_path / "b.json")
    assert doc.generator["stretch_factor"] > 1.0 and doc.generator["findings"] == []
    assert doc.metrics["feasible"] is True and doc.terminal_rest is False
    assert doc.waypoint_times_s[-1] > 2.4


def test_plan_hard_waypoints_round_trip(tmp_path: Path) -> None:
    wp = tmp_path / "w.json"
    wp.write_text(json.dumps({"waypoints": [[0, 0, -1], [2, 1, -1.5], [4, 0, -1]]}))
    res = _run(["--waypoints", str(wp), "--out", str(tmp_path / "h.json"), "--s", "inf"])
    assert res.exit_code == 0, res.output
    doc = read_plan(tmp_path / "h.json")
    assert doc.weights["S"] is None and doc.weights["S_hard"] is True
    assert doc.metrics["max_miss_m"] < 1e-9 and doc.metrics["solver"] == "banded"


def test_plan_objective_is_recorded_and_snap_is_the_paper_problem(tmp_path: Path) -> None:
    wp = tmp_path / "w.json"
    wp.write_text(
        json.dumps({"waypoints": [[0, 0, -1], [2, 0, -1], [2, 2, -2]], "times": [0, 2, 4]})
    )
    peaks = {}
    for objective in ("peak", "snap"):
        out = tmp_path / f"{objective}.json"
        args = ["--waypoints", str(wp), "--out", str(out), "--objective", objective]
        res = _run(args)
        assert res.exit_code == 0, res.output
        doc = read_plan(out)
        assert doc.generator["objective"] == objective
        assert doc.metrics["objective"] == objective
        assert doc.metrics["max_miss_m"] < 1e-3
        peaks[objective] = doc.metrics["peak_thrust_newton"]
    assert peaks["peak"] < peaks["snap"]
    res = _run(["--waypoints", str(wp), "--out", str(tmp_path / "x.json"), "--objective", "min"])
    assert res.exit_code == 2
    assert "objective must be peak or snap" in res.output
    assert "Traceback" not in res.output
