"""Offboard PVA setpoint streams: sampled at 20-50 Hz, tracked nearly as well as offline.

The built-in vehicle steps physics at 500 Hz; a client streams trajectory samples. Held
(zero-order hold) the setpoint made R_d jump at each arrival and the differenced Omega_d spike
(0.28 m RMS on the indoor plan); the navigator now extrapolates each setpoint over its age along
its own feed-forward (``sim.navigator.extrapolate_setpoint``). The oracle is offline tracking of
the same reference with ``Vehicle.track`` (the reference fed at every physics step).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from links.messages import FlightMode, Setpoint
from sim.autopilot import Autopilot, AutopilotConfig
from sim.commander import Conditions, Result
from sim.flight_tasks import NavContext
from sim.navigator import OFFBOARD_EXTRAPOLATION_MAX_S, extrapolate_setpoint
from sim.vehicle import Vehicle

NAN3 = np.full(3, math.nan)
HOVER_NED_M = np.array([0.0, 0.0, -1.5])
W = 2.0 * math.pi / 6.0  # figure-8 of tests/sim, 6 s period, up to 1.6 m/s and 3.3 m/s^2


def figure8(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s1, c1, s2, c2 = math.sin(W * t), math.cos(W * t), math.sin(2 * W * t), math.cos(2 * W * t)
    p = HOVER_NED_M + np.array([1.5 * s1, 0.75 * s2, 0.2 * s1])
    v = np.array([1.5 * W * c1, 1.5 * W * c2, 0.2 * W * c1])
    a = np.array([-1.5 * W * W * s1, -3.0 * W * W * s2, -0.2 * W * W * s1])
    return p, v, a


def fly_stream(
    stream_hz: float, laps: float = 2.0, jitter_s: float = 0.0, seed: int = 0
) -> tuple[float, float]:
    """Stream the figure-8 to the in-process autopilot in OFFBOARD at ``stream_hz`` (sim clock);
    return RMS and max position error over the last lap [m]. With ``jitter_s`` each send is
    late by U(0, jitter_s) and samples the trajectory at its own (late) send time."""
    ap = Autopilot(AutopilotConfig(links=("127.0.0.1:1",), rate_hz=500.0))  # never started
    rng = np.random.default_rng(seed)
    t_s = ap.vehicle.state.t_s
    hold = Setpoint.hold(HOVER_NED_M, 0.0, t_s)
    ap.navigator.offboard_setpoint(hold, t_s)
    assert ap.commander.request_arm(Conditions(landed=True), t_s) is Result.ACCEPTED
    ok = Conditions(landed=True, offboard_signal=True)
    assert ap.commander.request_mode(FlightMode.OFFBOARD, ok, t_s) is Result.ACCEPTED
    t0, lap = 4.0, 6.0  # climb and settle, then fly
    n_sends = int(laps * lap * stream_hz) + 2
    sends = t0 + np.arange(n_sends) / stream_hz + rng.uniform(0.0, jitter_s, n_sends)
    i = 0
    errs = []
    h = ap.dt_s
    for _ in range(round((t0 + laps * lap) / h)):
        t_s = ap.vehicle.state.t_s
        if t_s < t0:
            if round(t_s / h) % round(ap.config.rate_hz / stream_hz) == 0:
                ap.navigator.offboard_setpoint(Setpoint.hold(HOVER_NED_M, 0.0, t_s), t_s)
        while i < n_sends and sends[i] <= t_s + 1e-9:
            p, v, a = figure8(float(sends[i]) - t0)
            ap.navigator.offboard_setpoint(Setpoint(t_s, p, v, a, 0.0), t_s)
            i += 1
        ap.step_physics()
        s = ap.vehicle.state
        if s.t_s >= t0 + (laps - 1.0) * lap:
            errs.append(float(np.linalg.norm(s.position_ned_m - figure8(s.t_s - t0)[0])))
    assert ap.commander.mode is FlightMode.OFFBOARD and ap.commander.armed
    assert ap.vehicle.reference_period_s == pytest.approx(1.0 / stream_hz, rel=0.3)
    e = np.array(errs)
    return float(np.sqrt(np.mean(e**2))), float(e.max())


def offline_error() -> tuple[float, float]:
    """The oracle: ``Vehicle.track`` of the same figure-8 (reference at every step)."""
    t = np.arange(0.0, 12.0 + 1e-9, 0.002)
    ref = [figure8(float(x)) for x in t]
    p, v, a = (np.array([r[i] for r in ref]) for i in range(3))
    res = Vehicle("x500", rate_hz=500.0).track(t, p, v, a)
    e = res.position_error_m[res.t_s > 6.0]
    return float(np.sqrt(np.mean(e**2))), float(e.max())


@pytest.mark.slow
@pytest.mark.parametrize(
    ("stream_hz", "jitter_s", "rms_max_m", "max_max_m"),
    [(50.0, 0.0, 4e-3, 8e-3), (20.0, 0.0, 1e-2, 2e-2), (50.0, 0.01, 2.5e-2, 5e-2)],
    ids=["50Hz", "20Hz", "50Hz-jitter10ms"],
)
def test_sampled_pva_stream_tracks_nearly_as_offline(
    stream_hz: float, jitter_s: float, rms_max_m: float, max_max_m: float
) -> None:
    rms, worst = fly_stream(stream_hz, jitter_s=jitter_s)
    rms_off, worst_off = offline_error()
    print(f"{stream_hz:.0f} Hz stream RMS {rms:.4f} m max {worst:.4f} m; offline {rms_off:.4f}")
    # Measured: offline 1.1 mm RMS; streamed 50 Hz 1.6 mm (max 2.9), 20 Hz 5.2 mm (max 7.6),
    # 50 Hz with 10 ms send jitter ~13 mm; held (before the reconstruction) 0.25-0.28 m.
    assert rms_off < 2e-3
    assert rms < rms_max_m, (rms, worst, rms_off)
    assert worst < max_max_m, (rms, worst, worst_off)


def test_pure_position_setpoint_is_not_moved() -> None:
    hold = Setpoint.hold(np.array([1.0, 2.0, -3.0]), 0.5)
    out = extrapolate_setpoint(hold, 0.05)
    assert np.array_equal(out.position_ned_m, hold.position_ned_m)
    assert np.array_equal(out.velocity_ned_m_s, hold.velocity_ned_m_s)
    nan_ff = Setpoint(0.0, np.array([1.0, 2.0, -3.0]), NAN3, NAN3, 0.5)
    out = extrapolate_setpoint(nan_ff, 0.05)
    assert np.array_equal(out.position_ned_m, nan_ff.position_ned_m)
    assert np.all(np.isnan(out.velocity_ned_m_s)) and np.all(np.isnan(out.acceleration_ned_m_s2))


def test_a_hold_after_a_moving_stream_is_exact() -> None:
    """A stream that switches from a trajectory to a pure position setpoint: no jerk estimate
    (nor anything else) moves the hold point."""
    ap = Autopilot(AutopilotConfig(links=("127.0.0.1:1",)))
    nav = ap.navigator
    for k in range(5):
        t = 0.02 * k
        sp = Setpoint(t, np.array([t, 0.0, -1.0]), np.array([1.0, 0, 0]), np.array([k, 0.0, 0]))
        nav.offboard_setpoint(sp, t)
    target = np.array([0.1, 0.0, -1.0])
    nav.offboard_setpoint(Setpoint.hold(target, 0.0, 0.1), 0.1)
    ap.commander.request_arm(Conditions(landed=True), 0.1)
    ok = Conditions(landed=True, offboard_signal=True)
    assert ap.commander.request_mode(FlightMode.OFFBOARD, ok, 0.1) is Result.ACCEPTED
    for age in (0.0, 0.01, 0.03, 0.2):
        ctx = NavContext(0.1 + age, target, np.zeros(3), 0.0, False, True, ap.params)
        out = nav.update(ctx).setpoint
        assert out is not None and np.array_equal(out.position_ned_m, target)
        assert np.array_equal(out.velocity_ned_m_s, np.zeros(3))
        assert np.array_equal(out.acceleration_ned_m_s2, np.zeros(3))
    assert np.array_equal(nav.offboard_extrapolation(0.1)[0], np.zeros(3))


def test_velocity_setpoint_moves_only_along_its_acceleration() -> None:
    sp = Setpoint(0.0, NAN3, np.array([1.0, 0.0, math.nan]), np.array([2.0, math.nan, 1.0]))
    out = extrapolate_setpoint(sp, 0.05)
    assert np.all(np.isnan(out.position_ned_m))
    assert out.velocity_ned_m_s[0] == pytest.approx(1.1)
    assert out.velocity_ned_m_s[1] == 0.0  # NaN acceleration = no change
    assert math.isnan(out.velocity_ned_m_s[2])  # not commanded stays not commanded


def test_extrapolation_is_capped_and_a_stalled_stream_holds() -> None:
    """Past the cap the navigator's offboard output stops moving (the COM_OF_LOSS_T failsafe,
    not the extrapolation, ends a stalled stream)."""
    ap = Autopilot(AutopilotConfig(links=("127.0.0.1:1",)))
    nav = ap.navigator
    sp = Setpoint(0.0, np.zeros(3), np.array([2.0, 0.0, 0.0]), np.zeros(3), 0.0)
    nav.offboard_setpoint(sp, 10.0)
    ap.commander.request_arm(Conditions(landed=True), 10.0)
    ok = Conditions(landed=True, offboard_signal=True)
    assert ap.commander.request_mode(FlightMode.OFFBOARD, ok, 10.0) is Result.ACCEPTED

    def output(t_s: float) -> np.ndarray:
        ctx = NavContext(t_s, HOVER_NED_M, np.zeros(3), 0.0, False, True, ap.params)
        out = nav.update(ctx).setpoint
        assert out is not None
        return out.position_ned_m

    assert output(10.02)[0] == pytest.approx(0.04)
    cap = 2.0 * OFFBOARD_EXTRAPOLATION_MAX_S
    assert output(10.5)[0] == pytest.approx(cap) and output(10.9)[0] == pytest.approx(cap)
    assert nav.offboard_extrapolation(10.5)[2] == 0.0


finite = st.floats(-10.0, 10.0)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(finite, min_size=9, max_size=9),
    st.floats(0.0, OFFBOARD_EXTRAPOLATION_MAX_S / 2),
    st.floats(0.0, OFFBOARD_EXTRAPOLATION_MAX_S / 2),
)
def test_extrapolation_composes_and_matches_constant_acceleration(
    x: list[float], tau1: float, tau2: float
) -> None:
    sp = Setpoint(0.0, np.array(x[0:3]), np.array(x[3:6]), np.array(x[6:9]))
    two = extrapolate_setpoint(extrapolate_setpoint(sp, tau1), tau2)
    one = extrapolate_setpoint(sp, tau1 + tau2)
    assert np.allclose(two.position_ned_m, one.position_ned_m, atol=1e-12)
    assert np.allclose(two.velocity_ned_m_s, one.velocity_ned_m_s, atol=1e-12)
    # Second formulation: integrate the constant-acceleration motion numerically.
    tau = tau1 + tau2
    n = 1000
    p, v, a = sp.position_ned_m.copy(), sp.velocity_ned_m_s.copy(), sp.acceleration_ned_m_s2
    for _ in range(n):
        p = p + (v + 0.5 * a * tau / n) * tau / n
        v = v + a * tau / n
    assert np.allclose(one.position_ned_m, p, atol=1e-9)
    assert np.allclose(one.velocity_ned_m_s, v, atol=1e-9)


# ---- a stream on the vehicle's clock that runs early or late (a speed factor, issue 12) ----
# A quartic path, evaluated exactly here (the oracle): jerk changes, so holding the jerk
# estimate past its sample shows, and snap is small, so a correct reconstruction is sub-mm.
_C = np.array(
    [[0.0, 0.6, 0.5, 0.8, -0.3], [0.0, -0.2, 0.9, -0.5, 0.2], [-1.0, 0.0, 0.1, -0.2, 0.1]]
)


def _quartic(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = sum(_C[:, k] * t**k for k in range(5))
    v = sum(k * _C[:, k] * t ** (k - 1) for k in range(1, 5))
    a = sum(k * (k - 1) * _C[:, k] * t ** (k - 2) for k in range(2, 5))
    return p, v, a


def _fly_stream(shift_s: float, ticks: np.ndarray) -> tuple[float, float]:
    """50 Hz samples of the quartic, each dated at its own instant (an own-clock sender) and
    arriving ``shift_s`` after it (negative: before it); the navigator's output at ``ticks``
    against the path: (largest position error m, largest acceleration error m/s^2)."""
    ap = Autopilot(AutopilotConfig(links=("127.0.0.1:1",)))
    nav = ap.navigator
    ap.commander.request_arm(Conditions(landed=True), 0.0)
    stamps = np.arange(0.0, 2.0, 0.02)
    events = sorted([(s + shift_s, s) for s in stamps] + [(t, None) for t in ticks])
    started, perr, aerr = False, 0.0, 0.0
    for when, stamp in events:
        if stamp is not None:
            p, v, a = _quartic(stamp)
            nav.offboard_setpoint(Setpoint(stamp, p, v, a, 0.0), stamp, when)
            continue
        if not started:
            ok = Conditions(landed=True, offboard_signal=True)
            assert ap.commander.request_mode(FlightMode.OFFBOARD, ok, when) is Result.ACCEPTED
            started = True
        out = nav.update(NavContext(when, HOVER_NED_M, np.zeros(3), 0.0, False, True, ap.params))
        assert out.setpoint is not None
        p, _v, a = _quartic(when)
        perr = max(perr, float(np.linalg.norm(out.setpoint.position_ned_m - p)))
        aerr = max(aerr, float(np.linalg.norm(out.setpoint.acceleration_ned_m_s2 - a)))
    return perr, aerr


@pytest.mark.parametrize("shift_s", [0.004, 0.04, 0.06])
def test_a_late_own_clock_stream_keeps_its_acceleration_moving(shift_s: float) -> None:
    """Setpoints dated at their stamps but arriving 4-60 ms later (fly at a speed factor): the
    jerk estimate acts until 1.5 periods after each *arrival*. Counted from the stamp, the
    acceleration froze for up to 30 ms per sample (6-8 mm of tracking error at 10x)."""
    ticks = np.arange(0.5, 1.9, 0.002) + 0.0007
    perr, aerr = _fly_stream(shift_s, ticks)
    assert perr < 1e-4
    assert aerr < 0.06, aerr  # snap x age^2 / 2; frozen (before) 0.2-0.5 m/s^2


@pytest.mark.parametrize("lead_s", [0.05, 0.2])
def test_an_early_own_clock_setpoint_waits_for_its_instant(lead_s: float) -> None:
    """Setpoints arriving 50-200 ms before the instant they sample (fly's clock estimate ran
    ahead): each takes over at its instant, the one for now is used until then. Applied on
    arrival and carried back (clipped at the 0.1 s cap) the reference was up to 155 mm off."""
    ticks = np.arange(0.5, 1.9, 0.002) + 0.0007
    perr, aerr = _fly_stream(-lead_s, ticks)
    assert perr < 1e-4
    assert aerr < 0.06, aerr
