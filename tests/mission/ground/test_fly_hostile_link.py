"""Offboard flights through the seeded impairment relay (links.impair) to the REAL built-in vehicle.

The vehicle is ``uavmission sim`` as a child process sending to the relay, the relay forwards to
the ground's socket. Oracles: the relay's own counters (what it delivered), the ground's MCAP
log read back with the official reader, the vehicle's ground-truth log, the plan.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

# pytest puts this folder on sys.path (rootdir-relative imports, no package).
from test_fly_builtin_vehicle import _json, _short_plan

from links.impair import Impairment, ImpairmentRelay
from links.transport import UdpEndpoint

pytestmark = pytest.mark.system


@pytest.fixture(scope="module")
def plan_path(tmp_path_factory) -> Path:
    return _short_plan(tmp_path_factory.mktemp("plan") / "short.json")


def _through_relay(tmp_path: Path, plan_path: Path, impair: Impairment, seed: int, stem: str, **kw):
    """Fly ``plan_path`` offboard through a relay; returns (summary or error, relay, log)."""
    from mission.commands.fly import BuiltinVehicle, _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, fly

    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    close_socket = ep.close
    log = tmp_path / f"{stem}.mcap"
    summaries: list = []
    on_phase = kw.pop("on_phase", None)
    with ImpairmentRelay(
        "127.0.0.1:0", f"127.0.0.1:{ep.local_address[1]}", impair, seed=seed
    ) as relay:

        def count_then_close() -> None:
            # What the relay had delivered when fly closed its socket: later datagrams (the
            # vehicle keeps streaming until it is stopped) cannot be in the ground log.
            relay.delivered_at_close = relay.counters("to").forwarded  # type: ignore[attr-defined]
            close_socket()

        ep.close = count_then_close  # type: ignore[method-assign]
        vehicle = BuiltinVehicle(relay.listen_address[1], 1.0, plan_path, tmp_path, stem)
        try:
            result = fly(
                f"udpin://127.0.0.1:{ep.local_address[1]}",
                _load_plan(plan_path),
                log,
                FlightOptions(clock_rate=1.0, status=False, **kw),
                endpoint=ep,
                startup_allowance_s=60.0,
                on_summary=summaries.append,
                on_phase=(lambda p: on_phase(p, relay)) if on_phase else None,
            )
        except FlightError as err:
            result = err
        finally:
            vehicle.stop()
    return result, summaries, relay, log


def test_offboard_flight_through_loss_and_jitter_tracks_within_5_cm(
    tmp_path: Path, plan_path: Path
) -> None:
    """5 % loss and 30 +- 20 ms each way (so packets reorder): before, 3 flights in 4 failed
    ("left OFFBOARD (now TAKEOFF)": a TAKEOFF heartbeat sent before the OFFBOARD one arrived
    after it) and tracking was 81-104 mm RMS."""
    impair = Impairment(loss=0.05, delay_s=0.03, jitter_s=0.02)
    result, _s, relay, _log = _through_relay(tmp_path, plan_path, impair, 2, "lossy")
    assert not isinstance(result, Exception), result
    assert result.outcome == "completed"
    # The link really was that bad, both ways.
    for d in ("to", "from"):
        c = relay.counters(d)
        assert c.dropped > 0.02 * c.received and c.reordered > 0.05 * c.received, (d, c)
    assert result.rms_tracking_error_m < 0.05, result.lines()
    # The vehicle flew the trajectory in OFFBOARD throughout, never back to TAKEOFF.
    modes = [s["mode"] for s in _json(tmp_path / "lossy-vehicle.mcap", "/uav/state")]
    first = modes.index("OFFBOARD")
    assert "TAKEOFF" not in modes[first:]


def test_a_3_s_blackout_mid_offboard_is_the_vehicles_failsafe_reported_in_one_line(
    tmp_path: Path, plan_path: Path
) -> None:
    """Both directions black for 3 s half a second into the trajectory: the vehicle's
    offboard-loss failsafe (COM_OF_LOSS_T 1 s -> HOLD, then COM_OBL_RC_ACT land) acts, ``fly``
    waits for the link, names what happened in one line, waits for the landing; the summary
    has no NaN; the ground log holds every frame the relay delivered."""
    windows: list[float] = []

    def on_phase(phase: str, relay: ImpairmentRelay) -> None:
        if phase == "trajectory" and not windows:
            windows.append(start := relay.elapsed_s + 0.5)
            for d in ("to", "from"):
                relay.impair[d] = dataclasses.replace(relay.impair[d], blackouts=((start, 3.0),))

    result, summaries, relay, log = _through_relay(
        tmp_path, plan_path, Impairment(), 5, "blackout", on_phase=on_phase
    )
    assert isinstance(result, Exception)
    text = str(result)
    assert "\n" not in text
    assert re.fullmatch(
        # 3 s of blackout, as measured by a loaded machine; HOLD, or LAND if seen late.
        r"link lost for [2-5]\.\d s during (trajectory|hold); the vehicle's failsafe took over "
        r"\(now (HOLD|LAND); COM_OF_LOSS_T 1, COM_OBL_RC_ACT 4, COM_FAIL_ACT_T 5\); "
        r"the vehicle landed and disarmed",
        text,
    ), text
    assert relay.counters("to").dropped_blackout > 0 and relay.counters("from").dropped_blackout > 0
    lines = "\n".join(summaries[0].lines())
    assert "nan" not in lines.lower(), lines
    # The vehicle's own log: OFFBOARD -> HOLD -> LAND, as its parameters say.
    modes = [s["mode"] for s in _json(tmp_path / "blackout-vehicle.mcap", "/uav/state")]
    seq = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    assert seq[-3:] == ["OFFBOARD", "HOLD", "LAND"], seq
    # Every datagram the relay delivered to the ground (one frame each) while fly listened is
    # in the ground log (a few may be on the loopback when fly closes its socket).
    with open(log, "rb") as f:
        rx = sum(
            1
            for _s, ch, _m in make_reader(f).iter_messages()
            if ch.topic.startswith("/mavlink/")
        )
    assert relay.delivered_at_close - 3 <= rx <= relay.delivered_at_close, rx
    assert np.isfinite(summaries[0].rms_tracking_error_m)
