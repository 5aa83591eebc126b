"""The sitl campaign mode: one mission flown by ``fly`` against the built-in MAVLink vehicle.

In the worker process: the vehicle (``sim.autopilot.Autopilot``, the same PX4-like vehicle as
``uavmission sim``) starts on the floor below the plan's first waypoint with the mission's wind,
gusts and seed, its clock at ``sitl.speed_factor`` times the wall clock; ``mission.ground.fly``
flies the plan offboard over loopback UDP (ephemeral ports, so concurrent workers never clash),
optionally through ``links.impair.ImpairmentRelay`` dropping ``sitl.loss`` of the datagrams each
way. The vehicle's ground truth (50 Hz) gives the flown path.

What the row holds (documented in ``docs/campaigns.md``): tracking RMS/max are ``fly``'s own
figures (vehicle telemetry against the plan on the vehicle clock); clearance, peak thrust,
energy ``∫f² dt`` and the final error come from the ground truth of the trajectory and hold
phases only (take-off, approach and landing go to and from the floor, which the room's
geometry counts as a wall); flight time is the armed time; failsafe events add the vehicle's
STATUSTEXT lines that mention a failsafe. Unlike offline rows, sitl outputs are not
bit-reproducible: the vehicle is paced by the wall clock and the link is real UDP.
"""

from __future__ import annotations

import math
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

from mission.campaign.config import Campaign, Condition

#: Ground phases whose ground-truth samples count for clearance and thrust.
JUDGED_PHASES = ("trajectory", "hold")


def fly_sitl(
    campaign: Campaign,
    cond: Condition,
    row: dict[str, Any],
    spec: Any,
    traj: Any,
    goal: np.ndarray,
    wind: tuple[float, float, float],
    vehicle_seed: int,
) -> None:
    """Fly one planned trajectory against a fresh built-in vehicle and fill ``row``."""
    from links.transport import open_endpoint
    from mission.campaign.runner import judge
    from mission.errors import FlightError
    from mission.ground import FlightOptions, FlightPlan, fly
    from sim.autopilot import Autopilot, AutopilotConfig

    sitl = campaign.sitl
    phase = ["start"]
    lock = threading.Lock()
    samples: list[tuple[str, float, np.ndarray, float]] = []

    def sink(s: Any) -> None:
        with lock:
            samples.append((phase[0], s.t_s, np.array(s.position_ned_m), float(s.thrust_newton)))

    def on_phase(name: str) -> None:
        with lock:
            phase[0] = name

    ground = open_endpoint("udpin://127.0.0.1:0")
    g_port = ground.local_address[1]
    relay = None
    target = f"127.0.0.1:{g_port}"
    if sitl.loss > 0.0:
        from links.impair import Impairment, ImpairmentRelay

        relay = ImpairmentRelay(
            "127.0.0.1:0", target, Impairment(loss=sitl.loss), seed=vehicle_seed
        ).start()
        target = "{}:{}".format(*relay.listen_address)
    first = traj.position_ned_m[0]
    cfg = AutopilotConfig(
        links=(target,),
        airframe=cond.airframe,
        rate_hz=campaign.rate_hz,
        speed=sitl.speed_factor,
        wind_ned_m_s=wind,
        gust_std_m_s=cond.gust_std_m_s,
        seed=vehicle_seed,
        start_position_ned_m=(float(first[0]), float(first[1]), 0.0),
    )
    vehicle = Autopilot(cfg, truth_sink=sink)
    vehicle.add_link(target, bind="127.0.0.1:0")
    vehicle.start()
    try:
        with tempfile.TemporaryDirectory(prefix="uavmission-sitl-") as tmp:
            summary = fly(
                f"udp://127.0.0.1:{g_port}",
                FlightPlan(traj, traj.position_ned_m[traj.waypoint_indices]),
                Path(tmp) / "flight.mcap",
                FlightOptions(
                    clock_rate=sitl.speed_factor, connect_timeout_s=sitl.timeout_s, status=False
                ),
                endpoint=ground,
                on_phase=on_phase,
            )
    except FlightError as err:
        row["failure_reason"] = f"flight: {err}"
        raise
    finally:
        vehicle.stop()
        if relay is not None:
            relay.stop()
    with lock:
        judged = [s for s in samples if s[0] in JUDGED_PHASES]
    if len(judged) < 2:
        row["failure_reason"] = "flight: no ground truth of the trajectory phase was recorded"
        return
    t = np.array([s[1] for s in judged])
    pos = np.array([s[2] for s in judged])
    f = np.array([s[3] for s in judged])
    dt = np.diff(t, prepend=t[0])
    row["tracking_rms_m"] = float(summary.rms_tracking_error_m)
    row["tracking_max_m"] = float(summary.max_tracking_error_m)
    row["final_error_m"] = float(np.linalg.norm(pos[-1] - goal))
    row["peak_thrust_n"] = float(np.max(f))
    row["energy_n2_s"] = float(np.sum(f**2 * dt))
    row["impulse_n_s"] = float(np.sum(f * dt))
    row["flight_time_s"] = float(summary.flight_time_s)
    failsafes = tuple(
        "vehicle:" + line.strip().replace(",", ";")
        for line in summary.statustext
        if "failsafe" in line.lower()
    )
    if not math.isfinite(row["tracking_max_m"]):
        row["failure_reason"] = "flight: no tracking samples"
        return
    judge(campaign, row, spec, pos, failsafes)
