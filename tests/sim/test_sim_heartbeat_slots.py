"""The heartbeat schedule of a slow vehicle clock: at least one a wall second, and still one
per second of vehicle time once the clock runs again (sim.streams.StreamScheduler)."""

from __future__ import annotations

import dataclasses

import numpy as np

from sim.autopilot import Autopilot, AutopilotConfig


def test_wall_heartbeats_of_a_stalled_clock_keep_the_vehicle_time_slots() -> None:
    ap = Autopilot(AutopilotConfig())
    link = ap.add_link("udpout://127.0.0.1:9", bind="127.0.0.1:0")
    try:
        snap0 = ap.runner.snap
        sent: list[tuple[float, float]] = []  # (vehicle s, wall s) of each heartbeat

        def send(lk, msg) -> None:
            if msg is not None and msg.get_type() == "HEARTBEAT":
                sent.append((t, wall))

        # Vehicle time 0..3.4 s at 5x, then 1.5 wall s stalled at 3.4 s of vehicle time (a
        # speed factor waiting for setpoints), then 5x again up to 8 s; an io pass every
        # 2 ms of wall time.
        t = wall = 0.0
        while t < 8.0:
            stalled = 3.4 <= t and 0.68 <= wall < 2.18
            ap.streams.run(dataclasses.replace(snap0, t_s=t), [], wall, send)
            wall += 0.002
            if not stalled:
                t = round(t + 0.01, 6)
        vt = np.array([x[0] for x in sent])
        wt = np.array([x[1] for x in sent])
        assert np.max(np.diff(wt)) <= 1.0 + 0.002 + 1e-9  # never a wall second without
        # One per vehicle second: no gap of more than one slot (plus a pass) in vehicle time.
        assert np.max(np.diff(vt)) <= 1.0 + 0.01 + 1e-9, np.round(vt, 3)
        # The wall heartbeats came while the clock stood at 3.4 s.
        assert np.sum(np.isclose(vt, 3.4)) >= 1
    finally:
        link.close()
