"""``sim.emitters.prefetch_geodetic``: a fleet converts its vehicles' positions in one call.

A message must not depend on whether its point was prefetched (array call) or converted on
its own (scalar call): both go through pymap3d, and its array path must give the scalar path's
values bit for bit. Checked on the messages themselves, for random origins and points.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from links.codec import MavlinkCodec
from links.geo import GeoOrigin
from sim import emitters
from sim.autopilot import Autopilot, AutopilotConfig
from sim.emitters import EMITTERS, GEODETIC_CACHE_SIZE, GEODETIC_STREAMS, prefetch_geodetic
from sim.snapshot import Snapshot


@functools.cache
def _base_snapshot() -> Snapshot:
    ap = Autopilot(AutopilotConfig())
    for _ in range(10):
        ap.step_physics()
    return ap.runner.snap


origins = st.builds(
    GeoOrigin,
    st.floats(-80.0, 80.0),
    st.floats(-179.0, 179.0),
    st.floats(-100.0, 3000.0),
)
points = st.lists(
    st.tuples(*(st.floats(-3000.0, 3000.0, allow_nan=False),) * 3), min_size=1, max_size=12
)


def _messages(snaps: list[Snapshot]) -> list[bytes]:
    codec = MavlinkCodec(1, 1)
    mav = codec.mav
    return [EMITTERS[name](mav, s).pack(mav) for s in snaps for name in GEODETIC_STREAMS]


@settings(max_examples=60, deadline=None)
@given(st.lists(origins, min_size=1, max_size=2), points)
def test_prefetched_messages_equal_those_converted_one_by_one(
    origs: list[GeoOrigin], pts: list[tuple[float, float, float]]
) -> None:
    base = _base_snapshot()
    snaps = [
        dataclasses.replace(base, position_ned_m=np.array(p), origin=origs[i % len(origs)])
        for i, p in enumerate(pts)
    ]
    emitters._geo_cache.clear()
    one_by_one = _messages(snaps)
    emitters._geo_cache.clear()
    distinct = {(s.origin, *map(float, s.position_ned_m)) for s in snaps}
    assert prefetch_geodetic(snaps) == len(distinct)
    assert prefetch_geodetic(snaps) == 0  # all cached now
    assert _messages(snaps) == one_by_one


def test_the_cache_stays_bounded() -> None:
    base = _base_snapshot()
    emitters._geo_cache.clear()
    snaps = [
        dataclasses.replace(base, position_ned_m=np.array([float(i), 0.0, -1.0]))
        for i in range(GEODETIC_CACHE_SIZE + 40)
    ]
    assert prefetch_geodetic(snaps) == len(snaps)
    assert len(emitters._geo_cache) == GEODETIC_CACHE_SIZE
    # The newest are kept (the oldest went first).
    newest = snaps[-1].position_ned_m
    assert (base.origin, *map(float, newest)) in emitters._geo_cache
