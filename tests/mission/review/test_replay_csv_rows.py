"""``replay --csv`` against an independent reading of the same log: the official ``mcap`` reader,
``json.loads`` and google.protobuf's own ``MessageToDict`` on classes built from the embedded
descriptors, flattened here (nothing of ``links.replay`` or ``links.pbdict``). Also the protobuf
row functions against ``MessageToDict`` over random messages (hypothesis), and ``--jobs``."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mavlink
from replay_testlogs import make_plan_bytes

from links import replay
from links.pbdict import Shape, long_rows_function, long_text_function, row_function
from links.replay.csvfiles import _safe_name

# --- the oracle ------------------------------------------------------------------------------


def _cell(v: Any) -> str:
    """What csv.writer writes for a decoded value (None empty, bool/number via str)."""
    return "" if v is None else str(v)


def _flat(prefix: str, v: Any, out: dict[str, str]) -> None:
    if isinstance(v, dict):
        for k, x in v.items():
            _flat(f"{prefix}.{k}" if prefix else k, x, out)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _flat(f"{prefix}[{i}]", x, out)
    else:
        out[prefix] = _cell(v)


def _classes(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = {}
    for ch in summary.channels.values():
        sc = summary.schemas[ch.schema_id]
        if sc.encoding != "protobuf":
            continue
        pool = descriptor_pool.DescriptorPool()
        for fd in descriptor_pb2.FileDescriptorSet.FromString(sc.data).file:
            pool.Add(fd)
        out[ch.topic] = message_factory.GetMessageClass(pool.FindMessageTypeByName(sc.name))
    return out


def _to_dict(msg: Any) -> dict[str, Any]:
    return json_format.MessageToDict(
        msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
    )


def _expected(path: Path) -> dict[str, list[dict[str, str]]]:
    """topic -> rows (column -> cell), read independently. ``foxglove.PosesInFrame`` is the
    long layout the docs describe: one row per pose with ``poses.index``; no pose, one row
    with empty pose cells."""
    classes = _classes(path)
    rows: dict[str, list[dict[str, str]]] = {}
    t0 = None
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=True):
            t0 = m.log_time if t0 is None else t0
            t = f"{(m.log_time - t0) * 1e-9:.9f}"
            if ch.message_encoding == "json":
                d = json.loads(m.data)
                d.pop("_raw", None)
                row = {"log_time_s": t}
                _flat("", d, row)
                rows.setdefault(ch.topic, []).append(row)
                continue
            d = _to_dict(classes[ch.topic].FromString(m.data))
            if classes[ch.topic].DESCRIPTOR.full_name != "foxglove.PosesInFrame":
                row = {"log_time_s": t}
                _flat("", d, row)
                rows.setdefault(ch.topic, []).append(row)
                continue
            head = {"log_time_s": t, "timestamp": d.get("timestamp", ""), "frame_id": d["frame_id"]}
            poses = d["poses"] or [None]
            for i, p in enumerate(poses):
                row = dict(head)
                row["poses.index"] = "" if p is None else str(i)
                for part, keys in (("position", "xyz"), ("orientation", "xyzw")):
                    for k in keys:
                        v = None if p is None else p.get(part, {}).get(k)
                        row[f"poses.{part}.{k}"] = _cell(v)
                rows.setdefault(ch.topic, []).append(row)
    return rows


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# --- a log of the project's logger, with a growing trail ---------------------------------------


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from links.log import McapLogger
    from mission.review.scene import scene_from_plan_json

    path = tmp_path_factory.mktemp("csvrows") / "f.mcap"
    plan = make_plan_bytes()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    # Small chunks: several batches, so that --jobs 2 has work to share.
    with McapLogger(
        path, "ground", plan, scene=scene_from_plan_json(plan), trail_period_s=0.5,
        chunk_size=32 * 1024,
    ) as lg:  # fmt: skip
        for i in range(400):  # 8 s at 50 Hz: the trail grows to 16 poses
            boot_ms = 1000 + 20 * i
            for m in (
                mavlink.MAVLink_local_position_ned_message(boot_ms, 0.01 * i, 0.3, -1, 0, 0, 0),
                mavlink.MAVLink_attitude_message(boot_ms, 0.1, -0.2, 1e-7 * i, 0, 0, 0),
            ):
                lg.log_mavlink(mav.decode(bytearray(m.pack(mav))))
            if i % 50 == 0:
                hb = mavlink.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3)
                lg.log_mavlink(mav.decode(bytearray(hb.pack(mav))))
                lg.log_gps(boot_ms * 1_000_000, 47.397742, 8.545594, 488.0 + i)
                lg.log_text(None, f"tick {i}, with a comma")
            lg.log_state(
                boot_ms * 1_000_000,
                position_ned_m=[0.01 * i, 1.0 / 3.0, -1.0 - 1e-3 * i],
                velocity_ned_m_s=[0.5, 0.0, -0.1],
                attitude_q_wxyz=[math.cos(0.001 * i), 0.0, 0.0, math.sin(0.001 * i)],
                mode="OFFBOARD",
                armed=True,
                thrust_newton=14.7,
                battery_remaining_pct=None if i % 7 else 90.0,
            )
    return path


def _check_against_oracle(log_path: Path, out: Path, jobs: int) -> None:
    log = replay.open_log(log_path)
    files = {p.name: p for p in replay.write_csv(log, out, jobs=jobs)}
    expected = _expected(log_path)
    assert {_safe_name(t) + ".csv" for t in expected} == set(files)
    for topic, rows in expected.items():
        got = _read_csv(files[_safe_name(topic) + ".csv"])
        cols = list(dict.fromkeys(k for r in rows for k in r))
        # Every column of any row, each row padded with empty cells (the documented header).
        assert list(got[0].keys()) == cols or set(got[0].keys()) == set(cols), topic
        assert got == [{k: r.get(k, "") for k in got[0]} for r in rows], topic


def test_csv_equals_the_independent_reading(flight: Path, tmp_path: Path) -> None:
    _check_against_oracle(flight, tmp_path / "one", jobs=1)
    trail = _read_csv(tmp_path / "one" / "uav_trail.csv")
    # The trail is long: its last message has every pose, the header never grew.
    last = [r for r in trail if r["log_time_s"] == trail[-1]["log_time_s"]]
    assert len(last) == 16 and [r["poses.index"] for r in last] == [str(i) for i in range(16)]


def test_csv_with_worker_processes_is_the_same_file(flight: Path, tmp_path: Path) -> None:
    one = replay.write_csv(replay.open_log(flight), tmp_path / "one")
    two = replay.write_csv(replay.open_log(flight), tmp_path / "two", jobs=2)
    assert [p.name for p in one] == [p.name for p in two]
    for a, b in zip(one, two, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


# --- row functions over random messages -----------------------------------------------------


@pytest.fixture(scope="module")
def fg_classes(flight: Path) -> dict[str, Any]:
    return {c.DESCRIPTOR.full_name: c for c in _classes(flight).values()}


_F = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 1.0 / 3.0, 1e17]),
)


@settings(max_examples=60, deadline=None)
@given(
    xs=st.lists(_F, min_size=7, max_size=7),
    secs=st.integers(0, 2**33),
    nanos=st.integers(0, 999_999_999),
    frame=st.text(max_size=4),
    has=st.lists(st.booleans(), min_size=4, max_size=4),
    n=st.integers(0, 4),
)
def test_protobuf_rows_equal_message_to_dict(fg_classes, xs, secs, nanos, frame, has, n) -> None:
    tf_cls = fg_classes["foxglove.FrameTransform"]
    m = tf_cls(parent_frame_id=frame, child_frame_id="b")
    if has[0]:
        m.timestamp.seconds, m.timestamp.nanos = secs, nanos
    if has[1]:
        m.translation.x, m.translation.y, m.translation.z = xs[:3]
    if has[2]:
        m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w = xs[3:]
    sample = tf_cls()
    sample.CopyFrom(m)
    got = row_function(tf_cls.DESCRIPTOR, sample)
    assert got is not None
    cols, fn = got
    ref: dict[str, str] = {}
    _flat("", _to_dict(m), ref)
    try:
        row = fn(m)
    except Shape:
        assert not all(math.isfinite(x) for x in xs[: 3 * has[1]] + xs[3 : 3 + 4 * has[2]])
    else:
        assert dict(zip(cols, map(_cell, row), strict=True)) == ref
    # Another shape is refused, never written under the wrong columns.
    other = tf_cls()
    other.CopyFrom(m)
    if has[1]:
        other.ClearField("translation")
    else:
        other.translation.x = 1.0
    with pytest.raises(Shape):
        fn(other)

    poses_cls = fg_classes["foxglove.PosesInFrame"]
    pm = poses_cls(frame_id=frame)
    if has[3]:
        pm.timestamp.seconds, pm.timestamp.nanos = secs, nanos
    for i in range(n):
        p = pm.poses.add()
        if (i + has[0]) % 2:
            p.position.x, p.position.y, p.position.z = xs[i : i + 3]
        p.orientation.w = xs[6 - i]
    long = long_rows_function(poses_cls.DESCRIPTOR)
    assert long is not None
    lcols, rows_fn = long
    want = _long_rows(_to_dict(pm))
    got_rows = [
        dict(zip(["log_time_s", *lcols], map(_cell, r), strict=True)) for r in rows_fn(pm, "T")
    ]
    assert got_rows == [{"log_time_s": "T", **r} for r in want]

    # The CSV text of the same rows, with each element's cells kept: the second call reads
    # them back, and elements that differ only in a zero's sign (negated copies) are apart.
    text = long_text_function(poses_cls.DESCRIPTOR)
    assert text is not None and text[0] == lcols
    for p in list(pm.poses):
        q = pm.poses.add()
        q.CopyFrom(p)
        for part, keys in (("position", "xyz"), ("orientation", "xyzw")):
            if p.HasField(part):
                for k in keys:
                    setattr(getattr(q, part), k, -getattr(getattr(p, part), k))
    for msg in (pm, pm):
        want = _long_rows(_to_dict(msg))
        buf = io.StringIO()
        csv.writer(buf).writerows([["T", *(r[c] for c in lcols)] for r in want])
        assert text[1](msg, "T") == (buf.getvalue(), len(want))


def _long_rows(d: dict[str, Any]) -> list[dict[str, str]]:
    """The long layout's rows of a ``MessageToDict`` of a PosesInFrame (docs/logs.md)."""
    want = []
    for i, p in enumerate(d["poses"] or [None]):
        r = {"timestamp": d.get("timestamp", ""), "frame_id": d["frame_id"]}
        r["poses.index"] = "" if p is None else str(i)
        for part, keys in (("position", "xyz"), ("orientation", "xyzw")):
            for k in keys:
                r[f"poses.{part}.{k}"] = _cell(None if p is None else p.get(part, {}).get(k))
        want.append(r)
    return want


