"""Robustness: fuzzed and hostile input never takes the vehicle down; it keeps flying and
answering. Also MAVLink 2 signing over the socket, and the ``uavmission sim`` process."""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from vehicle_rig import HOLD_MODE, Gcs, M, VehicleRig

from links.codec import MavlinkCodec
from links.transport import UdpEndpoint
from sim.autopilot import Autopilot, AutopilotConfig

#: Every message type the vehicle handles, plus a few it does not.
INBOUND = [
    "HEARTBEAT",
    "PING",
    "COMMAND_LONG",
    "COMMAND_INT",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT",
    "MISSION_ACK",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_ATTITUDE_TARGET",
    "SYSTEM_TIME",
]
COMMANDS = [400, 185, 22, 21, 20, 176, 192, 300, 178, 179, 511, 510, 512, 520, 519, 31000]
INT_RANGES = {
    "int8_t": (-128, 127),
    "uint8_t": (0, 255),
    "int16_t": (-32768, 32767),
    "uint16_t": (0, 65535),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
SPECIAL_FLOATS = [
    math.nan,
    math.inf,
    -math.inf,
    0.0,
    -0.0,
    1e38,
    -1e38,
    1e-40,
    21196.0,
    1.0,
    4.0,
    6.0,
    3.0,
    242.0,
    148.0,
    1e6,
    -1.0,
]


def _value(rng: random.Random, ftype: str, name: str) -> object:
    if ftype == "char":
        return bytes(
            rng.choice(
                [
                    b"MIS_TAKEOFF_ALT",
                    b"SIM_POS_P",
                    b"COM_OBL_RC_ACT",
                    bytes(rng.randrange(256) for _ in range(rng.randrange(17))),
                ]
            )
        )
    if ftype in ("float", "double"):
        return rng.choice(SPECIAL_FLOATS) if rng.random() < 0.4 else rng.uniform(-1e4, 1e4)
    lo, hi = INT_RANGES[ftype]
    if name == "target_system":
        return rng.choice([0, 1, 1, 1, 2, 255])
    if name == "target_component":
        return rng.choice([0, 1, 1, 190])
    if name == "command":
        return rng.choice(COMMANDS)
    if name in ("seq", "count"):
        return rng.choice([0, 1, 2, 3, 5, 999, 1001, hi])
    if name in ("mission_type", "frame", "coordinate_frame"):
        return rng.choice([0, 1, 2, 3, 5, 6, 7, 8, 9, 255])
    if rng.random() < 0.2:
        return rng.choice([lo, hi, 0])
    return rng.randint(lo, hi)


def random_message(codec: MavlinkCodec, rng: random.Random) -> bytes:
    """A well-formed frame of an inbound type with random (often hostile) field values."""
    name = rng.choice(INBOUND)
    cls = M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{name}")]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = []
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[fname]
        if n and ftype != "char":
            values.append([_value(rng, ftype, fname) for _ in range(n)])
        else:
            values.append(_value(rng, ftype, fname))
    codec.mav.srcSystem = rng.choice([245, 245, 255, 0, 1, 7])
    return codec.encode(cls(*values))


def mutate(frame: bytes, rng: random.Random) -> bytes:
    b = bytearray(frame)
    kind = rng.randrange(6)
    if kind == 0 and b:  # bit flips
        for _ in range(rng.randint(1, 3)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == 1:  # truncation
        b = b[: rng.randrange(len(b) + 1)]
    elif kind == 2:  # junk inserted
        pos = rng.randrange(len(b) + 1)
        b[pos:pos] = os.urandom(rng.randint(1, 12))
    elif kind == 3:  # a length byte that lies
        if len(b) > 1:
            b[1] = rng.randrange(256)
    elif kind == 4:  # an unknown message id (CRC no longer matches either)
        if len(b) > 9:
            b[7], b[8], b[9] = rng.randrange(256), rng.randrange(256), rng.randrange(256)
    else:  # two frames glued, the first cut
        b = b[: rng.randrange(len(b) + 1)] + bytes(frame)
    return bytes(b)


@pytest.mark.slow
def test_fuzz_100k_frames_into_the_handlers_no_exception_escapes() -> None:
    rng = random.Random(20261213)
    sink = UdpEndpoint.open("udpin://127.0.0.1:0")
    ap = Autopilot(AutopilotConfig(links=(f"127.0.0.1:{sink.local_address[1]}",), speed=1.0))
    link = ap.add_link(f"127.0.0.1:{sink.local_address[1]}", bind="127.0.0.1:0")
    gcs = MavlinkCodec(245, 190)
    addr = ("127.0.0.1", 50000)
    n_random = n_valid = n_mutated = 0
    t0 = time.perf_counter()
    for i in range(100_000):
        r = i % 10
        if r < 3:
            data = os.urandom(rng.randrange(0, 280))
            n_random += 1
        elif r < 6:
            data = random_message(gcs, rng)
            n_valid += 1
        else:
            data = mutate(random_message(gcs, rng), rng)
            n_mutated += 1
        ap.handle_datagram(data, link, addr)  # must not raise
        if i % 2000 == 0:
            for _ in range(10):  # let the vehicle live meanwhile (physics, timers, emitters)
                ap.step_physics()
            ap.housekeeping()
            while sink.recv(0.0) is not None:
                pass
    elapsed = time.perf_counter() - t0
    s = ap.stats()
    codec_stats = s["links"][link.name]
    assert n_random + n_valid + n_mutated == 100_000
    assert s["handler_errors"] == 0, ap.last_handler_error
    assert codec_stats["other_errors"] == 0
    assert codec_stats["accepted"] >= n_valid  # every well-formed frame decoded
    assert codec_stats["bad_crc"] > 1000 and codec_stats["truncated"] > 1000
    assert s["handled"] > 10_000 and s["other_target"] > 1000
    assert s["physics_errors"] == 0 and s["nav_errors"] == 0, ap.last_handler_error
    assert np.all(np.isfinite(ap.state.position_ned_m))
    print(f"fuzz: 100k frames in {elapsed:.1f} s, {codec_stats}")
    # Still a working vehicle afterwards: it streams and answers a real client.
    ap.start()
    try:
        client = MavlinkCodec(245, 190)
        sink.send_to(
            client.encode(client.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)),
            link.endpoint.local_address,
        )
        seen: set[str] = set()
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not {"HEARTBEAT", "AUTOPILOT_VERSION"} <= seen:
            got = sink.recv(0.1)
            if got is not None:
                seen |= {m.get_type() for m in client.decode(got[0])}
        assert {"HEARTBEAT", "AUTOPILOT_VERSION"} <= seen
    finally:
        ap.stop()
        sink.close()


@pytest.mark.system
def test_hostile_traffic_over_the_socket_while_hovering(rig_factory) -> None:
    rig: VehicleRig = rig_factory(speed=2.0)
    gcs = rig.gcs
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: rig.ap.commander.mode is HOLD_MODE and rig.last("LOCAL_POSITION_NED").z < -2.2,
        15.0,
        "takeoff",
    )
    gcs.collect(0.5)
    hover = rig.ap.state.position_ned_m.copy()
    # A second sender (another "system") blasts garbage at the vehicle's socket.
    rng = random.Random(5)
    evil = UdpEndpoint.open(f"udpout://127.0.0.1:{rig.link.endpoint.local_address[1]}")
    codec = MavlinkCodec(77, 1)
    heartbeats = []
    for i in range(3000):
        kind = i % 3
        if kind == 0:
            evil.send(os.urandom(rng.randrange(1, 300)))
        else:
            frame = random_message(codec, rng)
            evil.send(mutate(frame, rng) if kind == 2 else frame)
        if i % 100 == 0:
            m = gcs.recv(0.0)
            if m is not None and m.get_type() == "HEARTBEAT":
                heartbeats.append(time.monotonic())
    evil.close()
    msgs = gcs.collect(1.5)
    heartbeats += [time.monotonic() for m in msgs if m.get_type() == "HEARTBEAT"]
    assert heartbeats, "no heartbeat during or after the burst"
    assert rig.ap.stats()["handler_errors"] == 0, rig.ap.last_handler_error
    # The fuzzer may have commanded modes (it targets system 1 too); the vehicle must still be
    # a flying, answering vehicle: our command is ACKed and it is finite and airborne or landed.
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert np.all(np.isfinite(rig.ap.state.position_ned_m))
    assert np.linalg.norm(rig.ap.state.position_ned_m[:2] - hover[:2]) < 200.0


