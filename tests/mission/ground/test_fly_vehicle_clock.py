"""fly on the vehicle's clock (issue 12): the setpoint grid, the vehicle dating a sender on its
own clock at its stamps, backward extrapolation, folded flight figures, and no "completed" over
zero tracking samples.

The oracles are written here from the definitions (a grid is multiples of the period; the
distance to a segment is the clamped projection; RMS is sqrt of the mean square), not taken
from the code under test.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from links.messages import Setpoint
from mission.ground.metrics import PolylineDistance
from mission.ground.recorder import FlightRecorder
from sim.navigator import extrapolate_setpoint
from sim.offboard import SenderClock

PERIOD = 0.02


class _NullLogger:
    """The recorder logs each state; these tests read its figures, not a log."""

    def log_state(self, *_a: object, **_k: object) -> None:
        pass


def _recorder(traj=None, wps=None, mode="offboard") -> FlightRecorder:
    from mission.types import Trajectory

    if traj is None:
        t = np.arange(0.0, 2.0, 0.01)
        pos = np.stack([t, 0 * t, -1 + 0 * t], axis=1)
        z = np.zeros_like(pos)
        vel = z + np.array([1.0, 0.0, 0.0])
        traj = Trajectory(t, pos, vel, z, z, z, 0 * t + 15, z, np.array([0]), 1.5, 9.81)
    w = np.array([[0.0, 0.0, -1.0]]) if wps is None else wps
    return FlightRecorder(traj, w, mode, _NullLogger())  # type: ignore[arg-type]


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    st.lists(st.floats(-0.03, 0.08), min_size=5, max_size=200),
    st.lists(st.booleans(), min_size=200, max_size=200),
)
def test_setpoint_instants_are_a_vehicle_time_grid(steps, frozen) -> None:
    """Whatever the clock estimate does (jumps, steps back, stops), the instants sampled are the
    first one plus whole periods, strictly increasing, never ahead of the estimate (unless the
    estimate stopped for longer than the wall gap, when the next instant goes anyway)."""
    rec = _recorder()
    est, wall, out = 10.0, 0.0, []
    for i, dv in enumerate(steps):
        wall += 0.005
        if not frozen[i]:
            est += dv
        t = rec.sample_instant(est, PERIOD, wall, 0.04)
        if math.isfinite(t):
            out.append((t, est, wall))
    assert out, "the first instant is always sent"
    t = np.array([o[0] for o in out])
    k = (t - t[0]) / PERIOD
    assert np.allclose(k, np.round(k), atol=1e-6)
    assert np.all(np.diff(t) > 0)
    walls = np.array([o[2] for o in out])
    # The stream never pauses more than the wall gap (plus one tick) while time goes on.
    assert np.all(np.diff(walls) <= 0.04 + 0.005 + 1e-9)


def test_setpoint_instants_need_a_known_clock() -> None:
    rec = _recorder()
    assert math.isnan(rec.sample_instant(math.nan, PERIOD, 0.0, 0.04))
    assert rec.sample_instant(5.0, PERIOD, 0.0, 0.04) == 5.0


def test_playback_starts_after_the_instants_already_streamed_with_the_hold() -> None:
    """Instants up to one lead ahead of the clock estimate were sent with the held setpoint:
    the trajectory starts after them, so every instant carries what the plan says for it (at
    --speed 100 its first 0.45 s used to be flown as a hold: 75 mm RMS over that part)."""
    rec = _recorder()
    hold = (np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3), 0.0)
    rec.hold_setpoint(hold)
    sent = []
    for k in range(30):  # the estimate 10.0 + 0.02 k, sampled 0.45 s ahead
        t = rec.sample_instant(10.45 + 0.02 * k, 0.02, float(k), 1.0)
        sent.append((t, rec.next_setpoint(t)))
    t0 = rec.start_playback(10.0 + 0.02 * 29)
    assert t0 == pytest.approx(sent[-1][0])
    for t, sp in sent:  # what was sent agrees with the plan as it is now timed
        assert sp is not None and np.allclose(sp[0], rec.trajectory.at(max(t - t0, 0.0))[0])
    later = rec.next_setpoint(t0 + 0.5)
    assert later is not None and np.allclose(later[0], [0.5, 0.0, -1.0])


@pytest.mark.parametrize("speed", [1.0, 20.0])
def test_a_sender_on_the_vehicle_clock_is_dated_at_its_stamps(speed: float) -> None:
    """A ground station stamping each setpoint with the vehicle-clock instant it samples: once
    the clocks' ratio is known (2 s of stream), each setpoint is dated at its stamp, whatever
    its delay (wall-time jitter times the speed factor)."""
    rng = np.random.default_rng(7)
    stamps = np.arange(3.0, 8.0, PERIOD)
    arrive = stamps + speed * rng.uniform(0.0, 0.004, stamps.size)
    clock = SenderClock(speed)
    pairs = zip(stamps, arrive, strict=True)
    dated = np.array([clock.sent_at(round(s * 1e3), a) for s, a in pairs])
    late = stamps > 6.0
    assert clock.own_clock
    assert np.allclose(dated[late], np.round(stamps[late] * 1e3) * 1e-3, atol=1e-9)


def test_an_own_clock_sender_stays_dated_at_its_stamps_through_a_stall() -> None:
    """The ground station stalls for 0.8 s (its stream pauses, the stamps jump with the clock):
    its setpoints after the gap are still dated at their stamps, not at arrival for 2 s."""
    clock = SenderClock(2.0)
    stamps = np.concatenate([np.arange(3.0, 6.0, PERIOD), np.arange(6.8, 8.0, PERIOD)])
    arrive = stamps + 0.003
    dated = [clock.sent_at(round(t * 1e3), a) for t, a in zip(stamps, arrive, strict=True)]
    after = stamps >= 6.8
    assert clock.own_clock
    assert np.allclose(np.array(dated)[after], np.round(stamps[after] * 1e3) * 1e-3, atol=1e-9)


@pytest.mark.parametrize(("speed", "ratio", "offset_s"), [(20.0, 20.0, 0.0), (1.0, 1.0, 3.0)])
def test_a_sender_on_its_own_clock_is_not_dated_at_its_stamps(speed, ratio, offset_s) -> None:
    """A wall-clock sender at a speed factor (ratio 20), or one whose clock started 3 s apart
    from the vehicle's: its stamps are not the vehicle's time, and are never taken for it."""
    sent = np.arange(0.0, 5.0, PERIOD)  # sender seconds
    arrive = 50.0 + offset_s + ratio * sent + 0.01
    clock = SenderClock(speed)
    dated = [clock.sent_at(round(s * 1e3), a) for s, a in zip(sent, arrive, strict=True)]
    assert not clock.own_clock
    assert abs(dated[-1] - arrive[-1]) < 0.05  # dated at arrival, as before


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.lists(st.floats(-5, 5), min_size=9, max_size=9),
    st.floats(-0.1, 0.1),
)
def test_extrapolation_runs_both_ways_along_the_feed_forward(vals, age) -> None:
    """A setpoint stamped for an instant still to come (negative age) is carried back along its
    velocity and acceleration, exactly as a positive age carries it forward (no jerk): the
    constant-acceleration polynomial, per axis."""
    p, v, a = np.array(vals[0:3]), np.array(vals[3:6]), np.array(vals[6:9])
    sp = Setpoint(0.0, p.copy(), v.copy(), a.copy(), 0.3, math.nan)
    out = extrapolate_setpoint(sp, age, max_age_s=0.5)
    assert np.allclose(out.position_ned_m, p + v * age + 0.5 * a * age * age, atol=1e-12)
    assert np.allclose(out.velocity_ned_m_s, v + a * age, atol=1e-12)
    assert out.yaw_rad == 0.3


def _closest_on_polyline(q: np.ndarray, path: np.ndarray) -> float:
    best = math.inf
    for a, b in itertools.pairwise(path):
        d = b - a
        s = 0.0 if not d.any() else min(1.0, max(0.0, float(np.dot(q - a, d) / np.dot(d, d))))
        best = min(best, float(np.linalg.norm(q - (a + s * d))))
    return best


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.floats(0.0, 3.0))
def test_polyline_distance_is_exact(seed, spread) -> None:
    """The k-d tree shortcut gives the exact distance to the polyline (a random walk of 60
    vertices, points around it), against the clamped projection on every segment."""
    rng = np.random.default_rng(seed)
    path = np.cumsum(rng.normal(0, 0.5, (60, 3)), axis=0)
    dist = PolylineDistance(path)
    for q in path[rng.integers(0, 60, 8)] + rng.normal(0, spread + 1e-3, (8, 3)):
        assert dist(q) == pytest.approx(_closest_on_polyline(q, path), abs=1e-9)


def _lpn(mav, t_ms: int, p) -> object:
    msg = mav.local_position_ned_encode(t_ms, p[0], p[1], p[2], 1.0, 0.0, 0.0)
    return mav.decode(bytearray(msg.pack(mav)))


def test_the_recorder_folds_its_figures_as_numpy_computes_them() -> None:
    """RMS, max, samples and the closest approach per waypoint, folded sample by sample (no
    list grows with the flight), against numpy over the same positions."""
    from mission.ground.link import Telemetry

    wps = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.9, 0.0, -1.0]])
    rec = _recorder(wps=wps)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    tel = Telemetry(armed=True)
    rng = np.random.default_rng(1)
    rec.start_playback(100.0)
    rec.phase = "trajectory"
    t = 100.0 + np.arange(0, 190) * 0.01
    pos = np.stack([t - 100.0, 0 * t, -1 + 0 * t], axis=1) + rng.normal(0, 0.02, (t.size, 3))
    for ti, p in zip(t, pos, strict=True):
        rec.on_state(tel, _lpn(mav, round(ti * 1e3), p))
    s = rec.summary(
        "completed",
        tel,
        planned_trajectory=rec.trajectory,
        autopilot="PX4",
        streamer_stats=(0, math.nan, math.nan),
        log_path="x",
        mission_items=None,
    )
    p32 = pos.astype(np.float32).astype(np.float64)  # LOCAL_POSITION_NED carries float32
    ref = np.stack([np.round(t * 1e3) * 1e-3 - 100.0, 0 * t, -1 + 0 * t], axis=1)
    err = np.linalg.norm(p32 - ref, axis=1)
    assert s.tracking_samples == t.size
    assert s.rms_tracking_error_m == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-6)
    assert s.max_tracking_error_m == pytest.approx(err.max(), rel=1e-6)
    miss = [np.min(np.linalg.norm(p32 - w, axis=1)) for w in wps]
    assert s.waypoint_miss_m == pytest.approx(miss, rel=1e-6)
    assert rec.tracking_span_s() == pytest.approx(t[-1] - t[0], abs=1e-3)


def test_fly_never_reports_success_over_zero_tracking_samples(tmp_path: Path) -> None:
    """The real vehicle stops its LOCAL_POSITION_NED stream as the trajectory starts (its other
    timed messages keep the clock going): fly fails with one line saying nothing was measured,
    instead of "completed" over 0 samples (issue 12)."""
    from test_fly_builtin_vehicle import _short_plan

    from links.transport import UdpEndpoint
    from mission.commands.fly import _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, fly
    from sim.autopilot import Autopilot, AutopilotConfig

    plan = _short_plan(tmp_path / "short.json")
    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    ap = Autopilot(AutopilotConfig(links=(f"127.0.0.1:{ep.local_address[1]}",), speed=4.0))

    def on_phase(phase: str) -> None:
        if phase == "trajectory":
            for link in ap.links:
                ap.streams.set_interval(link, "LOCAL_POSITION_NED", -1, ap.runner.sim_t_s)

    ap.start()
    try:
        with pytest.raises(FlightError, match=r"no position report from the vehicle during"):
            fly(f"udpin://127.0.0.1:{ep.local_address[1]}", _load_plan(plan),
                tmp_path / "zero.mcap", FlightOptions(clock_rate=4.0, status=False),
                endpoint=ep, on_phase=on_phase)  # fmt: skip
    finally:
        ap.stop()
