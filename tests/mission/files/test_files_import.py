"""Import of the real QGroundControl / Mission Planner files in shared/examples/qgc."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mission.cli import app
from mission.files.mission_items import flight_path, px4_refusal
from mission.files.planjson import read_plan
from mission.files.qgc_plan import read_plan_file, write_plan_file
from mission.files.wpl import read_wpl

runner = CliRunner()

# WGS-84, for an oracle independent of pymap3d: geodetic -> ECEF -> local NED (closed form).
_A = 6378137.0
_F = 1 / 298.257223563
_E2 = _F * (2 - _F)


def _ecef(lat_deg: float, lon_deg: float, h: float) -> np.ndarray:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = _A / math.sqrt(1 - _E2 * math.sin(lat) ** 2)
    return np.array(
        [
            (n + h) * math.cos(lat) * math.cos(lon),
            (n + h) * math.cos(lat) * math.sin(lon),
            (n * (1 - _E2) + h) * math.sin(lat),
        ]
    )


def ned_oracle(origin: tuple[float, float, float], lla: tuple[float, float, float]) -> np.ndarray:
    lat, lon = math.radians(origin[0]), math.radians(origin[1])
    d = _ecef(*lla) - _ecef(*origin)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    r = np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])
    return r @ d


def _qgc(shared_dir: Path, name: str) -> Path:
    return shared_dir / "examples" / "qgc" / name


def test_simple_square_imports_to_exact_ned(shared_dir: Path, tmp_path: Path) -> None:
    src = _qgc(shared_dir, "qgc_simple_square.plan")
    out = tmp_path / "plan.json"
    res = runner.invoke(app, ["import", str(src), "-o", str(out)])
    assert res.exit_code == 0, res.output
    doc = read_plan(out)
    raw = json.loads(src.read_text())
    home = tuple(raw["mission"]["plannedHomePosition"])
    assert (doc.origin.lat_deg, doc.origin.lon_deg, doc.origin.alt_amsl_m) == home
    items = raw["mission"]["items"]
    assert len(doc.waypoints_ned_m) == len(items) == 5
    for wp, it in zip(doc.waypoints_ned_m, items, strict=True):
        lat, lon, rel = it["params"][4:7]
        ref = ned_oracle(home, (lat, lon, home[2] + rel))
        assert np.linalg.norm(wp - ref) < 1e-3  # < 1 mm against the closed-form oracle
    # 0.001 deg of latitude at 47.4 deg is 111.2 m: the first leg goes north by that much.
    assert doc.waypoints_ned_m[1, 0] == pytest.approx(111.2, abs=0.1)
    assert doc.waypoints_ned_m[0] == pytest.approx([0.0, 0.0, -20.0], abs=1e-6)
    # The trajectory goes through the waypoints.
    assert doc.metrics["max_miss_m"] < 0.01
    assert doc.generator["mission"]["end"] == "none"


@pytest.mark.parametrize(
    ("name", "n_wp", "end", "notes"),
    [
        (
            "qgc_ArduPilotSITL-ArduCopter.plan",
            9,
            "land",
            ["flat terrain", "not a flight position", "plain waypoint", "landing point"],
        ),
        (
            "qgc_PX4SITL-PX4-MultiRotor.plan",
            9,
            "land",
            ["flat terrain", "not a flight position", "landing point"],
        ),
        ("qgc_MissionPlanner.waypoints", 5, "none", []),
    ],
)
def test_sitl_and_mission_planner_files_import_with_notes(
    shared_dir: Path, tmp_path: Path, name: str, n_wp: int, end: str, notes: list[str]
) -> None:
    out = tmp_path / "plan.json"
    res = runner.invoke(app, ["import", str(_qgc(shared_dir, name)), "-o", str(out)])
    assert res.exit_code == 0, res.output
    doc = read_plan(out)
    assert len(doc.waypoints_ned_m) == n_wp
    assert doc.generator["mission"]["end"] == end
    for n in notes:
        assert n in res.stderr, (n, res.stderr)
    assert doc.trajectory.t_s.size <= 20_001  # km-scale missions get a coarser step
    assert doc.metrics["max_miss_m"] < 0.05


def test_px4_sitl_plan_values(shared_dir: Path) -> None:
    m = read_plan_file(_qgc(shared_dir, "qgc_PX4SITL-PX4-MultiRotor.plan").read_text())
    assert (m.home_lat_deg, m.home_lon_deg, m.home_alt_amsl_m) == (47.397, 8.5455, 488.056)
    assert m.firmware_type == 12 and len(m.items) == 11
    fp = flight_path(m)
    # Item 3 is AltitudeMode 2 (AMSL 638.056 m) = 150 m above the 488.056 m home.
    assert fp.points_deg_rel_m[2] == pytest.approx((47.397, 8.585312, 150.0))
    # Item 5 is CalcAboveTerrain (params[6] null): its 80 m above terrain, flat terrain assumed.
    assert fp.points_deg_rel_m[3] == pytest.approx((47.3700507, 8.585312, 80.0))
    # LAND at the takeoff point: the vehicle first flies there at 15 m.
    assert fp.points_deg_rel_m[-1] == pytest.approx((47.3996949, 8.5455, 15.0))


def test_px4_rules_on_the_ardupilot_file(shared_dir: Path) -> None:
    m = read_plan_file(_qgc(shared_dir, "qgc_ArduPilotSITL-ArduCopter.plan").read_text())
    reasons = {i: px4_refusal(it) for i, it in enumerate(m.items)}
    assert "UNSUPPORTED_FRAME" in reasons[7] and "GLOBAL_TERRAIN_ALT" in reasons[7]
    assert "SPLINE" in reasons[8]
    assert "INVALID_PARAM1" in reasons[4]  # DO_SET_ROI with param1 0 in a global frame
    assert reasons[0] is None and reasons[1] is None and reasons[10] is None
    assert reasons[2] is None  # DO_CHANGE_SPEED in frame 2


def test_geofence_plan_is_parsed_but_has_nothing_to_fly(shared_dir: Path, tmp_path: Path) -> None:
    src = _qgc(shared_dir, "qgc_geofence_home_base.plan")
    m = read_plan_file(src.read_text())
    assert len(m.fence.polygons) == 2
    assert [p.inclusion for p in m.fence.polygons] == [True, False]
    assert m.fence.polygons[1].vertices_deg[0] == (38.750552, -77.4971324)
    assert all(len(p.vertices_deg) == 4 for p in m.fence.polygons)
    assert m.rally_points_deg == ()  # rallyPoints version 1: QGC ignores it, so do we
    res = runner.invoke(app, ["import", str(src), "-o", str(tmp_path / "x.json")])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "nothing to fly" in lines[0] and src.name in lines[0]


def test_wpl_reader_agrees_with_pymavlink(shared_dir: Path) -> None:
    from pymavlink import mavwp

    src = _qgc(shared_dir, "qgc_MissionPlanner.waypoints")
    mine = read_wpl(src.read_text())
    ref = mavwp.MAVWPLoader()
    ref.load(str(src))
    assert ref.count() == len(mine.items) + 1
    assert (ref.wp(0).x, ref.wp(0).y, ref.wp(0).z) == pytest.approx(
        (mine.home_lat_deg, mine.home_lon_deg, mine.home_alt_amsl_m)
    )
    for i, it in enumerate(mine.items, start=1):
        w = ref.wp(i)
        assert (w.command, w.frame) == (it.command, it.frame)
        assert (w.x, w.y, w.z) == pytest.approx((it.x_lat_deg, it.y_lon_deg, it.z_alt_m))


@pytest.mark.parametrize(
    "name",
    [
        "qgc_simple_square.plan",
        "qgc_PX4SITL-PX4-MultiRotor.plan",
        "qgc_ArduPilotSITL-ArduCopter.plan",
    ],
)
def test_rewriting_qgc_files_reproduces_them(shared_dir: Path, name: str) -> None:
    """Oracle: QGC's own files survive read -> write unchanged (every key, null and number)."""
    text = _qgc(shared_dir, name).read_text()
    assert json.loads(write_plan_file(read_plan_file(text))) == json.loads(text)