@pytest.mark.system
def test_other_systems_are_ignored_and_hover_is_kept(rig_factory) -> None:
    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(lambda: rig.ap.commander.mode is HOLD_MODE, 15.0, "takeoff")
    gcs.collect(1.0)
    before = rig.ap.state.position_ned_m.copy()
    for target in ((2, 1), (1, 50), (255, 0)):
        gcs.mav.command_long_send(*target, 400, 0, 0, 21196, 0, 0, 0, 0, 0)  # kill, not for us
        gcs.mav.command_long_send(*target, 21, 0, 0, 0, 0, 0, 0, 0, 0)
        gcs.mav.set_position_target_local_ned_send(
            0, *target, 1, 0x09F8, 50, 50, -20, 0, 0, 0, 0, 0, 0, 0, 0
        )
    msgs = gcs.collect(1.5)
    assert not [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert rig.ap.commander.armed and rig.ap.commander.mode is HOLD_MODE
    assert np.linalg.norm(rig.ap.state.position_ned_m - before) < 0.5


@pytest.mark.system
def test_client_vanishing_mid_upload_keeps_old_mission_and_flight(rig_factory) -> None:
    from test_vehicle_pymavlink import LossyMissionClient, _wp

    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    old = [_wp(i, 3.0 * i, 0.0, 6.0) for i in range(3)]
    assert LossyMissionClient(gcs, 0.0, 0.0).upload(old) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(lambda: rig.ap.commander.mode is HOLD_MODE, 15.0, "takeoff")
    # New upload: COUNT 10, two items, then silence. Out-of-sequence first.
    gcs.mav.mission_count_send(1, 1, 10, 0)
    req = gcs.wait("MISSION_REQUEST_INT", 2.0)
    assert req.seq == 0
    gcs.mav.mission_item_int_send(1, 1, 3, *_wp(3, 1, 1, 5)[1:], 0)  # out of sequence
    assert gcs.wait("MISSION_REQUEST_INT", 2.0).seq == 0  # asked again for the expected one
    for i in range(2):
        gcs.mav.mission_item_int_send(1, 1, i, *_wp(i, 1, 1, 5)[1:], 0)
    gcs.wait("MISSION_REQUEST_INT", 2.0, lambda m: m.seq == 2)
    # ... the client vanishes: the vehicle re-requests item 2 (PX4: every retry_s at most, here
    # the adaptive RTO within [min_retry_s, retry_s]) until timeout_s of silence, then gives up.
    proto = rig.ap.mission
    t_quiet = time.monotonic()
    quiet = []
    while time.monotonic() - t_quiet < proto.timeout_s + 1.5:
        m = gcs.recv(0.05)
        if m is not None:
            quiet.append((time.monotonic(), m))
    rereq = [(t, m) for t, m in quiet if m.get_type() == "MISSION_REQUEST_INT"]
    acks = [(t, m) for t, m in quiet if m.get_type() == "MISSION_ACK"]
    assert [m.type for _, m in acks] == [M.MAV_MISSION_OPERATION_CANCELLED]
    t_cancel = acks[0][0]
    assert len(rereq) >= 3 and all(m.seq == 2 for _, m in rereq)
    assert all(t <= t_cancel for t, _ in rereq)  # nothing asked for after giving up
    assert len(rereq) <= proto.timeout_s / proto.min_retry_s + 2
    # Gave up after the silence timeout, not before (the wall clock of this test, generous).
    assert t_cancel - t_quiet >= proto.timeout_s - 0.5
    assert rig.ap.mission.upload is None and rig.ap.mission.dropped == 1
    assert len(rig.ap.mission.stored[0]) == 3  # the old mission is kept
    assert rig.ap.commander.mode is HOLD_MODE and not rig.ap.state.landed
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 242).result == 0


