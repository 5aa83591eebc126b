"""Benchmark of the trajectory generator: peak thrust vs baselines and vs the convex limit, speed.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python bench/trajectory.py`` (about 10 minutes on the loaded
2-core machine: the SOCPs dominate); ``--smoke`` runs in seconds (CI). Options: ``--cases 200``
(per distribution), ``--seed 2027`` (A uses it, B ``seed + 1``; the peak objective's constants
were chosen on seeds 5 and 6, never on these), ``--cvx-cases 30``, ``--q 0,0,Qa,Qj`` (the snap
objective's Q), ``--skip-speed``, ``--skip-quality``, ``--skip-accuracy``.

Quality, on two held-out distributions (h = 0.01 s, 1.5 kg, terminal rest):
A: 4-12 waypoints uniform in a 20 m cube, times from distance at 2 m/s, segments >= 0.5 s;
B: indoor scale, 4-12 waypoints, segments 0.5-3 m in random directions at 1 m/s (>= 0.5 s).
For the default (``objective="peak"``): the fraction of cases whose peak thrust is <= the
clamped cubic spline's and <= the min-snap polynomial's (ties within 0.1 % count), and <= the
paper's snap objective's; its snap energy ``E = h sum ||u||^2`` and its F = int f dt relative
to the snap objective; waypoint miss and end speed. Then, on the first ``--cvx-cases`` of each
set, the peak excess over hover ``f_peak - m g`` divided by the convex minimum's: the lowest
peak of any trajectory of the chain through the same waypoints at the same samples (same start,
rest) with snap energy <= the default's, a second-order cone program the bench builds itself
(its own ZOH by ``expm``; cvxpy + Clarabel) -- for the default and, for reference, the snap
objective at its own energy.

Accuracy: the Riccati sweep and the banded KKT against the regularised sparse KKT oracle for
S/R = 1e4, 1e8, 1e12 (default Q and Q = 0), 6,000 steps.

Speed: microseconds per step of ``generate()`` with the peak objective (default; all its
solves) and with the snap objective, measured in the same run, of the Riccati core, against the
plain-numpy Riccati of the paper's 12-state form, the banded KKT and scipy ``CubicSpline``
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
import scipy.linalg  # noqa: E402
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
    """Distribution A: 4-12 waypoints uniform in a 20 m cube, times at 2 m/s, segments >= 0.5 s."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n_cases):
        k = int(rng.integers(4, 13))
        p = rng.uniform(0.0, 20.0, (k, 3))
        p[:, 2] -= 20.0  # NED: D in [-20, 0] (above ground)
        seg = np.maximum(np.linalg.norm(np.diff(p, axis=0), axis=1) / 2.0, 0.5)
        cases.append(Waypoints(p, np.concatenate(([0.0], np.cumsum(seg)))))
    return cases


