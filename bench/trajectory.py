"""Benchmark of the optimal trajectory generator: thrust quality vs baselines, and speed.

Run: ``.venv/bin/python bench/trajectory.py`` (about a minute on a loaded 2-core machine).
Options: ``--cases 200 --seed 2026`` (quality set), ``--q 0,0,Qa,Qj`` (override Q diagonal),
``--skip-speed``, ``--skip-quality``, ``--skip-accuracy``.

Accuracy: the Riccati sweep and the banded KKT against the regularised sparse KKT oracle for
S/R = 1e4, 1e8, 1e12 (default Q and Q = 0), 6,000 steps.

Quality: >= 200 seeded random waypoint sets (4-12 waypoints uniform in a 20 m cube, times from
distance at 2 m/s, mass 1.5 kg, h = 0.01 s). For each baseline, the fraction of cases in which
the optimal peak thrust is below the baseline's, and the median margin (baseline - optimal) /
baseline; the waypoint misses and end speeds; with the default weights and with pure snap (Q=0).

Speed: microseconds per step of ``generate()`` (whole API, warm) and of its Riccati core, against
the plain-numpy Riccati of the paper's 12-state form, the banded KKT and scipy ``CubicSpline``
(build + sample 4 derivatives), for 600, 6,000 and 60,000 steps, with ratios.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

# ``python bench/trajectory.py`` puts bench/ first on sys.path, where sibling scripts (e.g.
# bench/links.py) would shadow the project's packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
import scipy.interpolate  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import track  # noqa: E402
from rich.table import Table  # noqa: E402

from mission.traj import TrajConfig, TrajWeights, generate, make_schedule  # noqa: E402
from mission.traj import baselines as bl  # noqa: E402
from mission.traj.generator import lq_problem  # noqa: E402
from mission.traj.kkt import solve_banded  # noqa: E402
from mission.traj.riccati import solve_riccati, solve_riccati_numpy_12  # noqa: E402
from mission.types import Waypoints  # noqa: E402

console = Console(width=150)


def random_cases(n_cases: int, seed: int) -> list[Waypoints]:
    """4-12 waypoints uniform in a 20 m cube, times from distance at 2 m/s."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n_cases):
        k = int(rng.integers(4, 13))
        p = rng.uniform(0.0, 20.0, (k, 3))
        p[:, 2] -= 20.0  # NED: D in [-20, 0] (above ground)
        t = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1) / 2.0)))
        cases.append(Waypoints(p, t))
    return cases


def quality(n_cases: int, seed: int, weights: TrajWeights) -> None:
    cases = random_cases(n_cases, seed)
    cfg = TrajConfig(h_s=0.01, mass_kg=1.5, weights=weights)
    cfg_snap = replace(cfg, weights=replace(weights, q_diag=(0.0, 0.0, 0.0, 0.0), q_axis=None))
    names = ["cubic_spline_not_a_knot", "cubic_spline_clamped", "min_snap"]
    peaks = {n: [] for n in [*names, "optimal", "optimal_q0"]}
    miss, miss_q0, end_speed, base_end = [], [], [], {n: [] for n in names}
    for w in track(cases, description="quality cases", console=console):
        r = generate(w, cfg)
        r0 = generate(w, cfg_snap)
        peaks["optimal"].append(r.peak_thrust_newton)
        peaks["optimal_q0"].append(r0.peak_thrust_newton)
        miss.append(r.miss_m)
        miss_q0.append(r0.miss_m)
        end_speed.append(r.end_speed_m_s)
        for b in bl.all_baselines(w, cfg):
            peaks[b.method].append(b.peak_thrust_newton)
            base_end[b.method].append(b.end_speed_m_s)
    pk = {k: np.asarray(v) for k, v in peaks.items()}
    q = weights.q_matrix()
    table = Table(
        title=f"Peak thrust, {n_cases} random cases (seed {seed}); default Q diag "
        f"{tuple(float(x) for x in np.diag(q))}, R {weights.r:g}, S {weights.s:g}"
    )
    table.add_column("baseline")
    table.add_column("optimal lower in", justify="right")
    table.add_column("median margin", justify="right")
    table.add_column("pure snap (Q=0) lower in", justify="right")
    table.add_column("median margin (Q=0)", justify="right")
    table.add_column("baseline end speed max", justify="right")
    for n in names:
        frac = float(np.mean(pk["optimal"] < pk[n]))
        marg = float(np.median((pk[n] - pk["optimal"]) / pk[n]))
        frac0 = float(np.mean(pk["optimal_q0"] < pk[n]))
        marg0 = float(np.median((pk[n] - pk["optimal_q0"]) / pk[n]))
        table.add_row(
            n,
            f"{100 * frac:.1f} %",
            f"{100 * marg:+.2f} %",
            f"{100 * frac0:.1f} %",
            f"{100 * marg0:+.2f} %",
            f"{max(base_end[n]):.3g} m/s",
        )
    console.print(table)
    allm = np.concatenate(miss)
    allm0 = np.concatenate(miss_q0)
    console.print(
        f"optimal (default): waypoint miss max {1e3 * allm.max():.3f} mm, p95 "
        f"{1e3 * np.percentile(allm, 95):.4f} mm; end speed max {max(end_speed):.2e} m/s"
    )
    console.print(
        f"optimal (Q=0): waypoint miss max {1e3 * allm0.max():.3f} mm, p95 "
        f"{1e3 * np.percentile(allm0, 95):.4f} mm"
    )