def test_bytes_and_enums_follow_message_to_dict(fg_classes) -> None:
    # foxglove.Log: an enum (level) and strings; LocationFix: a repeated double and an enum.
    log_cls = fg_classes["foxglove.Log"]
    m = log_cls(level=3, message='a "quoted", line\nbreak', name="n", file="f", line=7)
    got = row_function(log_cls.DESCRIPTOR, m)
    assert got is not None
    ref: dict[str, str] = {}
    _flat("", _to_dict(m), ref)
    assert dict(zip(got[0], map(_cell, got[1](m)), strict=True)) == ref
    fix_cls = fg_classes["foxglove.LocationFix"]
    fix = fix_cls(latitude=47.1, longitude=8.2, altitude=400.0, position_covariance=[0.5] * 9)
    got = row_function(fix_cls.DESCRIPTOR, fix)
    assert got is not None
    ref = {}
    _flat("", _to_dict(fix), ref)
    assert dict(zip(got[0], map(_cell, got[1](fix)), strict=True)) == ref


# --- the summary's channel statistics ---------------------------------------------------------


def test_channel_counts_and_times_equal_the_official_reader(flight: Path) -> None:
    from mission.review.track import extract_track

    ref: dict[str, list[int]] = {}
    with open(flight, "rb") as f:
        for _s, ch, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=True):
            r = ref.setdefault(ch.topic, [0, m.log_time, m.log_time])
            r[0], r[2] = r[0] + 1, m.log_time
    log = replay.open_log(flight)
    assert log.channel_extents() is not None  # the whole log: statistics + message indexes
    whole, stats = extract_track(log)
    assert {t: [n, *stats.first_last[t]] for t, n in stats.counts.items()} == ref
    # The same as counting every message of a window that holds them all.
    windowed, wstats = extract_track(replay.open_log(flight), -1.0, 1e9)
    assert wstats.counts == stats.counts and wstats.first_last == stats.first_last
    assert whole.t_s.tolist() == windowed.t_s.tolist() and whole.modes == windowed.modes


