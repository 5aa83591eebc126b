"""Scene primitives the MCAP logger can draw: boxes, cylinders, spheres, labels, polylines, paths.

The logger knows nothing of plans or maps: whoever knows them (``mission.review.scene``) builds a
:class:`Scene` and hands it to :class:`links.log.McapLogger`, which draws it on ``/world/scene``
(``foxglove.SceneUpdate``) and each :class:`ScenePath` on its own topic (``foxglove.PosesInFrame``),
re-sent every 10 s so that a seek in Foxglove finds them (``docs/logs.md``).

Coordinates are in the frame the scene names: ``"ned"`` (local NED metres, the vehicle's frame,
converted by the logger to the log's ENU ``map`` frame as (E, N, -D)) or ``"enu"`` (already in
the log's ``map`` frame). Sizes are extents along the frame's own axes (a box's size is
(N, E, D) extents in NED). Colours are RGBA in [0, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

__all__ = [
    "Box",
    "Color",
    "Cylinder",
    "Label",
    "Polyline",
    "Scene",
    "SceneEntity",
    "ScenePath",
    "Sphere",
]

Vec3 = tuple[float, float, float]
Frame = Literal["ned", "enu"]


def _vec3(v: Sequence[float], what: str) -> Vec3:
    if len(v) != 3:
        raise ValueError(f"{what} needs 3 coordinates, got {len(v)}")
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True, slots=True)
class Color:
    """RGBA, each in [0, 1]."""

    r: float
    g: float
    b: float
    a: float = 1.0


@dataclass(frozen=True, slots=True)
class Box:
    """Axis-aligned box: centre and size (extents along the frame's axes)."""

    center: Vec3
    size: Vec3
    color: Color


@dataclass(frozen=True, slots=True)
class Cylinder:
    """Vertical cylinder: centre of its axis, radius and height (along the vertical)."""

    center: Vec3
    radius: float
    height: float
    color: Color


@dataclass(frozen=True, slots=True)
class Sphere:
    """Sphere: centre and diameter."""

    center: Vec3
    diameter: float
    color: Color


@dataclass(frozen=True, slots=True)
class Label:
    """Text drawn at a point, facing the camera."""

    position: Vec3
    text: str
    color: Color = Color(1.0, 1.0, 1.0)
    font_size: float = 14.0


@dataclass(frozen=True, slots=True)
class Polyline:
    """Line through points (``strip``) or separate segments from point pairs (``list``)."""

    points: tuple[Vec3, ...]
    color: Color
    thickness: float = 0.02
    kind: Literal["strip", "list"] = "strip"


@dataclass(frozen=True, slots=True)
class SceneEntity:
    """A named group of primitives (one ``foxglove.SceneEntity``)."""

    id: str
    boxes: tuple[Box, ...] = ()
    cylinders: tuple[Cylinder, ...] = ()
    spheres: tuple[Sphere, ...] = ()
    labels: tuple[Label, ...] = ()
    lines: tuple[Polyline, ...] = ()


@dataclass(frozen=True, slots=True)
class ScenePath:
    """A path drawn as poses on its own topic (e.g. ``/plan/path``)."""

    topic: str
    points: tuple[Vec3, ...]


@dataclass(frozen=True, slots=True)
class Scene:
    """What the logger draws: entities on ``/world/scene``, and paths on their topics."""

    entities: tuple[SceneEntity, ...] = ()
    paths: tuple[ScenePath, ...] = ()
    frame: Frame = "ned"
    notes: tuple[str, ...] = field(default=(), compare=False)  # what the builder skipped

    def __post_init__(self) -> None:
        if self.frame not in ("ned", "enu"):
            raise ValueError(f"scene frame must be 'ned' or 'enu', got {self.frame!r}")
        for p in self.paths:
            if not p.topic.startswith("/"):
                raise ValueError(f"scene path topic must start with '/', got {p.topic!r}")

    @property
    def empty(self) -> bool:
        return not self.entities and not self.paths


def vec3(v: Sequence[float], what: str = "point") -> Vec3:
    """A checked (x, y, z) tuple of floats."""
    return _vec3(v, what)
