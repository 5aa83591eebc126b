"""Benchmark: planners compared on the F of their flown plans, and the cost model's prediction.

Run: ``.venv/bin/python bench/planner.py [--maps 200] [--big-maps 50] [--large 3] [--smoke]``

1. Held-out maps (seeds 0.. are never drawn in training): ``--maps`` rooms of 16 x 16 x 8
   cells (density 0.1-0.25, standing/hanging obstacles, the training distribution's sizes) and
   ``--big-maps`` rooms of 24 x 24 x 12 cells with floating obstacles too (a size and shape the
   DQN never trained on). Each planner's waypoints are flown (generated, verified, repaired as
   ``plan`` does); ratios are flown F over the exact planner's flown F on the same map. Rows:
   exact (``anyangle``), DQN alone (no fallback), greedy heuristic (baseline), the previous
   planner (A* on the per-move table + greedy line-of-sight pruning, baseline, same run), and
   the pipeline (DQN + fallback). Collisions: final trajectories audited against the map's
   primitives by ``mission.plan.audit`` (independent geometry, 1 cm sampling = 5x the gate's
   5 cm); "raw": the trajectory through the planner's waypoints before any repair.
2. Prediction: |predicted F - flown F| / flown F over every flown plan; Spearman rank
   correlation between predicted and flown F over candidate waypoint sets per map (exact, DQN,
   greedy, previous planner, the previous planner's unpruned path, and three random in-sight
   prunings of it; each flown through its waypoints as given).
3. The exact planner (every free cell centre, closed sight) against the previous exact planner
   (corner cells + seed path, sampled sight; baseline, same run): predicted F and time.
4. Large rooms: 64 x 64 x 16 cells (32 x 32 x 8 m), boxes standing, hanging and floating: time
   of each planner alone and of the whole pipeline, the previous exact planner and the previous
   A* in the same run.
5. The indoor room, as found; then the issue's targets with PASS / MISS.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy.stats import spearmanr

from mission.maps import indoor_map
from mission.maps.generator import random_map
from mission.plan.evaluation import evaluate_map, held_out_maps, summarise

#: The model shipped before the flown-F retraining (the warm start of today's; a baseline row).
PREVIOUS_MODEL = Path(__file__).resolve().parents[1] / "mission" / "data" / "dqn_v1.pt"

LABELS = {
    "exact": "exact (anyangle)",
    "dqn": "DQN alone (no fallback)",
    "dqn_prev": "DQN alone, previous model",
    "greedy": "greedy heuristic (baseline)",
    "old": "previous A* + pruning (baseline)",
    "pipeline": "DQN + fallback (plan)",
}


def table(summary: dict[str, dict[str, float]], title: str) -> Table:
    t = Table(title=title)
    cols = (
        "planner",
        "success",
        "coll.",
        "raw coll.",
        "F ratio med",
        "p90",
        "<=1.05",
        "pred err med",
        "p90",
        "latency med ms",
    )
    for c in cols:
        t.add_column(c, justify="right")
    for name, s in summary.items():
        t.add_row(
            LABELS.get(name, name),
            f"{s['success_rate']:.3f}",
            f"{s['collisions']:.0f}",
            f"{s['raw_collisions']:.0f}",
            f"{s['ratio_median']:.3f}",
            f"{s['ratio_p90']:.3f}",
            f"{s['within_1_05']:.2f}",
            f"{100 * s['pred_err_median']:.2f} %",
            f"{100 * s['pred_err_p90']:.2f} %",
            f"{s['latency_median_ms']:.0f}",
        )
    return t


def random_prunings(spec: Any, blocked: Any, dense: Any, rng: Any, n: int) -> list[Any]:
    """In-sight prunings of a dense path with random jump lengths (varied segment counts)."""
    from mission.plan.sight import segment_clear

    out = []
    for _ in range(n):
        keep = [0]
        while keep[-1] < len(dense) - 1:
            i = keep[-1]
            far = i + 1
            for j in range(len(dense) - 1, i, -1):
                if segment_clear(spec, blocked, dense[i], dense[j]):
                    far = j
                    break
            keep.append(int(rng.integers(i + 1, far + 1)))
        out.append(dense[np.asarray(keep)])
    return out


def candidate_spearman(spec: Any, rec: dict[str, Any], costs: Any, rng: Any) -> float:
    """Spearman's rho of predicted vs flown F over a map's candidate waypoint sets."""
    from mission.plan.astar import astar
    from mission.plan.costs import load_move_costs, trajectory_cost
    from mission.plan.gridworld import make_problem
    from mission.plan.pipeline import _trajectory
    from mission.traj import TrajConfig

    start, goal = np.asarray(spec.start_ned_m), np.asarray(spec.goal_ned_m)
    p = make_problem(spec, spec.cell_of(start), spec.cell_of(goal))
    cands = [  # the previous model's row is a baseline, not one of the candidates
        f.waypoints
        for k, f in rec.items()
        if k != "dqn_prev" and f.ok and f.waypoints is not None
    ]
    old = astar(p.allowed, load_move_costs(spec.resolution_m), p.start, p.goal)
    dense = np.vstack([start, spec.cell_center(old.cells), goal])
    cands += [dense, *random_prunings(spec, p.blocked, dense, rng, 3)]
    pred, flown = [], []
    tc = TrajConfig()
    for w in cands:
        pred.append(costs.path(w))
        flown.append(trajectory_cost(_trajectory(np.asarray(w), tc, 1.0).trajectory))
    if len(set(np.round(flown, 9))) < 2:
        return float("nan")
    return float(spearmanr(pred, flown).statistic)


def run_set(
    maps: list[Any],
    net: Any,
    cfg: Any,
    costs: Any,
    console: Console,
    model: str | None,
    others: dict[str, Any] | None = None,
) -> list[Any]:
    recs = []
    t0 = time.perf_counter()
    for i, spec in enumerate(maps):
        recs.append(evaluate_map(spec, net, cfg, costs, model, pipeline=True, other_models=others))
        if (i + 1) % 25 == 0 or i + 1 == len(maps):
            console.print(f"  {i + 1}/{len(maps)} maps, {time.perf_counter() - t0:.0f} s")
    return recs


def large_rooms(
    n: int, net: Any, cfg: Any, costs: Any, with_old: bool, model: str | None
) -> list[dict[str, Any]]:
    from mission.plan.anyangle import plan_any_angle
    from mission.plan.astar import astar
    from mission.plan.costs import load_move_costs
    from mission.plan.dqn import greedy_rollout
    from mission.plan.gridworld import make_problem
    from mission.plan.pipeline import plan_on_map

    rows = []
    for seed in range(n):
        spec = random_map(
            seed, 64, density=0.35, shapes=("box",), shape=(64, 64, 16), floating=True
        )
        s, g = np.asarray(spec.start_ned_m), np.asarray(spec.goal_ned_m)
        t = time.perf_counter()
        p = make_problem(spec, spec.cell_of(s), spec.cell_of(g))
        t_grid = time.perf_counter() - t
        t = time.perf_counter()
        plan_any_angle(spec, p.blocked, s, g, costs)
        t_exact = time.perf_counter() - t
        t = time.perf_counter()
        plan_any_angle(spec, p.blocked, s, g, costs, "corners", "sampled")
        t_prev = time.perf_counter() - t
        t = time.perf_counter()
        greedy_rollout(net, cfg.world, costs, p)
        t_dqn = time.perf_counter() - t
        ex = plan_on_map(spec, s, g, "astar", costs=costs)
        dq = plan_on_map(spec, s, g, "dqn", model, costs=costs)
        row = {
            "seed": seed,
            "boxes": len(spec.obstacles),
            "grid_s": t_grid,
            "exact_s": t_exact,
            "prev_exact_s": t_prev,
            "dqn_s": t_dqn,
            "plan_exact_s": ex.latency_s,
            "plan_dqn_s": dq.latency_s,
            "F_exact": ex.F_ns,
            "F_dqn": dq.F_ns,
            "dqn_fallback": dq.fallback_reason is not None,
        }
        if with_old:
            t = time.perf_counter()
            old = astar(p.allowed, load_move_costs(spec.resolution_m), p.start, p.goal)
            row["old_astar_s"] = time.perf_counter() - t
            del old
        rows.append(row)
    return rows


def main() -> None:
    """Run the benchmark and print its tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=int, default=200)
    ap.add_argument("--big-maps", type=int, default=50)
    ap.add_argument("--large", type=int, default=3)
    ap.add_argument("--spearman-maps", type=int, default=100)
    ap.add_argument("--gap-maps", type=int, default=30)
    ap.add_argument("--model", type=str, default=None)
    ap.add_argument(
        "--previous-model",
        type=str,
        default=str(PREVIOUS_MODEL),
        help="also fly this model alone, as the baseline row ('' = none)",
    )
    ap.add_argument("--smoke", action="store_true", help="a few maps of each kind (seconds)")
    ap.add_argument("--json", type=str, default=None, help="also write the results here")
    args = ap.parse_args()
    if args.smoke:
        args.maps, args.big_maps, args.large, args.spearman_maps, args.gap_maps = 4, 2, 0, 2, 2
    from mission.plan.anyangle import plan_any_angle
    from mission.plan.flown import load_segment_costs
    from mission.plan.pipeline import load_planner_model, plan_on_map

    console = Console(width=150)
    costs = load_segment_costs()
    net, cfg = load_planner_model(args.model)
    others = {"dqn_prev": load_planner_model(args.previous_model)} if args.previous_model else None
    out: dict[str, Any] = {}
    t0 = time.perf_counter()
    console.print(f"[bold]1. {args.maps} maps 16x16x8 + {args.big_maps} maps 24x24x12 floating")
    a = held_out_maps(args.maps, 0, 16, (0.1, 0.25))
    b = held_out_maps(args.big_maps, 0, 24, (0.1, 0.25), shape=(24, 24, 12), floating=True)
    rec_a = run_set(a, net, cfg, costs, console, args.model, others)
    rec_b = run_set(b, net, cfg, costs, console, args.model, others)
    for name, recs in (("16x16x8", rec_a), ("24x24x12 floating", rec_b), ("all", rec_a + rec_b)):
        s = summarise(recs)
        out[name] = s
        console.print(table(s, f"{name}: {len(recs)} held-out maps"))

    console.print(f"[bold]2. prediction: Spearman over candidates, {args.spearman_maps} maps")
    rng = np.random.default_rng(0)
    rhos = [
        candidate_spearman(spec, rec, costs, rng)
        for spec, rec in list(zip(a + b, rec_a + rec_b, strict=True))[: args.spearman_maps]
    ]
    r = np.asarray([x for x in rhos if np.isfinite(x)])
    errs = [
        abs(f.predicted_F_ns - f.F_ns) / f.F_ns
        for rec in rec_a + rec_b
        for k, f in rec.items()
        if f.ok and k != "dqn_prev"
    ]
    out["prediction"] = {
        "plans": len(errs),
        "err_median": float(np.median(errs)),
        "err_p90": float(np.percentile(errs, 90)),
        "err_max": float(np.max(errs)),
        "spearman_maps": len(r),
        "spearman_median": float(np.median(r)) if len(r) else float("nan"),
        "spearman_p10": float(np.percentile(r, 10)) if len(r) else float("nan"),
        "spearman_min": float(np.min(r)) if len(r) else float("nan"),
        "spearman_share_ge_095": float(np.mean(r >= 0.95)) if len(r) else float("nan"),
    }
    pr = out["prediction"]
    console.print(
        f"  |pred - flown| / flown over {pr['plans']} flown plans: median "
        f"{100 * pr['err_median']:.2f} %, p90 {100 * pr['err_p90']:.2f} %, max "
        f"{100 * pr['err_max']:.2f} %\n  Spearman over 7-8 candidates per map "
        f"({pr['spearman_maps']} maps): median {pr['spearman_median']:.3f}, "
        f"p10 {pr['spearman_p10']:.3f}, min "
        f"{pr['spearman_min']:.3f}, share >= 0.95: {pr['spearman_share_ge_095']:.2f}"
    )

    console.print(
        f"[bold]3. exact planner (all cells, closed sight) vs previous (corners, sampled), "
        f"{args.gap_maps} maps"
    )
    ratios, t_new, t_old = [], [], []
    for spec in a[: args.gap_maps]:
        s, g = np.asarray(spec.start_ned_m), np.asarray(spec.goal_ned_m)
        blocked = spec.blocked()
        t = time.perf_counter()
        c_old = plan_any_angle(spec, blocked, s, g, costs, "corners", "sampled").cost
        t_old.append(time.perf_counter() - t)
        t = time.perf_counter()
        c_new = plan_any_angle(spec, blocked, s, g, costs).cost
        t_new.append(time.perf_counter() - t)
        ratios.append(c_new / c_old)
    ra = np.asarray(ratios)
    out["exact_vs_previous"] = {
        "maps": len(ra),
        "share_better": float(np.mean(ra < 1 - 1e-9)),
        "share_worse": float(np.mean(ra > 1 + 1e-9)),
        "ratio_median": float(np.median(ra)),
        "ratio_min": float(np.min(ra)),
        "ratio_max": float(np.max(ra)),
        "time_new_median_s": float(np.median(t_new)),
        "time_old_median_s": float(np.median(t_old)),
    }
    ev = out["exact_vs_previous"]
    console.print(
        f"  predicted F new / previous: median {ev['ratio_median']:.4f}, min "
        f"{ev['ratio_min']:.4f}, max {ev['ratio_max']:.4f}; lower on "
        f"{100 * ev['share_better']:.0f} % of maps, higher on {100 * ev['share_worse']:.0f} % "
        f"(the previous plans may cut blocked corners, which the closed rule forbids)\n"
        f"  time median: new {1e3 * ev['time_new_median_s']:.0f} ms, previous "
        f"{1e3 * ev['time_old_median_s']:.0f} ms "
        f"(x{ev['time_new_median_s'] / ev['time_old_median_s']:.2f})"
    )

    if args.large:
        console.print(f"[bold]4. large rooms 64x64x16 cells, {args.large} maps")
        rows = large_rooms(args.large, net, cfg, costs, True, args.model)
        out["large"] = rows
        t = Table(title="64 x 64 x 16 cells (32 x 32 x 8 m), boxes standing/hanging/floating")
        cols = (
            "seed",
            "boxes",
            "grid s",
            "exact s",
            "prev. exact s",
            "DQN s",
            "plan exact s",
            "plan DQN s",
            "F DQN / F exact",
            "fallback",
            "previous A* s",
            "prev. A* / exact",
        )
        for c in cols:
            t.add_column(c, justify="right")
        for row in rows:
            t.add_row(
                str(row["seed"]),
                str(row["boxes"]),
                f"{row['grid_s']:.2f}",
                f"{row['exact_s']:.2f}",
                f"{row['prev_exact_s']:.2f}",
                f"{row['dqn_s']:.2f}",
                f"{row['plan_exact_s']:.2f}",
                f"{row['plan_dqn_s']:.2f}",
                f"{row['F_dqn'] / row['F_exact']:.3f}",
                str(row["dqn_fallback"]),
                f"{row['old_astar_s']:.1f}",
                f"{row['old_astar_s'] / row['exact_s']:.0f}x",
            )
        console.print(t)

    console.print("[bold]5. indoor room (as found)")
    m = indoor_map()
    assert m.start_ned_m is not None and m.goal_ned_m is not None
    dqn = plan_on_map(m, m.start_ned_m, m.goal_ned_m, "dqn", args.model)
    exact = plan_on_map(m, m.start_ned_m, m.goal_ned_m, "astar")
    out["indoor"] = {
        "planner_used": dqn.planner,
        "fallback": dqn.fallback_reason,
        "F_ratio": dqn.F_ns / exact.F_ns,
        "F_dqn": dqn.F_ns,
        "F_exact": exact.F_ns,
        "min_clearance_m": dqn.verification.min_clearance_m,
        "latency_ms": 1e3 * dqn.latency_s,
    }
    ind = out["indoor"]
    console.print(
        f"  planner {dqn.planner} (fallback: {dqn.fallback_reason}), flown F x"
        f"{ind['F_ratio']:.3f} of the exact plan's, min clearance {ind['min_clearance_m']:.3f}"
        f" m, {ind['latency_ms']:.0f} ms"
    )

    d, al = out["all"]["dqn"], out["all"]
    targets = [
        ("prediction error median <= 3 %", pr["err_median"] <= 0.03, f"{pr['err_median']:.4f}"),
        ("prediction error p90 <= 8 %", pr["err_p90"] <= 0.08, f"{pr['err_p90']:.4f}"),
        (
            "Spearman per map >= 0.95 (median)",
            pr["spearman_median"] >= 0.95,
            f"{pr['spearman_median']:.3f}",
        ),
        ("DQN alone success >= 0.99", d["success_rate"] >= 0.99, f"{d['success_rate']:.3f}"),
        ("DQN median F ratio <= 1.02", d["ratio_median"] <= 1.02, f"{d['ratio_median']:.3f}"),
        ("DQN p90 F ratio <= 1.10", d["ratio_p90"] <= 1.10, f"{d['ratio_p90']:.3f}"),
        (
            "final trajectories collide: 0 (audit)",
            sum(al[k]["collisions"] for k in al) == 0,
            f"{sum(al[k]['collisions'] for k in al):.0f}",
        ),
        (
            "pipeline success = 1",
            al["pipeline"]["success_rate"] == 1.0,
            f"{al['pipeline']['success_rate']:.3f}",
        ),
    ]
    if args.large:
        worst = max(max(r["exact_s"], r["dqn_s"]) for r in out["large"])
        targets.append(("64x64x16: each planner <= 1 s", worst <= 1.0, f"{worst:.2f} s"))
        worst_plan = max(r["plan_exact_s"] for r in out["large"])
        targets.append(
            (
                "64x64x16: plan with the exact planner <= 1 s",
                worst_plan <= 1.0,
                f"{worst_plan:.2f} s",
            )
        )
    for name, ok, val in targets:
        console.print(f"  {'PASS' if ok else 'MISS'}  {name:40s} {val}")
    console.print(f"total {time.perf_counter() - t0:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str))


if __name__ == "__main__":
    main()
