"""Mixer: exact allocation when feasible, bounds always, priorities thrust > roll/pitch > yaw."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.airframes import PRESETS
from sim.mixer import lag_coefficient, mix, motor_lag

NAMES = sorted(PRESETS)


def _setup(name):
    a = PRESETS[name]
    A = a.allocation
    return a, A, np.linalg.inv(A)


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(NAMES),
    frac=st.floats(0.3, 0.7),
    m=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
)
def test_feasible_wrench_is_reproduced_exactly(name, frac, m) -> None:
    a, A, Ainv = _setup(name)
    f = 4 * a.rotor_thrust_max_newton * frac
    # scale the torque so every rotor stays inside [0, f_max]
    M = (
        np.array(m)
        * 0.05
        * a.rotor_thrust_max_newton
        * np.array([0.1, 0.1, a.yaw_moment_coefficient_m])
    )
    u = mix(f, M, Ainv, a.rotor_thrust_max_newton)
    assert np.allclose(A @ u, np.concatenate([[f], M]), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    name=st.sampled_from(NAMES),
    f=st.floats(-50.0, 500.0),
    m=st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=3),
)
def test_rotor_thrusts_always_within_limits_and_thrust_first(name, f, m) -> None:
    a, _, Ainv = _setup(name)
    fmax = a.rotor_thrust_max_newton
    u = mix(f, np.array(m), Ainv, fmax)
    assert np.all(u >= 0.0) and np.all(u <= fmax)
    # thrust has priority: the collective is what was asked, clipped to [0, 4 f_max]
    assert abs(u.sum() - min(max(f, 0.0), 4 * fmax)) <= 1e-9 * (1 + abs(f))


def test_yaw_gives_way_to_roll_pitch_and_thrust() -> None:
    a, A, Ainv = _setup("lee2010")  # c = 8e-4 m: tiny yaw authority
    f = a.mass_kg * 9.81
    M = np.array([0.3, -0.2, 1.7])  # the FTS law's yaw demand that made plain A^-1 fly away
    w = A @ mix(f, M, Ainv, a.rotor_thrust_max_newton)
    assert abs(w[0] - f) < 1e-9
    assert np.allclose(w[1:3], M[:2], atol=1e-9)
    assert 0.0 < w[3] < M[2]
    assert w[3] >= 0.9 * a.max_yaw_moment_nm * (1 - (0.3 + 0.2) / 5.0) - 1e-9


def test_roll_is_scaled_not_clipped_per_rotor() -> None:
    a, A, Ainv = _setup("x500")
    f = 0.5 * 4 * a.rotor_thrust_max_newton
    M = np.array([50.0, 5.0, 0.0])  # far beyond authority
    w = A @ mix(f, M, Ainv, a.rotor_thrust_max_newton)
    assert abs(w[0] - f) < 1e-9
    # the roll/pitch direction is kept (scaled together), yaw untouched at zero
    assert w[1] > 0 and abs(w[2] / w[1] - 0.1) < 1e-9 and abs(w[3]) < 1e-12


def test_allocation_signs_frd() -> None:
    for name in NAMES:
        a = PRESETS[name]
        A = a.allocation
        for i, ((x, y), d) in enumerate(
            zip(a.rotor_positions_frd_m, a.rotor_directions, strict=True)
        ):
            col = A[:, i]
            assert col[0] == 1.0
            assert np.sign(col[1]) == -np.sign(y) or y == 0  # right rotor up -> roll left (-)
            assert np.sign(col[2]) == np.sign(x) or x == 0  # front rotor up -> pitch up (+)
            assert np.sign(col[3]) == d  # CCW rotor (from above) -> +yaw reaction


def test_motor_lag_is_the_exact_first_order_response() -> None:
    h, tau_up, tau_down = 0.002, 0.0125, 0.025
    a_up, a_dn = lag_coefficient(tau_up, h), lag_coefficient(tau_down, h)
    u = np.zeros(4)
    cmd = np.full(4, 5.0)
    for k in range(1, 51):
        u = motor_lag(u, cmd, a_up, a_dn)
        assert np.allclose(u, 5.0 * (1 - math.exp(-k * h / tau_up)), rtol=1e-12)
    top = u.copy()
    for k in range(1, 51):
        u = motor_lag(u, np.zeros(4), a_up, a_dn)
        assert np.allclose(u, top * math.exp(-k * h / tau_down), rtol=1e-12)
    assert lag_coefficient(0.0, h) == 1.0
