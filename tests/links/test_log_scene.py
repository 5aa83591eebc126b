"""The scene of a plan (mission.review.scene): built from the map parser's own model, drawn by
the logger as primitives; what cannot be drawn is said on /log, not guessed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from links.log import McapLogger
from links.scene import Box, Cylinder
from mission.maps.io import indoor_map, map_to_dict
from mission.review.scene import MAX_PATH_POINTS, scene_from_plan_json


def _plan(map_doc, n_traj: int = 5) -> bytes:
    t = np.linspace(0.0, 1.0, n_traj)
    traj = np.column_stack([t, 2 * t, -1 - t])
    return json.dumps(
        {"waypoints": [[0, 0, -1], [1, 2, -2]], "trajectory": {"position": traj.tolist()},
         "map": map_doc}
    ).encode()  # fmt: skip


def test_map_obstacles_become_boxes_and_cylinders_of_the_map_document() -> None:
    doc = map_to_dict(indoor_map())
    scene = scene_from_plan_json(_plan(doc))
    assert not scene.notes
    ents = {e.id: e for e in scene.entities}
    assert len(ents["waypoints"].spheres) == 2 and ents["waypoints"].labels[1].text == "WP1"
    obs = ents["obstacles"]
    boxes = [o for o in doc["obstacles"] if o["type"] == "box"]
    cyls = [o for o in doc["obstacles"] if o["type"] == "cylinder"]
    assert len(obs.boxes) == len(boxes) and len(obs.cylinders) == len(cyls)
    for b, o in zip(obs.boxes, boxes, strict=True):
        assert isinstance(b, Box)
        lo, hi = np.array(o["min_ned_m"]), np.array(o["max_ned_m"])
        assert b.center == pytest.approx(tuple((lo + hi) / 2))
        assert b.size == pytest.approx(tuple(hi - lo))
    for c, o in zip(obs.cylinders, cyls, strict=True):
        assert isinstance(c, Cylinder)
        assert c.center[:2] == pytest.approx(tuple(o["center_ne_m"]))
        assert c.radius == o["radius_m"] and c.height == pytest.approx(o["d_max_m"] - o["d_min_m"])
    (room,) = obs.lines
    assert room.kind == "list" and len(room.points) == 24  # 12 edges
    (path,) = scene.paths
    assert path.topic == "/plan/path" and path.points[-1] == pytest.approx((1.0, 2.0, -2.0))


def test_long_paths_are_decimated_and_keep_their_end() -> None:
    scene = scene_from_plan_json(_plan(None, n_traj=10_001))
    (path,) = scene.paths
    assert len(path.points) <= MAX_PATH_POINTS + 1
    assert path.points[0] == (0.0, 0.0, -1.0) and path.points[-1] == (1.0, 2.0, -2.0)


def test_a_map_the_parser_rejects_is_not_drawn_and_said_on_the_log(tmp_path: Path) -> None:
    bad = {"bounds_ned_m": {"min": [0, 0, -3], "max": [8, 6, 0]}, "obstacles": []}  # no resolution
    plan = _plan(bad)
    scene = scene_from_plan_json(plan)
    assert [e.id for e in scene.entities] == ["waypoints"]
    assert len(scene.notes) == 1 and "map is not drawn" in scene.notes[0]
    path = tmp_path / "s.mcap"
    with McapLogger(path, "ground", plan, scene=scene) as log:
        log.log_state(
            10**9,
            position_ned_m=[0, 0, -1],
            velocity_ned_m_s=[0, 0, 0],
            attitude_q_wxyz=[1, 0, 0, 0],
            mode="HOLD",
            armed=False,
        )
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        texts = [d.message for _s, c, _m, d in reader.iter_decoded_messages(topics=["/log"])]
    assert any(t.startswith("scene: the plan's map is not drawn") for t in texts)


def test_plan_json_v2_encoded_arrays_are_drawn_like_lists() -> None:
    from links import dense

    t = np.linspace(0.0, 1.0, 7)
    traj = np.column_stack([t, 2 * t, -1 - t])
    as_lists = json.loads(_plan(None, n_traj=7))
    encoded = dict(as_lists, trajectory={"position": dense.encode(traj)})
    a = scene_from_plan_json(json.dumps(as_lists).encode())
    b = scene_from_plan_json(json.dumps(encoded).encode())
    assert not b.notes
    np.testing.assert_allclose(np.array(b.paths[0].points), np.array(a.paths[0].points))


def test_the_trail_keeps_the_latest_poses_only(tmp_path: Path) -> None:
    """``/uav/trail`` is the last TRAIL_POSES poses, in order, and the logger keeps no more
    than those (a list of every pose grew with the flight)."""
    from links.log import TRAIL_POSES

    path = tmp_path / "trail.mcap"
    n = TRAIL_POSES + 700
    with McapLogger(path, "vehicle", trail_period_s=0.001) as log:
        for i in range(n):  # one pose per 2 ms of log time; NED north i cm
            log.log_state(
                i * 2_000_000,
                position_ned_m=[0.01 * i, 0.0, -1.0],
                velocity_ned_m_s=[0.0, 0.0, 0.0],
                attitude_q_wxyz=[1.0, 0.0, 0.0, 0.0],
                mode="OFFBOARD",
                armed=True,
            )
        assert len(log._trail) == TRAIL_POSES
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        trails = [m for _s, _c, _m, m in reader.iter_decoded_messages(topics=["/uav/trail"])]
    last = trails[-1]
    # ENU y is NED north: the latest TRAIL_POSES samples, oldest first.
    ys = [p.position.y for p in last.poses]
    assert ys == pytest.approx([0.01 * i for i in range(n - TRAIL_POSES, n)])
    assert max(len(t.poses) for t in trails) == TRAIL_POSES
