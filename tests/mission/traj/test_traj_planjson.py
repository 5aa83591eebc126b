"""plan.json: write/read round trip and one-line errors on malformed files."""

from __future__ import annotations

import base64
import json
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.errors import InputError
from mission.files.planjson import plan_to_dict, read_plan, write_plan
from mission.offline.plandoc import build_plan_document
from mission.traj import TrajConfig
from mission.types import GeoOrigin, Waypoints

INDOOR = np.array([(0.6, 1.3, -1.0), (1.6, 2.6, -1.2), (2.2, 4.4, -1.25), (6.6, 2.2, -1.0)])


@pytest.fixture(scope="module")
def document():
    doc, results = build_plan_document(
        Waypoints(INDOOR),
        TrajConfig(),
        origin=GeoOrigin(47.397742, 8.545594, 488.0),
        planner_doc={"name": "manual"},
    )
    return doc, results


def _stored(values: np.ndarray, precision: str, attr: str) -> np.ndarray:
    """What a series becomes at a precision: numpy's own rounding to float32 (not the codec's)."""
    if precision == "float32" and attr not in ("t_s", "waypoint_indices"):
        return values.astype(np.float32).astype(np.float64)
    return values


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_round_trip_is_exact(tmp_path: Path, document, precision: str) -> None:
    doc, results = document
    path = write_plan(tmp_path / "sub" / "plan.json", doc, precision=precision)
    back = read_plan(path)
    for attr in (
        "t_s",
        "position_ned_m",
        "velocity_ned_m_s",
        "acceleration_ned_m_s2",
        "jerk_ned_m_s3",
        "snap_ned_m_s4",
        "thrust_newton",
        "thrust_direction_ned",
        "waypoint_indices",
    ):
        np.testing.assert_array_equal(
            getattr(back.trajectory, attr), _stored(getattr(doc.trajectory, attr), precision, attr)
        )
    np.testing.assert_array_equal(back.waypoints_ned_m, INDOOR)
    assert back.h_s == 0.01 and back.mass_kg == 1.5 and back.gravity_m_s2 == 9.81
    assert back.origin == doc.origin and back.planner == {"name": "manual"}
    assert set(back.baselines) == {"cubic_spline_not_a_knot", "cubic_spline_clamped", "min_snap"}
    nak = back.baselines["cubic_spline_not_a_knot"]
    np.testing.assert_array_equal(
        nak.trajectory.position_ned_m,
        _stored(results[1].trajectory.position_ned_m, precision, "position_ned_m"),
    )
    assert back.metrics["peak_thrust_newton"] == results[0].peak_thrust_newton
    # exact at the stored precision: writing what was read gives the same document
    assert plan_to_dict(back, precision=precision) == plan_to_dict(doc, precision=precision)
    if precision == "float64":
        assert plan_to_dict(back) == plan_to_dict(doc)


def _independent_decode(obj: dict) -> np.ndarray:
    """The encoded-array layout of docs/plan-format.md, decoded with base64/zlib/numpy only."""
    raw = zlib.decompress(base64.b64decode(obj["data"]))
    itemsize = int(obj["dtype"][2:])
    count = int(np.prod(obj["shape"]))
    if obj.get("filter") == "shuffle":
        raw = bytes(np.frombuffer(raw, np.uint8).reshape(itemsize, count).T.ravel())
    kind = {"f": "float", "i": "int"}[obj["dtype"][1]]
    arr = np.frombuffer(raw, dtype=np.dtype(f"<{kind[0]}{itemsize}"))
    return arr.reshape(obj["shape"], order=obj.get("order", "C")).astype(np.float64)