def _best_time(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _compile_time() -> tuple[float, float]:
    """Seconds of the first generate() in a fresh process: cold (empty numba cache), warm cache."""
    code = (
        "import time, numpy as np; t=time.perf_counter();"
        "from mission.traj import generate; from mission.types import Waypoints;"
        "generate(Waypoints(np.array([[0.,0,0],[1,1,-1]])));print(time.perf_counter()-t)"
    )
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for _ in range(2):
            res = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            out.append(float(res.stdout.strip()))
    return out[0], out[1]


def speed() -> None:
    rng = np.random.default_rng(7)
    table = Table(title="Speed, microseconds per step (best of repeats; 3 axes; same run)")
    for col in (
        "steps",
        "generate()",
        "Riccati core",
        "numpy 12-state Riccati",
        "banded KKT",
        "CubicSpline",
        "numpy/generate",
        "spline/generate",
        "solver",
    ):
        table.add_column(col, justify="right")
    for n_steps in (600, 6_000, 60_000):
        # 8 waypoints, a random walk flown at 2 m/s: equal segment times filling the horizon
        k = 8
        seg_t = n_steps * 0.01 / (k - 1)
        steps = rng.normal(size=(k - 1, 3))
        steps *= (2.0 * seg_t) / np.linalg.norm(steps, axis=1, keepdims=True)
        p = np.vstack((np.zeros(3), np.cumsum(steps, axis=0)))
        t = np.linspace(0.0, n_steps * 0.01, k)
        w = Waypoints(p, t)
        cfg = TrajConfig(h_s=0.01, mass_kg=1.5)
        generate(w, cfg)
        sched = make_schedule(w, cfg)
        prob = lq_problem(sched, cfg)
        reps = 20 if n_steps < 60_000 else 5
        t_gen = _best_time(lambda w=w, cfg=cfg: generate(w, cfg), reps)
        t_core = _best_time(lambda prob=prob: solve_riccati(prob), reps)
        t_np = _best_time(lambda prob=prob: solve_riccati_numpy_12(prob), 1 if n_steps > 600 else 3)
        t_band = _best_time(lambda prob=prob: solve_banded(prob), max(2, reps // 4))
        tt = np.arange(n_steps + 1) * 0.01

        def spline(sched=sched, tt=tt) -> None:
            s = scipy.interpolate.CubicSpline(sched.times_s, sched.positions_ned_m, axis=0)
            for nu in range(4):
                s(tt, nu)

        t_spl = _best_time(spline, reps)
        us = [x / n_steps * 1e6 for x in (t_gen, t_core, t_np, t_band, t_spl)]
        table.add_row(
            f"{n_steps:,}",
            *(f"{u:.3f}" for u in us),
            f"{t_np / t_gen:.0f}x",
            f"{t_spl / t_gen:.2f}x",
            generate(w, cfg).solver,
        )
    console.print(table)
    cold, warm = _compile_time()
    console.print(
        f"first generate() in a fresh process: {cold:.2f} s with an empty numba cache "
        f"(JIT compile), {warm:.2f} s with the cache (not included above)"
    )


def accuracy() -> None:
    """Riccati and banded KKT against the regularised sparse KKT oracle, as S/R grows."""
    from mission.traj.kkt import solve_sparse_oracle
    from mission.traj.riccati import cost

    rng = np.random.default_rng(11)
    table = Table(title="Accuracy vs S/R (6,000 steps, 8 waypoints): max relative state error")
    for col in ("Q diag", "S/R", "Riccati", "banded KKT", "Riccati cost rel. err", "max miss"):
        table.add_column(col, justify="right")
    p = rng.uniform(0.0, 20.0, (8, 3))
    w = Waypoints(p, np.linspace(0.0, 60.0, 8))
    for qd in (TrajWeights().q_diag, (0.0, 0.0, 0.0, 0.0)):
        for s in (1e4, 1e8, 1e12):
            cfg = TrajConfig(weights=TrajWeights(q_diag=qd, s=s, s_terminal=s))
            prob = lq_problem(make_schedule(w, cfg), cfg)
            xr, ur = solve_riccati(prob)
            xb, _ = solve_banded(prob)
            xo, uo = solve_sparse_oracle(prob, regularised=True)
            scale = np.abs(xo).max(axis=0)
            err_r = float(np.max(np.abs(xr - xo) / scale))
            err_b = float(np.max(np.abs(xb - xo) / scale))
            c_o = cost(prob, xo, uo)
            miss = np.abs(xo[prob.waypoint_indices, 0] - prob.waypoint_positions).max()
            table.add_row(
                str(tuple(qd)),
                f"{s:.0e}",
                f"{err_r:.1e}",
                f"{err_b:.1e}",
                f"{abs(cost(prob, xr, ur) - c_o) / c_o:.1e}",
                f"{miss:.1e} m",
            )
    console.print(table)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--q", type=str, default=None, help="Q diagonal p,v,a,j (default: TrajWeights)")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-quality", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="CI: 5 quality cases only (seconds)")
    args = ap.parse_args()
    if args.smoke:
        args.cases, args.skip_accuracy, args.skip_speed = 5, True, True
    weights = TrajWeights()
    if args.q:
        qd = tuple(float(x) for x in args.q.split(","))
        weights = replace(weights, q_diag=qd)  # type: ignore[arg-type]
    if not args.skip_quality:
        quality(args.cases, args.seed, weights)
    if not args.skip_accuracy:
        accuracy()
    if not args.skip_speed:
        speed()


if __name__ == "__main__":
    main()
