"""plan.json: write/read round trip and one-line errors on malformed files."""

from __future__ import annotations

import json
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


def test_round_trip_is_exact(tmp_path: Path, document) -> None:
    doc, results = document
    path = write_plan(tmp_path / "sub" / "plan.json", doc)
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
        np.testing.assert_array_equal(getattr(back.trajectory, attr), getattr(doc.trajectory, attr))
    np.testing.assert_array_equal(back.waypoints_ned_m, INDOOR)
    assert back.h_s == 0.01 and back.mass_kg == 1.5 and back.gravity_m_s2 == 9.81
    assert back.origin == doc.origin and back.planner == {"name": "manual"}
    assert set(back.baselines) == {"cubic_spline_not_a_knot", "cubic_spline_clamped", "min_snap"}
    nak = back.baselines["cubic_spline_not_a_knot"]
    np.testing.assert_array_equal(
        nak.trajectory.position_ned_m, results[1].trajectory.position_ned_m
    )
    assert back.metrics["peak_thrust_newton"] == results[0].peak_thrust_newton
    assert plan_to_dict(back) == plan_to_dict(doc)


def test_document_is_self_describing(tmp_path: Path, document) -> None:
    doc, _ = document
    obj = json.loads(write_plan(tmp_path / "p.json", doc).read_text())
    assert obj["format"] == "uavmission.plan" and obj["version"] == 1
    assert obj["frame"] == "local_ned"
    w = obj["weights"]
    assert np.array(w["Q"]).shape == (12, 12) and np.array(w["R"]).shape == (3, 3)
    assert np.array(w["S"]).shape == (3, 3) and np.array(w["terminal"]).shape == (12, 12)
    assert set(obj["trajectory"]) >= {"t", "position", "velocity", "acceleration", "jerk", "snap"}
    assert obj["initial_state"]["position_ned_m"] == list(INDOOR[0])
    idx = obj["waypoint_indices"]
    assert obj["waypoint_times_s"] == pytest.approx([i * obj["h_s"] for i in idx])
    # re-derive the thrust from the stored samples (eq. 22)
    a = np.array(obj["trajectory"]["acceleration"])
    a[:, 2] -= obj["gravity_m_s2"]
    f = obj["mass_kg"] * np.linalg.norm(a, axis=1)
    np.testing.assert_allclose(f, obj["trajectory"]["thrust"], rtol=1e-12)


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
        (lambda o: o.update(version=2), "version"),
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
    back = read_plan(write_plan(tmp_path / "r.json", doc))
    assert plan_to_dict(back) == plan_to_dict(doc)
    assert back.terminal_rest is rest
