"""Benchmark: the DQN planner against exact search (A*) and the greedy heuristic.

Run: ``.venv/bin/python bench/planner.py [--maps 200] [--seed 0] [--model PATH]``

On held-out seeded random maps of the default size (16 x 16 x 8 cells of 0.5 m, density
0.1-0.25; seeds 0.. are never drawn in training), it reports for each planner the success rate,
collisions, the median / p90 ratio of its cost to the exact optimum and the plan latency; the
"DQN+fallback+trajectory" row is the whole pipeline as ``uavmission plan`` runs it. Then the
indoor scenario, and the targets of issue 4 with pass/miss.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console

from mission.commands.evaluate import render_table
from mission.maps import indoor_map
from mission.plan.evaluation import evaluate_planners
from mission.plan.pipeline import plan_on_map


def main() -> None:
    """Run the benchmark and print its tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", type=str, default=None)
    ap.add_argument("--json", type=str, default=None, help="also write the results here")
    ap.add_argument("--smoke", action="store_true", help="CI: 3 maps (seconds; figures moot)")
    args = ap.parse_args()
    if args.smoke:
        args.maps = 3
    console = Console(width=130)
    t0 = time.perf_counter()
    res = evaluate_planners(args.maps, args.seed, 16, (0.1, 0.25), args.model, pipeline=True)
    wall = time.perf_counter() - t0
    title = f"{args.maps} held-out maps (seeds {args.seed}..), {wall:.0f} s"
    console.print(render_table(res, title))

    m = indoor_map()
    dqn = plan_on_map(m, m.start_ned_m, m.goal_ned_m, "dqn", args.model)
    exact = plan_on_map(m, m.start_ned_m, m.goal_ned_m, "astar")
    indoor = {
        "planner_used": dqn.planner,
        "fallback": dqn.fallback_reason,
        "grid_cost_ratio": dqn.grid_cost_ns / exact.grid_cost_ns,
        "F_ratio": dqn.F_ns / exact.F_ns,
        "min_clearance_m": dqn.verification.min_clearance_m,
        "latency_ms": 1e3 * dqn.latency_s,
    }
    console.print(
        f"indoor: planner {dqn.planner}, grid cost x{indoor['grid_cost_ratio']:.3f} of exact, "
        f"trajectory F x{indoor['F_ratio']:.3f}, min clearance {indoor['min_clearance_m']:.3f} m, "
        f"{indoor['latency_ms']:.1f} ms"
    )
    d, g, p = res["dqn"], res["greedy"], res["pipeline"]
    ir = indoor["grid_cost_ratio"]
    targets = [
        ("DQN alone success >= 0.97", d["success_rate"] >= 0.97, f"{d['success_rate']:.3f}"),
        ("DQN alone collisions = 0", d["collisions"] == 0, f"{d['collisions']:.0f}"),
        ("DQN median ratio <= 1.05", d["ratio_median"] <= 1.05, f"{d['ratio_median']:.3f}"),
        ("DQN p90 ratio <= 1.20", d["ratio_p90"] <= 1.20, f"{d['ratio_p90']:.3f}"),
        ("with fallback success = 1", p["success_rate"] == 1.0, f"{p['success_rate']:.3f}"),
        ("trajectory collisions = 0", p["collisions"] == 0, f"{p['collisions']:.0f}"),
        ("plan latency p90 <= 100 ms", p["latency_p90_ms"] <= 100, f"{p['latency_p90_ms']:.1f} ms"),
        (
            "DQN beats greedy (success)",
            d["success_rate"] > g["success_rate"],
            f"{d['success_rate']:.3f}",
        ),
        ("indoor within 5 % (grid cost)", ir <= 1.05, f"{ir:.3f}"),
    ]
    for name, ok, val in targets:
        console.print(f"  {'PASS' if ok else 'MISS'}  {name:32s} {val}")
    if args.json:
        Path(args.json).write_text(json.dumps({"random": res, "indoor": indoor}, indent=2))


if __name__ == "__main__":
    main()
