"""The trajectory gate's chord test against an independent oracle.

The oracle knows nothing of slabs: a chord enters the open cell (c, c+1)^3 exactly when the
smallest L-infinity distance from the cell's centre to a point of the chord is below one half,
and that one-dimensional convex minimum is found with scipy's bounded scalar minimiser.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from mission.maps.model import Box, MapSpec
from mission.plan.verify import chords_entering_blocked, verify_trajectory
from mission.types import Trajectory

RES = 0.5
SHAPE = (4, 4, 4)


def _spec() -> MapSpec:
    return MapSpec((0.0, 0.0, -2.0), (2.0, 2.0, 0.0), RES, ())


def _linf_depth(a: np.ndarray, b: np.ndarray, centre: np.ndarray) -> float:
    """0.5 minus the least L-inf distance from ``centre`` to the chord a-b (cells): > 0 inside."""
    res = minimize_scalar(
        lambda t: float(np.abs(a + t * (b - a) - centre).max()),
        bounds=(0.0, 1.0),
        method="bounded",
        options={"xatol": 1e-12},
    )
    ends = min(float(np.abs(a - centre).max()), float(np.abs(b - centre).max()))
    return 0.5 - min(float(res.fun), ends)


@settings(max_examples=300, deadline=None)
@given(
    cell=st.tuples(*(st.integers(0, n - 1) for n in SHAPE)),
    a=st.tuples(*(st.floats(0.0, n - 1e-6) for n in SHAPE)),
    step=st.tuples(*(st.floats(-0.99, 0.99) for _ in SHAPE)),
)
def test_chord_enters_a_blocked_cell_exactly_when_the_oracle_says(cell, a, step) -> None:
    spec = _spec()
    blocked = np.zeros(SHAPE, dtype=bool)
    blocked[cell] = True
    a_rel = np.array(a)
    b_rel = np.clip(a_rel + np.array(step), 0.0, np.array(SHAPE) - 1e-6)
    origin = np.array(spec.bounds_min_ned_m)
    pts = origin + RES * np.vstack([a_rel, b_rel])
    got = bool(chords_entering_blocked(spec, blocked, pts)[0])
    depth = _linf_depth(a_rel, b_rel, np.array(cell) + 0.5)
    if depth > 1e-6:
        assert got, f"chord {a_rel}->{b_rel} is {depth:.2e} cells inside cell {cell}"
    elif depth < -1e-6:
        assert not got, f"chord {a_rel}->{b_rel} misses cell {cell} by {-depth:.2e} cells"


def _trajectory(points: np.ndarray) -> Trajectory:
    n = len(points)
    z = np.zeros((n, 3))
    return Trajectory(
        t_s=0.01 * np.arange(n),
        position_ned_m=points,
        velocity_ned_m_s=z,
        acceleration_ned_m_s2=z,
        jerk_ned_m_s3=z,
        snap_ned_m_s4=z,
        thrust_newton=np.zeros(n),
        thrust_direction_ned=z,
        waypoint_indices=np.array([0, n - 1]),
        mass_kg=1.0,
        gravity_m_s2=9.81,
    )


def test_gate_rejects_a_chord_that_cuts_a_blocked_corner_between_samples() -> None:
    # Cell (1, 1, 1) blocked; the two samples lie in the free cells (0, 1, 1) and (1, 0, 1),
    # and the chord between them cuts the blocked cell's corner over t in (0.4, 0.6), between
    # the refinement points at t = 1/3 and 2/3 (a tenth of a cell apart), which lie outside it.
    box = Box((0.5, 0.5, -1.5), (1.0, 1.0, -1.0))
    spec = MapSpec(
        (0.0, 0.0, -2.0), (2.0, 2.0, 0.0), RES, (box,), vehicle_radius_m=0.0, margin_m=0.0
    )
    blocked = np.zeros(spec.shape, dtype=bool)
    blocked[1, 1, 1] = True
    origin = np.array(spec.bounds_min_ned_m)
    a = origin + RES * np.array([0.92, 1.12, 1.5])
    b = origin + RES * np.array([1.12, 0.92, 1.5])
    assert verify_trajectory(spec, blocked, _trajectory(np.vstack([a, a, b]))).ok is False
    # The same chord one fifth of a cell farther out passes the corner and is accepted.
    shift = RES * np.array([-0.2, -0.2, 0.0])
    clear = verify_trajectory(spec, blocked, _trajectory(np.vstack([a, a, b]) + shift))
    assert clear.ok and clear.blocked_cells == 0