@pytest.mark.system
def test_signing_rejects_unsigned_and_wrong_key_and_counts(tmp_path: Path) -> None:
    key = os.urandom(32)
    ground = UdpEndpoint.open("udpin://127.0.0.1:0")
    port = ground.local_address[1]
    ap = Autopilot(AutopilotConfig(links=(f"127.0.0.1:{port}",), speed=4.0, signing_key=key))
    link = ap.add_link(f"127.0.0.1:{port}", bind="127.0.0.1:0")
    ap.start()
    try:
        good = MavlinkCodec(245, 190, signing_key=key)
        plain = MavlinkCodec(245, 190)
        wrong = MavlinkCodec(245, 190, signing_key=os.urandom(32))

        def acks_after(codec: MavlinkCodec, command: int) -> list:
            ground.send_to(
                codec.encode(
                    codec.mav.command_long_encode(1, 1, command, 0, 148, 0, 0, 0, 0, 0, 0)
                ),
                link.endpoint.local_address,
            )
            out = []
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                got = ground.recv(0.05)
                if got is not None:
                    out += [m for m in good.decode(got[0]) if m.get_type() == "COMMAND_ACK"]
            return out

        # The vehicle's own frames are signed with the key.
        got = ground.recv(3.0)
        assert got is not None and got[0][2] & M.MAVLINK_IFLAG_SIGNED
        assert plain.decode(got[0])  # (an unsigned-only parser still reads them)
        assert acks_after(plain, 512) == []
        assert acks_after(wrong, 512) == []
        ok = acks_after(good, 512)
        assert [a.command for a in ok] == [512]
        st = ap.stats()["links"][link.name]
        assert st["unsigned_rejected"] >= 1 and st["bad_signature"] >= 1
    finally:
        ap.stop()
        ground.close()


