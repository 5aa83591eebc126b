"""The one reading path streams: windows and topic filters against the official mcap reader,
bounded memory of the summary, the CSV fast paths against their general forms, dropped counts."""

from __future__ import annotations

import csv
import itertools
import math
import tracemalloc
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from replay_testlogs import write_test_flight

from links import replay
from links.replay.rows import _flatten, _protobuf_decoder, _Shape, compile_row
from mission import review


@pytest.fixture(scope="module")
def chunked(tmp_path_factory: pytest.TempPathFactory):
    # Small chunks: many chunks, so that windows and topic filters skip some.
    return write_test_flight(tmp_path_factory.mktemp("stream") / "f.mcap", chunk_size=16 * 1024)


def _official(path: Path, topics, start_s, end_s):
    """An independent read: the official reader, every message in log-time order, then the
    window rule (seconds after the first message, both ends included) applied here."""
    with open(path, "rb") as f:
        rows = [
            (c.topic, m.log_time, m.data)
            for _s, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=True)
        ]
    t0 = rows[0][1]
    lo = -math.inf if start_s is None else start_s
    hi = math.inf if end_s is None else end_s
    return [
        r for r in rows if (topics is None or r[0] in topics) and lo <= (r[1] - t0) * 1e-9 <= hi
    ]


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    a=st.one_of(st.none(), st.floats(-1.0, 12.0)),
    span=st.one_of(st.none(), st.floats(0.0, 6.0)),
    topics=st.one_of(
        st.none(),
        st.sets(
            st.sampled_from(["/uav/state", "/mavlink/HEARTBEAT", "/mavlink/ATTITUDE", "/nope"]),
            min_size=1,
        ),
    ),
)
def test_window_and_topic_filters_match_the_official_reader(chunked, a, span, topics) -> None:
    end = None if a is None or span is None else a + span
    log = replay.open_log(chunked.path)
    got = [(m.topic, m.log_time_ns, m.data) for m in log.iter_messages(topics, a, end)]
    assert got == _official(chunked.path, topics, a, end)


def test_truncated_log_windows_are_windows_of_the_kept_prefix(chunked, tmp_path: Path) -> None:
    data = chunked.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    log = replay.open_log(cut)
    assert log.recovered
    kept = [(m.topic, m.log_time_ns, m.data) for m in log.iter_messages()]
    full = _official(chunked.path, None, None, None)
    assert 0 < len(kept) < len(full) and kept == full[: len(kept)]
    window = [(m.topic, m.log_time_ns) for m in log.iter_messages(None, 2.0, 3.0)]
    t0 = kept[0][1]
    assert window == [(t, n) for t, n, _ in kept if 2.0 <= (n - t0) * 1e-9 <= 3.0]


def test_summary_is_streamed_in_memory_far_below_the_log(tmp_path: Path) -> None:
    # 60 s at 50 Hz: ~25k messages, ~5 MB of message bytes, in 64 kB chunks.
    fl = write_test_flight(tmp_path / "long.mcap", duration_s=60.0, chunk_size=64 * 1024)
    log = replay.open_log(fl.path)
    total = sum(len(m.data) for m in log.iter_messages())
    # The plan comparison works on the plan's arrays, whatever the log's length: leave it out.
    del log.attachments["plan.json"]
    tracemalloc.start()
    try:
        s = review.summarize(log)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert sum(c for _t, c, _r in s.messages_per_channel) == log.message_count
    # Holding the messages would take more than their bytes; the pass holds a few chunks and
    # the samples it keeps (8 bytes a number).
    assert peak < total / 4, (peak, total)


def _walk_json(depth: int = 2):
    leaf = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(), st.text(max_size=3))
    return st.recursive(
        leaf,
        lambda kids: st.one_of(
            st.lists(kids, max_size=3), st.dictionaries(st.text(max_size=2), kids, max_size=3)
        ),
        max_leaves=8,
    )


@settings(max_examples=100, deadline=None)
@given(sample=st.dictionaries(st.text(max_size=3), _walk_json(), max_size=4), other=_walk_json())
def test_compiled_row_equals_the_general_flatten_or_refuses(sample, other) -> None:
    fn = compile_row(sample)
    assert fn is not None
    flat: dict = {}
    _flatten("", {k: v for k, v in sample.items() if k != "_raw"}, flat)
    assert fn(sample) == list(flat.values())
    candidate = {**sample, "x": other} if sample else {"x": other}
    ref: dict = {}
    _flatten("", {k: v for k, v in candidate.items() if k != "_raw"}, ref)
    try:
        got = fn(candidate)
    except (_Shape, KeyError, IndexError, TypeError):
        return  # a different shape is refused, never flattened wrongly
    assert list(ref.keys()) == list(flat.keys()) and got == list(ref.values())


