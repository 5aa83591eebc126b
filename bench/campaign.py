"""Benchmark: offline campaign throughput on 1 and 2 local workers and on local Ray (same run).

Run: ``.venv/bin/python bench/campaign.py [--missions 100] [--rounds 3] [--target 1000] [--smoke]``

The missions are the shipped example campaign's (``mission/data/campaigns/indoor_wind.toml``:
the indoor room, random start/goal, A* and DQN, wind 0-6 m/s, gusts, estimator noise), the
"default mission size", one mission per task (``chunk = 1``), into no store (the executors
alone). The machine is shared, so the three executors are measured **interleaved**, ``--rounds``
times (the order rotates each round), and every figure is given as the median and the spread
(min-max) over the rounds. Per measurement: start-up (to the first row), "all busy" (until every
worker has delivered a row: each worker's own warm-up is start-up too) and the steady rate (rows
after that, to the last row). Figures, each computed within one round:

* scaling efficiency 1 -> 2 workers = rate(pool 2) / (2 rate(pool 1)) (target >= 85 %);
* Ray overhead per task = steady wall per mission of Ray - that of the pool, at 2 workers
  each, and as a fraction of the pool's wall per mission (target <= 10 %). Ray is started once
  (``ray.init``, shown separately) and kept for every round; both workers are warmed (torch,
  the model) by untimed missions first, shown apart too (else a warm-up falls in a steady window);
* ``--target N``: a real ``run_campaign`` of N missions (journal + Parquet store) on the default
  2-worker pool, wall time incl. start-up (target: 1,000 missions <= 90 s), with the campaign
  process's own CPU time (its per-row work: journal, Parquet, dispatch).

The load average (``os.getloadavg``, 1 min) is printed with each measurement: on 2 cores shared
with other work, two workers can only scale when the machine gives them two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

os.environ.setdefault("OMP_NUM_THREADS", "1")

from rich.console import Console
from rich.table import Table

from mission.campaign import executors as ex
from mission.campaign import load_campaign, run_campaign

EXAMPLE = Path(__file__).resolve().parents[1] / "mission/data/campaigns/indoor_wind.toml"


def _measure(batches: Any) -> dict[str, Any]:
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    arrivals: list[float] = []
    first_of: dict[str, float] = {}
    cpu = 0.0
    for rows in batches:
        now = time.perf_counter()
        for r in rows:
            arrivals.append(now)
            first_of.setdefault(r["worker"], now)
            cpu += r["mission_cpu_s"]
    n = len(arrivals)
    # The steady window opens when *every* worker has delivered a row: a worker still warming
    # up (imports, numba cache loads, ~2-3 s of CPU each) is start-up, not throughput; timed
    # from the first row only, a 2-worker pool's late second worker counted against it.
    t_all = max(first_of.values()) if first_of else float("nan")
    after = [t for t in arrivals if t > t_all]
    if len(after) < max(2, n // 2):  # a worker that came very late: the whole window then
        t_all, after = arrivals[0] if arrivals else float("nan"), arrivals[1:]
    steady_s = arrivals[-1] - t_all if n > 1 else float("nan")
    return {
        "n": n,
        "workers": len(first_of),
        "wall_s": time.perf_counter() - t0,
        "startup_s": arrivals[0] - t0 if arrivals else float("nan"),
        "all_busy_s": t_all - t0,
        "steady_s": steady_s,
        "rate": len(after) / steady_s if n > 1 and steady_s > 0 else float("nan"),
        "cpu_ms": 1e3 * cpu / max(n, 1),
        "load": (load0, os.getloadavg()[0]),
    }


def _spread(values: list[float], fmt: str) -> str:
    if len(values) == 1:
        return format(values[0], fmt)
    med = statistics.median(values)
    return f"{format(med, fmt)} ({format(min(values), fmt)}-{format(max(values), fmt)})"


def main() -> None:
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=100, help="missions per measurement")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved repetitions")
    ap.add_argument("--target", type=int, default=1000, help="missions of the 90 s target run")
    ap.add_argument("--no-ray", action="store_true", help="skip the local Ray executor")
    ap.add_argument(
        "--smoke", action="store_true", help="seconds: 4 A* missions, pools only, no target run"
    )
    args = ap.parse_args()
    campaign = load_campaign(EXAMPLE)
    if args.smoke:
        args.missions, args.target, args.no_ray, args.rounds = 4, 0, True, 1
        campaign = dataclasses.replace(campaign, planners=("astar",))  # no torch start-up
    need = max(args.missions, args.target)
    if need > campaign.n_missions:
        reps = -(-need // len(campaign.conditions))
        campaign = dataclasses.replace(campaign, repetitions=reps)
    n = args.missions
    indices = list(range(n))
    console = Console(width=140)
    console.print(
        f"{n} missions of {EXAMPLE.name} per measurement, {args.rounds} interleaved rounds, "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start"
    )
    use_ray = not args.no_ray and ex.ray_available()
    ray_init_s = ray_warm_s = float("nan")
    if use_ray:
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
                 configure_logging=False, object_store_memory=100 * 1024 * 1024)
        ray_init_s = time.perf_counter() - t0
        # Untimed warm-up until both Ray workers have run a mission (imports torch, loads the
        # model): otherwise the second worker's warm-up lands inside round 1's steady window.
        t0 = time.perf_counter()
        seen: set[str] = set()
        for _ in range(5):
            for rows in ex.run_ray(campaign, list(range(4)), workers=2, chunk=1):
                seen.update(r["worker"] for r in rows)
            if len(seen) >= 2:
                break
        ray_warm_s = time.perf_counter() - t0
    runs: dict[str, Any] = {
        "pool, 1 worker": lambda: ex.run_pool(campaign, indices, workers=1, chunk=1),
        "pool, 2 workers": lambda: ex.run_pool(campaign, indices, workers=2, chunk=1),
    }
    if use_ray:
        runs["local Ray, 2 CPUs"] = lambda: ex.run_ray(campaign, indices, workers=2, chunk=1)
    names = list(runs)
    res: dict[str, list[dict[str, Any]]] = {k: [] for k in names}
    try:
        for rnd in range(args.rounds):
            order = names[rnd % len(names):] + names[: rnd % len(names)]
            for name in order:
                m = _measure(runs[name]())
                res[name].append(m)
                console.print(
                    f"  round {rnd + 1} {name}: {m['rate']:.2f} missions/s steady, start-up "
                    f"{m['startup_s']:.1f} s (all {m['workers']} workers busy at "
                    f"{m['all_busy_s']:.1f} s), CPU {m['cpu_ms']:.0f} ms/mission, load "
                    f"{m['load'][0]:.1f} -> {m['load'][1]:.1f}"
                )
    finally:
        if use_ray:
            ray.shutdown()

    table = Table(title=f"offline campaign throughput, median (min-max) over {args.rounds} rounds")
    for col in ("executor", "missions", "start-up [s]", "all busy [s]", "steady [missions/s]",
                "wall per mission [ms]", "CPU per mission [ms]", "load avg"):
        table.add_column(col, justify="left" if col == "executor" else "right")
    for name in names:
        ms = res[name]
        table.add_row(
            name, str(n), _spread([m["startup_s"] for m in ms], ".1f"),
            _spread([m["all_busy_s"] for m in ms], ".1f"),
            _spread([m["rate"] for m in ms], ".2f"),
            _spread([1e3 / m["rate"] for m in ms], ".0f"),
            _spread([m["cpu_ms"] for m in ms], ".0f"),
            _spread([x for m in ms for x in m["load"]], ".1f"),
        )
    console.print(table)
    p1, p2 = res["pool, 1 worker"], res["pool, 2 workers"]
    eff = [b["rate"] / (2 * a["rate"]) for a, b in zip(p1, p2, strict=True)]
    ok = "met" if statistics.median(eff) >= 0.85 else "not met"
    if n < 20:  # rows arrive in pairs from two workers: a handful of missions judges nothing
        ok = "too few missions to judge"
    console.print(
        f"scaling efficiency 1 -> 2 workers: {_spread([100 * e for e in eff], '.0f')} % "
        f"(target >= 85 %: {ok} on the median)"
    )
    # The same by CPU: how much more CPU a mission costs on 2 workers than on 1. What holds on
    # a shared machine: the wall figure above is bounded by the CPU the machine gives the
    # workers (each worker has its own session, so its own autogroup share).
    cpu_eff = [a["cpu_ms"] / b["cpu_ms"] for a, b in zip(p1, p2, strict=True)]
    got = [
        (b["cpu_ms"] * b["rate"] / 1e3, a["cpu_ms"] * a["rate"] / 1e3)
        for a, b in zip(p1, p2, strict=True)
    ]
    console.print(
        f"scaling by CPU per mission 1 -> 2 workers: {_spread([100 * e for e in cpu_eff], '.0f')} %"
        f" (CPU per mission on 1 worker / on 2); cores the workers got while steady: 2 workers "
        f"{_spread([g[0] for g in got], '.2f')}, 1 worker {_spread([g[1] for g in got], '.2f')}"
    )
    if use_ray:
        rr = res["local Ray, 2 CPUs"]
        over = [1.0 / r["rate"] - 1.0 / p["rate"] for r, p in zip(rr, p2, strict=True)]
        frac = [o * p["rate"] for o, p in zip(over, p2, strict=True)]
        ok = "met" if statistics.median(frac) <= 0.10 else "not met"
        console.print(
            f"Ray overhead per task vs pool, 2 workers, start-up excluded: "
            f"{_spread([1e3 * o for o in over], '+.1f')} ms = "
            f"{_spread([100 * f for f in frac], '+.1f')} % of the pool's wall per mission "
            f"(target <= 10 %: {ok} on the median); Ray start-up, apart: ray.init "
            f"{ray_init_s:.1f} s, "
            f"warming both workers {ray_warm_s:.1f} s, then to the first row of a round "
            f"{_spread([r['startup_s'] for r in rr], '.1f')} s"
        )
    if args.target:
        load0 = os.getloadavg()[0]
        big = dataclasses.replace(campaign, repetitions=-(-args.target // len(campaign.conditions)))
        with tempfile.TemporaryDirectory() as tmp:
            c0 = time.process_time()
            s = run_campaign(big, Path(tmp) / "out", executor="pool", workers=2,
                             progress=False, limit=args.target)
            parent_cpu = time.process_time() - c0
            from mission.campaign.store import load_results

            cpu_col = load_results(Path(tmp) / "out")["mission_cpu_s"].to_pylist()
            mission_cpu = float(sum(x for x in cpu_col if x is not None))
        verdict = "met" if s.elapsed_s <= 90 else "missed"
        console.print(
            f"{s.ran} missions, run_campaign on the 2-worker pool into a store: "
            f"{s.elapsed_s:.1f} s incl. start-up (target <= 90 s: {verdict}); CPU: missions "
            f"{mission_cpu:.1f} s ({1e3 * mission_cpu / max(s.ran, 1):.0f} ms each), campaign "
            f"process "
            f"{parent_cpu:.1f} s; load average {load0:.1f} -> {os.getloadavg()[0]:.1f} on "
            f"{os.cpu_count()} cores"
        )


if __name__ == "__main__":
    main()
