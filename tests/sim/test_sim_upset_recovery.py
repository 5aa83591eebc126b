"""Upset recovery: a vehicle started far from level (up to nearly inverted) in hover rights itself.

Eq. 25's collective is F_d's projection on the body axis, 0 once the body is tilted more than
90 degrees from F_d; the prioritised mixer (rotors >= 0) then has no differential thrust
either, so without a collective floor (``ControllerGains.collective_min_fraction``, PX4's
MPC_THR_MIN) the vehicle tumbled with no torque to right itself: an x500 started at 100 degrees
of pitch 30 m up fell 28 m. Oracle: the physics itself (altitude kept, hover point regained),
with the starting rotation from scipy, not from the simulator's own SO(3) code.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.airframes.x500 import X500
from sim.control.gains import ControllerGains
from sim.errors import SimError
from sim.vehicle import Vehicle, hover_setpoint

HOVER = (0.0, 0.0, -30.0)


def _fly_upset(vehicle: Vehicle, euler: str, degrees: tuple[float, ...], seconds: float):
    q_xyzw = Rotation.from_euler(euler, degrees, degrees=True).as_quat()
    vehicle.reset(HOVER, attitude_q_wxyz=np.roll(q_xyzw, 1))
    sp = hover_setpoint(HOVER)
    lowest = -np.inf
    for _ in range(int(seconds * vehicle.rate_hz)):
        s = vehicle.step(sp)
        lowest = max(lowest, float(s.position_ned_m[2]))  # NED: down is positive
    return s, lowest - HOVER[2]


@pytest.mark.parametrize("airframe", ["x500", "hummingbird", "lee2010"])
@pytest.mark.parametrize(
    ("euler", "degrees"), [("y", (100.0,)), ("y", (150.0,)), ("x", (175.0,)), ("xy", (120.0, 40.0))]
)
def test_a_vehicle_started_upside_down_rights_itself_and_regains_its_hover_point(
    airframe: str, euler: str, degrees: tuple[float, ...]
) -> None:
    vehicle = Vehicle(airframe)
    state, altitude_lost_m = _fly_upset(vehicle, euler, degrees, seconds=8.0)
    assert altitude_lost_m < 10.0, altitude_lost_m  # 28 m (a fall) without the floor
    assert np.linalg.norm(state.position_ned_m - HOVER) < 0.05, state.position_ned_m
    assert state.rotation_matrix[2, 2] > 0.99  # level again (body down ~ NED down)


def test_without_the_collective_floor_the_upset_x500_falls() -> None:
    """The check can fail: the same start with the floor removed loses most of its altitude."""
    gains = dataclasses.replace(ControllerGains.for_airframe(X500), collective_min_fraction=0.0)
    vehicle = Vehicle("x500", gains=gains)
    _state, altitude_lost_m = _fly_upset(vehicle, "y", (100.0,), seconds=4.0)
    assert altitude_lost_m > 20.0, altitude_lost_m


def test_a_bad_initial_attitude_is_a_clear_error() -> None:
    with pytest.raises(SimError, match="unit quaternion"):
        Vehicle("x500").reset(HOVER, attitude_q_wxyz=(1.0, 1.0, 0.0, 0.0))
    with pytest.raises(SimError, match="collective_min_fraction"):
        dataclasses.replace(ControllerGains.for_airframe(X500), collective_min_fraction=0.95)
