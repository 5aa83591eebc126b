"""The auto-mode paths obey the PX4 limits the parameters set, at every sample.

The oracle is independent of ``sim.pathgen``: at each window of n+1 consecutive samples it fits
the degree-n polynomial through the positions (a batched Vandermonde solve) and reads its n-th
derivative -- a weighted mean of the path's true n-th derivative over the window, so it can
only be within a limit the path obeys. Speed (n=1), acceleration (n=2) and jerk (n=3) are
checked horizontally, up and down against MPC_XY_CRUISE / MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN,
MPC_ACC_HOR, MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX and MPC_JERK_AUTO.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.flight_tasks import NavContext, make_path
from sim.params import ParamTable

LIMIT_PARAMS = {
    "MPC_XY_CRUISE": (0.5, 20.0),
    "MPC_XY_VEL_MAX": (0.5, 20.0),
    "MPC_Z_VEL_MAX_UP": (0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": (0.5, 4.0),
    "MPC_ACC_HOR": (2.0, 15.0),
    "MPC_ACC_UP_MAX": (2.0, 15.0),
    "MPC_ACC_DOWN_MAX": (2.0, 15.0),
    "MPC_JERK_AUTO": (1.0, 80.0),
}
REL = 1e-6


def derivative_windows(t: np.ndarray, p: np.ndarray, n: int) -> np.ndarray:
    """The n-th derivative of the interpolating polynomial of each window of n+1 samples."""
    k = t.shape[0] - n
    if k < 1:
        return np.zeros((0, 3))
    idx = np.arange(k)[:, None] + np.arange(n + 1)[None, :]
    tw = t[idx] - t[idx][:, :1]  # shift for conditioning
    vander = tw[:, :, None] ** np.arange(n + 1)[None, None, :]
    coef = np.linalg.solve(vander, p[idx])  # (k, n+1, 3), lowest power first
    return coef[:, n, :] * math.factorial(n)


def check_within(path, params: ParamTable, speed: float) -> None:
    p = params.real
    t, pos = path.t_s, path.position_ned_m
    v, a, j = (derivative_windows(t, pos, n) for n in (1, 2, 3))
    xy = min(speed, p("MPC_XY_VEL_MAX"))

    def under(x: np.ndarray, lim: float, what: str) -> None:
        if x.size:
            assert float(x.max()) <= lim * (1 + REL) + 1e-9, f"{what}: {x.max():.4f} > {lim:.4f}"

    under(np.hypot(v[:, 0], v[:, 1]), xy, "horizontal speed")
    under(-v[:, 2], p("MPC_Z_VEL_MAX_UP"), "climb rate")
    under(v[:, 2], p("MPC_Z_VEL_MAX_DN"), "descent rate")
    under(np.hypot(a[:, 0], a[:, 1]), p("MPC_ACC_HOR"), "horizontal acceleration")
    under(-a[:, 2], p("MPC_ACC_UP_MAX"), "upward acceleration")
    under(a[:, 2], p("MPC_ACC_DOWN_MAX"), "downward acceleration")
    under(np.linalg.norm(j, axis=1), p("MPC_JERK_AUTO"), "jerk")


def _ctx(params: ParamTable, start: np.ndarray) -> NavContext:
    return NavContext(0.0, start.copy(), np.zeros(3), 0.0, False, True, params)


missions = st.lists(
    st.tuples(st.floats(-80, 80), st.floats(-80, 80), st.floats(-40, -1)), min_size=2, max_size=6
)
param_values = st.fixed_dictionaries(
    {name: st.floats(lo, hi) for name, (lo, hi) in LIMIT_PARAMS.items()}
)


def _params(values: dict[str, float]) -> ParamTable:
    table = ParamTable()
    for name, value in values.items():
        assert table.set(name, value)
    return table


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(missions, param_values, st.one_of(st.none(), st.floats(0.5, 25.0)))
def test_builtin_path_within_px4_limits_at_every_sample(pts, values, change_speed) -> None:
    params = _params(values)
    w = np.array(pts, dtype=np.float64)
    # A DO_CHANGE_SPEED speed (clamped to MPC_XY_VEL_MAX by the vehicle) or the cruise speed.
    speed = params.real("MPC_XY_CRUISE") if change_speed is None else change_speed
    path = make_path(None, w, speed, _ctx(params, w[0]))
    assert np.allclose(path.position_ned_m[-1], w[-1], atol=1e-6)
    check_within(path, params, speed)


@pytest.fixture(scope="module")
def optimal_generator():
    from mission.sitl import optimal_path_generator

    return optimal_path_generator(2.0)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(missions, param_values)
def test_optimal_path_within_px4_limits_at_every_sample(optimal_generator, pts, values) -> None:
    # What `uavmission sim --path optimal` injects: the optimal trajectory, whose peaks exceed
    # the speed its times were allocated for (the reported 3.76 m/s at MPC_XY_CRUISE 3).
    params = _params(values)
    w = np.array(pts, dtype=np.float64)
    w[1:, :2] += np.sign(w[1:, :2] - w[:1, :2] + 1e-9) * 2.0  # horizontal legs (> 1 m)
    speed = params.real("MPC_XY_CRUISE")
    path = make_path(optimal_generator, w, speed, _ctx(params, w[0]))
    assert np.allclose(path.position_ned_m[-1], w[-1], atol=0.05)
    check_within(path, params, speed)


def test_optimal_leg_at_cruise_3_peaks_at_most_3(optimal_generator) -> None:
    params = _params({"MPC_XY_CRUISE": 3.0})
    w = np.array([[0.0, 0.0, -5.0], [30.0, 0.0, -5.0], [30.0, 20.0, -8.0]])
    raw = optimal_generator(w, 3.0, np.zeros(3))
    raw_peak = float(np.hypot(*raw.velocity_ned_m_s[:, :2].T).max())
    assert raw_peak > 3.05  # the unlimited generator does overshoot: the check has teeth
    path = make_path(optimal_generator, w, 3.0, _ctx(params, w[0]))
    check_within(path, params, 3.0)


@pytest.mark.system
def test_flown_mission_legs_stay_within_cruise_and_change_speed(rig_factory, optimal_generator):
    # The reported fault: MPC_XY_CRUISE 3 m/s, legs flown on the injected optimal path at up
    # to 3.76 m/s. Now the flown horizontal ground speed stays within cruise + tracking slack,
    # and after a DO_CHANGE_SPEED item (2 m/s) within that speed once the vehicle has slowed.
    import time

    from test_vehicle_pymavlink import MISSION, LossyMissionClient, _wp
    from vehicle_rig import M

    rig = rig_factory(speed=4.0)
    gcs = rig.gcs
    gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", 3.0, M.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "MPC_XY_CRUISE")
    rig.ap.navigator.path_generator = optimal_generator
    rig.ap.navigator.executor.path_generator = optimal_generator
    items = [_wp(0, 0.0, 0.0, 5.0), _wp(1, 25.0, 0.0, 5.0)]
    items.append((2, 2, 178, 0, 1, 1.0, 2.0, -1.0, 0.0, 0, 0, 0.0))  # DO_CHANGE_SPEED 2 m/s
    items += [_wp(3, 25.0, 15.0, 5.0), _wp(4, 0.0, 15.0, 5.0), _wp(5, 0.0, 15.0, 0.0, cmd=21)]
    assert LossyMissionClient(gcs, 0.0, 0.0).upload(items) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(400, 1).result == 0
    assert gcs.set_mode(*MISSION, armed=True) == 0
    samples = []  # (sim time, active item, horizontal speed)
    seen_armed = False
    wall_end = time.monotonic() + 120.0
    while time.monotonic() < wall_end:
        m = gcs.recv(0.05)
        if m is None:
            continue
        if m.get_type() == "LOCAL_POSITION_NED":
            seq = rig.ap.navigator.executor.current_seq
            samples.append((m.time_boot_ms * 1e-3, seq, math.hypot(m.vx, m.vy)))
        elif m.get_type() == "HEARTBEAT":
            armed = bool(m.base_mode & 128)
            seen_armed |= armed
            if seen_armed and not armed:
                break
    else:
        raise AssertionError("mission not flown to the end")
    first = [v for _, seq, v in samples if seq <= 1]
    assert max(first) <= 3.0 + 0.25, f"flown {max(first):.2f} m/s at MPC_XY_CRUISE 3"
    assert max(first) > 2.0  # it did cruise, not crawl
    t_change = min(t for t, seq, _ in samples if seq >= 3)
    later = [v for t, seq, v in samples if seq >= 3 and t > t_change + 2.0]
    assert later and max(later) <= 2.0 + 0.25, f"flown {max(later):.2f} m/s after change 2"
    assert max(later) > 1.5
