"""Export of plan.json to QGC .plan / WPL 110, loaders of other tools, and exact round trips."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_files_import import ned_oracle
from typer.testing import CliRunner

from links.geo import geodetic_to_ned, ned_to_geodetic
from mission.cli import app
from mission.errors import InputError
from mission.files.mission_items import MavCmd, flight_path, mission_from_path
from mission.files.planjson import document_from_result, read_plan, write_plan
from mission.files.qgc_plan import read_plan_file, write_plan_file
from mission.files.wpl import read_wpl, write_wpl
from mission.types import GeoOrigin

runner = CliRunner()
INDOOR = np.array(
    [[0.6, 1.3, -1.0], [1.6, 2.6, -1.2], [2.2, 4.4, -1.25], [4.5, 4.2, -1.4], [6.6, 2.2, -1.0]]
)
HOME = "47.397742,8.545594,488"


@pytest.fixture(scope="module")
def plan_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    cfg = TrajConfig(h_s=0.02)
    res = generate(Waypoints(INDOOR), cfg)
    doc = document_from_result(Waypoints(INDOOR), cfg, res)
    return write_plan(tmp_path_factory.mktemp("files") / "indoor.json", doc)


def _export(plan: Path, out: Path, *args: str) -> str:
    res = runner.invoke(app, ["export", str(plan), "-o", str(out), *args])
    assert res.exit_code == 0, res.output
    return res.stderr


def _check_qgc_master_and_release(doc: dict) -> None:
    """FORMATS.md section 1, independently of the reader: what both QGC versions accept."""
    null_ok = set()

    def walk(v: object, path: str) -> None:
        if v is None:
            assert path in null_ok or path.rsplit(".", 1)[-1] == "AMSLAltAboveTerrain", path
        elif isinstance(v, float):
            assert math.isfinite(v), path
        elif isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{path}.{k}")
        elif isinstance(v, list):
            for i, x in enumerate(v):
                walk(x, f"{path}[{i}]")

    for i in range(len(doc["mission"]["items"])):
        null_ok.update(f".mission.items[{i}].params[{j}]" for j in range(7))
    null_ok.update(f".mission.plannedHomePosition[{j}]" for j in range(3))
    walk(doc, "")
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    assert isinstance(doc["groundStation"], str)
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2
    items = doc["mission"]["items"]
    assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
    for it in items:
        assert it["type"] == "SimpleItem" and isinstance(it["autoContinue"], bool)
        assert len(it["params"]) == 7 and it["frame"] != 1  # never LOCAL_NED
        if "Altitude" in it:
            assert {"AltitudeMode", "AMSLAltAboveTerrain"} <= set(it)
            assert it["Altitude"] == it["params"][6] and it["AltitudeMode"] == 1


def test_export_plan_is_what_qgc_writes(plan_path: Path, tmp_path: Path, shared_dir) -> None:
    out = tmp_path / "m.plan"
    _export(plan_path, out, "--home", HOME)
    text = out.read_text()
    doc = json.loads(text)
    # QGC's layout: sorted keys, 4-space indent (FORMATS.md).
    assert text == json.dumps(doc, indent=4, sort_keys=True) + "\n"
    _check_qgc_master_and_release(doc)
    items = doc["mission"]["items"]
    assert [it["command"] for it in items] == [22, 16, 16, 16, 16, 21]
    assert all(it["frame"] == 3 for it in items)
    assert doc["mission"]["plannedHomePosition"] == [47.397742, 8.545594, 488]
    # Same keys as the items QGC itself wrote in its test plan.
    ref = json.loads((shared_dir / "examples/qgc/qgc_simple_square.plan").read_text())
    assert set(items[0]) == set(ref["mission"]["items"][0])
    assert set(doc) == set(ref) and set(doc["mission"]) == set(ref["mission"])
    # Positions: back to local NED with the closed-form WGS-84 oracle, < 1 cm (here < 2 mm).
    home = (47.397742, 8.545594, 488.0)
    for wp, it in zip(INDOOR, items[:5], strict=True):
        lat, lon, rel = it["params"][4:7]
        assert np.linalg.norm(ned_oracle(home, (lat, lon, home[2] + rel)) - wp) < 2e-3


def test_rtl_item_as_qgc_writes_it(plan_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "rtl.plan"
    _export(plan_path, out, "--home", HOME, "--end", "rtl")
    last = json.loads(out.read_text())["mission"]["items"][-1]
    assert last["command"] == 20 and last["frame"] == 2 and last["params"] == [0] * 7
    assert "Altitude" not in last


def test_export_without_origin_uses_px4_sitl_home_with_a_note(plan_path, tmp_path) -> None:
    err = _export(plan_path, tmp_path / "m.plan")
    assert "PX4 SITL" in err and "--home" in err
    doc = json.loads((tmp_path / "m.plan").read_text())
    assert doc["mission"]["plannedHomePosition"] == [47.397742, 8.545594, 488]


def test_exported_waypoints_load_in_pymavlink_mavwp(plan_path: Path, tmp_path: Path) -> None:
    from pymavlink import mavwp

    out = tmp_path / "m.waypoints"
    _export(plan_path, out, "--format", "waypoints", "--home", HOME)
    raw = out.read_bytes()
    assert b"\r" not in raw and raw.endswith(b"\n") and b"\n\n" not in raw
    lines = raw.decode().split("\n")[:-1]
    assert lines[0] == "QGC WPL 110"
    assert not any(" " in ln or ln.startswith("#") for ln in lines[1:])
    assert all(len(ln.split("\t")) == 12 for ln in lines[1:])  # QGC's stricter rule
    assert [int(ln.split("\t")[0]) for ln in lines[1:]] == list(range(len(lines) - 1))
    assert all(len(ln.split("\t")[8].split(".")[1]) >= 7 for ln in lines[1:])
    loader = mavwp.MAVWPLoader()
    loader.load(str(out))
    assert loader.count() == 7  # home + takeoff + 4 waypoints + land
    home = loader.wp(0)
    assert (home.command, home.frame, home.current) == (16, 0, 1)
    assert (home.x, home.y, home.z) == pytest.approx((47.397742, 8.545594, 488.0))
    cmds = [loader.wp(i).command for i in range(1, 7)]
    assert cmds == [22, 16, 16, 16, 16, 21]
    lla = ned_to_geodetic(GeoOrigin(47.397742, 8.545594, 488.0), INDOOR)
    for i in range(5):
        w = loader.wp(i + 1)
        assert w.frame == 3
        assert (w.x, w.y) == pytest.approx(tuple(lla[i, :2]), abs=1e-7)
        assert w.z == pytest.approx(lla[i, 2] - 488.0, abs=1e-5)
    # mavwp's own save (6 decimals, tabs) is readable by ours.
    loader.save(str(tmp_path / "resaved.waypoints"))
    again = read_wpl((tmp_path / "resaved.waypoints").read_text())
    assert len(again.items) == 6


@pytest.mark.parametrize("fmt", ["plan", "waypoints"])
@pytest.mark.parametrize("end", ["land", "rtl"])
def test_export_import_export_is_byte_exact(plan_path, tmp_path, fmt: str, end: str) -> None:
    f1, f2 = tmp_path / f"a.{fmt}", tmp_path / f"b.{fmt}"
    _export(plan_path, f1, "--format", fmt, "--home", HOME, "--end", end)
    res = runner.invoke(app, ["import", str(f1), "-o", str(tmp_path / "back.json")])
    assert res.exit_code == 0, res.output
    back = read_plan(tmp_path / "back.json")
    # Up to the format's precision (1e-8 deg = 1.1 mm; altitude 1 mm in .plan).
    assert np.abs(back.waypoints_ned_m - INDOOR).max() < 2e-3
    _export(tmp_path / "back.json", f2, "--format", fmt)  # origin now comes from plan.json
    assert f2.read_bytes() == f1.read_bytes()


origins = st.tuples(st.floats(-85, 85), st.floats(-179.9, 179.9), st.floats(-400, 4000)).map(
    lambda t: GeoOrigin(*t)
)
paths = st.lists(
    st.tuples(st.floats(-3000, 3000), st.floats(-3000, 3000), st.floats(-300, -0.5)),
    min_size=1,
    max_size=8,
)


@settings(max_examples=60, deadline=None)
@given(origin=origins, ned=paths, end=st.sampled_from(["land", "rtl"]))
def test_round_trip_property(origin: GeoOrigin, ned, end: str) -> None:
    """NED -> lat/lon (pymap3d) -> file -> file -> NED, both formats; file text is a fixpoint."""
    ned = np.array(ned, dtype=float)
    lla = ned_to_geodetic(origin, ned)
    rows = np.column_stack([lla[:, :2], lla[:, 2] - origin.alt_amsl_m]).tolist()
    m = mission_from_path(origin.lat_deg, origin.lon_deg, origin.alt_amsl_m, rows, end=end)
    for write, read in ((write_plan_file, read_plan_file), (write_wpl, read_wpl)):
        text = write(m)
        m2 = read(text)
        assert write(m2) == text
        fp = flight_path(m2)
        assert fp.end == end
        home = GeoOrigin(m2.home_lat_deg, m2.home_lon_deg, m2.home_alt_amsl_m)
        back = geodetic_to_ned(
            home, [(a, b, m2.home_alt_amsl_m + c) for a, b, c in fp.points_deg_rel_m]
        )
        # 1e-8 deg <= 1.2 mm per axis, altitude and home rounding 1 mm: < 1 cm overall.
        assert np.abs(back - ned).max() < 5e-3


@pytest.mark.parametrize(
    ("mutate", "path_or_reason"),
    [
        (lambda d: d.update(fileType="Mission"), "fileType"),
        (lambda d: d.update(version=2), "version"),
        (lambda d: d.pop("geoFence"), "geoFence: required key missing"),
        (lambda d: d["mission"].pop("firmwareType"), "mission.firmwareType"),
        (lambda d: d["mission"]["items"][1].update(autoContinue=1), "items[1].autoContinue"),
        (lambda d: d["mission"]["items"][2]["params"].pop(), "items[2].params"),
        (lambda d: d["mission"]["items"][0]["params"].__setitem__(0, "x"), "items[0].params[0]"),
        (lambda d: d["mission"]["items"][3].pop("AltitudeMode"), "items[3].AltitudeMode"),
        (lambda d: d["mission"]["items"][0].update(type="Foo"), "Unknown item type"),
        (
            lambda d: d["mission"]["items"].append(
                {"type": "ComplexItem", "complexItemType": "survey"}
            ),
            "survey",
        ),
        (
            lambda d: d["mission"]["items"].append(
                {
                    "type": "SimpleItem",
                    "autoContinue": True,
                    "command": 177,
                    "frame": 2,
                    "params": [42, 1, 0, 0, 0, 0, 0],
                }
            ),
            "doJumpId: 42",
        ),
        (lambda d: d["mission"].update(plannedHomePosition=[1, 2]), "plannedHomePosition"),
        (lambda d: d["geoFence"].update(version=3), "geoFence.version"),
    ],
)
def test_bad_plan_files_name_the_json_path(shared_dir, tmp_path, mutate, path_or_reason) -> None:
    doc = json.loads((shared_dir / "examples/qgc/qgc_simple_square.plan").read_text())
    mutate(doc)
    p = tmp_path / "bad.plan"
    p.write_text(json.dumps(doc))
    res = runner.invoke(app, ["import", str(p), "-o", str(tmp_path / "x.json")])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {p}: ") and path_or_reason in lines[0]


def test_plan_with_nan_literal_or_local_frame_is_rejected(shared_dir, tmp_path) -> None:
    text = (shared_dir / "examples/qgc/qgc_simple_square.plan").read_text()
    with pytest.raises(InputError, match="not valid JSON"):
        read_plan_file(text.replace('"cruiseSpeed": 15', '"cruiseSpeed": NaN'))
    doc = json.loads(text)
    doc["mission"]["items"][1]["frame"] = 1
    with pytest.raises(InputError, match="local frame 1"):
        flight_path(read_plan_file(json.dumps(doc)))


GOOD_WPL = (
    "QGC WPL 110\n"
    "0\t1\t0\t16\t0\t0\t0\t0\t47.0\t8.0\t400.0\t1\n"
    "1\t0\t3\t22\t0\t0\t0\t0\t47.0\t8.0\t10.0\t1\n"
    "2\t0\t3\t16\t0\t0\t0\t0\t47.001\t8.0\t10.0\t1\n"
)


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        (GOOD_WPL.replace("QGC WPL 110", "QGC WPL 120"), "line 1: header"),
        ("", "line 1: empty"),
        (
            GOOD_WPL.replace("2\t0\t3\t16\t0\t0\t0\t0", "2 0 3 16 0 0 0 0"),
            "line 4: 5 TAB-separated fields, expected 12 (fields must be TAB-separated)",
        ),
        (GOOD_WPL + "\n3\t0\t3\t16\t0\t0\t0\t0\t47\t8\t10\t1\n", "line 5: blank line"),
        (GOOD_WPL.replace("1\t0\t3\t22", "# takeoff\n1\t0\t3\t22"), "line 3: comment"),
        (GOOD_WPL.replace("2\t0\t3\t16", "5\t0\t3\t16"), "line 4: INDEX is 5, expected 2"),
        (GOOD_WPL.replace("\t1\n", "\n", 1), "line 2: 11 TAB-separated fields"),
        (GOOD_WPL.replace("47.001", "north"), "line 4: P1..P4, X, Y, Z must be numbers"),
        (GOOD_WPL.replace("0\t1\t0\t16", "0\t1\t3\t16"), "home row 0 must be in frame 0"),
    ],
)
def test_bad_wpl_files_name_the_line(tmp_path: Path, text: str, reason: str) -> None:
    p = tmp_path / "bad.waypoints"
    p.write_text(text)
    res = runner.invoke(app, ["import", str(p), "-o", str(tmp_path / "x.json")])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0], lines


def test_good_wpl_with_crlf_is_accepted() -> None:
    m = read_wpl(GOOD_WPL.replace("\n", "\r\n"))
    assert len(m.items) == 2 and m.items[0].command == MavCmd.NAV_TAKEOFF


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (["--home", "47.3,8.5"], "LAT,LON,ALT_AMSL"),
        (["--home", "95,8.5,100"], "latitude"),
        (["--format", "kml"], "--format"),
        (["--end", "crash"], "--end"),
    ],
)
def test_export_bad_options(plan_path: Path, tmp_path: Path, args, reason) -> None:
    res = runner.invoke(app, ["export", str(plan_path), "-o", str(tmp_path / "x"), *args])
    assert res.exit_code == 2
    assert reason in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_export_missing_plan_and_import_unknown_file(tmp_path: Path) -> None:
    res = runner.invoke(app, ["export", str(tmp_path / "nope.json"), "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "not found" in res.stderr
    (tmp_path / "a.kml").write_text("<kml/>")
    res = runner.invoke(app, ["import", str(tmp_path / "a.kml"), "-o", str(tmp_path / "x.json")])
    assert res.exit_code == 2 and "not a mission file" in res.stderr


def test_mavlink_command_numbers_match_pymavlink() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from mission.files.mission_items import MavFrame

    for c in MavCmd:
        assert getattr(mavlink, f"MAV_CMD_{c.name}") == c.value
    for f in MavFrame:
        assert getattr(mavlink, f"MAV_FRAME_{f.name}") == f.value


def test_upload_items_px4_and_ardupilot() -> None:
    from mission.files.mission_items import MavFrame, MissionItem, upload_items

    m = mission_from_path(47.0, 8.0, 400.0, [(47.0, 8.0, 10.0), (47.001, 8.0, 10.0)])
    px4 = upload_items(m, "px4")
    assert px4 == m.items and px4[0].command == MavCmd.NAV_TAKEOFF
    x, y, z = px4[1].int_fields()
    assert (x, y, z) == (470010000, 80000000, 10.0)
    ap = upload_items(m, "ardupilot")
    assert ap[0].frame == MavFrame.GLOBAL and ap[0].z_alt_m == 400.0 and ap[1:] == m.items
    bad = type(m)(47.0, 8.0, 400.0, (MissionItem(16, 1, x_lat_deg=1.0, y_lon_deg=2.0),))
    with pytest.raises(InputError, match="UNSUPPORTED_FRAME"):
        upload_items(bad, "px4")


INDOOR_MAP = {
    "format": "uavmission.map",
    "version": 1,
    "name": "indoor",
    "frame": "local_ned",
    "bounds_ned_m": {"min": [0.0, 0.0, -3.0], "max": [8.0, 6.0, 0.0]},
    "obstacles": [
        {
            "type": "cylinder",
            "name": "pillar",
            "center_ne_m": [3.5, 2.5],
            "radius_m": 0.3,
            "d_min_m": -3.0,
            "d_max_m": 0.0,
        },
        {
            "type": "box",
            "name": "small desk",
            "min_ned_m": [1.8, 3.8, -0.75],
            "max_ned_m": [2.6, 5.0, 0.0],
        },
    ],
}


def test_export_fence_from_the_map(plan_path: Path, tmp_path: Path) -> None:
    import dataclasses

    doc = dataclasses.replace(read_plan(plan_path), map=INDOOR_MAP)
    src = write_plan(tmp_path / "with_map.json", doc)
    out = tmp_path / "fence.plan"
    err = _export(src, out, "--home", HOME, "--fence")
    assert "small desk" in err and "overflown" in err
    text = out.read_text()
    _check_qgc_master_and_release(json.loads(text))
    m = read_plan_file(text)
    (room,) = m.fence.polygons
    assert room.inclusion
    home = (47.397742, 8.545594, 488.0)
    corners = [ned_oracle(home, (a, b, 488.0))[:2] for a, b in room.vertices_deg]
    np.testing.assert_allclose(corners, [[0, 0], [8, 0], [8, 6], [0, 6]], atol=2e-3)
    (pillar,) = m.fence.circles
    assert not pillar.inclusion and pillar.radius_m == 0.3
    c = ned_oracle(home, (*pillar.center_deg, 488.0))[:2]
    np.testing.assert_allclose(c, [3.5, 2.5], atol=2e-3)
    res = runner.invoke(
        app, ["export", str(src), "-o", str(tmp_path / "x"), "-f", "waypoints", "--fence"]
    )
    assert res.exit_code == 2 and "--fence needs --format plan" in res.stderr