def test_rewriting_the_geofence_file_keeps_it_up_to_precision(shared_dir: Path) -> None:
    text = _qgc(shared_dir, "qgc_geofence_home_base.plan").read_text()
    a, b = json.loads(text), json.loads(write_plan_file(read_plan_file(text)))
    assert b["rallyPoints"] == {"points": [], "version": 2}  # version 1 would be ignored by QGC
    pa, pb = a["geoFence"]["polygons"], b["geoFence"]["polygons"]
    assert [p["inclusion"] for p in pa] == [p["inclusion"] for p in pb]
    assert np.abs(np.array([p["polygon"] for p in pa]) - [p["polygon"] for p in pb]).max() <= 5e-9


def test_ardupilot_takeoff_at_current_position(tmp_path: Path) -> None:
    text = (
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t-35.363261\t149.165230\t584.0\t1\n"
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t20.0\t1\n"
        "2\t0\t3\t16\t0\t0\t0\t0\t-35.362\t149.165230\t20.0\t1\n"
        "3\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1\n"
    )
    fp = flight_path(read_wpl(text))
    assert fp.points_deg_rel_m == ((-35.363261, 149.16523, 20.0), (-35.362, 149.16523, 20.0))
    assert fp.end == "land" and any("0/0 = current position" in n for n in fp.notes)
