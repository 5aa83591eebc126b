"""``uavmission simulate``: metrics, JSON, plots, and one-line errors with exit 2."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from mission.cli import app

G = 9.81
MASS = 2.0


def _trajectory(T: float, dist: np.ndarray, h: float = 0.01) -> dict:
    """A rest-to-rest quintic (minimum-jerk) move by ``dist`` from (0, 0, -1)."""
    t = np.arange(0.0, T + 1e-9, h)
    s = t / T
    pos_s = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel_s = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    acc_s = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    jerk_s = (60 - 360 * s + 360 * s**2) / T**3
    snap_s = (-360 + 720 * s) / T**4
    p = np.array([0.0, 0.0, -1.0]) + np.outer(pos_s, dist)
    a = np.outer(acc_s, dist)
    thrust_vec = MASS * (a - np.array([0.0, 0.0, G]))
    f = np.linalg.norm(thrust_vec, axis=1)
    return {
        "t": t.tolist(),
        "position": p.tolist(),
        "velocity": np.outer(vel_s, dist).tolist(),
        "acceleration": a.tolist(),
        "jerk": np.outer(jerk_s, dist).tolist(),
        "snap": np.outer(snap_s, dist).tolist(),
        "thrust": f.tolist(),
        "thrust_direction": (thrust_vec / f[:, None]).tolist(),
    }


def _plan(tmp_path, with_baseline: bool = True, **overrides) -> str:
    dist = np.array([2.0, 1.0, -0.5])
    doc = {
        "format": "uavmission.plan",
        "version": 1,
        "frame": "local_ned",
        "origin": None,
        "waypoints": [[0.0, 0.0, -1.0], (np.array([0.0, 0.0, -1.0]) + dist).tolist()],
        "waypoint_times_s": [0.0, 4.0],
        "waypoint_indices": [0, 400],
        "h_s": 0.01,
        "mass_kg": MASS,
        "gravity_m_s2": G,
        "weights": {"Q": [[1.0]], "R": [[1.0]], "S": [[1.0]]},
        "initial_state": {
            "position_ned_m": [0.0, 0.0, -1.0],
            "velocity_ned_m_s": [0.0, 0.0, 0.0],
            "acceleration_ned_m_s2": [0.0, 0.0, 0.0],
            "jerk_ned_m_s3": [0.0, 0.0, 0.0],
        },
        "terminal_rest": True,
        "trajectory": _trajectory(4.0, dist),
        "metrics": {},
    }
    if with_baseline:
        # a more aggressive profile through the same endpoints (it needs more peak thrust)
        fast = _trajectory(2.5, dist)
        n_pad = 150
        for key in fast:
            if key == "t":
                fast[key] = np.arange(0.0, 4.0 + 1e-9, 0.01).tolist()
            else:
                last = fast[key][-1]
                rest = last if key in ("position", "thrust", "thrust_direction") else [0.0] * 3
                fast[key] = fast[key] + [rest] * n_pad
        doc["baselines"] = {"cubic_spline_not_a_knot": {"trajectory": fast, "metrics": {}}}
    doc.update(overrides)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return str(path)


def test_simulate_json_metrics_and_thrust_comparison(tmp_path) -> None:
    result = CliRunner().invoke(app, ["simulate", _plan(tmp_path), "--json", "--rate", "250"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    opt = report["runs"]["optimal"]
    assert opt["rms_position_error_m"] < 0.02 and opt["max_position_error_m"] < 0.05
    # the gentle move needs less peak thrust than the aggressive one, as planned
    spline = report["runs"]["cubic_spline_not_a_knot"]
    assert opt["peak_thrust_newton"] < spline["peak_thrust_newton"]
    assert report["comparison"]["peak_thrust_optimal_over_spline"] < 1.0
    # the flown mean thrust is about the weight (the move starts and ends at rest)
    assert abs(opt["mean_thrust_newton"] - MASS * G) < 0.05 * MASS * G
    assert opt["thrust_energy_n2_s"] == pytest.approx((MASS * G) ** 2 * opt["duration_s"], rel=0.05)
    assert all(math.isfinite(v) for v in opt.values())


def test_simulate_plots_and_table(tmp_path) -> None:
    out = tmp_path / "figs"
    result = CliRunner().invoke(
        app, ["simulate", _plan(tmp_path), "--plot", str(out), "--wind", "1,0,0"]
    )
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == [
        "fig4_tracking_optimal.png",
        "fig5_tracking_cubic_spline_not_a_knot.png",
        "fig6_thrust.png",
    ]
    assert all((out / n).stat().st_size > 10_000 for n in names)
    assert "RMS position error" in result.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--airframe", "f450"], "unknown airframe"),
        (["--wind", "1,2"], "--wind"),
        (["--rate", "5"], "--rate"),
    ],
)
def test_bad_options_are_one_line_exit_2(tmp_path, args, needle) -> None:
    result = CliRunner().invoke(app, ["simulate", _plan(tmp_path), *args])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0]


def test_bad_plans_are_one_line_exit_2(tmp_path) -> None:
    bad_airframe = tmp_path / "bad.toml"
    bad_airframe.write_text('base = "x500"\nmass_kg = -2\n', encoding="utf-8")
    cases = [
        (_plan(tmp_path, trajectory=None), "trajectory"),
        (_plan(tmp_path, trajectory={"t": [0.0, float("nan")]}), "plan.json"),
    ]
    for path, needle in cases:
        result = CliRunner().invoke(app, ["simulate", path])
        assert result.exit_code == 2, result.output
        assert result.output.count("\n") == 1 and needle in result.output
    result = CliRunner().invoke(app, ["simulate", str(tmp_path / "missing.json")])
    assert result.exit_code == 2 and "not found" in result.output
    result = CliRunner().invoke(
        app, ["simulate", _plan(tmp_path, False), "--airframe", str(bad_airframe)]
    )
    assert result.exit_code == 2 and "mass_kg" in result.output
