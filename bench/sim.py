"""Closed-loop simulator speed: steps/s and real-time factor at 200, 500 and 1000 Hz.

Run: ``.venv/bin/python bench/sim.py [--seconds 2] [--profile] [--compile]`` (``--smoke``: 0.1
simulated seconds, one repeat, for CI; the figures then mean nothing).

Rows, all measured in this run on the same 1 m helix reference (x500 airframe):

* ``numba track``: ``Vehicle.track`` (dynamics + eq. 25 + FTS attitude law + mixer, one compiled
  loop); the offline path.
* ``numba step()``: ``Vehicle.step(Setpoint)`` per step from Python, returning a ``TrueState``
  (what the real-time MAVLink vehicle calls).
* ``numba step_vector``: the per-step fast path without setpoint validation / state objects.
* ``plain numpy``: the very same step code with ``NUMBA_DISABLE_JIT=1`` (numpy on 3x3 arrays),
  in a subprocess; the baseline for the ratios.
* ``rotorpy``: RotorPy's ``Multirotor.step`` (solve_ivp per step) + its ``SE3Control`` on its
  hummingbird, if rotorpy is importable (``pip install rotorpy``; not a project dependency).

``--profile`` prints where the plain-numpy step spends its time (cProfile, top functions).
``--compile`` measures the numba first-call compile time with an empty cache (subprocess).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

# This file is named sim.py: drop its own directory from the path so `import sim` finds the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

RATES = (200.0, 500.0, 1000.0)


def _helix(rate: float, seconds: float) -> tuple[np.ndarray, ...]:
    t = np.arange(0.0, seconds + 1e-9, 1.0 / rate)
    w = 2 * np.pi / 4
    c, s = np.cos(w * t), np.sin(w * t)
    p = np.stack([c, s, -1.0 - 0.1 * t], 1)
    v = np.stack([-w * s, w * c, -0.1 + 0 * t], 1)
    a = np.stack([-w * w * c, -w * w * s, 0 * t], 1)
    return t, p, v, a


def _best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def _measure_rate(rate: float, seconds: float, repeats: int, modes: tuple[str, ...]) -> dict:
    from links.messages import Setpoint
    from sim.vehicle import Vehicle

    t, p, v, a = _helix(rate, seconds)
    veh = Vehicle("x500", rate_hz=rate)
    veh.track(t[:3], p[:3], v[:3], a[:3])  # compile / warm up
    sps = [Setpoint(0.0, p[k], v[k], a[k], 0.0) for k in range(t.size)]
    vecs = [veh.setpoint_vector(s) for s in sps]

    def run_track() -> int:
        return veh.track(t, p, v, a).t_s.size

    def run_step() -> int:
        veh.reset(p[0])
        for s in sps:
            veh.step(s)
        return len(sps)

    def run_vec() -> int:
        veh.reset(p[0])
        for s in vecs:
            veh.step_vector(s)
        return len(vecs)

    fns = {"track": run_track, "step": run_step, "step_vector": run_vec}
    return {m: _best_of(fns[m], repeats) for m in modes}


def measure_ours(
    seconds: float, repeats: int, modes: tuple[str, ...]
) -> dict[str, dict[str, float]]:
    """Seconds per step of our closed loop, per mode and rate."""
    out: dict[str, dict[str, float]] = {m: {} for m in modes}
    for rate in RATES:
        for m, val in _measure_rate(rate, seconds, repeats, modes).items():
            out[m][str(rate)] = val
    return out


def measure_rotorpy(seconds: float) -> dict[str, float] | str:
    """Seconds per closed-loop step of RotorPy (Multirotor.step + SE3Control.update)."""
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except Exception as err:  # any import failure means "not available"
        return f"not available ({type(err).__name__}: {err})"
    out = {}
    for rate in RATES:
        t, p, v, a = _helix(rate, min(seconds, 0.5))
        quad = Multirotor(quad_params)
        ctrl = SE3Control(quad_params)
        state = {
            "x": p[0].copy(),
            "v": np.zeros(3),
            "q": np.array([0.0, 0.0, 0.0, 1.0]),
            "w": np.zeros(3),
            "wind": np.zeros(3),
            "rotor_speeds": np.full(4, 1788.53),
        }
        t0 = time.perf_counter()
        for k in range(t.size):
            flat = {
                "x": p[k],
                "x_dot": v[k],
                "x_ddot": a[k],
                "x_dddot": np.zeros(3),
                "x_ddddot": np.zeros(3),
                "yaw": 0.0,
                "yaw_dot": 0.0,
            }
            control = ctrl.update(t[k], state, flat)
            state = quad.step(state, control, 1.0 / rate)
        out[str(rate)] = (time.perf_counter() - t0) / t.size
    return out


def _subprocess_numpy(seconds: float, profile: bool) -> dict:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    args = [sys.executable, __file__, "--worker", "--seconds", str(seconds)]
    if profile:
        args.append("--profile")
    res = subprocess.run(args, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _worker(seconds: float, profile: bool) -> None:
    """Runs with NUMBA_DISABLE_JIT=1: the plain-numpy execution of the same step."""
    result: dict = {"numpy": measure_ours(seconds, 1, ("track",))["track"]}
    if profile:
        import cProfile
        import pstats

        from sim.vehicle import Vehicle

        t, p, v, a = _helix(500.0, 1.0)
        veh = Vehicle("x500", rate_hz=500.0)
        prof = cProfile.Profile()
        prof.enable()
        veh.track(t, p, v, a)
        prof.disable()
        stats = pstats.Stats(prof)
        total = sum(v[2] for v in stats.stats.values())  # type: ignore[attr-defined]
        rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:10]  # type: ignore[attr-defined]
        result["profile"] = [
            (f"{k[2]} ({os.path.basename(k[0])})", v[2] / total, v[1]) for k, v in rows
        ]
    print(json.dumps(result))


def _compile_time() -> float:
    code = (
        "import time; t=time.perf_counter();"
        "import numpy as np; from sim.vehicle import Vehicle; from links.messages import Setpoint;"
        "v=Vehicle('x500', position_ned_m=(0,0,-1)); v.step(Setpoint.hold(np.array([0,0,-1.0])));"
        "t1=np.arange(0,0.1,0.01); v.track(t1, np.zeros((10,3))-[0,0,1]);"
        "print(time.perf_counter()-t)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        res = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
    return float(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per rate")
    ap.add_argument("--profile", action="store_true", help="profile the plain-numpy step")
    ap.add_argument("--compile", action="store_true", help="measure cold numba compile time")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--smoke", action="store_true", help="seconds-long run for CI")
    args = ap.parse_args()
    repeats = 5
    if args.smoke:
        args.seconds, repeats = 0.1, 1
    if args.worker:
        _worker(args.seconds, args.profile)
        return

    from rich.console import Console
    from rich.table import Table

    console = Console(width=150)
    with console.status("measuring numba paths..."):
        ours = measure_ours(args.seconds, repeats, ("track", "step", "step_vector"))
    with console.status("measuring plain numpy (same code, NUMBA_DISABLE_JIT=1)..."):
        np_res = _subprocess_numpy(min(args.seconds, 1.0), args.profile)
    with console.status("measuring rotorpy..."):
        rp = measure_rotorpy(args.seconds)
    rows: list[tuple[str, dict[str, float]]] = [
        ("numba track (compiled loop)", ours["track"]),
        ("numba step(Setpoint) -> TrueState", ours["step"]),
        ("numba step_vector", ours["step_vector"]),
        ("plain numpy (same code, no JIT)", np_res["numpy"]),
    ]
    if isinstance(rp, dict):
        rows.append(("rotorpy Multirotor.step + SE3Control", rp))
    table = Table(title=f"closed-loop step, x500, 1 m helix, {os.cpu_count()} CPUs")
    table.add_column("implementation")
    for rate in RATES:
        table.add_column(f"{rate:g} Hz: µs/step (steps/s)", justify="right")
        table.add_column("× real time", justify="right")
    table.add_column("speed-up vs numpy (500 Hz)", justify="right")
    base = np_res["numpy"][str(500.0)]
    for name, res in rows:
        cells = []
        for rate in RATES:
            s = res[str(rate)]
            cells += [f"{s * 1e6:.1f} ({1.0 / s:,.0f})", f"{1.0 / (s * rate):.0f}"]
        table.add_row(name, *cells, f"{base / res[str(500.0)]:.1f}")
    console.print(table)
    if not isinstance(rp, dict):
        console.print(f"rotorpy: {rp}")
    target = ours["track"][str(500.0)]
    verdict = "meets" if target <= 40e-6 else "MISSES"
    console.print(
        f"target >= 50x real time at 500 Hz (<= 40 µs/step): compiled loop {target * 1e6:.1f} µs "
        f"-> {verdict}; per-step API {ours['step'][str(500.0)] * 1e6:.1f} µs "
        f"= {ours['step'][str(500.0)] * 500 * 100:.1f} % of one core at 500 Hz"
    )
    if "profile" in np_res:
        prof = Table(title="where the plain-numpy step spends its time (cProfile, tottime)")
        prof.add_column("function")
        prof.add_column("share", justify="right")
        prof.add_column("calls", justify="right")
        for name, share, calls in np_res["profile"]:
            prof.add_row(name, f"{share * 100:.1f} %", str(calls))
        console.print(prof)
    if args.compile:
        with console.status("cold numba compile..."):
            console.print(f"numba cold compile + first step: {_compile_time():.1f} s")


if __name__ == "__main__":
    main()