def test_protobuf_rows_equal_message_to_dict(tmp_path: Path) -> None:
    """links.pbdict against google.protobuf's MessageToDict on every Foxglove message."""
    import json

    from pymavlink.dialects.v20 import common as mavlink
    from replay_testlogs import make_plan_bytes

    from links.log import McapLogger
    from mission.review.scene import scene_from_plan_json

    path = tmp_path / "s.mcap"
    plan = make_plan_bytes()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with McapLogger(path, "ground", plan, scene=scene_from_plan_json(plan)) as lg:
        gps = mavlink.MAVLink_global_position_int_message(
            900, 473977420, 85455940, 489000, 0, 0, 0, 0, 0
        )
        lg.log_mavlink(mav.decode(bytearray(gps.pack(mav))))
        for i in range(60):
            lg.log_state(
                1_000_000_000 + i * 20_000_000,
                position_ned_m=[0.6, 1.3, -1.0],
                velocity_ned_m_s=[0.0, 0.0, 0.0],
                attitude_q_wxyz=[1.0, 0.0, 0.0, 0.0],
                mode="OFFBOARD",
                armed=True,
            )
        lg.log_text(None, "landed")
    log = replay.open_log(path)
    dec = _protobuf_decoder()
    seen = set()
    for m in log.iter_messages():
        if m.encoding != "protobuf":
            continue
        fds = descriptor_pb2.FileDescriptorSet.FromString(log.schemas[m.topic][1])
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(m.schema_name))
        ref = json_format.MessageToDict(
            cls.FromString(m.data),
            preserving_proto_field_name=True,
            always_print_fields_with_no_presence=True,
        )
        assert dec(m.schema_name, log.schemas[m.topic][1], m.data) == ref, m.topic
        seen.add(m.schema_name)
    assert {"foxglove.SceneUpdate", "foxglove.PoseInFrame", "foxglove.Log"} <= seen
    # And the CSV of those channels parses back to the same numbers.
    files = {p.name: p for p in replay.write_csv(log, tmp_path / "csv")}
    with open(files["uav_pose.csv"], newline="") as f:
        rows = list(csv.DictReader(f))
    first = json.loads(json.dumps(rows[0]))
    assert float(first["pose.position.x"]) == pytest.approx(1.3)  # E of NED (0.6, 1.3, -1)


def test_messages_on_an_undefined_channel_are_counted_and_shown(tmp_path: Path) -> None:
    p = tmp_path / "orphan.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("uav.State", "jsonschema", b"{}")
        cid = w.register_channel("/uav/state", "json", sid)
        for i in range(10):
            data = b'{"t_s": 0, "position_ned_m": [%d, 0, 0], "mode": "HOLD"}' % i
            w.add_message(cid, log_time=i * 10**8, publish_time=i * 10**8, data=data)
        for i in range(3):
            w.add_message(cid + 7, log_time=i * 10**8, publish_time=i * 10**8, data=b"{}")
        w.finish()
    s = review.summarize(replay.open_log(p))
    assert dict(s.dropped) == {"messages on a channel the file never defines": 3}
    assert "dropped: 3 messages on a channel the file never defines" in review.summary_text(s)
    assert s.distance_m == pytest.approx(9.0)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(18, 300),
    k=st.integers(1, 400),
    spread=st.floats(0.01, 20.0),
)
def test_pruned_polyline_distance_is_the_brute_force_minimum(seed, m, k, spread) -> None:
    import numpy as np

    rng = np.random.default_rng(seed)
    curve = np.cumsum(rng.normal(scale=rng.uniform(0.01, 3.0), size=(m, 3)), axis=0)
    pts = curve[rng.integers(0, m, k)] + rng.normal(scale=spread, size=(k, 3))
    ref = np.array(
        [min(_segment(p, a, b) for a, b in itertools.pairwise(curve)) for p in pts]
    )
    got = review.distance_to_polyline(pts, curve, prune_above=0)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    # The pruned path picks the same minimum as the chunked every-segment path, bit for bit.
    np.testing.assert_array_equal(got, review.distance_to_polyline(pts, curve))


def _segment(p, a, b) -> float:
    """Point-to-segment distance, written out (the oracle)."""
    import numpy as np

    ab = b - a
    u = 0.0 if not ab.any() else min(1.0, max(0.0, float(np.dot(p - a, ab) / np.dot(ab, ab))))
    return float(np.linalg.norm(p - (a + u * ab)))
