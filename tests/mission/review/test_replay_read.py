"""Reading logs for replay: MCAP (intact and truncated), tlog, summary figures against oracles."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from replay_testlogs import OFFSET_D_M, PLAN_START_S, write_test_flight, write_test_tlog
from scipy.integrate import trapezoid
from scipy.spatial import cKDTree

from links import replay
from links.errors import LogFormatError
from mission import review


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory):
    return write_test_flight(tmp_path_factory.mktemp("replay") / "flight.mcap")


@pytest.fixture(scope="module")
def small_chunk_flight(tmp_path_factory: pytest.TempPathFactory):
    # Small chunks (about 30 of them) so that a cut keeps a useful prefix.
    return write_test_flight(
        tmp_path_factory.mktemp("replay") / "chunked.mcap", chunk_size=8 * 1024
    )


def test_intact_mcap_is_read_in_log_time_order_with_plan_and_metadata(flight) -> None:
    log = replay.open_log(flight.path)
    assert log.kind == "mcap" and not log.recovered
    # Same messages as the official reader (oracle), CRCs on.
    with open(flight.path, "rb") as f:
        ref = [
            (c.topic, m.log_time, m.data)
            for _, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=True)
        ]
    assert [(m.topic, m.log_time_ns, m.data) for m in list(log.iter_messages())] == ref
    assert log.attachments["plan.json"] == flight.plan_bytes
    assert log.metadata["uavmission"]["role"] == "ground"
    frames = replay.mavlink_frames(log)
    assert frames == flight.frames  # every raw frame, in the order it was logged


def test_summary_against_independent_computations(flight) -> None:
    log = replay.open_log(flight.path)
    s = review.summarize(log)
    t, p = flight.t_state_s, flight.position_ned_m
    assert s.duration_s == pytest.approx(t[-1] - t[0], abs=1e-9)
    assert s.distance_m == pytest.approx(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    assert [m for _, m in s.modes] == [m for _, m in flight.mode_changes]
    assert [round(t, 6) for t, _ in s.modes] == [round(t, 6) for t, _ in flight.mode_changes]
    assert s.tracking_rms_m == pytest.approx(OFFSET_D_M)
    # Path deviation oracle: nearest neighbour on a 1 mm resampling of the plan (scipy KD-tree).
    plan = np.array(json.loads(flight.plan_bytes)["trajectory"]["position"])
    seg = np.linalg.norm(np.diff(plan, axis=0), axis=1)
    dense = np.vstack(
        [
            np.linspace(a, b, max(2, int(np.ceil(d / 1e-3))) + 1)
            for a, b, d in zip(plan[:-1], plan[1:], seg, strict=True)
        ]
    )
    # The plan is compared over the samples flown in OFFBOARD (the tracking mode).
    (t_on, _), (t_off, _) = flight.mode_changes[1], flight.mode_changes[2]
    on = (t >= t_on) & (t < t_off)
    assert s.plan_compare_s == pytest.approx((t[on][0], t[on][-1]))
    d_ref, _ = cKDTree(dense).query(p[on])
    assert s.path_deviation_max_m == pytest.approx(d_ref.max(), abs=1e-3)
    assert s.path_deviation_rms_m == pytest.approx(np.sqrt(np.mean(d_ref**2)), abs=1e-3)
    assert 0.05 < s.path_deviation_max_m <= OFFSET_D_M + 1e-9
    # Time alignment against the plan finds when the plan started; the error is then the offset.
    assert s.plan_time_offset_s == pytest.approx(PLAN_START_S, abs=1e-3)
    assert s.plan_error_rms_m == pytest.approx(OFFSET_D_M, abs=1e-3)
    assert s.plan_error_max_m == pytest.approx(OFFSET_D_M, abs=5e-3)
    f = flight.thrust_newton
    assert s.thrust_max_newton == pytest.approx(f.max())
    assert s.thrust_mean_newton == pytest.approx(f.mean())
    assert s.thrust_impulse_newton_s == pytest.approx(trapezoid(f, t))
    assert s.thrust_squared_integral_n2_s == pytest.approx(trapezoid(f**2, t))
    assert s.battery_used_pct == pytest.approx(flight.battery_pct[0] - flight.battery_pct[-1])
    n_sys = flight.counts["/mavlink/SYS_STATUS"]
    assert s.electrical_energy_j == pytest.approx(160.0 * (n_sys - 1))  # 160 W, 1 Hz samples
    per = {topic: (count, rate) for topic, count, rate in s.messages_per_channel}
    assert {k: v[0] for k, v in per.items()} == flight.counts
    assert per["/mavlink/LOCAL_POSITION_NED"][1] == pytest.approx(50.0, rel=1e-9)
    assert s.has_plan


def test_window_restricts_everything(flight) -> None:
    log = replay.open_log(flight.path)
    s = review.summarize(log, start_s=2.0, end_s=4.0)
    assert s.window_s == pytest.approx((2.0, 4.0))
    per = {t: c for t, c, _ in s.messages_per_channel}
    assert per["/uav/state"] == 101  # 2.00, 2.02, ..., 4.00 at 50 Hz
    with pytest.raises(LogFormatError, match="no messages between"):
        review.summarize(log, start_s=100.0)


def test_mavlink_only_summary_uses_local_position_and_heartbeat(tmp_path: Path) -> None:
    fl = write_test_flight(tmp_path / "nostate.mcap", with_state=False)
    s = review.summarize(replay.open_log(fl.path))
    assert s.position_source == "/mavlink/LOCAL_POSITION_NED"
    # Positions went through float32 on the wire.
    p32 = fl.position_ned_m.astype(np.float32).astype(np.float64)
    assert s.distance_m == pytest.approx(np.sum(np.linalg.norm(np.diff(p32, axis=0), axis=1)))
    assert [m for _, m in s.modes] == ["POSCTL", "OFFBOARD", "LAND"]
    assert s.thrust_max_newton is None and s.tracking_rms_m is None


def _truncations(path: Path) -> list[int]:
    """Cut points in the message region (after the plan.json attachment written first)."""
    with open(path, "rb") as f:
        att = make_reader(f).get_summary().attachment_indexes[0]
    lo, size = att.offset + att.length, path.stat().st_size
    return [lo + (size - lo) * k // 10 for k in (1, 3, 5, 7)] + [size - 30, size - 1]


def test_truncated_mcap_is_recovered_as_a_prefix(small_chunk_flight, tmp_path: Path) -> None:
    data = small_chunk_flight.path.read_bytes()
    full = replay.open_log(small_chunk_flight.path)
    for cut in _truncations(small_chunk_flight.path):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        log = replay.open_log(p)
        assert log.recovered, cut
        assert "truncated" in log.notes[0]
        assert log.attachments["plan.json"] == small_chunk_flight.plan_bytes  # written first
        got = [(m.topic, m.log_time_ns, m.data) for m in list(log.iter_messages())]
        want = [(m.topic, m.log_time_ns, m.data) for m in list(full.iter_messages())]
        # Chunks are kept whole and in order: the survivors are exactly a prefix of the log.
        assert 0 < len(got) < len(want) or cut >= len(data) - 30
        assert got == want[: len(got)]
    # The last cut loses only the footer region: every message survives.
    p = tmp_path / "nofooter.mcap"
    p.write_bytes(data[: len(data) - 1])
    assert len(list(replay.open_log(p).iter_messages())) == len(list(full.iter_messages()))


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(frac=st.floats(0.0, 1.0))
def test_any_cut_either_recovers_or_fails_with_one_line(small_chunk_flight, tmp_path, frac) -> None:
    data = small_chunk_flight.path.read_bytes()
    cut = int(frac * len(data))
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:cut])
    try:
        log = replay.open_log(p)
    except LogFormatError as err:
        assert "\n" not in str(err)
        return
    assert list(log.iter_messages())
    assert log.recovered or cut == len(data)


@pytest.mark.parametrize(("compression", "match"), [("", "CRC check failed"), ("lz4", "corrupt")])
def test_corrupted_chunk_is_rejected(tmp_path: Path, compression: str, match: str) -> None:
    from mcap.writer import CompressionType

    kind = CompressionType.NONE if compression == "" else CompressionType.LZ4
    fl = write_test_flight(tmp_path / "c.mcap", duration_s=2.0, compression=kind)
    data = bytearray(fl.path.read_bytes())
    with open(fl.path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data[chunk.chunk_start_offset + chunk.chunk_length - 20] ^= 0xFF  # inside its records
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(data))
    # Reading is streamed: the corrupt chunk is found when it is read, as one line.
    with pytest.raises(LogFormatError, match=match) as info:
        for _ in replay.open_log(p).iter_messages():
            pass
    assert "\n" not in str(info.value)


def test_tlog_matches_pymavlink_own_reader(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    frames = write_test_tlog(path, n=150)
    log = replay.open_log(path)
    assert log.kind == "tlog"
    assert [(m.log_time_ns // 1000, m.data) for m in list(log.iter_messages())] == frames
    assert replay.mavlink_frames(log) == [(us * 1000, raw) for us, raw in frames]
    # Oracle: pymavlink's mavutil tlog reader (MAVLink 2 dialect), in a clean process.
    code = (
        "import sys, json\n"
        "from pymavlink import mavutil\n"
        "m = mavutil.mavlink_connection(sys.argv[1], dialect='common')\n"
        "out = []\n"
        "while True:\n"
        "    msg = m.recv_match()\n"
        "    if msg is None: break\n"
        "    out.append([msg.get_type(), round(msg._timestamp * 1e6)])\n"
        "print(json.dumps(out))\n"
    )
    env = dict(os.environ, MAVLINK20="1")
    res = subprocess.run(
        [sys.executable, "-c", code, str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
        check=True,
    )
    ref = json.loads(res.stdout)
    mine = [[m.topic.split("/")[-1], m.log_time_ns // 1000] for m in list(log.iter_messages())]
    assert [r[0] for r in ref] == [r[0] for r in mine]
    assert all(abs(a[1] - b[1]) <= 1 for a, b in zip(ref, mine, strict=True))
    s = review.summarize(log)
    assert s.distance_m == pytest.approx(0.1 * 149, rel=1e-5)
    assert [m for _, m in s.modes] == ["POSCTL", "OFFBOARD"]


def test_truncated_tlog_keeps_complete_records(tmp_path: Path) -> None:
    path = tmp_path / "cut.tlog"
    frames = write_test_tlog(path, n=20)
    data = path.read_bytes()
    path.write_bytes(data[:-5])
    log = replay.open_log(path)
    assert log.recovered
    assert [m.data for m in list(log.iter_messages())] == [raw for _, raw in frames[:-1]]


def test_mcap_json_payloads_carry_base64_raw(flight) -> None:
    log = replay.open_log(flight.path)
    m = next(m for m in list(log.iter_messages()) if m.topic == "/mavlink/HEARTBEAT")
    d = m.decoded()
    assert d is not None and base64.b64decode(d["_raw"]) == m.raw_mavlink()


@pytest.mark.parametrize(
    ("content", "name", "match"),
    [
        (None, "missing.mcap", "no such file"),
        (b"", "empty.mcap", "empty file"),
        (b"hello, this is not a log\n", "text.mcap", "not an MCAP"),
        (b"\x00" * 64, "zeros.tlog", "not a MAVLink start byte|no complete"),
    ],
)
def test_bad_inputs_are_one_line_errors(tmp_path: Path, content, name, match) -> None:
    p = tmp_path / name
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(LogFormatError, match=match) as info:
        replay.open_log(p)
    assert "\n" not in str(info.value) and info.value.exit_code == 2


def test_mcap_without_messages_is_rejected(tmp_path: Path) -> None:
    from mcap.writer import Writer

    p = tmp_path / "nomsg.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(LogFormatError, match="no messages"):
        replay.open_log(p)


def test_ardupilot_heartbeat_modes_are_named(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "ap.tlog"
    with open(path, "wb") as f:
        for i, mode in enumerate((0, 4, 6)):  # ArduCopter STABILIZE, GUIDED, RTL
            hb = mavlink.MAVLink_heartbeat_message(2, 3, 129, mode, 4, 3)
            f.write((1_767_225_600_000_000 + i * 1_000_000).to_bytes(8, "big") + hb.pack(mav))
    s = review.summarize(replay.open_log(path))
    assert [m for _, m in s.modes] == ["STABILIZE", "GUIDED", "RTL"]


def test_polyline_distance_kdtree_path_matches_brute_force(rng) -> None:
    # A long, finely sampled 3D curve (the shape of a plan's trajectory) and points near it.
    t = np.linspace(0, 60, 6001)
    curve = np.column_stack([np.cos(t / 3) * 20, np.sin(t / 5) * 15, -5 - np.sin(t / 7)])
    pts = curve[rng.integers(0, t.size, 200)] + rng.normal(scale=0.5, size=(200, 3))
    exact = review.distance_to_polyline(pts, curve, max_exact_vertices=10**9)
    fast = review.distance_to_polyline(pts, curve, max_exact_vertices=100)
    np.testing.assert_allclose(fast, exact, rtol=0, atol=1e-12)


def test_alignment_is_fast_and_right_on_a_long_log() -> None:
    import time

    t_plan = np.arange(0, 600, 0.01)
    plan = np.column_stack([np.sin(t_plan / 10) * 50, np.cos(t_plan / 13) * 40, -10 + 0 * t_plan])
    t_log = np.arange(0, 700, 0.02)
    flown = np.column_stack([np.interp(t_log - 37.123, t_plan, plan[:, i]) for i in range(3)])
    t0 = time.perf_counter()
    tau, err = review.align_to_plan(t_log, flown, t_plan, plan)
    assert time.perf_counter() - t0 < 20.0  # 35,000 samples x 60,000-sample plan
    assert tau == pytest.approx(37.123, abs=1e-3)
    assert np.sqrt(np.mean(err**2)) < 0.01
