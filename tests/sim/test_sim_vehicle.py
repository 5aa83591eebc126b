"""The Vehicle step API: setpoint semantics, tracking, ground, disturbances, symmetry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from links.messages import Setpoint
from sim.airframes import PRESETS
from sim.errors import NumericalError, SetpointError, SimError
from sim.so3 import rotation_z, yaw_of
from sim.vehicle import Vehicle
from sim.vehicle_types import Disturbances, TrueState

NAN3 = np.full(3, np.nan)


def sp(pos=NAN3, vel=NAN3, acc=NAN3, yaw=math.nan, yaw_rate=math.nan) -> Setpoint:
    return Setpoint(
        0.0, np.asarray(pos, float), np.asarray(vel, float), np.asarray(acc, float), yaw, yaw_rate
    )


def helix(t):
    w = 2 * np.pi / 4
    c, s = np.cos(w * t), np.sin(w * t)
    z = np.zeros_like(t)
    p = np.stack([c, s, -1.0 - 0.1 * t], 1)
    v = np.stack([-w * s, w * c, -0.1 + z], 1)
    a = np.stack([-w * w * c, -w * w * s, z], 1)
    return p, v, a


def figure8(t):
    w = 2 * np.pi / 6
    s1, c1, s2, c2 = np.sin(w * t), np.cos(w * t), np.sin(2 * w * t), np.cos(2 * w * t)
    p = np.stack([1.5 * s1, 0.75 * s2, -1.5 + 0.2 * s1], 1)
    v = np.stack([1.5 * w * c1, 1.5 * w * c2, 0.2 * w * c1], 1)
    a = np.stack([-1.5 * w * w * s1, -3.0 * w * w * s2, -0.2 * w * w * s1], 1)
    return p, v, a


def steady_error(name, ref, rate, yaw=None, T=12.0):
    t = np.arange(0.0, T + 1e-9, 0.001)
    p, v, a = ref(t)
    res = Vehicle(name, rate_hz=rate).track(t, p, v, a, yaw(t) if yaw else None)
    e = res.position_error_m
    return float(np.max(e[e.size // 2 :])), res


@pytest.mark.parametrize("ref", [helix, figure8], ids=["helix", "figure8"])
@pytest.mark.parametrize("name", ["lee2010", "x500"])
def test_tracking_error_is_millimetres_and_shrinks_with_the_step(name, ref) -> None:
    e200, res = steady_error(name, ref, 200.0)
    e400, _ = steady_error(name, ref, 400.0)
    assert e200 <= 5e-3, e200
    assert e400 < e200
    if PRESETS[name].motor_time_constant_up_s == 0.0:
        # no motor lag: the first-order position update dominates, error ~ h (pitfall 6)
        assert 0.4 < e400 / e200 < 0.6
    # rotor limits are on: every rotor stayed within [0, f_max]
    assert np.all(res.rotor_thrust_newton >= 0.0)
    assert np.all(res.rotor_thrust_newton <= PRESETS[name].rotor_thrust_max_newton + 1e-12)


def test_heavy_vehicle_with_small_yaw_authority_does_not_diverge() -> None:
    # a turning heading on a 4.34 kg vehicle with c = 8e-4 m (max yaw moment 0.034 N m)
    e, res = steady_error("lee2010", figure8, 200.0, yaw=lambda t: 0.1 * t, T=15.0)
    assert e < 0.01
    assert np.all(np.isfinite(res.attitude_error_rad))
    # bounded, not converging: yaw lags by up to ~0.3 rad on this manoeuvre (yaw authority)
    assert np.max(res.attitude_error_rad[res.t_s.size // 2 :]) < 0.5


def test_track_equals_stepping_with_setpoints() -> None:
    t = np.arange(0.0, 1.0 + 1e-9, 0.002)
    p, v, a = helix(t)
    res = Vehicle("x500", rate_hz=500.0).track(t, p, v, a)
    veh = Vehicle("x500", rate_hz=500.0, position_ned_m=p[0])
    for k in range(t.size - 1):
        s = veh.step(sp(p[k], v[k], a[k], 0.0))
    assert np.max(np.abs(s.position_ned_m - res.position_ned_m[-1])) < 1e-12
    assert abs(s.thrust_newton - res.thrust_newton[-1]) < 1e-9


@settings(max_examples=12, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), name=st.sampled_from(["x500", "lee2010", "hummingbird"]))
def test_closed_loop_hover_stays_put_for_any_yaw(yaw, name) -> None:
    v = Vehicle(name, position_ned_m=(1.0, -2.0, -3.0), yaw_rad=yaw)
    for _ in range(500):
        s = v.step(Setpoint.hold(np.array([1.0, -2.0, -3.0]), yaw))
    assert np.max(np.abs(s.position_ned_m - [1.0, -2.0, -3.0])) < 1e-9
    assert abs(s.thrust_newton - PRESETS[name].mass_kg * 9.81) < 1e-6
    assert not s.landed


@settings(max_examples=8, deadline=None)
@given(alpha=st.floats(-math.pi, math.pi))
def test_rotating_the_problem_about_the_vertical_rotates_the_response(alpha) -> None:
    Rz = rotation_z(alpha)
    p0, p1, yaw = np.array([0.5, -0.3, -1.0]), np.array([2.0, 1.0, -2.0]), 0.4
    a = Vehicle("lee2010", position_ned_m=p0, yaw_rad=0.1)
    b = Vehicle("lee2010", position_ned_m=Rz @ p0, yaw_rad=0.1 + alpha)
    for _ in range(600):
        sa = a.step(sp(p1, [0.2, 0.0, 0.0], yaw=yaw))
        sb = b.step(sp(Rz @ p1, Rz @ [0.2, 0.0, 0.0], yaw=yaw + alpha))
    assert np.max(np.abs(Rz @ sa.position_ned_m - sb.position_ned_m)) < 1e-8
    assert np.max(np.abs(Rz @ sa.velocity_ned_m_s - sb.velocity_ned_m_s)) < 1e-8
    assert np.max(np.abs(Rz @ sa.rotation_matrix - sb.rotation_matrix)) < 1e-8
    assert np.max(np.abs(sa.angular_velocity_frd_rad_s - sb.angular_velocity_frd_rad_s)) < 1e-7


def test_velocity_acceleration_and_yaw_rate_setpoints() -> None:
    v = Vehicle("x500", position_ned_m=(0.0, 0.0, -2.0))
    for _ in range(1500):  # 3 s: velocity north, hold altitude, yaw at 0.5 rad/s
        s = v.step(sp([math.nan, 0.0, -2.0], [1.0, math.nan, math.nan], yaw_rate=0.5))
    assert abs(s.velocity_ned_m_s[0] - 1.0) < 1e-3
    assert abs(s.position_ned_m[2] + 2.0) < 5e-3
    y0 = yaw_of(s.rotation_matrix)
    for _ in range(250):
        s = v.step(sp([math.nan, 0.0, -2.0], [1.0, math.nan, math.nan], yaw_rate=0.5))
    assert abs((yaw_of(s.rotation_matrix) - y0) - 0.25) < 0.01
    # both yaw fields NaN: hold the heading the vehicle has
    y1 = yaw_of(s.rotation_matrix)
    for _ in range(1000):
        s = v.step(sp([math.nan, 0.0, -2.0], [1.0, math.nan, math.nan]))
    assert abs(yaw_of(s.rotation_matrix) - y1) < 0.02
    # acceleration only on D: a fresh hover accelerating up at 0.5 m/s^2 (no yaw transient:
    # the asymmetric motor lag makes a yawing x500 produce extra collective thrust)
    v = Vehicle("x500", position_ned_m=(0.0, 0.0, -2.0))
    acc = [
        v.step(sp([0.0, 0.0, math.nan], acc=[0.0, 0.0, -0.5], yaw=0.0)).acceleration_ned_m_s2
        for _ in range(500)
    ]
    assert np.max(np.abs(np.array(acc[100:]) - [0.0, 0.0, -0.5])) < 1e-3


@pytest.mark.parametrize(
    "bad",
    [
        sp([0.0, 0.0], yaw=0.0),
        sp([0.0, 0.0, math.inf]),
        sp([0.0, 0.0, -1.0], yaw=math.inf),
        sp([0.0, math.nan, -1.0]),  # the east axis commands nothing
        "hover please",
    ],
)
def test_malformed_setpoints_raise(bad) -> None:
    v = Vehicle("x500", position_ned_m=(0.0, 0.0, -1.0))
    before = v.state
    with pytest.raises(SetpointError):
        v.step(bad)
    assert np.array_equal(v.state.position_ned_m, before.position_ned_m)


def test_disarmed_drop_rests_on_the_floor_without_bounce_or_tunnelling() -> None:
    for floor in (0.0, -0.75):
        v = Vehicle("x500", position_ned_m=(0.0, 0.0, floor - 2.0), floor_d_m=floor)
        touched = None
        for k in range(1500):
            s = v.step(None)
            assert s.position_ned_m[2] <= floor
            if touched is None and s.position_ned_m[2] == floor:
                touched = k
            if touched is not None:
                assert s.position_ned_m[2] == floor  # never leaves the floor again
        assert touched is not None
        assert s.landed and np.all(s.velocity_ned_m_s == 0.0)
        assert np.all(s.rotor_thrust_newton < 1e-6)  # spun down


def test_armed_below_ground_sits_on_the_ground_then_takes_off() -> None:
    v = Vehicle("x500", yaw_rad=0.3)
    assert v.state.landed
    for _ in range(500):
        s = v.step(Setpoint.hold(np.array([0.0, 0.0, 1.0]), 0.3))
    assert s.landed and s.position_ned_m[2] == 0.0
    assert abs(yaw_of(s.rotation_matrix) - 0.3) < 1e-12
    for _ in range(2500):
        s = v.step(Setpoint.hold(np.array([0.0, 0.0, -1.0]), 0.3))
    assert not s.landed
    assert np.max(np.abs(s.position_ned_m - [0.0, 0.0, -1.0])) < 0.01


def test_seeded_disturbances_are_reproducible_and_noise_is_only_reported() -> None:
    d = Disturbances(
        wind_ned_m_s=(2.0, 0.0, 0.0),
        gust_std_m_s=1.0,
        position_noise_std_m=0.05,
        gyro_noise_std_rad_s=0.01,
    )
    runs = []
    for seed in (7, 7, 8):
        v = Vehicle("x500", disturbances=d, seed=seed, position_ned_m=(0.0, 0.0, -1.0))
        states = [v.step(Setpoint.hold(np.array([0.0, 0.0, -1.0]))) for _ in range(1000)]
        runs.append(states)
    a, b, c = runs
    assert all(
        np.array_equal(x.position_ned_m, y.position_ned_m) for x, y in zip(a, b, strict=True)
    )
    assert all(
        np.array_equal(x.reported().position_ned_m, y.reported().position_ned_m)
        for x, y in zip(a, b, strict=True)
    )
    assert not np.array_equal(a[-1].position_ned_m, c[-1].position_ned_m)
    noise = np.array([s.reported().position_ned_m - s.position_ned_m for s in a])
    assert abs(np.std(noise) - 0.05) < 0.005
    gyro = np.array(
        [s.reported().angular_velocity_frd_rad_s - s.angular_velocity_frd_rad_s for s in a]
    )
    assert abs(np.std(gyro) - 0.01) < 0.001
    clean = Vehicle("x500").state
    assert isinstance(clean, TrueState) and clean.reported() is clean


def test_constant_wind_gives_the_predicted_steady_offset() -> None:
    """With drag F = (c_bd + c_rd) w at hover, eq. 25 settles where P e = F (no integrator)."""
    a = PRESETS["x500"]
    wind = 3.0
    v = Vehicle(
        "x500", disturbances=Disturbances(wind_ned_m_s=(wind, 0.0, 0.0)), position_ned_m=(0, 0, -1)
    )
    for _ in range(5000):
        s = v.step(Setpoint.hold(np.array([0.0, 0.0, -1.0])))
    expected = (
        (a.body_drag_coefficient_n_s_m + a.rotor_drag_coefficient_n_s_m) * wind / (16.0 * a.mass_kg)
    )
    assert s.position_ned_m[0] > 0  # blown downwind
    assert abs(s.position_ned_m[0] - expected) < 0.05 * expected


def test_reset_repeats_exactly() -> None:
    v = Vehicle("lee2010", disturbances=Disturbances(gust_std_m_s=0.5), position_ned_m=(0, 0, -1))
    first = [v.step(Setpoint.hold(np.array([1.0, 0.0, -1.0]))).position_ned_m for _ in range(200)]
    v.reset((0, 0, -1))
    again = [v.step(Setpoint.hold(np.array([1.0, 0.0, -1.0]))).position_ned_m for _ in range(200)]
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))
    assert v.rate_hz == 500.0 and v.airframe.name == "lee2010"


def test_an_unstable_run_raises_numerical_error_never_nan() -> None:
    # 2 Hz is far too slow for the x500's attitude loop: it must fail loudly, not emit NaN
    v = Vehicle("x500", rate_hz=2.0, position_ned_m=(0.0, 0.0, -5.0))
    with pytest.raises(NumericalError):
        for _ in range(2000):
            s = v.step(Setpoint.hold(np.array([10.0, -5.0, -8.0]), 3.0))
            assert np.all(np.isfinite(s.position_ned_m))
    last = v.state  # the last good step is kept
    assert np.all(np.isfinite(last.rotation_matrix)) and np.all(np.isfinite(last.position_ned_m))


@pytest.mark.parametrize(
    "kwargs",
    [{"rate_hz": 0.0}, {"rate_hz": math.nan}, {"position_ned_m": (0.0, math.nan, 0.0)}],
)
def test_bad_construction_raises_sim_error(kwargs) -> None:
    with pytest.raises(SimError):
        Vehicle("x500", **kwargs)


def test_large_goto_in_gusts_stays_upright_and_arrives() -> None:
    """The safety limits around eq. 25: a 10 m climb and a 20 m move in 2 m/s gusts from the
    ground (0.1 m g as the down-thrust floor let this flip the x500 while braking the climb)."""
    d = Disturbances(wind_ned_m_s=(3.0, 0.0, 0.0), gust_std_m_s=2.0)
    v = Vehicle("x500", disturbances=d, seed=1)
    worst = 0.0
    for target in ((0.0, 0.0, -10.0), (20.0, 5.0, -3.0)):
        for _ in range(3000):
            s = v.step(Setpoint.hold(np.array(target), 1.0))
            worst = max(worst, math.degrees(math.acos(min(1.0, s.rotation_matrix[2, 2]))))
        assert np.linalg.norm(s.position_ned_m - target) < 0.5
    assert worst <= 50.0


def test_plain_numpy_execution_matches_the_compiled_kernels(tmp_path) -> None:
    """The benchmark's baseline (NUMBA_DISABLE_JIT=1, numpy @) computes the same closed loop."""
    import os
    import subprocess
    import sys

    code = (
        "import sys, numpy as np; from sim.vehicle import Vehicle;"
        "t = np.arange(0, 0.5 + 1e-9, 0.002); w = 2 * np.pi / 4;"
        "p = np.stack([np.cos(w * t), np.sin(w * t), -1 - 0.1 * t], 1);"
        "np.save(sys.argv[1], Vehicle('x500').track(t, p).position_ned_m)"
    )
    out = tmp_path / "numpy.npy"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    subprocess.run([sys.executable, "-c", code, str(out)], env=env, check=True, timeout=300)
    t = np.arange(0, 0.5 + 1e-9, 0.002)
    w = 2 * np.pi / 4
    p = np.stack([np.cos(w * t), np.sin(w * t), -1 - 0.1 * t], 1)
    compiled = Vehicle("x500").track(t, p).position_ned_m
    assert np.max(np.abs(np.load(out) - compiled)) < 1e-12
