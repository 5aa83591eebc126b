"""Stalls at a speed factor (issue 12's one-hour flight: 7.9 m max at 10x).

The built-in vehicle stood still for 3.2-3.5 wall s while ``fly`` streamed on: the ground
advanced its setpoint grid 20 ms per fallback send past a vehicle clock that did not move, and
the vehicle, running again, found the plan 1.35 s ahead of its clock. Here: the stream's rules
(``FlightRecorder.sample_instant``) against what they must be, and the real thing over UDP,
the built-in vehicle stopped with SIGSTOP mid-trajectory.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_fly_vehicle_clock import _recorder

from links.log import McapLogger
from mission.ground.recorder import FALLBACK_AHEAD_MAX_S, RETIME_AFTER_S, FlightRecorder

PERIOD = 0.02


def test_a_silent_vehicle_never_finds_the_stream_more_than_half_a_second_ahead() -> None:
    """Nothing heard after vehicle time 10.0: the fallback sends on (the stream lives), but
    the instants stop 0.5 s past it and then repeat (same instant, same content)."""
    rec = _recorder()
    heard = 10.0
    sent = [rec.sample_instant(heard, PERIOD, 0.0, 0.05, heard)]
    # The estimate stops (capped extrapolation) while the wall runs for 4 s: a send per 50 ms.
    sent += [rec.sample_instant(heard + 0.25, PERIOD, 0.06 * k, 0.05, heard) for k in range(1, 70)]
    instants = [t for t in sent if np.isfinite(t)]
    assert len(instants) == 70  # never a pause longer than the fallback's wall gap
    assert max(instants) <= heard + FALLBACK_AHEAD_MAX_S + 1e-9
    assert max(instants) >= heard + FALLBACK_AHEAD_MAX_S - PERIOD - 1e-9
    assert all(b >= a for a, b in itertools.pairwise(instants))
    # The vehicle speaks again: the grid goes on from where it was, at the estimate's pace.
    assert rec.sample_instant(heard + 0.8, PERIOD, 5.0, 0.05, heard + 0.5) > max(instants)


def test_a_vehicle_heard_past_the_stream_re_times_the_plan(tmp_path: Path) -> None:
    """Playing the plan (t0 = 0.5): the vehicle is heard 1.2 s past the last instant sent (a
    downlink gap ended): the next setpoint is the plan where the stream stopped, not 1.2 s on."""
    base = _recorder()
    logger = McapLogger(tmp_path / "g.mcap", "ground")
    rec = FlightRecorder(base.trajectory, base.waypoints_ned_m, "offboard", logger)
    for k in range(10):
        rec.sample_instant(0.5 + PERIOD * k, PERIOD, 0.01 * k, 0.05, 0.5 + PERIOD * k)
    t0 = rec.start_playback(0.5)
    last = rec.sample_instant(0.5 + PERIOD * 10, PERIOD, 0.1, 0.05, 0.5 + PERIOD * 10)
    jump = 1.2
    t = rec.sample_instant(last + jump, PERIOD, 0.2, 0.05, last + jump)
    assert t == pytest.approx(last + jump, abs=PERIOD)  # the stamp is the vehicle's instant
    start = rec.playback_start_s
    assert start is not None and start - t0 == pytest.approx(jump - PERIOD, abs=PERIOD)
    p, _v, _a, _y = rec.next_setpoint(t)
    # The plan (x = t, 1 m/s) at the instant the stream had reached, one period on.
    assert p[0] == pytest.approx(last + PERIOD - t0, abs=1e-6)
    # A jump below RETIME_AFTER_S is caught up as before (skipped), not re-timed.
    small = rec.sample_instant(t + RETIME_AFTER_S * 0.8, PERIOD, 0.3, 0.05, t)
    assert rec.playback_start_s == start and small > t + PERIOD
    logger.close()
    from links.logread import open_log

    texts = [m.data for m in open_log(tmp_path / "g.mcap").iter_messages(["/log"])]
    assert any(b"re-timed" in d for d in texts)


@pytest.mark.slow
def test_a_vehicle_frozen_for_seconds_at_10x_is_not_flown_ahead_of_its_plan(tmp_path) -> None:
    """Over UDP, the built-in vehicle at --speed 10 stopped (SIGSTOP) for 6 wall s mid-
    trajectory while fly streams on. Before: the reference jumped 1.2-1.7 s ahead of the plan
    (4.5 m max on this 5 m/s square, 9 m in the hour). Bound: 0.5 m (measured 8-13 mm)."""
    from links.transport import UdpEndpoint
    from mission.commands.fly import BuiltinVehicle, _load_plan
    from mission.files.planjson import document_from_result, write_plan
    from mission.ground import FlightOptions, fly
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    wps = np.array([[0.0, 0.0, -3.0], [20.0, 0.0, -3.0], [20.0, 20.0, -3.0], [0.0, 20.0, -3.0]])
    cfg = TrajConfig(speed_m_s=5.0, accel_m_s2=2.0)
    doc = document_from_result(Waypoints(wps), cfg, generate(Waypoints(wps), cfg))
    plan = write_plan(tmp_path / "square.json", doc)
    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    vehicle = BuiltinVehicle(ep.local_address[1], 10.0, plan, tmp_path, "vehicle")
    pid = vehicle.proc.pid
    stopper: list[subprocess.Popen] = []

    def on_phase(phase: str) -> None:
        if phase == "trajectory":
            cmd = f"sleep 0.3; kill -STOP {pid}; sleep 6; kill -CONT {pid}"
            stopper.append(subprocess.Popen(["sh", "-c", cmd]))

    summaries: list = []
    try:
        fly(f"udpin://127.0.0.1:{ep.local_address[1]}", _load_plan(plan), tmp_path / "g.mcap",
            FlightOptions(clock_rate=10.0, status=False), endpoint=ep, startup_allowance_s=60.0,
            on_summary=summaries.append, on_phase=on_phase)  # fmt: skip
    finally:
        for p in stopper:
            p.wait(timeout=10)
        if vehicle.proc.poll() is None:
            os.kill(pid, signal.SIGCONT)
        vehicle.stop()
    assert stopper, "the trajectory phase never began"
    s = summaries[-1]
    assert s.outcome.startswith("completed"), s.lines()
    assert s.tracking_samples > 100
    assert s.max_tracking_error_m < 0.5, s.lines()
