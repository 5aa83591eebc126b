"""Live view for real: McapLogger(live_port=) against an independent Foxglove WebSocket client.

The client is the ``websockets`` package speaking the Foxglove WebSocket protocol on loopback.
foxglove-sdk's server (0.30) only completes the handshake for the subprotocol's current name,
``foxglove.sdk.v1`` -- the same protocol as ``foxglove.websocket.v1`` renamed (foxglove-sdk
PR #347; Lichtblick PR #819) -- so the client offers both names, as the Foxglove app does. It
reads serverInfo and advertise, subscribes to the pose and scene channels, receives binary
messageData frames and decodes them with the schema the advertisement carries (a protobuf
FileDescriptorSet, loaded with google.protobuf's descriptor_pool / message_factory -- nothing
of foxglove-sdk's own classes).
"""

from __future__ import annotations

import base64
import json
import struct
import time
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

from links.log import McapLogger
from links.scene import Box, Color, Scene, SceneEntity, ScenePath, Sphere

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


def _message_class(schema_name: str, schema_b64: str):
    """A protobuf class built from the advertised FileDescriptorSet alone."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _state(log: McapLogger, t_ns: int) -> None:
    log.log_state(
        t_ns,
        position_ned_m=[1.0, 2.0, -3.0],
        velocity_ned_m_s=[0.0, 0.0, 0.0],
        attitude_q_wxyz=[1.0, 0.0, 0.0, 0.0],
        mode="OFFBOARD",
        armed=True,
    )


@pytest.mark.system
def test_live_view_serves_pose_and_scene_decodable_with_the_advertised_schemas(
    tmp_path: Path,
) -> None:
    grey = Color(0.5, 0.5, 0.5)
    scene = Scene(
        entities=(
            SceneEntity(
                "obstacles",
                boxes=(Box((2.0, 1.0, -0.5), (1.0, 2.0, 1.0), grey),),
                spheres=(Sphere((4.0, 0.0, -1.0), 0.2, grey),),
            ),
        ),
        paths=(ScenePath("/plan/path", ((0.0, 0.0, -1.0), (4.0, 0.0, -1.0))),),
    )
    with McapLogger(tmp_path / "live.mcap", "ground", live_port=0, scene=scene) as log:
        assert log.live_url is not None and log.live_url.startswith("ws://127.0.0.1:")
        _state(log, 1_000_000_000)  # creates (and advertises) the channels
        with connect(log.live_url, subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            ops: dict[str, list[dict]] = {}
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not ("serverInfo" in ops and "advertise" in ops):
                frame = ws.recv(timeout=5)
                if isinstance(frame, str):
                    doc = json.loads(frame)
                    ops.setdefault(doc["op"], []).append(doc)
            assert "serverInfo" in ops and "advertise" in ops
            channels = {c["topic"]: c for a in ops["advertise"] for c in a["channels"]}
            pose_ch, scene_ch = channels["/uav/pose"], channels["/world/scene"]
            assert (
                pose_ch["encoding"] == "protobuf"
                and pose_ch["schemaName"] == "foxglove.PoseInFrame"
            )
            assert scene_ch["schemaName"] == "foxglove.SceneUpdate"
            classes = {
                1: _message_class(pose_ch["schemaName"], pose_ch["schema"]),
                2: _message_class(scene_ch["schemaName"], scene_ch["schema"]),
            }
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": 1, "channelId": pose_ch["id"]},
                            {"id": 2, "channelId": scene_ch["id"]},
                        ],
                    }
                )
            )
            got: dict[int, tuple[int, object]] = {}
            t_ns = 1_000_000_000
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and len(got) < 2:
                # Keep logging until both subscriptions have delivered (the server applies a
                # subscription asynchronously); re-setting the scene re-sends it at once.
                t_ns += 20_000_000
                log.set_scene(scene)
                _state(log, t_ns)
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == OP_MESSAGE_DATA:
                    sub, stamp = struct.unpack_from("<IQ", frame, 1)
                    got[sub] = (stamp, classes[sub].FromString(frame[13:]))
    assert set(got) == {1, 2}, "no messageData for the pose and scene subscriptions"
    stamp, pose = got[1]
    assert stamp >= 1_000_000_000  # the vehicle-clock log time
    assert pose.frame_id == "map"
    # NED (1, 2, -3) is ENU (E, N, -D) = (2, 1, 3).
    p = pose.pose.position
    assert (p.x, p.y, p.z) == pytest.approx((2.0, 1.0, 3.0))
    _, update = got[2]
    (ent,) = update.entities
    assert ent.id == "obstacles" and ent.frame_id == "map"
    cube = ent.cubes[0]
    assert (cube.pose.position.x, cube.pose.position.y, cube.pose.position.z) == pytest.approx(
        (1.0, 2.0, 0.5)
    )
    # A NED size (N 1, E 2, D 1) is the ENU extent (x = E 2, y = N 1, z 1).
    assert (cube.size.x, cube.size.y, cube.size.z) == pytest.approx((2.0, 1.0, 1.0))
    assert ent.spheres[0].size.x == pytest.approx(0.2)
