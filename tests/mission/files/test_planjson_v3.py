"""plan.json version 3 (the series in time blocks, the trajectory last) and the streamed source
fly serves it from (``mission.ground.plansource.StreamedTrajectory``).

Oracles: the version 2 encoding of the same document (one encoded array per series) decoded by
``read_plan``; numpy's own interpolation (``np.interp``) over the fully decoded arrays, which
shares nothing with the block window.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.errors import InputError
from mission.files.planjson import (
    PlanDocument,
    plan_to_dict,
    read_plan,
    write_plan,
)
from mission.files.planstream import open_plan_stream
from mission.ground.plansource import StreamedTrajectory
from mission.types import Trajectory

_SERIES = (
    "t_s",
    "position_ned_m",
    "velocity_ned_m_s",
    "acceleration_ned_m_s2",
    "jerk_ned_m_s3",
    "snap_ned_m_s4",
    "thrust_newton",
    "thrust_direction_ned",
    "yaw_rad",
)


def _document(n: int, seed: int) -> PlanDocument:
    """A plan of ``n`` random (finite) samples at h = 0.01 s and one waypoint."""
    rng = np.random.default_rng(seed)

    def v3() -> np.ndarray:
        return rng.normal(scale=50.0, size=(n, 3))

    traj = Trajectory(
        t_s=np.arange(n) * 0.01,
        position_ned_m=v3(),
        velocity_ned_m_s=v3(),
        acceleration_ned_m_s2=v3(),
        jerk_ned_m_s3=v3(),
        snap_ned_m_s4=v3(),
        thrust_newton=rng.uniform(5, 20, n),
        thrust_direction_ned=v3(),
        waypoint_indices=np.array([n - 1]),
        mass_kg=1.5,
        gravity_m_s2=9.81,
        yaw_rad=rng.uniform(-3, 3, n),
    )
    return PlanDocument(
        waypoints_ned_m=traj.position_ned_m[-1:].copy(),
        waypoint_times_s=traj.t_s[-1:].copy(),
        waypoint_indices=np.array([n - 1]),
        h_s=0.01,
        mass_kg=1.5,
        gravity_m_s2=9.81,
        weights={"Q": [[1.0]], "R": [[1.0]], "S": [[1.0]]},
        initial_state_ned=np.zeros((4, 3)),
        terminal_rest=True,
        trajectory=traj,
        metrics={"peak_thrust_newton": float(traj.thrust_newton.max())},
        generator={"speed_m_s": 5.0},
    )


def _write_v2(path: Path, doc: PlanDocument, precision: str) -> Path:
    path.write_text(json.dumps(plan_to_dict(doc, precision=precision)))
    return path


_FIXTURE_OK = [HealthCheck.function_scoped_fixture]


@settings(max_examples=25, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(
    block=st.integers(1, 40),
    shape=st.sampled_from(["one", "block", "block+1", "any"]),
    extra=st.integers(2, 130),
    precision=st.sampled_from(["float32", "float64"]),
    seed=st.integers(0, 2**16),
)
def test_v3_reads_back_exactly_what_v2_decodes(tmp_path: Path, block, shape, extra, precision,
                                               seed) -> None:  # fmt: skip
    n = {"one": 1, "block": block, "block+1": block + 1, "any": extra}[shape]
    doc = _document(n, seed)
    v2 = read_plan(_write_v2(tmp_path / f"v2-{seed}.json", doc, precision))
    p3 = write_plan(tmp_path / f"v3-{seed}.json", doc, precision=precision, block_samples=block)
    obj = json.loads(p3.read_text())
    assert obj["version"] == 3 and list(obj)[-1] == "trajectory"
    assert len(obj["trajectory"]["blocks"]) == -(-n // block)
    v3 = read_plan(p3)
    for name in _SERIES:
        a, b = getattr(v2.trajectory, name), getattr(v3.trajectory, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert np.array_equal(v2.trajectory.waypoint_indices, v3.trajectory.waypoint_indices)
    # The streaming reader's header is the whole reader's.
    stream = open_plan_stream(p3)
    assert stream is not None
    assert np.array_equal(stream.header.waypoints_ned_m, v3.waypoints_ned_m)
    assert stream.summary.samples == n and stream.summary.t_end_s == v3.trajectory.duration_s
    # The summary's figures are the document's, before the series' rounding to float32.
    assert stream.summary.peak_thrust_newton == float(np.max(doc.trajectory.thrust_newton))
    stream.close()
    # Old files are not streamed: fly reads them whole.
    assert open_plan_stream(tmp_path / f"v2-{seed}.json") is None


def _oracle(traj: Trajectory, t: float):
    """np.interp over the float32 values fly keeps; yaw of the sample at or before t."""
    ts = traj.t_s
    tc = min(max(t, ts[0]), ts[-1])
    cols = []
    for arr in (traj.position_ned_m, traj.velocity_ned_m_s, traj.acceleration_ned_m_s2):
        a = np.asarray(arr, dtype=np.float32).astype(np.float64)
        cols.append(np.array([np.interp(tc, ts, a[:, k]) for k in range(3)]))
    i = min(int(np.searchsorted(ts, tc, side="right")) - 1, ts.size - 2) if ts.size > 1 else 0
    return (*cols, float(np.float32(traj.yaw_rad[max(i, 0)])))


@settings(max_examples=20, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(
    n=st.integers(2, 300),
    block=st.integers(1, 50),
    seed=st.integers(0, 2**16),
    times=st.lists(st.floats(-0.5, 3.5), min_size=1, max_size=40),
)
def test_streamed_source_serves_the_trajectory_at_any_time(tmp_path: Path, n, block, seed,
                                                           times) -> None:  # fmt: skip
    doc = _document(n, seed)
    path = write_plan(tmp_path / f"s-{seed}.json", doc, block_samples=block)
    whole = read_plan(path).trajectory
    stream = open_plan_stream(path)
    assert stream is not None
    src = StreamedTrajectory(stream, history_s=1e9)  # keeps every block: any order of times
    try:
        # Block boundaries and the ends are where a window can go wrong.
        edges = [whole.t_s[k] for k in range(0, n, block)] + [whole.t_s[-1], 0.0]
        for t in [*sorted(times), *edges]:
            got = src.at(t)
            assert got is not None
            want = _oracle(whole, t)
            for g, w in zip(got[:3], want[:3], strict=True):
                np.testing.assert_allclose(g, w, rtol=0, atol=1e-9 * (1 + np.abs(w).max()))
            assert got[3] == want[3]
        assert src.duration_s == whole.duration_s and src.samples == n
    finally:
        src.close()


def test_window_is_bounded_and_answers_none_behind_it(tmp_path: Path) -> None:
    n, block = 2000, 100  # 20 s of samples, 1 s a block
    path = write_plan(tmp_path / "w.json", _document(n, 1), block_samples=block)
    stream = open_plan_stream(path)
    assert stream is not None
    src = StreamedTrajectory(stream, history_s=2.0)
    try:
        for t in np.arange(0.0, 19.9, 0.05):
            assert src.at(float(t)) is not None
        # The history kept (2 s) plus the current and the next block: never the 20 read.
        assert src.peak_blocks <= 5
        assert src.at(1.0) is None and src.misses == 1
    finally:
        src.close()


def _truncated(tmp_path: Path, fraction: float, block: int = 50) -> Path:
    path = write_plan(tmp_path / "full.json", _document(1000, 3), block_samples=block)
    data = path.read_bytes()
    bad = tmp_path / f"cut-{fraction}.json"
    bad.write_bytes(data[: int(len(data) * fraction)])
    return bad


def test_truncated_before_the_blocks_is_one_line_error(tmp_path: Path) -> None:
    bad = _truncated(tmp_path, 0.01)
    with pytest.raises(InputError, match=r"truncated|JSON"):
        open_plan_stream(bad)
    with pytest.raises(InputError, match="not JSON"):
        read_plan(bad)
    out = subprocess.run(
        [sys.executable, "-m", "mission", "fly", str(bad), "--udp", "--quiet"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode != 0
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "truncated" in out.stderr and "uavmission plan" in out.stderr


def test_truncated_mid_blocks_holds_the_last_sample_at_rest(tmp_path: Path) -> None:
    bad = _truncated(tmp_path, 0.5)
    stream = open_plan_stream(bad)
    assert stream is not None
    src = StreamedTrajectory(stream, history_s=1e9)
    try:
        assert src.error is None
        seen = [src.at(float(t)) for t in np.arange(0.0, 10.0, 0.01)]
        assert src.error is not None and "truncated" in src.error
        p, v, a, _yaw = seen[-1]
        assert np.all(v == 0) and np.all(a == 0)
        # The rest point is the last sample read: one of the plan's own positions.
        full = read_plan(tmp_path / "full.json").trajectory.position_ned_m.astype(np.float32)
        assert np.any(np.all(full == p.astype(np.float32), axis=1))
    finally:
        src.close()


def test_a_block_out_of_order_is_found_when_reached(tmp_path: Path) -> None:
    path = write_plan(tmp_path / "o.json", _document(300, 5), block_samples=100)
    obj = json.loads(path.read_text())
    blocks = obj["trajectory"]["blocks"]
    blocks[1], blocks[2] = blocks[2], blocks[1]
    path.write_text(json.dumps(obj))
    with pytest.raises(InputError, match="increasing"):
        read_plan(path)
    stream = open_plan_stream(path)
    assert stream is not None
    src = StreamedTrajectory(stream)
    try:
        for t in np.arange(0.0, 3.0, 0.01):
            src.at(float(t))
        assert src.error is not None and "does not follow" in src.error
    finally:
        src.close()


def test_baselines_are_skipped_by_the_stream_and_read_by_read_plan(tmp_path: Path) -> None:
    from mission.files.planjson import PlanBaseline

    doc = _document(120, 7)
    other = _document(120, 8).trajectory
    doc = replace(doc, baselines={"min_snap": PlanBaseline(other, {"peak_thrust_newton": 1.0})})
    path = write_plan(tmp_path / "b.json", doc, block_samples=32)
    back = read_plan(path)
    assert np.array_equal(
        back.baselines["min_snap"].trajectory.position_ned_m,
        other.position_ned_m.astype(np.float32).astype(np.float64),
    )
    stream = open_plan_stream(path)
    assert stream is not None
    src = StreamedTrajectory(stream)
    try:
        got = src.at(0.5)
        assert got is not None
        np.testing.assert_allclose(got[0], _oracle(back.trajectory, 0.5)[0], atol=1e-9)
    finally:
        src.close()


def test_replay_readers_of_an_attached_v3_plan(tmp_path: Path) -> None:
    """What replay reads of a log's attached plan.json: the planned t and positions (blocks
    joined) and the scene's path (the simplified one, within its tolerance of every sample)."""
    from mission.ground.metrics import path_deviation_m
    from mission.review.compare import planned_trajectory_from_plan_json
    from mission.review.scene import scene_from_plan_json

    doc = _document(500, 11)
    path = write_plan(tmp_path / "r.json", doc, block_samples=64)
    whole = read_plan(path).trajectory
    got = planned_trajectory_from_plan_json(path.read_bytes())
    assert got is not None and got[0] is not None
    assert np.array_equal(got[0], whole.t_s) and np.array_equal(got[1], whole.position_ned_m)
    scene = scene_from_plan_json(path.read_bytes())
    (plan_path,) = [p for p in scene.paths if p.topic == "/plan/path"]
    pts = np.array(plan_path.points)  # 500 points: under the scene's decimation limit
    assert pts.shape[1] == 3 and not scene.notes
    assert np.max(path_deviation_m(whole.position_ned_m, pts)) <= 0.01 + 1e-6


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 400), seed=st.integers(0, 2**16), tol=st.sampled_from([1e-3, 1e-2, 0.1]))
def test_simplified_path_keeps_every_sample_within_its_tolerance(n, seed, tol) -> None:
    """Oracle: the exact point-to-polyline distance of mission.ground.metrics (brute force over
    every segment), not the simplification's own arithmetic."""
    from mission.files.planjson import simplified_path
    from mission.ground.metrics import path_deviation_m

    pts = np.cumsum(np.random.default_rng(seed).normal(scale=0.02, size=(n, 3)), axis=0)
    kept = simplified_path(pts, tol)
    assert np.array_equal(kept[0], pts[0]) and np.array_equal(kept[-1], pts[-1])
    assert all(np.any(np.all(pts == k, axis=1)) for k in kept)  # vertices of the input
    assert np.max(path_deviation_m(pts, kept)) <= tol * (1 + 1e-9)
