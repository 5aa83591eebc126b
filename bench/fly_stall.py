"""Benchmark: tracking through a stall of the vehicle or of the ground, at a speed factor.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python bench/fly_stall.py [--speed 10] [--stall 6]
[--who vehicle,ground] [--repeats 1] [--base main]``; ``--smoke``: one 1.5 s vehicle stall at
speed 10, this tree only (about 20 s).

Issue 12's one-hour survey at ``--speed 10`` tracked at 0.18 m RMS but 7.9 m max: twice the
built-in vehicle stood still for 3.2-3.5 wall s (a flush of its own log waited for the disk),
``fly`` streamed on, and the vehicle took the queued setpoints, up to 1.35 s ahead of its clock,
as if they were meant for their arrival. This bench reproduces that on purpose: ``fly`` flies a
20 m square (5 m/s, about 15 s of trajectory) against the built-in vehicle over UDP, and
``--stall`` wall seconds after the trajectory starts plus 0.3 s the vehicle process (``who
vehicle``) or this process, the ground (``who ground``), is stopped with SIGSTOP and resumed
with SIGCONT ``--stall`` s later (the ground's stall: ``--ground-stall``, 0.3 s by default).

Each flight runs in a worker process on the code of its tree (this one, and ``--base REF``
exported with ``git archive``; the built-in vehicle, a child of the worker, runs the same
tree). Reported per tree and stall: outcome, tracking RMS and max (``fly``'s own summary: each
LOCAL_POSITION_NED against the plan at its ``time_boot_ms``), and the ratio of this tree's
figures to the base's in the same run. A row without a stall is the reference.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
os.environ.setdefault("OMP_NUM_THREADS", "1")


def export_tree(ref: str, into: Path) -> Path | None:
    """The packages of revision ``ref`` (``git archive``), or None when git cannot give it."""
    try:
        data = subprocess.run(
            ["git", "-C", str(REPO), "archive", ref, "links", "mission", "sim"],
            capture_output=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    into.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=data, check=True)
    return into


def worker(speed: float, who: str, stall: float, out: Path) -> None:
    """One flight on the tree first on ``sys.path``; prints one json line of its figures."""
    import time

    import numpy as np

    from links.transport import UdpEndpoint
    from mission.commands.fly import BuiltinVehicle, _load_plan
    from mission.errors import FlightError
    from mission.files.planjson import document_from_result, write_plan
    from mission.ground import FlightOptions, fly
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    out.mkdir(parents=True, exist_ok=True)
    wps = np.array([[0.0, 0.0, -3.0], [20.0, 0.0, -3.0], [20.0, 20.0, -3.0], [0.0, 20.0, -3.0]])
    cfg = TrajConfig(speed_m_s=5.0, accel_m_s2=2.0)
    doc = document_from_result(Waypoints(wps), cfg, generate(Waypoints(wps), cfg))
    plan = write_plan(out / "plan.json", doc)
    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    vehicle = BuiltinVehicle(ep.local_address[1], speed, plan, out, "vehicle")
    target = vehicle.proc.pid if who == "vehicle" else os.getpid()

    def on_phase(phase: str) -> None:
        if phase != "trajectory" or stall <= 0:
            return
        # A separate process sends both signals: a stopped ground cannot resume itself.
        subprocess.Popen(["sh", "-c", f"sleep 0.3; kill -STOP {target}; sleep {stall}; "
                          f"kill -CONT {target}"])  # fmt: skip

    lines: list[str] = []
    t0 = time.monotonic()
    try:
        fly(f"udpin://127.0.0.1:{ep.local_address[1]}", _load_plan(plan), out / "ground.mcap",
            FlightOptions(clock_rate=speed, status=False), endpoint=ep, startup_allowance_s=60.0,
            on_summary=lambda s: lines.extend(s.lines()), on_phase=on_phase)  # fmt: skip
    except FlightError as err:
        lines.append(f"error: {err}")
    finally:
        vehicle.stop()
    text = "\n".join(lines)
    m = re.search(r"RMS ([0-9.]+) m, max ([0-9.]+) m", text)
    print(json.dumps({
        "completed": "outcome: completed" in text,
        "rms_m": float(m.group(1)) if m else float("nan"),
        "max_m": float(m.group(2)) if m else float("nan"),
        "wall_s": time.monotonic() - t0,
        "error": next((ln for ln in lines if ln.startswith("error")), ""),
    }))  # fmt: skip


def run(tree: Path, speed: float, who: str, stall: float, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [PY, str(Path(__file__).resolve()), "--worker", f"{speed}", who, f"{stall}", str(out)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    for line in reversed(res.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    return {"completed": False, "rms_m": float("nan"), "max_m": float("nan"), "wall_s": 0.0,
            "error": (res.stderr or res.stdout)[-300:]}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=10.0)
    ap.add_argument("--stall", type=float, default=6.0, help="vehicle stall [wall s]")
    ap.add_argument("--ground-stall", type=float, default=0.3, help="ground stall [wall s]")
    ap.add_argument("--who", default="vehicle,ground", help="what is stalled: vehicle, ground")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--base", default="main", help="previous implementation: a git revision")
    ap.add_argument("--smoke", action="store_true", help="one 1.5 s vehicle stall, this tree")
    ap.add_argument("--worker", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        sys.path.insert(0, os.environ.get("PYTHONPATH", str(REPO)))
        worker(float(args.worker[0]), args.worker[1], float(args.worker[2]), Path(args.worker[3]))
        return
    from rich.console import Console
    from rich.table import Table

    whos = ["vehicle"] if args.smoke else [w for w in args.who.split(",") if w]
    stalls = {"vehicle": 1.5 if args.smoke else args.stall, "ground": args.ground_stall}
    with tempfile.TemporaryDirectory(prefix="fly-stall-") as tmp:
        trees: list[tuple[str, Path]] = [("this", REPO)]
        if not args.smoke:
            base = export_tree(args.base, Path(tmp, "base"))
            if base is None:
                print(f"note: cannot export {args.base!r}: no base rows", file=sys.stderr)
            else:
                trees.append((args.base, base))
        cases = [("none", 0.0)] + [(w, stalls[w]) for w in whos]
        t = Table(title=f"fly through a stall at --speed {args.speed:g} (load "
                  f"{os.getloadavg()[0]:.1f})")  # fmt: skip
        for col in ("stalled", "tree", "completed", "RMS m", "max m", "wall s", "max vs base"):
            t.add_column(col, justify="right")
        failed = False
        for who, stall in cases:
            figures: dict[str, list[dict]] = {}
            for name, tree in trees:
                for k in range(args.repeats):
                    out = Path(tmp, f"{who}-{name}-{k}")
                    figures.setdefault(name, []).append(run(tree, args.speed, who, stall, out))
            base_max = max((r["max_m"] for r in figures.get(args.base, [])), default=None)
            for name, rows in figures.items():
                for r in rows:
                    ratio = f"{r['max_m'] / base_max:.3f}" if base_max and name == "this" else ""
                    t.add_row(f"{who} {stall:g} s" if stall else "none", name,
                              "yes" if r["completed"] else f"no {r['error'][:60]}",
                              f"{r['rms_m']:.3f}", f"{r['max_m']:.3f}", f"{r['wall_s']:.0f}",
                              ratio)  # fmt: skip
                    failed |= name == "this" and not r["completed"]
        Console().print(t)
        print(f"load after: {os.getloadavg()[0]:.1f}")
    if failed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