def test_document_is_self_describing(tmp_path: Path, document) -> None:
    doc, _ = document
    obj = json.loads(write_plan(tmp_path / "p.json", doc).read_text())
    assert obj["format"] == "uavmission.plan" and obj["version"] == 3
    assert list(obj)[-1] == "trajectory"  # last: a streaming reader has the header first
    assert obj["frame"] == "local_ned"
    w = obj["weights"]
    assert np.array(w["Q"]).shape == (12, 12) and np.array(w["R"]).shape == (3, 3)
    assert np.array(w["S"]).shape == (3, 3) and np.array(w["terminal"]).shape == (12, 12)
    assert obj["trajectory"]["layout"] == "blocks"
    assert set(obj["trajectory"]["blocks"][0]) >= {
        "t", "position", "velocity", "acceleration", "jerk", "snap"
    }
    assert obj["initial_state"]["position_ned_m"] == list(INDOOR[0])
    idx = obj["waypoint_indices"]
    assert obj["waypoint_times_s"] == pytest.approx([i * obj["h_s"] for i in idx])
    first = obj["trajectory"]["blocks"][0]
    assert first["t"]["dtype"] == "<f8" and first["position"]["dtype"] == "<f4"
    tr = _joined(obj["trajectory"])
    t = tr["t"]
    np.testing.assert_array_equal(t, doc.trajectory.t_s)
    np.testing.assert_allclose(
        tr["position"], doc.trajectory.position_ned_m, rtol=0, atol=1e-6
    )
    # re-derive the thrust from the stored samples (eq. 22), to float32 precision
    a = tr["acceleration"].copy()
    a[:, 2] -= obj["gravity_m_s2"]
    f = obj["mass_kg"] * np.linalg.norm(a, axis=1)
    np.testing.assert_allclose(f, tr["thrust"], rtol=1e-6)
    # float64 storage keeps eq. 22 to rounding
    obj64 = json.loads(write_plan(tmp_path / "p64.json", doc, precision="float64").read_text())
    tr64 = _joined(obj64["trajectory"])
    a = tr64["acceleration"].copy()
    a[:, 2] -= obj64["gravity_m_s2"]
    f = obj64["mass_kg"] * np.linalg.norm(a, axis=1)
    np.testing.assert_allclose(f, tr64["thrust"], rtol=1e-12)


def _joined(traj: dict) -> dict[str, np.ndarray]:
    """A version 3 trajectory's series, its blocks decoded independently and joined."""
    return {
        key: np.concatenate([_independent_decode(b[key]) for b in traj["blocks"]])
        for key in traj["blocks"][0]
    }


def _mutate(tmp_path: Path, document, fn) -> Path:
    doc, _ = document
    obj = plan_to_dict(doc)
    fn(obj)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(obj))
    return p


@pytest.mark.parametrize(
    ("mutation", "match"),
    [
        (lambda o: o.update(format="other"), "format"),
        (lambda o: o.update(version=4), "version"),
        (lambda o: o.update(frame="enu"), "frame"),
        (lambda o: o.pop("waypoints"), "waypoints"),
        (lambda o: o.update(h_s=-1), "h_s"),
        (lambda o: o.update(weights={"Q": []}), "weights"),
        (lambda o: o["trajectory"].pop("jerk"), "jerk"),
        (lambda o: o["trajectory"]["position"].pop(), "rows"),
        (lambda o: o["trajectory"]["t"].__setitem__(3, None), "NaN"),
        (lambda o: o["trajectory"]["t"].__setitem__(3, 0.0), "increasing"),
        (lambda o: o.update(terminal_rest="yes"), "terminal_rest"),
        (lambda o: o["baselines"]["min_snap"].pop("trajectory"), "baselines.min_snap"),
        (lambda o: o.update(origin={"lat_deg": 1}), "origin"),
    ],
)
def test_malformed_plans_raise_one_line_input_error(
    tmp_path: Path, document, mutation, match: str
) -> None:
    with pytest.raises(InputError, match=match) as info:
        read_plan(_mutate(tmp_path, document, mutation))
    assert "\n" not in str(info.value)


def _mutate_encoded(tmp_path: Path, document, fn) -> Path:
    doc, _ = document
    obj = plan_to_dict(doc, precision="float32")
    fn(obj)
    p = tmp_path / "bad2.json"
    p.write_text(json.dumps(obj))
    return p


def _truncate(arr: dict) -> None:
    raw = zlib.decompress(base64.b64decode(arr["data"]))
    arr["data"] = base64.b64encode(zlib.compress(raw[:-4])).decode()


