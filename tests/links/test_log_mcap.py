"""McapLogger: official reader with CRCs, schema validation, frames, crash recovery.

Oracles: the official ``mcap`` readers (seeking and streaming, CRC checks on), the official
protobuf decoder for MCAP (``mcap_protobuf``) working only from the descriptors embedded in the
file, ``jsonschema`` for the json channels, pymavlink re-decoding ``_raw`` and scipy's rotations
for the NED/FRD -> ENU/FLU conversion.
"""

from __future__ import annotations

import base64
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from pymavlink.dialects.v20 import common as mavlink
from scipy.spatial.transform import Rotation

from links.log import McapLogger
from links.logjson import STATE_SCHEMA, mavlink_json_schema, mavlink_payload
from links.logrecover import recover_log
from links.logscene import enu_from_ned, q_enu_flu_from_ned_frd
from mission.review.scene import scene_from_plan_json

REPO = Path(__file__).resolve().parents[2]


class JsonDecoderFactory(McapDecoderFactory):
    """The json message encoding of the MCAP registry: UTF-8 JSON text."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


PLAN = {
    "format": "uavmission.plan",
    "waypoints": [[0.6, 1.3, -1.0], [2.2, 4.4, -1.25], [6.6, 2.2, -1.0]],
    "trajectory": {
        "t": [0.0, 1.0, 2.0],
        "position": [[0.6, 1.3, -1.0], [2.2, 4.4, -1.25], [6.6, 2.2, -1.0]],
    },
    # The map document of mission.maps.io (map_to_dict): the indoor room, a pillar, a desk.
    "map": {
        "bounds_ned_m": {"min": [0, 0, -3], "max": [8, 6, 0]},
        "resolution_m": 0.5,
        "obstacles": [
            {
                "type": "cylinder",
                "center_ne_m": [3.5, 2.5],
                "radius_m": 0.3,
                "d_min_m": -3.0,
                "d_max_m": 0.0,
            },
            {"type": "box", "min_ned_m": [1.8, 3.8, -0.75], "max_ned_m": [2.6, 5.0, 0.0]},
        ],
    },
}

_VEHICLE = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def received(msg):
    """Pack as the vehicle would and decode as the ground does: a real received message."""
    return _VEHICLE.decode(bytearray(msg.pack(_VEHICLE)))


def _sample_messages():
    return [
        mavlink.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3),
        mavlink.MAVLink_attitude_message(1000, 0.1, -0.2, math.nan, 0.0, 0.0, math.inf),
        mavlink.MAVLink_statustext_message(3, b"Arming denied: no GPS", 0, 0),
        mavlink.MAVLink_global_position_int_message(
            1200, 473977420, 85455940, 489000, 1000, 10, -5, 0, 9000
        ),
        mavlink.MAVLink_battery_status_message(
            0, 0, 0, 2500, [4000] * 10, -1, -1, -1, 80, 0, 0, [0] * 4, 0, 0
        ),
        mavlink.MAVLink_set_position_target_local_ned_message(
            1300, 1, 1, 1, 0x0800, 1, 2, -3, 0.1, 0.2, 0.3, 0, 0, 0, 0.5, math.nan
        ),
    ]


def _write_sample(path: Path) -> None:
    plan = json.dumps(PLAN).encode()
    # The scene is built on the mission side (the logger does not read plans or maps).
    with McapLogger(
        path, "ground", plan, vehicle="test", scene=scene_from_plan_json(plan)
    ) as log:
        for msg in _sample_messages():
            log.log_mavlink(received(msg))
        for i in range(50):
            yaw = 0.05 * i
            log.log_state(
                1_300_000_000 + i * 20_000_000,
                position_ned_m=[0.6 + 0.01 * i, 1.3, -1.0],
                velocity_ned_m_s=[0.5, 0.0, 0.0],
                attitude_q_wxyz=[math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)],
                mode="OFFBOARD",
                armed=True,
                thrust_newton=14.7,
                battery_remaining_pct=None,
                setpoint_position_ned_m=[0.6, 1.3, -1.0],
                tracking_error_m=0.01 * i,
            )
        log.log_text(None, "landed", "info")


def test_log_reads_back_with_crcs_and_every_channel_validates(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _write_sample(path)

    # The streaming reader checks chunk CRCs and the data-section CRC of DataEnd.
    with open(path, "rb") as f:
        n_stream = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
    with open(path, "rb") as f:
        reader = make_reader(
            f, validate_crcs=True, decoder_factories=[DecoderFactory(), JsonDecoderFactory()]
        )
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, "indexed, chunked file"
        assert all(ci.compression == "lz4" for ci in summary.chunk_indexes)
        topics = {c.topic for c in summary.channels.values()}
        assert {
            "/tf",
            "/uav/pose",
            "/uav/gps",
            "/plan/path",
            "/uav/trail",
            "/world/scene",
            "/log",
            "/uav/state",
            "/mavlink/HEARTBEAT",
            "/mavlink/STATUSTEXT",
        } <= topics
        atts = list(reader.iter_attachments())
        assert [(a.name, a.media_type) for a in atts] == [("plan.json", "application/json")]
        assert json.loads(atts[0].data) == PLAN
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["uavmission"]["role"] == "ground"
        assert set(meta["uavmission"]) >= {"version", "role", "vehicle", "start_time_utc"}

        n = 0
        fox_frames: set[str] = set()
        logs: list[str] = []
        for schema, channel, message, decoded in reader.iter_decoded_messages(
            topics=None, log_time_order=True
        ):
            n += 1
            assert message.log_time == message.publish_time
            if schema.name.startswith("foxglove."):
                # Decoded from the FileDescriptorSet embedded in the file, nothing else.
                assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
                assert decoded.DESCRIPTOR.full_name == schema.name
                if hasattr(decoded, "frame_id") and decoded.frame_id:
                    fox_frames.add(decoded.frame_id)
                if schema.name == "foxglove.SceneUpdate":
                    ents = {e.id: e for e in decoded.entities}
                    assert len(ents["waypoints"].spheres) == 3
                    obs = ents["obstacles"]
                    assert len(obs.cubes) == 1 and len(obs.cylinders) == 1
                    cyl = obs.cylinders[0]  # ENU: x = E, y = N, z = -D
                    assert (cyl.pose.position.x, cyl.pose.position.y) == (2.5, 3.5)
                    assert cyl.pose.position.z == pytest.approx(1.5) and cyl.size.z == 3.0
                    assert obs.cubes[0].size.x == pytest.approx(1.2)  # E extent
                    assert len(obs.lines[0].points) == 24  # the room's 12 edges
                if schema.name == "foxglove.Log":
                    logs.append(decoded.message)
                if schema.name == "foxglove.LocationFix":
                    assert len(decoded.position_covariance) == 9
                    assert decoded.latitude == pytest.approx(47.397742, abs=1e-6)
            else:
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                doc = json.loads(schema.data)
                assert doc["title"] == schema.name
                payload = decoded
                jsonschema.Draft202012Validator(doc).validate(payload)
        assert n == n_stream == summary.statistics.message_count
        assert fox_frames <= {"map", "gps"}
        assert "Arming denied: no GPS" in logs and "landed" in logs


def test_mavlink_channel_keeps_ids_raw_frame_and_vehicle_clock(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    _write_sample(path)
    with open(path, "rb") as f:
        by_topic = {}
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages():
            if schema.encoding != "jsonschema":
                continue
            by_topic.setdefault(channel.topic, []).append((message, json.loads(message.data)))
    att_msg, att = by_topic["/mavlink/ATTITUDE"][0]
    assert att_msg.log_time == 1000 * 1_000_000  # time_boot_ms on the vehicle's clock
    assert att["yaw"] is None and att["yawspeed"] is None  # NaN / inf as JSON null
    assert att["_src_system"] == 1 and att["_src_component"] == 1
    again = mavlink.MAVLink(None).decode(bytearray(base64.b64decode(att["_raw"])))
    assert math.isnan(again.yaw) and again.roll == pytest.approx(0.1)
    # HEARTBEAT has no time_boot_ms: it waited for the first timed message, then was mapped
    # onto the vehicle clock (received just before ATTITUDE's 1.000 s).
    hb_msg, hb = by_topic["/mavlink/HEARTBEAT"][0]
    assert 0.9e9 < hb_msg.log_time <= 1.0e9 + 1e6
    assert hb["custom_mode"] == 393216
    _st_msg, st_payload = by_topic["/mavlink/STATUSTEXT"][0]
    assert st_payload["text"] == "Arming denied: no GPS"


def test_tf_is_enu_flu_of_the_ned_frd_attitude() -> None:
    rng = np.random.default_rng(7)
    p_ned_enu = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], dtype=float)
    s_frd_flu = np.diag([1.0, -1.0, -1.0])
    for _ in range(50):
        r = Rotation.random(random_state=rng)
        x, y, z, w = r.as_quat()
        qw, qx, qy, qz = q_enu_flu_from_ned_frd([w, x, y, z])
        got = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
        want = p_ned_enu @ r.as_matrix() @ s_frd_flu
        np.testing.assert_allclose(got, want, atol=1e-12)
    # Level, nose north: base_link's x axis points along ENU +y (north), z up.
    qw, qx, qy, qz = q_enu_flu_from_ned_frd([1, 0, 0, 0])
    m = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
    np.testing.assert_allclose(m[:, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(m[:, 2], [0, 0, 1], atol=1e-12)
    assert enu_from_ned([1.0, 2.0, -3.0]) == (2.0, 1.0, 3.0)


_ALL_MESSAGES = sorted(
    (c for c in mavlink.mavlink_map.values() if c.fieldnames), key=lambda c: c.msgname
)


def _value(draw, ctype: str, length: int):
    def one():
        if ctype in ("float", "double"):
            return draw(
                st.one_of(
                    st.floats(-1e6, 1e6, width=32),
                    st.sampled_from([math.nan, math.inf, -math.inf]),
                )
            )
        lo, hi = {
            "int8_t": (-128, 127),
            "uint8_t": (0, 255),
            "uint8_t_mavlink_version": (0, 255),
            "int16_t": (-(2**15), 2**15 - 1),
            "uint16_t": (0, 2**16 - 1),
            "int32_t": (-(2**31), 2**31 - 1),
            "uint32_t": (0, 2**32 - 1),
            "int64_t": (-(2**63), 2**63 - 1),
            "uint64_t": (0, 2**64 - 1),
        }[ctype]
        return draw(st.integers(lo, hi))

    if ctype == "char":
        text = draw(st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=length))
        return text.encode()
    return [one() for _ in range(length)] if length else one()


@st.composite
def _random_message(draw):
    cls = draw(st.sampled_from(_ALL_MESSAGES))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = [_value(draw, types[n], lengths.get(n, 0)) for n in cls.fieldnames]
    return cls(*args)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
@given(_random_message())
def test_every_mavlink_message_validates_against_its_generated_schema(msg) -> None:
    rx = received(msg)
    payload = mavlink_payload(rx)
    schema = mavlink_json_schema(type(rx))
    # Round trip through JSON text, as the file stores it (NaN must not survive as a token).
    text = json.dumps(payload, allow_nan=False)
    jsonschema.Draft202012Validator(schema).validate(json.loads(text))
    raw = base64.b64decode(payload["_raw"])
    assert raw == bytes(rx.get_msgbuf())
    again = mavlink.MAVLink(None).decode(bytearray(raw))
    assert again.get_type() == rx.get_type()


def test_state_channel_matches_schema(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    _write_sample(path)
    with open(path, "rb") as f:
        states = [
            json.loads(m.data)
            for _s, _c, m in make_reader(f, validate_crcs=True).iter_messages(topics=["/uav/state"])
        ]
    assert len(states) == 50
    v = jsonschema.Draft202012Validator(STATE_SCHEMA)
    for s in states:
        v.validate(s)
    assert states[-1]["tracking_error_m"] == pytest.approx(0.49)
    assert states[0]["t_s"] == pytest.approx(1.3)


_WRITER = r"""
import json, sys, time
from pymavlink.dialects.v20 import common as mavlink
from links.log import McapLogger
mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
log = McapLogger(sys.argv[1], "vehicle", json.dumps({"waypoints": [[0, 0, -1]]}).encode())
t0 = time.monotonic()
i = 0
while True:
    t_ms = i * 5
    m = mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    log.log_mavlink(mav.decode(bytearray(m.pack(mav))))
    log.log_state(t_ms * 1_000_000, position_ned_m=[0, 0, -1], velocity_ned_m_s=[0, 0, 0],
                  attitude_q_wxyz=[1, 0, 0, 0], mode="HOLD", armed=False)
    # Report what was handed to the logger (log time), then keep real time at 200 Hz.
    print(t_ms, flush=True)
    i += 1
    time.sleep(max(0.0, t0 + i * 0.005 - time.monotonic()))
