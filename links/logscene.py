"""The Foxglove side of the MCAP logs: frames, stamps, and the pose, trail and scene messages.

Foxglove's 3D panel is ENU/FLU; the vehicle is NED/FRD, so positions map as
(x, y, z)_ENU = (E, N, -D) and attitudes as q_ENU<-FLU = q_P * q_NED<-FRD * q_S, where
P (NED -> ENU, a 180 deg turn about (1, 1, 0)/sqrt 2) and S = diag(1, -1, -1) (FLU -> FRD,
180 deg about x) are both proper rotations. The messages are the official ``foxglove-sdk``
classes (``foxglove.messages``), built here for ``links.log.McapLogger``: ``/tf`` and
``/uav/pose`` from a state sample, ``/uav/trail`` from the decimated track, and ``/world/scene``
plus the scene's paths (such as ``/plan/path``) from a ``links.scene.Scene``, which its caller
builds (``mission.review.scene``): nothing here reads plans or maps.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from links.scene import Color, Scene

__all__ = [
    "enu_from_ned",
    "fg_messages",
    "log_level",
    "pose_messages",
    "q_enu_flu_from_ned_frd",
    "scene_messages",
    "stamp",
    "trail_message",
]

# --------------------------------------------------------------------------------------------
# Frames: NED/FRD -> ENU/FLU
# --------------------------------------------------------------------------------------------

_H = math.sqrt(0.5)
_Q_P = (0.0, _H, _H, 0.0)  # wxyz: NED -> ENU, 180 deg about (1, 1, 0)/sqrt(2)
_Q_S = (0.0, 1.0, 0.0, 0.0)  # wxyz: FLU -> FRD, 180 deg about x


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def q_enu_flu_from_ned_frd(q_wxyz: Sequence[float]) -> tuple[float, float, float, float]:
    """Attitude of the FLU body in ENU from the attitude of the FRD body in NED (wxyz)."""
    return _qmul(_qmul(_Q_P, [float(x) for x in q_wxyz]), _Q_S)


def enu_from_ned(p_ned: Sequence[float]) -> tuple[float, float, float]:
    """(x, y, z)_ENU = (E, N, -D)."""
    return (float(p_ned[1]), float(p_ned[0]), -float(p_ned[2]))


# --------------------------------------------------------------------------------------------
# foxglove-sdk messages
# --------------------------------------------------------------------------------------------


def fg_messages() -> Any:
    """foxglove.messages, imported on first use (it loads a compiled extension)."""
    import foxglove.messages as fg

    return fg


_LEVEL_NAMES = ("Unknown", "Debug", "Info", "Warning", "Error", "Fatal")


def log_level(level: int) -> Any:
    """The foxglove LogLevel member of a number 0-5 (the pyo3 enum cannot be built from an
    int); anything else is Unknown."""
    return getattr(fg_messages().LogLevel, _LEVEL_NAMES[level if 0 <= level <= 5 else 0])


def stamp(fg: Any, t_ns: int) -> Any:
    """A foxglove Timestamp of a time in nanoseconds."""
    return fg.Timestamp(sec=int(t_ns // 1_000_000_000), nsec=int(t_ns % 1_000_000_000))


def pose_messages(
    fg: Any, p_ned: Sequence[float], q_ned_frd: Sequence[float], t_ns: int
) -> tuple[Any, Any, tuple[float, float, float]]:
    """``/tf`` (FrameTransform ``map`` -> ``base_link``) and ``/uav/pose`` (PoseInFrame) of a
    NED position and FRD-in-NED attitude, with the ENU position (for the trail)."""
    ts = stamp(fg, t_ns)
    x, y, z = enu_from_ned(p_ned)
    qw, qx, qy, qz = q_enu_flu_from_ned_frd(q_ned_frd)
    pos = fg.Vector3(x=x, y=y, z=z)
    rot = fg.Quaternion(x=qx, y=qy, z=qz, w=qw)
    tf = fg.FrameTransform(
        timestamp=ts,
        parent_frame_id="map",
        child_frame_id="base_link",
        translation=pos,
        rotation=rot,
    )
    pose = fg.PoseInFrame(timestamp=ts, frame_id="map", pose=fg.Pose(position=pos, orientation=rot))
    return tf, pose, (x, y, z)


def trail_message(fg: Any, points_enu: Iterable[tuple[float, float, float]], t_ns: int) -> Any:
    """``/uav/trail``: a PosesInFrame of ENU points (identity orientations)."""
    ident = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    poses = [
        fg.Pose(position=fg.Vector3(x=a, y=b, z=c), orientation=ident) for a, b, c in points_enu
    ]
    return fg.PosesInFrame(timestamp=stamp(fg, t_ns), frame_id="map", poses=poses)


def scene_messages(fg: Any, scene: Scene, t_ns: int) -> list[tuple[str, Any]]:
    """(topic, message) of a scene: a PosesInFrame per path, then ``/world/scene``
    (SceneUpdate) if the scene has entities."""
    ts = stamp(fg, t_ns)
    ident = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    to_map = enu_from_ned if scene.frame == "ned" else (lambda p: p)
    out: list[tuple[str, Any]] = []
    for path in scene.paths:
        poses = [
            fg.Pose(position=fg.Vector3(**_xyz(to_map(p))), orientation=ident) for p in path.points
        ]
        out.append((path.topic, fg.PosesInFrame(timestamp=ts, frame_id="map", poses=poses)))
    if scene.entities:
        out.append(("/world/scene", fg.SceneUpdate(entities=_scene_entities(fg, scene, ts))))
    return out


def _xyz(p: Sequence[float]) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _fg_color(fg: Any, c: Color) -> Any:
    return fg.Color(r=float(c.r), g=float(c.g), b=float(c.b), a=float(c.a))


def _scene_entities(fg: Any, scene: Scene, stamp: Any) -> list[Any]:
    """foxglove SceneEntities of a :class:`links.scene.Scene` (frame ``map``, ENU)."""
    to_map = enu_from_ned if scene.frame == "ned" else (lambda p: (p[0], p[1], p[2]))
    ident = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def pose(p: Sequence[float]) -> Any:
        return fg.Pose(position=fg.Vector3(**_xyz(to_map(p))), orientation=ident)

    def extent(size: Sequence[float]) -> Any:
        # A size is a set of extents, not a point: swap axes, never negate them.
        x, y, z = size if scene.frame == "enu" else (size[1], size[0], size[2])
        return fg.Vector3(x=float(x), y=float(y), z=float(z))

    out = []
    for ent in scene.entities:
        out.append(
            fg.SceneEntity(
                timestamp=stamp,
                frame_id="map",
                id=ent.id,
                cubes=[
                    fg.CubePrimitive(
                        pose=pose(b.center), size=extent(b.size), color=_fg_color(fg, b.color)
                    )
                    for b in ent.boxes
                ],
                cylinders=[
                    fg.CylinderPrimitive(
                        pose=pose(c.center),
                        size=fg.Vector3(x=2 * c.radius, y=2 * c.radius, z=float(c.height)),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_fg_color(fg, c.color),
                    )
                    for c in ent.cylinders
                ],
                spheres=[
                    fg.SpherePrimitive(
                        pose=pose(sp.center),
                        size=fg.Vector3(x=sp.diameter, y=sp.diameter, z=sp.diameter),
                        color=_fg_color(fg, sp.color),
                    )
                    for sp in ent.spheres
                ],
                texts=[
                    fg.TextPrimitive(
                        pose=pose(t.position),
                        billboard=True,
                        font_size=float(t.font_size),
                        scale_invariant=True,
                        color=_fg_color(fg, t.color),
                        text=t.text,
                    )
                    for t in ent.labels
                ],
                lines=[
                    fg.LinePrimitive(
                        type=fg.LinePrimitiveLineType.LineList
                        if ln.kind == "list"
                        else fg.LinePrimitiveLineType.LineStrip,
                        pose=fg.Pose(position=fg.Vector3(x=0.0, y=0.0, z=0.0), orientation=ident),
                        thickness=float(ln.thickness),
                        points=[fg.Point3(**_xyz(to_map(q))) for q in ln.points],
                        color=_fg_color(fg, ln.color),
                    )
                    for ln in ent.lines
                ],
            )
        )
    return out