@pytest.mark.system
def test_cli_process_ready_heartbeat_and_clean_sigterm(tmp_path: Path) -> None:
    gcs = Gcs()
    log = tmp_path / "truth.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mission",
            "sim",
            "--udp",
            f"127.0.0.1:{gcs.port}",
            "--gcs",
            "none",
            "--bind",
            "127.0.0.1:0",
            "--speed",
            "2",
            "--log",
            str(log),
            "--path",
            "builtin",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()  # blocks until ready (or exit)
        assert line.startswith("ready"), line + proc.stderr.read()
        hb = gcs.wait("HEARTBEAT", 10.0)
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert gcs.command(400, 1).result == 0
        assert gcs.command(22, *[math.nan] * 7).result == 0
        gcs.collect(2.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        gcs.close()
    from mcap.reader import make_reader

    with log.open("rb") as f:
        reader = make_reader(f)
        states = [m for _, ch, m in reader.iter_messages(topics=["/uav/state"])]
    assert len(states) > 50  # ground truth at 50 Hz of sim time
    import json

    docs = [json.loads(m.data) for m in states]
    t = np.array([d["t_s"] for d in docs])
    assert np.all(np.diff(t) > 0) and np.median(np.diff(t)) == pytest.approx(0.02, abs=1e-6)
    assert {"HOLD", "TAKEOFF"} <= {d["mode"] for d in docs} and any(d["armed"] for d in docs)
    climb = [d["position_ned_m"][2] for d in docs if d["armed"]]
    assert min(climb) < -0.5  # the takeoff is in the ground truth
    bad = subprocess.run(
        [sys.executable, "-m", "mission", "sim", "--home", "91,0,0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        bad.returncode == 2 and bad.stderr.startswith("error: ") and "Traceback" not in bad.stderr
    )
