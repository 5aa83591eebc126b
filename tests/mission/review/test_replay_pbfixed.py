"""``replay --csv`` of Foxglove protobuf channels (``/tf``: FrameTransform, ``/uav/pose``:
PoseInFrame), whose fixed-layout messages are written many at once (``links.replay.pbfixed``),
against an independent reading: the official ``mcap`` reader, google.protobuf's ``FromString``
and ``MessageToDict`` on classes built from the embedded descriptors, flattened here, and
``csv.DictWriter`` over every column of any row (nothing of ``links.replay`` or
``links.pbdict``). Hypothesis varies the messages, including those that have no fixed layout
or that the fast path must leave to the per-message path: unset and zero (omitted) fields,
lengths that change, an unknown field, a field written twice (merged), NaN, +-inf, -0.0, huge
and tiny exponents, strings that need quotes. Also the time cells against the float path."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from links import replay
from links.replay.csvfiles import _safe_name
from links.replay.rows import time_cells

TOPICS = {"/tf": "foxglove.FrameTransform", "/uav/pose": "foxglove.PoseInFrame"}


# --- the schemas, as the project's logger writes them ---------------------------------------


@pytest.fixture(scope="module")
def schemas(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[str, bytes]]:
    """topic -> (schema name, FileDescriptorSet) of a log written by ``McapLogger``."""
    from links.log import McapLogger

    path = tmp_path_factory.mktemp("pbfixed") / "s.mcap"
    with McapLogger(path, "ground") as lg:
        lg.log_state(
            10**9,
            position_ned_m=[1.0, 2.0, -3.0],
            velocity_ned_m_s=[0.0, 0.0, 0.0],
            attitude_q_wxyz=[1.0, 0.0, 0.0, 0.0],
            mode="OFFBOARD",
            armed=True,
        )
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = {}
    for ch in summary.channels.values():
        if ch.topic in TOPICS:
            sc = summary.schemas[ch.schema_id]
            assert sc.name == TOPICS[ch.topic]
            out[ch.topic] = (sc.name, sc.data)
    assert set(out) == set(TOPICS)
    return out


def _class(name: str, data: bytes) -> Any:
    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


# --- the oracle ------------------------------------------------------------------------------


def _in_field_order(d: dict[str, Any], desc: Any) -> dict[str, Any]:
    """``d`` (a ``MessageToDict``, which puts set fields before defaults) with its keys in
    the type's field order, the CSV's column order (docs/logs.md)."""
    out = {}
    for f in desc.fields:
        if f.name in d:
            v = d[f.name]
            sub = f.message_type
            if isinstance(v, dict) and sub is not None:
                v = _in_field_order(v, sub)
            out[f.name] = v
    assert len(out) == len(d)
    return out


def _flat(prefix: str, v: Any, out: dict[str, Any]) -> None:
    if isinstance(v, dict):
        for k, x in v.items():
            _flat(f"{prefix}.{k}" if prefix else k, x, out)
    else:
        out[prefix] = v


def _expected_files(path: Path) -> dict[str, bytes]:
    """topic -> the CSV file's bytes: a header of every column of any row (first-seen order),
    each row's missing cells empty, as docs/logs.md says."""
    classes: dict[str, Any] = {}
    rows: dict[str, list[dict[str, Any]]] = {}
    t0 = None
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for sc, ch, m in reader.iter_messages(log_time_order=True):
            t0 = m.log_time if t0 is None else t0
            cls = classes.get(ch.topic)
            if cls is None:
                cls = classes[ch.topic] = _class(sc.name, sc.data)
            d = json_format.MessageToDict(
                cls.FromString(m.data),
                preserving_proto_field_name=True,
                always_print_fields_with_no_presence=True,
            )
            d = _in_field_order(d, cls.DESCRIPTOR)
            row: dict[str, Any] = {"log_time_s": f"{(m.log_time - t0) * 1e-9:.9f}"}
            _flat("", d, row)
            rows.setdefault(ch.topic, []).append(row)
    out = {}
    for topic, rs in rows.items():
        buf = io.StringIO()
        cols = list(dict.fromkeys(k for r in rs for k in r))
        w = csv.DictWriter(buf, fieldnames=cols, restval="")
        w.writeheader()
        w.writerows(rs)
        out[topic] = buf.getvalue().encode("utf-8")
    return out


