"""Geofence: zone geometry against matplotlib's point-in-polygon, and a breach in flight."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as MplPath
from vehicle_rig import M

from links.geo import PX4_SITL_HOME, ned_to_geodetic
from links.vocab import WireMissionItem
from sim.geofence import Zone, breached, zones_from_items


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=3, max_size=9),
    st.lists(st.tuples(st.floats(-60, 60), st.floats(-60, 60)), min_size=1, max_size=20),
)
def test_polygon_contains_matches_matplotlib(vertices, points) -> None:
    v = np.array(vertices)
    zone = Zone(True, v)
    oracle = MplPath(np.vstack([v, v[:1]]), closed=True)
    for p in points:
        q = np.array(p)
        # skip points within 1 mm of an edge, where "inside" is a matter of convention
        edges = zip(v, np.roll(v, -1, axis=0), strict=True)
        near = min(
            float(
                np.linalg.norm(
                    q
                    - (
                        a
                        + np.clip(np.dot(q - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
                        * (b - a)
                    )
                )
            )
            for a, b in edges
        )
        if near < 1e-3:
            continue
        assert zone.contains(q) == bool(oracle.contains_point(q))


def _fence_item(seq: int, cmd: int, p1: float, n: float, e: float) -> WireMissionItem:
    lat, lon, _ = (float(x) for x in ned_to_geodetic(PX4_SITL_HOME, (n, e, 0.0)))
    return WireMissionItem(
        seq, 5, cmd, 0, 1, p1, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0.0, 1
    )


def test_zones_from_items_and_breach_rules() -> None:
    square = [(-20, -20), (-20, 20), (20, 20), (20, -20)]
    items = [_fence_item(i, 5001, 4, n, e) for i, (n, e) in enumerate(square)]
    items.append(_fence_item(4, 5004, 5.0, 10.0, 10.0))  # exclusion circle
    items.append(_fence_item(5, 5001, 5, 0.0, 0.0))  # a polygon cut short: ignored
    zones, bad = zones_from_items(items, PX4_SITL_HOME)
    assert len(zones) == 2 and bad == 1
    home = np.zeros(3)
    assert breached(zones, np.array([0.0, 0.0, -5.0]), home) is None
    assert breached(zones, np.array([10.0, 11.0, -5.0]), home) == "exclusion zone"
    assert breached(zones, np.array([25.0, 0.0, -5.0]), home) == "outside the inclusion zone"
    assert breached([], np.array([25.0, 0.0, -50.0]), home, 20.0) == "max horizontal distance"
    assert breached([], np.array([5.0, 0.0, -50.0]), home, 0.0, 40.0) == "max altitude"


@pytest.mark.system
def test_breach_in_flight_holds_inside_reach(rig_factory) -> None:
    from test_vehicle_pymavlink import LossyMissionClient

    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    fence = [
        (
            0,
            5,
            5003,
            0,
            1,
            15.0,
            0,
            0,
            0,
            *(round(v * 1e7) for v in ned_to_geodetic(PX4_SITL_HOME, (0.0, 0.0, 0.0))[:2]),
            0.0,
        )
    ]
    assert LossyMissionClient(gcs, 0.0, 0.0).upload(fence, mission_type=1) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22, *[math.nan] * 7).result == 0
    rig.sim_wait(
        lambda: rig.ap.commander.mode.name == "HOLD" and rig.last("LOCAL_POSITION_NED").z < -2.2,
        15.0,
        "takeoff",
    )
    lat, lon, _ = (float(v) for v in ned_to_geodetic(PX4_SITL_HOME, (40.0, 0.0, 0.0)))
    gcs.mav.command_int_send(
        1,
        1,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1,
        1,
        0,
        math.nan,
        round(lat * 1e7),
        round(lon * 1e7),
        490.5,
    )
    st = gcs.wait("STATUSTEXT", 10.0, lambda m: "Geofence" in m.text)
    assert "inclusion" in st.text
    gcs.collect(2.0)
    lp = rig.last("LOCAL_POSITION_NED")
    assert rig.ap.commander.mode.name == "HOLD" and math.hypot(lp.vx, lp.vy) < 0.5
    assert 14.0 < lp.x < 25.0  # stopped just beyond the 15 m fence, far short of the 40 m goal
