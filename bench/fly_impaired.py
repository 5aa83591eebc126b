"""Benchmark: offboard tracking through the impairment relay, vs loss, delay and jitter.

Run: ``.venv/bin/python bench/fly_impaired.py`` (indoor plan, about 3 minutes; ``--smoke``: a
4 s plan, clean link and the issue's 5 % + 30 +- 20 ms, well under a minute).

``fly`` (mission.ground) flies offboard to the built-in vehicle (``uavmission sim`` as a child,
speed 1) through ``links.impair.ImpairmentRelay``, the same impairment both ways, seeded. Per
condition: outcome, tracking RMS and max (vehicle clock, vs the plan) and the relay's count of
reordered datagrams per direction.
Baseline: the clean link in the same run (ratios). Target (issue 12): 5 % loss + 30 +- 20 ms
completes with RMS < 5 cm. ``--speeds`` adds built-in vehicle speed factors on a clean link
(the issue's "within 2x of speed 1").
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(REPO))
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from links.impair import Impairment, ImpairmentRelay  # noqa: E402
from links.transport import UdpEndpoint  # noqa: E402


def short_plan(path: Path) -> Path:
    """Three waypoints, about 4 s of optimal trajectory (the fly tests' plan)."""
    from mission.files.planjson import document_from_result, write_plan
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    wps = np.array([[0.0, 0.0, -1.0], [1.5, 0.5, -1.2], [2.5, 0.0, -1.0]])
    config = TrajConfig(speed_m_s=1.5, accel_m_s2=1.5)
    res = generate(Waypoints(wps), config)
    return write_plan(path, document_from_result(Waypoints(wps), config, res))


def indoor_plan(path: Path) -> Path:
    """The indoor scenario's reference waypoints, planned (about 8 s)."""
    import subprocess

    subprocess.run(
        [sys.executable, "-m", "mission", "plan", "--scenario", "indoor", "--planner", "none",
         "--out", str(path)],
        check=True, capture_output=True,
    )  # fmt: skip
    return path


def fly_once(plan: Path, work: Path, impair: Impairment, seed: int, speed: float, stem: str):
    """(outcome, rms m, max m, reordered to, reordered from)."""
    from mission.commands.fly import BuiltinVehicle, _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, fly

    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    with ImpairmentRelay(
        "127.0.0.1:0", f"127.0.0.1:{ep.local_address[1]}", impair, seed=seed
    ) as relay:
        vehicle = BuiltinVehicle(relay.listen_address[1], speed, plan, work, stem)
        try:
            s = fly(
                f"udpin://127.0.0.1:{ep.local_address[1]}",
                _load_plan(plan),
                work / f"{stem}.mcap",
                FlightOptions(clock_rate=speed, status=False),
                endpoint=ep,
                startup_allowance_s=60.0,
            )
            out = ("completed", s.rms_tracking_error_m, s.max_tracking_error_m)
        except FlightError as err:
            out = (f"failed: {str(err)[:50]}", float("nan"), float("nan"))
        finally:
            vehicle.stop()
        return (*out, relay.counters("to").reordered, relay.counters("from").reordered)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="short plan, 2 conditions")
    ap.add_argument("--seeds", type=int, default=2, help="runs per condition (seeds 1..N)")
    ap.add_argument("--speeds", action="store_true", help="also speed factors 5, 10, 20")
    ap.add_argument("--speeds-only", action="store_true", help="clean link, speeds 1, 5, 10, 20")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fly-impaired-"))
    plan = short_plan(work / "short.json") if args.smoke else indoor_plan(work / "indoor.json")
    conditions = [("clean", Impairment(), 1.0)]
    if args.smoke:
        conditions.append(("5 % + 30±20 ms", Impairment(0.05, 0.03, 0.02), 1.0))
    else:
        conditions += [
            ("5 % loss", Impairment(loss=0.05), 1.0),
            ("30 ms", Impairment(delay_s=0.03), 1.0),
            ("30±20 ms", Impairment(delay_s=0.03, jitter_s=0.02), 1.0),
            ("5 % + 30±20 ms", Impairment(0.05, 0.03, 0.02), 1.0),
            ("10 % + 50±30 ms", Impairment(0.1, 0.05, 0.03), 1.0),
        ]
    if args.speeds_only:
        conditions = conditions[:1]
    if args.speeds or args.speeds_only:
        conditions += [(f"clean, speed {k:g}", Impairment(), k) for k in (5.0, 10.0, 20.0)]
    seeds = 1 if args.smoke else args.seeds
    console = Console()
    t = Table(title=f"offboard tracking through the relay ({plan.stem} plan, both ways)")
    for col in ("link", "seed", "outcome", "RMS mm", "max mm", "vs clean", "reord to/from"):
        t.add_column(col, justify="right")
    base = float("nan")
    for name, imp, speed in conditions:
        for seed in range(1, seeds + 1):
            stem = f"{name.replace(' ', '_')}-{seed}".replace("%", "pc").replace("±", "pm")
            outcome, rms, mx, r_to, r_from = fly_once(plan, work, imp, seed, speed, stem)
            if name == "clean" and seed == 1:
                base = rms
            ratio = rms / base if np.isfinite(base) and base > 0 else float("nan")
            t.add_row(name, str(seed), outcome, f"{rms * 1e3:.1f}", f"{mx * 1e3:.1f}",
                      f"{ratio:.2f}x", f"{r_to}/{r_from}")  # fmt: skip
            console.print(f"{name} seed {seed}: {outcome} RMS {rms * 1e3:.1f} mm", style="dim")
    console.print(t)


if __name__ == "__main__":
    main()
