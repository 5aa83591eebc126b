"""The per-step setpoint track and the navigator's stream period, on plain floats.

``SetpointTrack.at`` runs on every physics step and ``Navigator.offboard_period_s`` on every
navigator tick; both were rewritten from numpy on 3- and 9-element arrays to scalar math (CPU of
a flying fleet). They must give what the array formulas gave: the track bit for bit what
``extrapolate_pva`` gives (same float operations in the same order), and both what an
independent oracle written here gives (the piecewise polynomial of the docstring, and the
textbook median) within float rounding.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from links.geo import GeoOrigin
from links.messages import Setpoint
from sim.commander import Commander
from sim.navigator import (
    Navigator,
    SetpointTrack,
    extrapolate_pva,
    extrapolate_setpoint,
    median_of,
)
from sim.params import ParamTable

finite = st.floats(-50.0, 50.0, allow_nan=False)
maybe = st.one_of(finite, st.just(math.nan), st.just(0.0))
vectors = st.lists(maybe, min_size=11, max_size=11)
jerks = st.lists(st.one_of(finite, st.just(0.0), st.just(math.nan)), min_size=3, max_size=3)
times = st.floats(-0.5, 3.0, allow_nan=False)
horizons = st.floats(-0.1, 0.5, allow_nan=False)
caps = st.one_of(st.floats(0.0, 2.0, allow_nan=False), st.just(math.inf))


def _oracle(vec: list[float], jerk: list[float], tau: float, jerk_s: float) -> list[float]:
    """Per axis, from the definition: constant jerk for the first ``min(tau, jerk_s)`` s, then
    constant acceleration; NaN acceleration/jerk count as 0, NaN components stay NaN, position
    moves only with a finite velocity."""
    tau = max(tau, 0.0)
    t1 = min(tau, max(jerk_s, 0.0))
    t2 = tau - t1
    out = list(vec)
    for i in range(3):
        p, v, a = vec[i], vec[3 + i], vec[6 + i]
        j = jerk[i] if math.isfinite(jerk[i]) and math.isfinite(a) else 0.0
        a_ = a if math.isfinite(a) else 0.0
        v_ = v if math.isfinite(v) else 0.0
        # State after the jerk phase, then carried with constant acceleration.
        p1 = v_ * t1 + a_ * t1**2 / 2 + j * t1**3 / 6
        v1 = a_ * t1 + j * t1**2 / 2
        acc1 = a_ + j * t1
        p2 = p1 + (v_ + v1) * t2 + acc1 * t2**2 / 2
        v2 = v1 + acc1 * t2
        out[i] = p + p2 if math.isfinite(p) and math.isfinite(v) else p
        out[3 + i] = v + v2
        out[6 + i] = a + j * t1
    return out


@settings(max_examples=300, deadline=None)
@given(vectors, jerks, times, horizons, caps, st.floats(-1.0, 1.0, allow_nan=False))
def test_track_equals_extrapolate_pva_bit_for_bit(
    vec: list[float], jerk: list[float], t: float, jerk_s: float, cap: float, base: float
) -> None:
    v = np.array(vec)
    track = SetpointTrack(v, base, np.array(jerk), jerk_s, cap)
    got = track.at(base + t)
    # The array formula the track used before, applied as it applied it.
    if track.moving:
        want = v.copy()
        tau = min((base + t) - base, cap)  # the age as the track sees it (rounded)
        want[0:3], want[3:6], want[6:9] = extrapolate_pva(
            want[0:3], want[3:6], want[6:9], np.array(jerk), tau, jerk_s
        )
    else:
        want = v
    np.testing.assert_array_equal(got, want)
    assert got.shape == (11,) and got.dtype == np.float64


@settings(max_examples=300, deadline=None)
@given(vectors, jerks, times, horizons, caps)
def test_track_matches_the_polynomial_oracle(
    vec: list[float], jerk: list[float], t: float, jerk_s: float, cap: float
) -> None:
    track = SetpointTrack(np.array(vec), 0.0, np.array(jerk), jerk_s, cap)
    got = track.at(t)
    want = _oracle(vec, jerk, min(t, cap), jerk_s) if track.moving else vec
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


def test_track_holds_motors_off_and_pure_position_setpoints() -> None:
    off = SetpointTrack(None)
    assert not off.motors_on and np.isnan(off.at(1.0)).all() and off.at(1.0).shape == (11,)
    hold = np.array([1.0, 2.0, -3.0, 0, 0, 0, math.nan, math.nan, math.nan, 0.5, math.nan])
    track = SetpointTrack(hold, 0.0)
    assert not track.moving and track.at(5.0) is hold  # "go there and hold" is exact
    moving = hold.copy()
    moving[3] = 1.0
    track = SetpointTrack(moving, 2.0)
    assert track.moving
    out = track.at(2.25)
    assert out[0] == 1.25 and out[1] == 2.0 and out[9] == 0.5 and math.isnan(out[10])
    assert out is not moving and moving[0] == 1.0  # the base vector is never written


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(1e-4, 0.5, allow_nan=False), min_size=0, max_size=12))
def test_median_of_equals_numpy_median(values: list[float]) -> None:
    got = median_of(values)
    if not values:
        assert got == 0.0
        return
    assert got == float(np.median(np.asarray(values)))
    # The textbook definition: as many values at or below as at or above.
    below = sum(x <= got for x in values)
    above = sum(x >= got for x in values)
    assert below >= len(values) / 2 and above >= len(values) / 2


def _navigator() -> Navigator:
    return Navigator(Commander(ParamTable()), GeoOrigin(47.0, 8.0, 400.0))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.0, 0.8, allow_nan=False), min_size=1, max_size=30))
def test_navigator_period_is_the_median_of_the_last_nine_intervals(gaps: list[float]) -> None:
    nav = _navigator()
    t, window = 0.0, []

    def send(t: float) -> None:
        p, v = np.array([t, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
        nav.offboard_setpoint(Setpoint(t, p, v, np.zeros(3), 0.0), t)

    send(t)  # the first setpoint makes no interval
    assert nav.offboard_period_s == 0.0
    for step in gaps:
        t_new = t + step
        g, t = t_new - t, t_new  # the interval the navigator sees (rounded as it rounds)
        send(t)
        if 0.0 < g <= 0.5:
            window = [*window, g][-9:]
        elif g > 0.5:  # a pause: the period is unknown again
            window = []
        xs, n = sorted(window), len(window)
        expect = 0.0 if n == 0 else (xs[n // 2] if n % 2 else (xs[n // 2 - 1] + xs[n // 2]) / 2)
        assert nav.offboard_period_s == expect


def _extrapolate_setpoint_arrays(
    sp: Setpoint, age: float, jerk: np.ndarray, horizon: float, cap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The array formula ``extrapolate_setpoint`` used before it went to plain floats."""
    tau = min(max(age, -cap), cap)
    pos, vel, acc = sp.position_ned_m, sp.velocity_ned_m_s, sp.acceleration_ned_m_s2
    if tau < 0.0:
        a = np.where(np.isfinite(acc), acc, 0.0)
        v0 = np.where(np.isfinite(vel), vel, 0.0)
        move = np.isfinite(pos) & np.isfinite(vel)
        return np.where(move, pos + v0 * tau + a * (tau * tau / 2.0), pos), vel + a * tau, acc
    return extrapolate_pva(pos, vel, acc, jerk, tau, horizon)


@settings(max_examples=300, deadline=None)
@given(vectors, jerks, st.floats(-0.3, 0.3, allow_nan=False), horizons, caps)
def test_extrapolate_setpoint_equals_the_array_formula_bit_for_bit(
    vec: list[float], jerk: list[float], age: float, horizon: float, cap: float
) -> None:
    sp = Setpoint(1.5, np.array(vec[0:3]), np.array(vec[3:6]), np.array(vec[6:9]), 0.25, 0.5)
    out = extrapolate_setpoint(sp, age, 2.0, np.array(jerk), horizon, cap)
    want = _extrapolate_setpoint_arrays(sp, age, np.array(jerk), horizon, cap)
    for got, exp in zip(
        (out.position_ned_m, out.velocity_ned_m_s, out.acceleration_ned_m_s2), want, strict=True
    ):
        np.testing.assert_array_equal(got, exp)
    assert (out.t_s, out.yaw_rad, out.yaw_rate_rad_s) == (2.0, 0.25, 0.5)
    # The input is never written.
    np.testing.assert_array_equal(sp.position_ned_m, np.array(vec[0:3]))