# --- messages ----------------------------------------------------------------------------------

_DOUBLE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-30.0, 30.0),  # the common case
    st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1e-5, 1.5e-7, 1e16, 1e22]),
)
# (seconds, nanos) whose varints take 2 + 4, 3 + 3 and 1 + 5 bytes: messages of one length
# with different layouts. 262787's varint ends in 0x10, the nanos' tag: its message has the
# first one's structure bytes, and only the continuation bits tell them apart.
_STAMPS = st.sampled_from(
    [(1770, 220_000_000), (300_000, 2_000_000), (262787, 2_000_000), (5, 999_999_999)]
)
_FRAME = st.sampled_from(["map", "base_link", "", "a,b", 'say "hi"', "two\nlines", "grün", "{x}"])


@st.composite
def _message(draw: Any, classes: dict[str, Any]) -> tuple[str, bytes]:
    topic = draw(st.sampled_from(sorted(TOPICS)))
    m = classes[topic]()
    if draw(st.booleans()) or draw(st.booleans()):
        m.timestamp.seconds = draw(
            st.sampled_from([0, 1, 1770, 2**31, 253402300799]) | st.integers(0, 2**34)
        )
        m.timestamp.nanos = draw(st.sampled_from([0, 1, 999_999_999]) | st.integers(0, 999_999_999))
    if topic == "/tf":
        m.parent_frame_id = draw(_FRAME)
        m.child_frame_id = draw(_FRAME)
        vec, quat = m.translation, m.rotation
        has_vec, has_quat = draw(st.booleans()) or draw(st.booleans()), draw(st.booleans())
    else:
        m.frame_id = draw(_FRAME)
        vec, quat = m.pose.position, m.pose.orientation
        has_vec = draw(st.booleans()) or draw(st.booleans())
        has_quat = draw(st.booleans())
        if not (has_vec or has_quat) and draw(st.booleans()):
            m.pose.SetInParent()  # a pose with both parts unset
    if has_vec:
        vec.SetInParent()
        vec.x, vec.y, vec.z = (draw(_DOUBLE) for _ in range(3))
    if has_quat:
        quat.SetInParent()
        quat.x, quat.y, quat.z, quat.w = (draw(_DOUBLE) for _ in range(4))
    data = m.SerializeToString()
    extra = draw(st.sampled_from(["", "", "", "", "unknown", "twice"]))
    if extra == "unknown":
        data += b"\x78\x05"  # field 15, varint 5: not in the type (kept as unknown)
    elif extra == "twice" and has_vec:
        again = classes[topic]()
        (again.translation if topic == "/tf" else again.pose.position).x = 2.5
        data += again.SerializeToString()  # merged: x is 2.5 now, the rest kept
    return topic, data


def _write(path: Path, msgs: list[tuple[str, bytes]], schemas: Any, chunk: int, zstd: bool) -> None:
    with open(path, "wb") as f:
        w = Writer(
            f,
            chunk_size=chunk,
            compression=CompressionType.ZSTD if zstd else CompressionType.NONE,
        )
        w.start("uavmission", "test")
        ids = {}
        for topic, (name, data) in schemas.items():
            sid = w.register_schema(name, "protobuf", data)
            ids[topic] = w.register_channel(topic, "protobuf", sid)
        t = 5 * 10**9
        for i, (topic, data) in enumerate(msgs):
            t += 1 + (i * 7_919_000) % 40_000_000  # increasing: no ties to order
            w.add_message(ids[topic], log_time=t, data=data, publish_time=t)
        w.finish()


