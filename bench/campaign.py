"""Benchmark: offline campaign throughput on 1 and 2 local workers and on local Ray (same run).

Run: ``.venv/bin/python bench/campaign.py [--missions 300] [--target 1000] [--smoke]``

The missions are the shipped example campaign's (``mission/data/campaigns/indoor_wind.toml``:
the indoor room, random start/goal, A* and DQN, wind 0-6 m/s, gusts, estimator noise), the
"default mission size". Each executor runs the same mission indices, one mission per task
(``chunk = 1``), into no store (the executors alone). Reported per executor: wall time including
start-up, start-up (to the first row), steady throughput (first to last row), and the
per-mission CPU time the rows report. Ratios, all against the 1-worker pool of the same run:

* scaling efficiency 1 -> 2 workers = rate(2) / (2 rate(1)), steady rates (target >= 85 %);
* Ray overhead per task = 2 / rate(Ray) - 2 / rate(pool 2), per task on a worker, and as a
  fraction of the pool's per-task time (target <= 10 %);
* ``--target N``: N missions through the default 2-worker pool, wall time incl. start-up
  (target: 1,000 missions <= 90 s);
* CPU efficiency = CPU per mission on 1 worker / on 2 workers: the part of the scaling that a
  loaded machine cannot hide (wall-clock scaling also needs two free cores).

The machine is shared: the load average (``os.getloadavg``) before and after each measurement
is printed, and the scaling numbers mean little when the load exceeds the core count.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

os.environ.setdefault("OMP_NUM_THREADS", "1")

from rich.console import Console
from rich.table import Table

from mission.campaign import executors as ex
from mission.campaign import load_campaign

EXAMPLE = Path(__file__).resolve().parents[1] / "mission/data/campaigns/indoor_wind.toml"


def _measure(name: str, batches: Any) -> dict[str, Any]:
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    arrivals: list[float] = []
    wall: list[float] = []
    cpu: list[float] = []
    for rows in batches:
        now = time.perf_counter()
        for r in rows:
            arrivals.append(now)
            wall.append(r["mission_time_s"])
            cpu.append(r["mission_cpu_s"])
    t1 = time.perf_counter()
    n = len(arrivals)
    steady = (n - 1) / (arrivals[-1] - arrivals[0]) if n > 1 and arrivals[-1] > arrivals[0] else 0
    return {
        "name": name,
        "n": n,
        "wall_s": t1 - t0,
        "startup_s": arrivals[0] - t0 if arrivals else float("nan"),
        "rate": steady,
        "mission_ms": 1e3 * sum(wall) / max(n, 1),
        "cpu_ms": 1e3 * sum(cpu) / max(n, 1),
        "load": (load0, os.getloadavg()[0]),
    }


def main() -> None:
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=300, help="missions per executor")
    ap.add_argument("--target", type=int, default=1000, help="missions of the 90 s target run")
    ap.add_argument("--no-ray", action="store_true", help="skip the local Ray executor")
    ap.add_argument(
        "--smoke", action="store_true", help="seconds: 4 A* missions, pools only, no target run"
    )
    args = ap.parse_args()
    campaign = load_campaign(EXAMPLE)
    if args.smoke:
        import dataclasses

        args.missions, args.target, args.no_ray = 4, 0, True
        campaign = dataclasses.replace(campaign, planners=("astar",))  # no torch start-up
    n = min(args.missions, campaign.n_missions)
    if n < args.missions or args.target > campaign.n_missions:
        import dataclasses

        reps = -(-max(args.missions, args.target) // len(campaign.conditions))
        campaign = dataclasses.replace(campaign, repetitions=reps)
        n = args.missions
    indices = list(range(n))
    console = Console(width=130)
    console.print(
        f"{n} missions of {EXAMPLE.name} per executor, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f} at start"
    )
    res = [
        _measure("pool, 1 worker", ex.run_pool(campaign, indices, workers=1, chunk=1)),
        _measure("pool, 2 workers", ex.run_pool(campaign, indices, workers=2, chunk=1)),
    ]
    if not args.no_ray and ex.ray_available():
        res.append(_measure("local Ray, 2 CPUs", ex.run_ray(campaign, indices, workers=2, chunk=1)))
    target = None
    if args.target:
        idx = list(range(args.target))
        target = _measure(f"target: pool, 2 workers, {args.target}", ex.run_pool(campaign, idx, 2))

    table = Table(title="offline campaign throughput (steady = first to last row)")
    for col in ("executor", "missions", "wall [s]", "start-up [s]", "steady [missions/s]",
                "per mission: wall / CPU [ms]", "load avg before/after", "vs pool 1"):
        table.add_column(col, justify="left" if col == "executor" else "right")
    base = res[0]["rate"]
    for r in [*res, *([target] if target else [])]:
        table.add_row(
            r["name"], str(r["n"]), f"{r['wall_s']:.1f}", f"{r['startup_s']:.1f}",
            f"{r['rate']:.2f}", f"{r['mission_ms']:.0f} / {r['cpu_ms']:.0f}",
            f"{r['load'][0]:.1f} / {r['load'][1]:.1f}", f"x{r['rate'] / base:.2f}" if base else "-",
        )
    console.print(table)
    eff = res[1]["rate"] / (2 * base) if base else float("nan")
    console.print(f"scaling efficiency 1 -> 2 workers: {100 * eff:.0f} % (target >= 85 %)")
    # Load-independent part of the scaling: does a mission cost more CPU with two workers (cache,
    # memory bandwidth, lock contention)? 100 % = parallelism limited only by free cores.
    console.print(
        f"CPU per mission, 1 worker / 2 workers: {res[0]['cpu_ms']:.0f} / "
        f"{res[1]['cpu_ms']:.0f} ms = {100 * res[0]['cpu_ms'] / res[1]['cpu_ms']:.0f} % "
        "CPU efficiency"
    )
    if len(res) > 2 and res[2]["rate"] > 0:
        per_pool = 2.0 / res[1]["rate"]
        over = 2.0 / res[2]["rate"] - per_pool
        console.print(
            f"Ray overhead per task: {1e3 * over:+.1f} ms = {100 * over / per_pool:+.1f} % of the "
            f"pool's {1e3 * per_pool:.0f} ms per task (target <= 10 %)"
        )
    cpu = res[1]["cpu_ms"] / 1e3
    if n >= 50:  # a handful of missions says nothing about the steady CPU time
        console.print(
            f"CPU per mission {1e3 * cpu:.0f} ms: an idle 2-core machine would run 1,000 missions "
            f"in ~{1000 * cpu / 2:.0f} s plus start-up (projection from CPU time, not measured)"
        )
    if target is not None:
        verdict = "met" if target["wall_s"] <= 90 else "missed"
        console.print(
            f"{args.target} missions on the 2-worker pool: {target['wall_s']:.1f} s incl. start-up "
            f"(target <= 90 s: {verdict}; load average {target['load'][0]:.1f} -> "
            f"{target['load'][1]:.1f} on {os.cpu_count()} cores)"
        )


if __name__ == "__main__":
    main()