def indoor_cases(n_cases: int, seed: int) -> list[Waypoints]:
    """Distribution B: indoor scale, 4-12 waypoints, segments 0.5-3 m in random directions at
    1 m/s (times = length / 1 m/s, at least 0.5 s), starting 1.5 m up."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n_cases):
        k = int(rng.integers(4, 13))
        d = rng.normal(size=(k - 1, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        length = rng.uniform(0.5, 3.0, k - 1)
        p = np.vstack((np.zeros(3), np.cumsum(d * length[:, None], axis=0)))
        p[:, 2] -= 1.5
        seg = np.maximum(length / 1.0, 0.5)
        cases.append(Waypoints(p, np.concatenate(([0.0], np.cumsum(seg)))))
    return cases


DISTRIBUTIONS = {
    "A (20 m cube, 2 m/s)": random_cases,
    "B (indoor, 0.5-3 m at 1 m/s)": indoor_cases,
}


def _zoh(h: float) -> tuple[np.ndarray, np.ndarray]:
    """The bench's own exact discretisation of the 4-integrator chain (expm of the augmented
    matrix; nothing of mission.traj.model)."""
    m = np.zeros((5, 5))
    m[:3, 1:4] = np.eye(3)
    m[3, 4] = 1.0
    e = scipy.linalg.expm(m * h)
    return e[:4, :4], e[:4, 4:]


def convex_min_peak(
    h: float,
    idx: np.ndarray,
    pos: np.ndarray,
    x0: np.ndarray,
    mass: float,
    g: float,
    energy: float,
    rest: bool,
) -> tuple[float, str]:
    """Lowest peak thrust ``max_i m ||a_i - g e3||`` of any trajectory of the chain through the
    waypoints (hard) at the same samples, same start (and rest), with ``h sum ||u||^2 <=
    energy``: a second-order cone program, cvxpy + Clarabel."""
    import cvxpy as cp

    n = int(idx[-1])
    ad, bd = _zoh(h)
    xs = [cp.Variable((4, n + 1)) for _ in range(3)]
    us = [cp.Variable((1, n)) for _ in range(3)]
    t = cp.Variable()
    cons = []
    for c in range(3):
        # rows divided by h keep the equality entries O(1) for Clarabel's equilibration
        cons += [(xs[c][:, 1:] - ad @ xs[c][:, :-1] - bd @ us[c]) / h == 0]
        cons += [xs[c][:, 0] == x0[:, c], xs[c][0, idx] == pos[:, c]]
        if rest:
            cons += [xs[c][1:, n] == 0]
    acc = cp.vstack([xs[0][2], xs[1][2], xs[2][2] - g])
    cons += [cp.norm(acc, 2, axis=0) <= t]
    cons += [cp.norm(cp.hstack(us), 2) <= np.sqrt(energy / h)]
    prob = cp.Problem(cp.Minimize(t), cons)
    try:
        prob.solve(solver=cp.CLARABEL, tol_gap_rel=1e-7, tol_gap_abs=1e-7, tol_feas=1e-7)
    except cp.error.SolverError:
        try:  # Clarabel stalls near the optimum on a few long, flat-peak cases: looser stop
            prob.solve(solver=cp.CLARABEL, tol_gap_rel=1e-5, tol_gap_abs=1e-5, tol_feas=1e-6)
        except cp.error.SolverError:
            return float("nan"), "failed"
    if t.value is None:
        return float("nan"), str(prob.status)
    return mass * float(t.value), str(prob.status)


def _energy(res) -> float:
    return float(res.config.h_s * np.sum(res.trajectory.snap_ned_m_s4[:-1] ** 2))


def quality(
    n_cases: int, seed: int, n_cvx: int, weights: TrajWeights, only: str | None = None
) -> None:
    """Peak objective vs the snap objective, clamped spline and min-snap polynomial, and vs the
    convex minimum at its own snap energy, on both distributions (seeds seed, seed + 1)."""
    summary = Table(
        title=f"Peak thrust on held-out sets ({n_cases} cases each; seeds {seed} / {seed + 1}; "
        "ties within 0.1 % count)"
    )
    for col in (
        "distribution",
        "<= clamped spline",
        "<= min-snap",
        "<= snap objective",
        "snap obj. <= clamped",
        "snap obj. <= min-snap",
        "median peak cut vs snap obj.",
        "E / E_snap obj. (median, max)",
        "F change vs snap obj. (median)",
        "max miss",
        "max end speed",
    ):
        summary.add_column(col, justify="right")
    ratio_table = Table(
        title=f"Peak excess over hover (f_peak - m g) / convex minimum at the same snap energy "
        f"(cvxpy + Clarabel SOCP, first {n_cvx} cases of each set)"
    )
    for col in ("distribution", "cases", "median", "p90", "max", "snap obj. median", "status"):
        ratio_table.add_column(col, justify="right")
    for d_i, (name, draw) in enumerate(DISTRIBUTIONS.items()):
        if only is not None and name[0] != only:
            continue
        speed = 2.0 if d_i == 0 else 1.0
        cfg = TrajConfig(h_s=0.01, mass_kg=1.5, speed_m_s=speed, weights=weights)
        cases = draw(n_cases, seed + d_i)
        rows = []
        ratios, ratios_snap, statuses = [], [], []
        for c_i, w in enumerate(track(cases, description=f"quality {name}", console=console)):
            r = generate(w, cfg)
            s = generate(w, cfg, objective="snap")
            cl = bl.cubic_spline(w, cfg, "clamped")
            ms = bl.min_snap(w, cfg)
            rows.append(
                (
                    r.peak_thrust_newton,
                    s.peak_thrust_newton,
                    cl.peak_thrust_newton,
                    ms.peak_thrust_newton,
                    _energy(r) / _energy(s),
                    r.energy_thrust_integral_ns / s.energy_thrust_integral_ns - 1.0,
                    r.max_miss_m,
                    r.end_speed_m_s,
                )
            )
            if c_i < n_cvx:
                sched = make_schedule(w, cfg)
                hover = cfg.mass_kg * cfg.gravity_m_s2
                args = (cfg.h_s, sched.indices, sched.positions_ned_m, sched.x0)
                f_min, status = convex_min_peak(
                    *args, cfg.mass_kg, cfg.gravity_m_s2, _energy(r), cfg.terminal_rest
                )
                statuses.append(status)
                if np.isfinite(f_min):
                    ratios.append((r.peak_thrust_newton - hover) / (f_min - hover))
                f_min_s, _ = convex_min_peak(
                    *args, cfg.mass_kg, cfg.gravity_m_s2, _energy(s), cfg.terminal_rest
                )
                if np.isfinite(f_min_s):
                    ratios_snap.append((s.peak_thrust_newton - hover) / (f_min_s - hover))
        a = np.asarray(rows)
        tie = 1.001
        summary.add_row(
            name,
            f"{100 * np.mean(a[:, 0] <= tie * a[:, 2]):.1f} %",
            f"{100 * np.mean(a[:, 0] <= tie * a[:, 3]):.1f} %",
            f"{100 * np.mean(a[:, 0] <= a[:, 1] * (1 + 1e-9)):.1f} %",
            f"{100 * np.mean(a[:, 1] <= tie * a[:, 2]):.1f} %",
            f"{100 * np.mean(a[:, 1] <= tie * a[:, 3]):.1f} %",
            f"{100 * np.median((a[:, 1] - a[:, 0]) / a[:, 1]):.2f} %",
            f"{np.median(a[:, 4]):.2f}, {a[:, 4].max():.3f}",
            f"{100 * np.median(a[:, 5]):+.2f} %",
            f"{1e3 * a[:, 6].max():.3f} mm",
            f"{a[:, 7].max():.1e} m/s",
        )
        if ratios:
            rr = np.asarray(ratios)
            ok = sum(st == "optimal" for st in statuses)
            ratio_table.add_row(
                name,
                str(rr.size),
                f"{np.median(rr):.3f} (target <= 1.3)",
                f"{np.percentile(rr, 90):.3f} (target <= 1.6)",
                f"{rr.max():.3f}",
                f"{np.median(ratios_snap):.3f}",
                f"{ok}/{len(statuses)} optimal, {len(statuses) - rr.size} failed",
            )
    console.print(summary)
    console.print(ratio_table)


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


def speed(sizes: tuple[int, ...] = (600, 6_000, 60_000), smoke: bool = False) -> None:
    rng = np.random.default_rng(7)
    table = Table(title="Speed, microseconds per step (best of repeats; 3 axes; same run)")
    for col in (
        "steps",
        "generate() peak (default)",
        "generate() snap",
        "peak/snap",
        "peak solves",
        "Riccati core",
        "numpy 12-state Riccati",
        "banded KKT",
        "CubicSpline",
        "numpy/snap",
        "solver",
    ):
        table.add_column(col, justify="right")
    for n_steps in sizes:
        # 8 waypoints, a random walk flown at 2 m/s: equal segment times filling the horizon
        k = 8
        seg_t = n_steps * 0.01 / (k - 1)
        steps = rng.normal(size=(k - 1, 3))
        steps *= (2.0 * seg_t) / np.linalg.norm(steps, axis=1, keepdims=True)
        p = np.vstack((np.zeros(3), np.cumsum(steps, axis=0)))
        t = np.linspace(0.0, n_steps * 0.01, k)
        w = Waypoints(p, t)
        cfg = TrajConfig(h_s=0.01, mass_kg=1.5)
        cfg_s = replace(cfg, objective="snap")
        res = generate(w, cfg)
        generate(w, cfg_s)
        sched = make_schedule(w, cfg_s)
        prob = lq_problem(sched, cfg_s)
        reps = 3 if smoke else (20 if n_steps < 60_000 else 5)
        t_peak = _best_time(lambda w=w, cfg=cfg: generate(w, cfg), reps)
        t_snap = _best_time(lambda w=w, cfg=cfg_s: generate(w, cfg), reps)
        t_core = _best_time(lambda prob=prob: solve_riccati(prob), reps)
        if smoke and n_steps > 600:
            t_np = float("nan")
        else:
            n_np = 1 if n_steps > 600 else 3
            t_np = _best_time(lambda prob=prob: solve_riccati_numpy_12(prob), n_np)
        t_band = _best_time(lambda prob=prob: solve_banded(prob), max(2, reps // 4))
        tt = np.arange(n_steps + 1) * 0.01

        def spline(sched=sched, tt=tt) -> None:
            s = scipy.interpolate.CubicSpline(sched.times_s, sched.positions_ned_m, axis=0)
            for nu in range(4):
                s(tt, nu)

        t_spl = _best_time(spline, reps)
        us = [x / n_steps * 1e6 for x in (t_peak, t_snap)]
        us2 = [x / n_steps * 1e6 for x in (t_core, t_np, t_band, t_spl)]
        iters = res.peak_trace.iterations if res.peak_trace is not None else 0
        table.add_row(
            f"{n_steps:,}",
            f"{us[0]:.3f} ({1e3 * t_peak:.1f} ms)",
            f"{us[1]:.3f} ({1e3 * t_snap:.1f} ms)",
            f"{t_peak / t_snap:.1f}x",
            str(iters),
            *(f"{u:.3f}" for u in us2),
            f"{t_np / t_snap:.0f}x" if np.isfinite(t_np) else "-",
            res.solver,
        )
    console.print(table)
    if smoke:
        return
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
    ap.add_argument("--cases", type=int, default=200, help="cases per distribution")
    ap.add_argument("--seed", type=int, default=2027, help="A uses seed, B seed + 1")
    ap.add_argument("--cvx-cases", type=int, default=30, help="cases per set with the SOCP")
    ap.add_argument("--q", type=str, default=None, help="Q diagonal p,v,a,j (default: TrajWeights)")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-quality", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="a few seconds: tiny sets, 600 steps")
    ap.add_argument("--dist", choices=("A", "B"), default=None, help="quality on one set only")
    args = ap.parse_args()
    weights = TrajWeights()
    if args.q:
        qd = tuple(float(x) for x in args.q.split(","))
        weights = replace(weights, q_diag=qd)  # type: ignore[arg-type]
    if args.smoke:
        quality(3, args.seed, 0, weights, "A")
        quality(3, args.seed, 1, weights, "B")
        speed((600, 6_000), smoke=True)
        return
    if not args.skip_quality:
        quality(args.cases, args.seed, args.cvx_cases, weights, args.dist)
    if not args.skip_accuracy:
        accuracy()
    if not args.skip_speed:
        speed()


if __name__ == "__main__":
    main()