def test_a_message_index_that_lies_is_one_line(tmp_path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    from links.errors import LogFormatError

    p = tmp_path / "lie.mcap"
    with open(p, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        sid = w.register_schema("uav.State", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", sid)
        b = w.register_channel("/b", "json", sid)
        for i in range(20):
            for c in (a, b):
                w.add_message(c, log_time=i * 10**7, publish_time=i * 10**7, data=b'{"i": %d}' % i)
        w.finish()
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    off = summary.chunk_indexes[0].message_index_offsets[a]
    data = bytearray(p.read_bytes())
    # The first entry of /a's index: after opcode, length, channel id and the entries' length.
    first = off + 1 + 8 + 2 + 4
    data[first + 8 : first + 16] = (
        int.from_bytes(data[first + 8 : first + 16], "little") + 1
    ).to_bytes(8, "little")
    p.write_bytes(bytes(data))
    log = replay.open_log(p)
    with pytest.raises(LogFormatError, match=r"message index does not match|record is cut"):
        list(log.iter_messages(["/a"]))


@settings(max_examples=200, deadline=None)
@given(
    seconds=st.one_of(
        st.integers(-62135596800, 253402300799),  # the Timestamp range: year 1 to 9999
        st.integers(-(2**40), 2**40),  # and out of it
        st.integers(0, 10**6),
    ),
    nanos=st.one_of(
        st.integers(0, 999_999_999),
        st.integers(0, 999).map(lambda k: k * 1_000_000),  # 3 digits
        st.integers(0, 999_999).map(lambda k: k * 1_000),  # 6 digits
        st.integers(-5, 2 * 10**9),
    ),
)
def test_timestamp_text_is_to_json_string(seconds: int, nanos: int) -> None:
    from google.protobuf.timestamp_pb2 import Timestamp

    from links.pbdict import timestamp_text

    try:
        want = Timestamp(seconds=seconds, nanos=nanos).ToJsonString()
    except ValueError:
        with pytest.raises(ValueError):
            timestamp_text(seconds, nanos)
        return
    assert timestamp_text(seconds, nanos) == want
    assert timestamp_text(seconds, nanos) == want  # from the kept parts


def test_auto_jobs_counts_the_cores_the_load_leaves_free() -> None:
    """``replay --csv`` without ``--jobs``: a worker per free core, 1 when the cores are busy."""
    assert replay.auto_jobs(cores=2, load=0.1) == 2
    assert replay.auto_jobs(cores=2, load=1.2) == 1  # one core busy elsewhere
    assert replay.auto_jobs(cores=2, load=7.0) == 1  # never fewer than one
    assert replay.auto_jobs(cores=1, load=0.0) == 1
    assert replay.auto_jobs(cores=16, load=0.0) == replay.csvfiles.AUTO_JOBS_MAX
    assert 1 <= replay.auto_jobs() <= replay.csvfiles.AUTO_JOBS_MAX