"""


@pytest.mark.system
def test_sigkill_mid_flight_loses_at_most_about_a_second(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    last_ms = -1
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            last_ms = int(line)
            if last_ms >= 3000:  # three seconds of vehicle time written
                break
        os.kill(proc.pid, signal.SIGKILL)
        # Whatever the child printed before dying was handed to the logger before the kill.
        for line in proc.stdout:
            last_ms = int(line)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert last_ms >= 3000, "the writer did not get going"

    # The killed file has no footer: the seeking reader cannot use a summary of it.
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89MCAP0\r\n"
        f.seek(-8, os.SEEK_END)
        assert f.read(8) != b"\x89MCAP0\r\n"

    fixed = tmp_path / "recovered.mcap"
    rep = recover_log(path, fixed)
    assert not rep.complete
    with open(fixed, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        times = [m.log_time for _s, _c, m in reader.iter_messages(topics=["/mavlink/ATTITUDE"])]
        assert [a.name for a in reader.iter_attachments()] == ["plan.json"]
        assert next(reader.iter_metadata()).metadata["role"] == "vehicle"
    # Nothing before the loss window is missing, and the window is at most about a second.
    assert times == [i * 5_000_000 for i in range(len(times))]
    lost_s = (last_ms * 1e6 - times[-1]) * 1e-9
    print(f"SIGKILL lost {lost_s:.3f} s of log")
    assert 0.0 <= lost_s <= 1.2, f"lost {lost_s:.2f} s of log"
    with open(fixed, "rb") as f:
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) > 0

    # The command-line form of the same recovery.
    out = subprocess.run(
        [sys.executable, "-m", "links.log", "recover", str(path), str(tmp_path / "cli.mcap")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0 and "truncated" in out.stdout


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.floats(0.0, 1.0))
def test_recovery_of_a_file_cut_anywhere(tmp_path_factory, fraction: float) -> None:
    tmp = tmp_path_factory.mktemp("cut")
    full = tmp / "full.mcap"
    with McapLogger(full, "ground", flush_period_s=1e9) as log:
        for i in range(400):
            log.log_mavlink(
                received(mavlink.MAVLink_attitude_message(i, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            )
            if i % 50 == 49:
                log.flush()  # eight closed chunks
    data = full.read_bytes()
    cut = tmp / "cut.mcap"
    cut.write_bytes(data[: max(8, int(len(data) * fraction))])
    rep = recover_log(cut, tmp / "fixed.mcap")
    with open(tmp / "fixed.mcap", "rb") as f:
        times = [m.log_time for _s, _c, m in make_reader(f, validate_crcs=True).iter_messages()]
    # Whole chunks only: a prefix of the original, in multiples of 50 messages.
    assert times == [i * 1_000_000 for i in range(len(times))]
    assert len(times) % 50 == 0
    assert rep.messages == len(times)
    if fraction == 1.0:
        assert rep.complete and len(times) == 400


def test_recover_rejects_a_non_mcap_file(tmp_path: Path) -> None:
    from links.errors import LogFormatError

    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        recover_log(bad, tmp_path / "y.mcap")


def _ws_frames(sock, n: int) -> list[tuple[int, bytes]]:
    """Read ``n`` WebSocket frames (server frames are unmasked): (opcode, payload)."""
    import struct as _struct

    def read(k: int) -> bytes:
        buf = b""
        while len(buf) < k:
            chunk = sock.recv(k - len(buf))
            assert chunk, "the server closed the connection"
            buf += chunk
        return buf

    out = []
    for _ in range(n):
        b0, b1 = read(2)
        length = b1 & 0x7F
        if length == 126:
            length = _struct.unpack(">H", read(2))[0]
        elif length == 127:
            length = _struct.unpack(">Q", read(8))[0]
        out.append((b0 & 0x0F, read(length)))
    return out


@pytest.mark.system
def test_live_view_serves_the_channels_to_a_foxglove_websocket_client(tmp_path: Path) -> None:
    """``live_port``: the Foxglove WebSocket protocol (serverInfo, advertise) on loopback."""
    import socket as _socket

    with McapLogger(
        tmp_path / "live.mcap", "ground", json.dumps(PLAN).encode(), live_port=0
    ) as log:
        assert log.live_url is not None and log.live_url.startswith("ws://127.0.0.1:")
        port = int(log.live_url.rsplit(":", 1)[1])
        log.log_state(
            1_000_000_000,
            position_ned_m=[1, 2, -3],
            velocity_ned_m_s=[0, 0, 0],
            attitude_q_wxyz=[1, 0, 0, 0],
            mode="HOLD",
            armed=False,
        )
        sock = _socket.create_connection(("127.0.0.1", port), timeout=10)
        sock.sendall(
            b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            b"Sec-WebSocket-Version: 13\r\n"
            b"Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n"
        )
        head = b""
        while b"\r\n\r\n" not in head:
            head += sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head
        ops: dict[str, list] = {}
        for _ in range(20):
            ((opcode, payload),) = _ws_frames(sock, 1)
            if opcode == 1:  # text: JSON control messages
                doc = json.loads(payload)
                ops.setdefault(doc["op"], []).append(doc)
            if "serverInfo" in ops and "advertise" in ops:
                break
        sock.close()
    assert "serverInfo" in ops and "time" in ops["serverInfo"][0]["capabilities"]
    topics = {c["topic"]: c for a in ops.get("advertise", []) for c in a["channels"]}
    assert topics["/uav/state"]["schemaName"] == "uav.State"
    assert topics["/tf"]["schemaName"] == "foxglove.FrameTransform"