def _check(tmp: Path, msgs: list[tuple[str, bytes]], schemas: Any, chunk: int, zstd: bool) -> None:
    path = tmp / "m.mcap"
    _write(path, msgs, schemas, chunk, zstd)
    expected = _expected_files(path)
    out = tmp / "csv"
    files = {p.name: p for p in replay.write_csv(replay.open_log(path), out)}
    assert set(files) == {_safe_name(t) + ".csv" for t in expected}
    for topic, want in expected.items():
        assert files[_safe_name(topic) + ".csv"].read_bytes() == want, topic


@settings(
    max_examples=50,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data(), chunk=st.sampled_from([200, 2000, 1 << 20]), zstd=st.booleans())
def test_csv_of_protobuf_channels_equals_the_independent_reading(
    schemas: Any, tmp_path_factory: pytest.TempPathFactory, data: Any, chunk: int, zstd: bool
) -> None:
    classes = {t: _class(*schemas[t]) for t in TOPICS}
    # Runs of one message repeated with its values changed keep layouts that the fast path
    # learns; the drawn messages around them vary everything.
    msgs = data.draw(st.lists(_message(classes), min_size=1, max_size=25))
    base = classes["/tf"](parent_frame_id="map", child_frame_id="base_link")
    for i in range(data.draw(st.integers(0, 40))):
        base.timestamp.seconds, base.timestamp.nanos = data.draw(_STAMPS)
        base.translation.x = data.draw(_DOUBLE) if i % 5 == 0 else -9.7 + i / 7
        base.translation.y = 17.4 - i / 3
        base.translation.z = 10.0
        base.rotation.w = math.cos(i / 9)
        msgs.insert(data.draw(st.integers(0, len(msgs))), ("/tf", base.SerializeToString()))
    _check(tmp_path_factory.mktemp("pb"), msgs, schemas, chunk, zstd)


def test_fixed_layouts_are_learned_and_used(schemas: Any, tmp_path: Path) -> None:
    """The logger's kind of messages take the fast path (so the property test above tests
    it), and what it writes is the independent reading's."""
    from links.replay.builder import _CsvBuilder

    classes = {t: _class(*schemas[t]) for t in TOPICS}
    msgs = []
    for i in range(300):
        tf = classes["/tf"](parent_frame_id="map", child_frame_id="base_link")
        tf.timestamp.seconds, tf.timestamp.nanos = 100 + i // 50, (i % 50) * 20_000_000
        tf.translation.x, tf.translation.y, tf.translation.z = i / 3, -i / 7, 10.0
        tf.rotation.z, tf.rotation.w = -0.7071067811865475, 0.7071067811865476
        pose = classes["/uav/pose"](frame_id="map")
        pose.timestamp.seconds, pose.timestamp.nanos = tf.timestamp.seconds, tf.timestamp.nanos
        pose.pose.position.x, pose.pose.position.y = i / 3, -i / 7
        pose.pose.orientation.w = 1.0
        msgs += [("/tf", tf.SerializeToString()), ("/uav/pose", pose.SerializeToString())]
    _check(tmp_path, msgs, schemas, 1 << 20, False)
    log = replay.open_log(tmp_path / "m.mcap")
    builder = _CsvBuilder(log)
    for plan in log.plan_batches():
        builder.batch(log.read_batch(plan))
    for topic in TOPICS:
        fixed = builder.chans[topic].fixed
        assert fixed is not None and 1 <= len(fixed.kept) <= 6, topic  # a few varint lengths


# --- the time cells --------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    ns=st.lists(
        st.one_of(
            st.integers(0, 2 * 10**15 + 10),
            st.integers(-(2**62), 2**62),
            st.sampled_from([0, 1, 10**9 - 1, 10**9, 2 * 10**15 - 1, 2 * 10**15, -1]),
        ),
        min_size=1,
        max_size=50,
    )
)
def test_time_cells_are_the_float_text(ns: list[int]) -> None:
    a = np.array(ns, dtype=np.int64)
    # The per-message path: the float64 product, nine decimals.
    assert time_cells(a).tolist() == [f"{x:.9f}".encode() for x in (a * 1e-9).tolist()]
