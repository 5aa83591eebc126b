"""The scene a flight log draws for its plan: waypoints, the planned path, the map's room and
obstacles, as ``links.scene`` primitives handed to ``links.log.McapLogger(scene=...)``.

The map is read by ``mission.maps.io.map_from_dict`` (the one map parser); a map it rejects is
left out and said in ``Scene.notes`` (the logger puts them on ``/log``), never guessed at.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from links import dense
from links.scene import (
    Box,
    Color,
    Cylinder,
    Label,
    Polyline,
    Scene,
    SceneEntity,
    ScenePath,
    Sphere,
    vec3,
)
from mission.errors import InputError
from mission.maps.io import map_from_dict
from mission.maps.model import Box as MapBox
from mission.maps.model import MapSpec

__all__ = ["MAX_PATH_POINTS", "plan_scene", "scene_from_plan_json", "scene_from_plan_parts"]

#: The planned path is decimated to at most this many poses (Foxglove draws it every 10 s).
MAX_PATH_POINTS = 2000

_WAYPOINT = Color(1.0, 0.6, 0.0)
_OBSTACLE = Color(0.6, 0.6, 0.65, 0.8)
_ROOM = Color(0.3, 0.8, 1.0)
# The 12 edges of a box as pairs of corner indices (corner k: bits of k pick lo/hi of N, E, D).
_EDGES = (0, 1, 0, 2, 0, 4, 1, 3, 1, 5, 2, 3, 2, 6, 3, 7, 4, 5, 4, 6, 5, 7, 6, 7)


def _decimate(points: np.ndarray, limit: int) -> list[tuple[float, float, float]]:
    step = max(1, len(points) // limit)
    picked = list(points[::step])
    if len(points) and (len(points) - 1) % step:
        picked.append(points[-1])  # always end where the plan ends
    return [vec3(p) for p in picked]


def map_entity(spec: MapSpec) -> SceneEntity:
    """Obstacles (boxes, vertical cylinders) and the room's edges, in NED."""
    boxes, cylinders = [], []
    for ob in spec.obstacles:
        if isinstance(ob, MapBox):
            lo, hi = np.asarray(ob.min_ned_m), np.asarray(ob.max_ned_m)
            boxes.append(Box(vec3((lo + hi) / 2), vec3(hi - lo), _OBSTACLE))
        else:
            c = (ob.center_ne_m[0], ob.center_ne_m[1], (ob.d_min_m + ob.d_max_m) / 2)
            cylinders.append(Cylinder(vec3(c), ob.radius_m, ob.d_max_m - ob.d_min_m, _OBSTACLE))
    lo, hi = spec.bounds_min_ned_m, spec.bounds_max_ned_m
    corners = [(n, e, d) for n in (lo[0], hi[0]) for e in (lo[1], hi[1]) for d in (lo[2], hi[2])]
    room = Polyline(tuple(vec3(corners[i]) for i in _EDGES), _ROOM, 0.02, "list")
    return SceneEntity("obstacles", boxes=tuple(boxes), cylinders=tuple(cylinders), lines=(room,))


def plan_scene(
    waypoints_ned_m: Sequence[Sequence[float]] | np.ndarray,
    path_ned_m: Sequence[Sequence[float]] | np.ndarray | None = None,
    map_spec: MapSpec | None = None,
    notes: Sequence[str] = (),
) -> Scene:
    """Waypoints (spheres + ``WP<i>`` labels), ``/plan/path`` and the map, as a NED scene."""
    wps = np.asarray(waypoints_ned_m, dtype=np.float64).reshape(-1, 3)
    entities = []
    if len(wps):
        spheres = tuple(Sphere(vec3(w), 0.2, _WAYPOINT) for w in wps)
        # 0.25 m above the waypoint: up is -D.
        labels = tuple(Label(vec3((w[0], w[1], w[2] - 0.25)), f"WP{i}") for i, w in enumerate(wps))
        entities.append(SceneEntity("waypoints", spheres=spheres, labels=labels))
    if map_spec is not None:
        entities.append(map_entity(map_spec))
    paths = ()
    if path_ned_m is not None:
        pts = np.asarray(path_ned_m, dtype=np.float64).reshape(-1, 3)
        paths = (ScenePath("/plan/path", tuple(_decimate(pts, MAX_PATH_POINTS))),)
    return Scene(tuple(entities), paths, "ned", tuple(notes))


def scene_from_plan_json(data: bytes) -> Scene:
    """The scene of a plan.json: waypoints, trajectory positions (the waypoints if there is no
    trajectory) and the map it carries. What cannot be drawn is said in ``notes``."""
    notes: list[str] = []
    try:
        doc: Any = json.loads(data)
    except ValueError as err:
        return Scene(notes=(f"plan.json is not JSON ({err}): nothing drawn",))
    if not isinstance(doc, dict):
        return Scene(notes=("plan.json is not a JSON object: nothing drawn",))
    wps = _points(doc.get("waypoints"), "waypoints", notes)
    traj = doc.get("trajectory")
    if isinstance(traj, dict) and isinstance(traj.get("path"), dict):
        traj = traj["path"]  # version 3: the simplified path (blocks are not decoded)
    path = _points(traj.get("position") if isinstance(traj, dict) else None, "trajectory", notes)
    if path is None:
        path = wps
    spec = None
    if doc.get("map") is not None:
        try:
            spec = map_from_dict(doc["map"])
        except InputError as err:
            notes.append(f"the plan's map is not drawn: {err}")
    return plan_scene(wps if wps is not None else np.zeros((0, 3)), path, spec, notes)


def scene_from_plan_parts(
    waypoints_ned_m: np.ndarray, path_ned_m: np.ndarray, map_doc: dict[str, Any] | None
) -> Scene:
    """The same scene from what a streaming reader has (``planstream.open_plan_stream``): the
    waypoints, the (simplified) path and the map object."""
    notes: list[str] = []
    spec = None
    if map_doc is not None:
        try:
            spec = map_from_dict(map_doc)
        except InputError as err:
            notes.append(f"the plan's map is not drawn: {err}")
    return plan_scene(waypoints_ned_m, path_ned_m, spec, notes)


def _points(v: Any, what: str, notes: list[str]) -> np.ndarray | None:
    if v is None:
        return None
    try:  # JSON lists (plan.json v1) or an encoded array (v2, links.dense)
        a = dense.as_array(v)
    except (TypeError, ValueError):
        a = np.zeros((0,))
    if a.ndim != 2 or a.shape[1] != 3 or not np.all(np.isfinite(a)):
        notes.append(f"plan.json {what} is not a list of finite [N, E, D] points: not drawn")
        return None
    return a
