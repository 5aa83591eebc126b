"""A vehicle frozen while its ground station streamed on (issue 12's one-hour flight at 10x).

The built-in vehicle stood still for 3.2 and 3.5 wall s (a flush of its log waited for the disk);
``fly``, hearing nothing, streamed on, so the vehicle found ~60 setpoints queued, stamped on its
own clock up to 1.35 s ahead. It took them for arrival-dated (the own-clock judgment allowed
1 s ahead) and its reference jumped 9 m ahead of the plan. The expected dating is written here
from the stream itself: every stamp is the instant the setpoint is meant for.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from links.messages import FlightMode, Setpoint
from sim.autopilot import Autopilot, AutopilotConfig
from sim.commander import Conditions, Result
from sim.flight_tasks import NavContext
from sim.offboard import SenderClock


@settings(max_examples=40, deadline=None)
@given(
    freeze_s=st.floats(0.3, 6.0),
    late_s=st.floats(0.002, 0.06),
    speed=st.sampled_from([1.0, 4.0, 10.0, 20.0]),
)
def test_setpoints_queued_during_a_freeze_keep_their_stamps(
    freeze_s: float, late_s: float, speed: float
) -> None:
    clock = SenderClock(speed)
    period = 0.02
    t = 100.0
    # 3 s of a normal own-clock stream: each setpoint arrives late_s after its instant.
    for k in range(150):
        stamp = t + k * period
        assert clock.sent_at(round(stamp * 1e3), stamp + late_s) >= stamp - 1e-9 or k < 30
    assert clock.own_clock
    frozen_at = t + 150 * period + late_s
    # The vehicle stops; the sender goes on for freeze_s wall s, one setpoint per 0.25 s of
    # vehicle time (fly's fallback): all arrive at once when the vehicle runs again.
    n = max(1, int(freeze_s / (0.25 / speed)))
    stamps = [t + (150 + k) * period for k in range(n)]
    for stamp in stamps:
        dated = clock.sent_at(round(stamp * 1e3), frozen_at + 0.03)
        assert math.isclose(dated, round(stamp * 1e3) * 1e-3, abs_tol=1e-9), (stamp, dated)
    assert clock.own_clock


def test_a_queue_of_future_setpoints_is_flown_at_their_instants() -> None:
    """1.6 s of setpoints (x = t, 1 m/s) arrive at once: the navigator's output at each of
    their instants is that setpoint itself (oracle: x = t), not the newest one."""
    ap = Autopilot(AutopilotConfig(links=("127.0.0.1:1",)))  # never started
    nav = ap.navigator
    arrival = 10.0
    nav.offboard_setpoint(Setpoint.hold(np.array([arrival, 0.0, -1.0]), 0.0, arrival), arrival)
    assert ap.commander.request_arm(Conditions(landed=True), arrival) is Result.ACCEPTED
    ok = Conditions(landed=True, offboard_signal=True)
    assert ap.commander.request_mode(FlightMode.OFFBOARD, ok, arrival) is Result.ACCEPTED
    for k in range(80):
        dated = arrival + 0.02 * (k + 1)
        sp = Setpoint(dated, np.array([dated, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]), np.zeros(3))
        nav.offboard_setpoint(sp, dated, arrival)
    for k in range(80):
        now = arrival + 0.02 * (k + 1)
        ctx = NavContext(now, np.array([now, 0.0, -1.0]), np.zeros(3), 0.0, False, True, ap.params)
        out = nav.update(ctx).setpoint
        assert out is not None and abs(out.position_ned_m[0] - now) < 1e-9, (now, out)
