"""Benchmark: offboard tracking through the impairment relay, vs loss, delay and jitter.

Run: ``.venv/bin/python bench/fly_impaired.py`` (indoor plan, about 3 minutes; ``--smoke``: a
4 s plan, clean link and the issue's 5 % + 30 +- 20 ms, well under a minute).

``fly`` (mission.ground) flies offboard to the built-in vehicle (``uavmission sim`` as a child,
speed 1) through ``links.impair.ImpairmentRelay``, the same impairment both ways, seeded. Per
condition: outcome, tracking RMS and max (vehicle clock, vs the plan) and the relay's count of
reordered datagrams per direction.
Baseline: the clean link in the same run (ratios). Target (issue 12): 5 % loss + 30 +- 20 ms
completes with RMS < 5 cm.

``--speeds`` (alone: ``--speeds-only``): the built-in vehicle at speed factors (default 1, 2, 5,
10, 20, 50, 100; ``--speed-factors``), no relay (``fly`` straight to the vehicle, as
``uavmission fly --udp --speed K``), ``--repeats`` flights each. Per factor: flights completed,
median and worst tracking RMS, max error, the speed the vehicle really kept (its own report:
a simulator that cannot keep 20x runs slower, and ``fly`` follows its clock) and the ratio of
the median RMS to speed 1's, measured in the same run. Target (issue 12): every factor
completes and tracks within 2x of speed 1. ``--smoke`` adds one flight at speed 20.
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


def fly_direct(plan: Path, work: Path, speed: float, stem: str):
    """One flight straight to the built-in vehicle: (outcome, rms m, max m, samples, kept speed)."""
    import re

    from mission.commands.fly import BuiltinVehicle, _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, fly

    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    vehicle = BuiltinVehicle(ep.local_address[1], speed, plan, work, stem)
    try:
        s = fly(
            f"udpin://127.0.0.1:{ep.local_address[1]}",
            _load_plan(plan),
            work / f"{stem}.mcap",
            FlightOptions(clock_rate=speed, status=False),
            endpoint=ep,
            startup_allowance_s=60.0,
        )
        out = ("completed", s.rms_tracking_error_m, s.max_tracking_error_m, s.tracking_samples)
    except FlightError as err:
        out = (f"failed: {str(err)[:60]}", float("nan"), float("nan"), 0)
    finally:
        vehicle.stop()
    text = vehicle.output_path.read_text(errors="replace")
    m = re.search(r"achieved speed ([\d.]+)", text)
    return (*out, float(m.group(1)) if m else float("nan"))


def speed_table(plan: Path, work: Path, factors: list[float], repeats: int, console) -> None:
    """The speed-factor table (see the module docstring)."""
    t = Table(title=f"offboard tracking vs the vehicle's speed factor ({plan.stem} plan)")
    for col in ("--speed", "completed", "RMS mm median", "RMS mm worst", "max mm",
                "kept speed", "vs speed 1"):  # fmt: skip
        t.add_column(col, justify="right")
    base = float("nan")
    for k in factors:
        runs = []
        for i in range(repeats):
            r = fly_direct(plan, work, k, f"speed{k:g}-{i}")
            runs.append(r)
            console.print(f"speed {k:g} #{i + 1}: {r[0]} RMS {r[1] * 1e3:.1f} mm, "
                          f"{r[3]} samples, vehicle kept {r[4]:.1f}x", style="dim")  # fmt: skip
        ok = [r for r in runs if r[0] == "completed"]
        rms = np.array([r[1] for r in ok]) if ok else np.array([np.nan])
        med = float(np.median(rms))
        if k == 1.0:
            base = med
        ratio = med / base if np.isfinite(base) and base > 0 else float("nan")
        t.add_row(f"{k:g}", f"{len(ok)}/{len(runs)}", f"{med * 1e3:.1f}",
                  f"{np.max(rms) * 1e3:.1f}",
                  f"{max((r[2] for r in ok), default=float('nan')) * 1e3:.1f}",
                  f"{np.median([r[4] for r in runs]):.1f}", f"{ratio:.2f}x")  # fmt: skip
    console.print(t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="short plan, 2 conditions")
    ap.add_argument("--seeds", type=int, default=2, help="runs per condition (seeds 1..N)")
    ap.add_argument("--speeds", action="store_true", help="also the speed-factor table")
    ap.add_argument("--speeds-only", action="store_true", help="only the speed-factor table")
    ap.add_argument("--speed-factors", type=float, nargs="+",
                    default=[1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0],
                    help="speed factors of the table (1 is the baseline)")  # fmt: skip
    ap.add_argument("--repeats", type=int, default=2, help="flights per speed factor")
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
    seeds = 1 if args.smoke else args.seeds
    console = Console()
    if args.smoke:
        speed_table(plan, work, [1.0, 20.0], 1, console)
    elif args.speeds or args.speeds_only:
        factors = sorted(set(args.speed_factors) | {1.0})
        speed_table(plan, work, factors, max(1, args.repeats), console)
    if args.speeds_only:
        return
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