@pytest.mark.parametrize(
    ("mutation", "match"),
    [
        (lambda o: o["trajectory"]["position"].update(data="%%%"), "base64"),
        (lambda o: o["trajectory"]["position"].update(dtype="<f2"), "dtype"),
        (lambda o: o["trajectory"]["position"].update(shape=[3]), "shape"),
        (lambda o: o["trajectory"]["velocity"].update(compression="lz4"), "compression"),
        (lambda o: _truncate(o["trajectory"]["jerk"]), "bytes"),
        (lambda o: o["trajectory"]["snap"].update(data=base64.b64encode(b"xx").decode()), "zlib"),
        (lambda o: o["trajectory"]["yaw"].update(shape="n"), "shape"),
    ],
)
def test_malformed_encoded_series_raise_one_line_input_error(
    tmp_path: Path, document, mutation, match: str
) -> None:
    with pytest.raises(InputError, match=match) as info:
        read_plan(_mutate_encoded(tmp_path, document, mutation))
    assert "\n" not in str(info.value) and "plan.json" in str(info.value)


def test_version_1_files_still_read_and_baselines_can_be_skipped(tmp_path: Path, document) -> None:
    doc, _ = document
    v1 = plan_to_dict(doc)  # version 1 had exactly this layout, with JSON lists
    v1["version"] = 1
    p = tmp_path / "v1.json"
    p.write_text(json.dumps(v1))
    back = read_plan(p)
    np.testing.assert_array_equal(back.trajectory.position_ned_m, doc.trajectory.position_ned_m)
    assert set(back.baselines) == set(doc.baselines)
    # without baselines nothing of them is decoded, so a broken one does not matter
    v1["baselines"]["min_snap"]["trajectory"] = "broken"
    p.write_text(json.dumps(v1))
    with pytest.raises(InputError, match=r"baselines\.min_snap"):
        read_plan(p)
    lean = read_plan(p, baselines=False)
    assert lean.baselines == {}
    np.testing.assert_array_equal(lean.trajectory.thrust_newton, doc.trajectory.thrust_newton)


def test_not_json_and_missing(tmp_path: Path) -> None:
    p = tmp_path / "x.json"
    p.write_text("n,e,d\n1,2,3\n")
    with pytest.raises(InputError, match="not JSON"):
        read_plan(p)
    with pytest.raises(InputError, match="not found"):
        read_plan(tmp_path / "absent.json")


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    points=st.lists(
        st.tuples(*[st.floats(-10.0, 10.0, allow_nan=False)] * 3), min_size=1, max_size=6
    ),
    rest=st.booleans(),
)
def test_property_round_trip_random_plans(tmp_path: Path, points, rest: bool) -> None:
    doc, _ = build_plan_document(
        Waypoints(np.array(points)), TrajConfig(terminal_rest=rest), baselines=len(points) < 4
    )
    back = read_plan(write_plan(tmp_path / "r.json", doc, precision="float64"))
    assert plan_to_dict(back) == plan_to_dict(doc)
    assert back.terminal_rest is rest
    back32 = read_plan(write_plan(tmp_path / "r32.json", doc))
    assert plan_to_dict(back32, precision="float32") == plan_to_dict(doc, precision="float32")
    np.testing.assert_allclose(
        back32.trajectory.position_ned_m, doc.trajectory.position_ned_m, rtol=1e-7, atol=1e-9
    )


def test_review_reads_the_encoded_series(document) -> None:
    from mission.review import planned_trajectory_from_plan_json

    doc, _ = document
    lists = json.dumps(plan_to_dict(doc)).encode()
    packed = json.dumps(plan_to_dict(doc, precision="float32")).encode()
    t1, p1 = planned_trajectory_from_plan_json(lists)
    t2, p2 = planned_trajectory_from_plan_json(packed)
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_allclose(p2, p1, rtol=0, atol=1e-6)
    assert len(packed) < len(lists) / 3


def test_a_survey_plan_file_is_compact(tmp_path: Path) -> None:
    """Dense samples cost bytes, not kilobytes: a 2-minute lawnmower at 100 Hz (version 1 wrote
    ~1.3 kB per sample with baselines, ~330 B without)."""
    legs = [[(0.0, 10.0 * k, -30.0), (200.0, 10.0 * k, -30.0)] for k in range(4)]
    pts = np.array([p for k, leg in enumerate(legs) for p in (leg if k % 2 == 0 else leg[::-1])])
    doc, _ = build_plan_document(Waypoints(pts), TrajConfig(speed_m_s=5.0), baselines=False)
    n = doc.trajectory.t_s.size
    assert n > 10_000
    size = write_plan(tmp_path / "s.json", doc).stat().st_size
    assert size < 64 * n, size / n
    back = read_plan(tmp_path / "s.json", baselines=False)
    assert back.trajectory.t_s.size == n and back.baselines == {}
