"""Running campaigns: rows, determinism across executors and worker counts, resume after SIGKILL."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from campaign_helpers import deterministic
from typer.testing import CliRunner

from mission.campaign import COLUMNS, load_campaign, load_results, read_manifest, run_campaign
from mission.campaign.runner import smooth_noise
from mission.campaign.store import read_journal
from mission.cli import app

UAVMISSION = Path(sys.executable).parent / "uavmission"


def test_rows_are_complete_and_plausible(serial_rows: list[dict]) -> None:
    assert [r["index"] for r in serial_rows] == list(range(24))
    assert all(set(r) == set(COLUMNS) for r in serial_rows)
    ok = [r for r in serial_rows if r["success"]]
    assert len(ok) >= 20  # gentle conditions: nearly everything flies
    for r in ok:
        assert r["failure_reason"] is None
        assert 0.0 < r["tracking_rms_m"] <= r["tracking_max_m"] < 0.5
        assert r["min_clearance_m"] >= 0.0
        assert r["peak_thrust_n"] > 0 and r["energy_n2_s"] > 0 and r["flight_time_s"] > 1
        assert r["plan_time_s"] > 0 and r["generate_time_s"] > 0
    for r in serial_rows:
        if not r["success"]:
            assert r["failure_reason"]
    # Wind is the campaign's wind: speed, and a direction drawn per mission.
    for r in serial_rows:
        if r["wind_direction_deg"] is not None:
            assert math.hypot(r["wind_n_m_s"], r["wind_e_m_s"]) == pytest.approx(
                r["wind_speed_m_s"], abs=1e-12
            )
    # Per-mission random maps: one map seed per random-map mission, all different.
    seeds = [r["map_seed"] for r in serial_rows if r["map_kind"] == "random"]
    assert len(seeds) == 12 and len(set(seeds)) == 12
    # Wind hurts tracking: the windy missions' median RMS is larger than the calm ones'.
    calm = np.median([r["tracking_rms_m"] for r in ok if r["wind_speed_m_s"] == 0])
    windy = np.median([r["tracking_rms_m"] for r in ok if r["wind_speed_m_s"] == 4])
    assert windy > calm


@pytest.mark.parametrize(("workers", "chunk"), [(1, 1), (2, 3)])
def test_pool_equals_serial(
    small_campaign_file: Path, serial_rows: list[dict], tmp_path: Path, workers: int, chunk: int
) -> None:
    run_campaign(
        load_campaign(small_campaign_file),
        tmp_path,
        executor="pool",
        workers=workers,
        chunk=chunk,
        progress=False,
    )
    rows = load_results(tmp_path).to_pylist()
    assert deterministic(rows) == deterministic(serial_rows)
    pids = {r["worker"] for r in rows}
    assert len(pids) <= workers and str(os.getpid()) not in {p.split(":")[1] for p in pids}


def test_limit_then_resume_runs_each_index_once(
    small_campaign_file: Path, serial_rows: list[dict], tmp_path: Path
) -> None:
    c = load_campaign(small_campaign_file)
    first = run_campaign(c, tmp_path, executor="serial", progress=False, limit=10, batch_rows=4)
    assert (first.ran, first.complete) == (10, False)
    assert read_manifest(tmp_path)["complete"] is False
    before = {r["index"]: r for r in load_results(tmp_path).to_pylist()}
    second = run_campaign(c, tmp_path, executor="serial", progress=False, batch_rows=4)
    assert (second.already_done, second.ran, second.complete) == (10, 14, True)
    rows = load_results(tmp_path).to_pylist()
    assert deterministic(rows) == deterministic(serial_rows)
    for r in rows:  # the first call's rows are kept as written, timing included
        if r["index"] in before:
            assert r == before[r["index"]]
    assert read_manifest(tmp_path)["complete"] is True
    again = run_campaign(c, tmp_path, executor="serial", progress=False)
    assert again.ran == 0


def test_other_campaign_in_same_dir_is_refused(small_campaign_file: Path, tmp_path: Path) -> None:
    run_campaign(load_campaign(small_campaign_file), tmp_path, "serial", progress=False, limit=1)
    other = tmp_path / "other.toml"
    other.write_text(small_campaign_file.read_text().replace("seed = 11", "seed = 12"))
    r = CliRunner().invoke(app, ["campaign", "run", str(other), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "different campaign" in r.output


def _rows_written(out: Path) -> int:
    n = len(read_journal(out))
    for p in out.glob("part-*.parquet"):
        try:
            n += pq.read_metadata(p).num_rows
        except OSError:
            pass
    return n


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purposes (its parent, the killed campaign, never reaped it).
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.system
def test_sigkill_mid_run_then_resume(
    small_campaign_file: Path, serial_rows: list[dict], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    cmd = [str(UAVMISSION), "campaign", "run", str(small_campaign_file), "--out", str(out),
           "--workers", "2", "--chunk", "1", "--flush-every", "4", "--quiet"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while _rows_written(out) < 6 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the campaign finished before it could be interrupted"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    written = {r["index"]: r for r in load_results(out).to_pylist()}
    assert 6 <= len(written) < 24
    assert list(out.glob("part-*.parquet"))  # both a part-file and the journal were in use
    # The pool's workers notice their campaign is gone and exit on their own.
    pids = {int(r["worker"].split(":")[1]) for r in written.values()}
    deadline = time.monotonic() + 15
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids)

    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{len(written)} were already done" in done.stdout
    assert "24/24 complete" in done.stdout
    rows = load_results(out).to_pylist()
    assert [r["index"] for r in rows] == list(range(24))  # each index exactly once
    assert deterministic(rows) == deterministic(serial_rows)
    for r in rows:  # nothing written before the kill was lost or run again
        if r["index"] in written:
            assert r == written[r["index"]]


def test_report_prints_conditions_and_writes_plots(
    small_campaign_file: Path, tmp_path: Path
) -> None:
    run_campaign(load_campaign(small_campaign_file), tmp_path / "r", "serial", progress=False,
                 limit=8)
    res = CliRunner().invoke(
        app, ["campaign", "report", str(tmp_path / "r"), "--plots", str(tmp_path / "png")]
    )
    assert res.exit_code == 0, res.output
    assert "8 of 24 missions (incomplete)" in res.output
    assert "wind=4" in res.output and "p95" in res.output
    for name in ("cdf_tracking_rms", "cdf_tracking_max", "cdf_clearance", "success_vs_wind"):
        png = tmp_path / "png" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_smooth_noise_is_stationary_unit_variance() -> None:
    rng = np.random.default_rng(5)
    h, tau = 0.002, 0.2
    n = smooth_noise(rng, (2, 200_000, 3), h, tau)
    assert n.shape == (2, 200_000, 3)
    # 200k samples at h = 2 ms span 400 s = 2000 correlation times: std within a few percent,
    # at the start as at the end (started stationary).
    assert np.std(n) == pytest.approx(1.0, rel=0.05)
    assert np.std(n[:, :5000]) == pytest.approx(1.0, rel=0.35)
    # Correlated over tau, decorrelated far beyond it.
    x = n[0, :, 0]
    lag = int(tau / h)
    assert np.corrcoef(x[:-lag // 10], x[lag // 10:])[0, 1] > 0.8
    assert abs(np.corrcoef(x[:-20 * lag], x[20 * lag:])[0, 1]) < 0.1


def test_dqn_and_given_waypoints_missions() -> None:
    from mission.campaign import parse_campaign, run_mission
    from mission.maps import indoor_map

    m = indoor_map()
    c = parse_campaign(
        {
            "seed": 3,
            "planner": {
                "kind": ["dqn", "waypoints"],
                "waypoints": [list(m.start_ned_m), [3.0, 1.0, -1.5], list(m.goal_ned_m)],
            },
            "wind": {"speed_m_s": 2.0, "direction_deg": 90.0},
        }
    )
    dqn, wps = run_mission(c, 0), run_mission(c, 1)
    assert dqn["planner"] == "dqn" and dqn["planner_used"] in ("dqn", "astar")
    assert dqn["success"], dqn["failure_reason"]
    # Wind from the east (90 deg) blows towards the west: -E.
    assert (dqn["wind_n_m_s"], dqn["wind_e_m_s"]) == pytest.approx((0.0, -2.0), abs=1e-12)
    assert wps["planner_used"] == "waypoints" and wps["n_waypoints"] == 3
    assert (wps["start_n_m"], wps["goal_n_m"]) == (m.start_ned_m[0], m.goal_ned_m[0])
    assert wps["min_clearance_m"] is not None and wps["tracking_rms_m"] > 0


@pytest.mark.system
def test_ctrl_c_keeps_rows_and_says_how_to_resume(
    small_campaign_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    cmd = [str(UAVMISSION), "campaign", "run", str(small_campaign_file), "--out", str(out),
           "--workers", "1", "--chunk", "1", "--quiet"]
    proc = subprocess.Popen(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while _rows_written(out) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130
    assert err.strip().splitlines() == [
        f"interrupted: every finished mission is kept in {out}; run the same command again to "
        "resume"
    ]
    assert 2 <= load_results(out).num_rows < 24


@pytest.mark.system
def test_sitl_missions_fly_concurrently_through_a_lossy_link(tmp_path: Path) -> None:
    from mission.campaign import parse_campaign

    c = parse_campaign(
        {
            "seed": 5,
            "repetitions": 2,
            "mode": "sitl",
            "planner": {"kind": "astar"},
            "wind": {"speed_m_s": 1.0},
            # Speed 2, not 4: the vehicle's offboard-loss failsafe counts vehicle time, and on a
            # loaded machine a 4x vehicle met a stalled ground station inside it.
            "sitl": {"speed_factor": 2.0, "loss": 0.05},
        }
    )
    # Two workers: two built-in vehicles on their own loopback ports at the same time.
    run_campaign(c, tmp_path, executor="pool", workers=2, progress=False)
    rows = load_results(tmp_path).to_pylist()
    assert [r["index"] for r in rows] == [0, 1]
    assert len({r["worker"] for r in rows}) == 2
    for r in rows:
        assert r["mode"] == "sitl"
        assert r["success"], r["failure_reason"]
        assert 0.0 < r["tracking_rms_m"] <= r["tracking_max_m"] < 0.5
        assert r["min_clearance_m"] >= 0.0 and r["final_error_m"] < 0.25
        assert r["flight_time_s"] > 5.0 and r["peak_thrust_n"] > 9.81 * 2.0
