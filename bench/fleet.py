"""How many built-in vehicles keep real time at 500 Hz physics on this machine, flying at once.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python bench/fleet.py [--counts 1,2,5,10]
[--arch fleet,fleet2,threads,processes]``
(a few minutes; ``--smoke``: one vehicle of each architecture at 4x, for CI: the figures then
mean nothing about real time).

For each fleet size N and each architecture the bench starts N vehicles at ``--rate 500
--speed 1`` on private loopback ports and flies the same short offboard plan on all N at once
through :func:`mission.ground.fleet.fly_fleet` (one ground process, as ``uavmission fly A B ...
--udp`` does; the vehicle processes in a session of their own, as ``fly`` starts them, unless
``--same-session``). Architectures:

* ``fleet``: one ``uavmission sim --count N --processes 1`` process, N autopilots on one shared
  physics thread and one shared io thread (``sim.fleet``);
* ``fleet2``: ``uavmission sim --count N --processes 2``: the fleet split over two processes
  (one per core of this machine), each a ``sim.fleet`` scheduler over its half (what
  ``--count 10`` does by default on 2 cores);
* ``threads``: one ``uavmission sim --count N --scheduler vehicle`` process, N autopilots with
  2 threads each sharing one interpreter (the architecture before ``sim.fleet``, the baseline);
* ``processes``: N ``uavmission sim --instance i`` processes (what ``fly`` starts for a built-in
  fleet).

Per row, over all N vehicles:

* **speed**: simulated time / wall time of each vehicle, as it reports it when stopped
  (``achieved speed``, from its own start to the end of its physics thread); the physics thread
  drops debt it cannot catch up (``physics resyncs``), so a vehicle that falls behind shows < 1;
* **missed heartbeats**: gaps > 1.5 s between HEARTBEATs in the ground logs (PX4 sends 1 Hz);
* **setpoint p99**: the worst flight's p99 |period - 20 ms| of the ground's setpoint stream;
* **flights**: completed flights (a vehicle that fails its offboard-loss check fails its
  flight).

A row "keeps real time" if every flight completed, no heartbeat was missed, no physics resync
happened and the slowest vehicle ran at >= 0.99x. Baselines, measured in the same run: N = 1 of
the same architecture (the setpoint p99 against it), and ``threads`` at the same N (the slowest
vehicle's speed against it). **CPU vehicles/ground** is the CPU time of the vehicle process(es)
and of the ground (this process, every flight's thread) while the fleet flew, per wall second
(cores). The load average of the machine is printed with the table:
the machine is shared, and the figures depend on it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

# This file sits beside bench/sim.py: keep `import sim` resolving to the package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

UAVMISSION = [sys.executable, "-m", "mission"]
ARCHS = ("fleet", "fleet2", "threads", "processes")
_STOPPED = re.compile(
    r"(?:sysid (\d+): )?stopped at sim time [\d.]+ s after [\d.]+ s wall "
    r"\(achieved speed ([\d.]+)\);.* (\d+) physics resyncs"
)


def _short_plan(path: Path) -> Path:
    """Three waypoints 1 m above home, ~4 s of optimal trajectory (the tests' short plan)."""
    from mission.files.planjson import document_from_result, write_plan
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    wps = np.array([[0.0, 0.0, -1.0], [1.5, 0.5, -1.2], [2.5, 0.0, -1.0]])
    config = TrajConfig(speed_m_s=1.5, accel_m_s2=1.5)
    res = generate(Waypoints(wps), config)
    return write_plan(path, document_from_result(Waypoints(wps), config, res))


def _free_block(n: int) -> int:
    for _ in range(500):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n > 65535:
            continue
        socks = []
        try:
            for p in range(base, base + n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError("no block of free UDP ports")


def _heartbeat_gaps(log: Path, speed: float) -> tuple[int, int]:
    """(heartbeats, gaps > 1.5 s of wall time) in a ground log (log time: the vehicle's clock,
    ``speed`` times the wall clock; the vehicle's streams are paced on the wall clock)."""
    from links.logread import open_log

    t = [m.log_time_ns / 1e9 for m in open_log(log).iter_messages(topics=["/mavlink/HEARTBEAT"])]
    gaps = np.diff(np.asarray(t)) if len(t) > 1 else np.zeros(0)
    return len(t), int(np.sum(gaps > 1.5 * speed))


def _start(
    arch: str, n: int, base: int, speed: float, rate: float, out: Path, own_session: bool
) -> list:
    common = ["--gcs", "none", "--bind", "127.0.0.1:0", "--path", "builtin"]
    common += ["--speed", f"{speed:g}", "--rate", f"{rate:g}", "--duration", "900"]
    if arch in ("fleet", "fleet2", "threads"):
        common += ["--scheduler", "vehicle" if arch == "threads" else "fleet"]
        common += ["--processes", str(min(2, n) if arch == "fleet2" else 1)]
        cmds = [[*UAVMISSION, "sim", "--count", str(n), "--udp", f"127.0.0.1:{base}", *common]]
    else:
        cmds = [
            [*UAVMISSION, "sim", "--instance", str(i), "--udp", f"127.0.0.1:{base + i}", *common]
            for i in range(n)
        ]
    procs = []
    for k, cmd in enumerate(cmds):
        err = open(out / f"sim-{arch}-{n}-{k}.err", "w+")
        # A session of its own, as ``fly`` starts its built-in vehicles (and as a vehicle started
        # from another terminal runs): with the kernel's autogroup scheduler CPU is shared per
        # session, and the vehicles then do not split one share with this ground process.
        p = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=err, text=True, start_new_session=own_session
        )
        procs.append((p, err))
    return procs


def _wait_ready(procs: list, timeout_s: float) -> None:
    """Wait for each process's final ``ready`` line."""
    deadline = time.monotonic() + timeout_s
    for p, _err in procs:
        while True:
            line = p.stdout.readline()
            if not line:
                raise RuntimeError(f"a vehicle process exited early (code {p.poll()})")
            if line.startswith("ready"):
                break
            if time.monotonic() > deadline:
                raise RuntimeError("vehicles not ready in time")


_FLEET = re.compile(r"longest pass ([\d.]+) ms, longest oversleep ([\d.]+) ms")


def _cpu_s(pid: int) -> float:
    """CPU time (user + system) a process and its live children used so far, from /proc
    (Linux; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return float("nan")
    own = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return own + sum(_cpu_s(int(k)) for k in kids)


def _stop(procs: list) -> tuple[list[float], int, list[float]]:
    """Stop the vehicles; (achieved speed of each vehicle, physics resyncs in all, the fleet
    scheduler's longest physics pass and oversleep in ms, NaN without one)."""
    for p, _err in procs:
        p.send_signal(signal.SIGINT)
    speeds, resyncs, fleet = [], 0, [float("nan"), float("nan")]
    for p, err in procs:
        p.wait(timeout=30)
        err.seek(0)
        text = err.read()
        for m in _STOPPED.finditer(text):
            speeds.append(float(m.group(2)))
            resyncs += int(m.group(3))
        for m in _FLEET.finditer(text):
            fleet = [
                float(np.fmax(fleet[0], float(m.group(1)))),
                float(np.fmax(fleet[1], float(m.group(2)))),
            ]
        err.close()
    return speeds, resyncs, fleet


def run_row(
    arch: str, n: int, speed: float, rate: float, plan: Path, out: Path, own_session: bool = True
) -> dict:
    from links.transport import UdpEndpoint
    from mission.commands.fly import _load_plan
    from mission.ground import FlightOptions
    from mission.ground.fleet import FleetFlight, fly_fleet

    base = _free_block(n)
    endpoints = [UdpEndpoint.open(f"udpin://127.0.0.1:{base + i}") for i in range(n)]
    procs = _start(arch, n, base, speed, rate, out, own_session)
    try:
        _wait_ready(procs, 120.0 + 15.0 * n)
        fp = _load_plan(plan)
        flights = [
            FleetFlight(
                f"udpin://127.0.0.1:{base + i}",
                fp,
                out / f"{arch}-{n}-v{i + 1}.mcap",
                f"v{i + 1}",
                endpoint=endpoints[i],
            )
            for i in range(n)
        ]
        t0 = time.monotonic()
        cpu0 = sum(_cpu_s(p.pid) for p, _err in procs)
        ground0 = time.process_time()
        results = fly_fleet(flights, FlightOptions(clock_rate=speed, log_sent=False))
        wall = time.monotonic() - t0
        cpu = sum(_cpu_s(p.pid) for p, _err in procs) - cpu0
        ground_cpu = time.process_time() - ground0
    finally:
        speeds, resyncs, fleet_ms = _stop(procs)
    hb = [_heartbeat_gaps(f.log_path, speed) for f in flights]
    p99 = [r.summary.setpoint_period_p99_error_ms for r in results if r.summary is not None]
    row = {
        "arch": arch,
        "n": n,
        "completed": sum(r.ok for r in results),
        "errors": [r.error for r in results if r.error],
        "speed_min": min(speeds) if speeds else float("nan"),
        "speed_mean": float(np.mean(speeds)) if speeds else float("nan"),
        "heartbeats": sum(h[0] for h in hb),
        "missed_heartbeats": sum(h[1] for h in hb),
        "resyncs": resyncs,
        "setpoint_p99_ms": max(p99) if p99 else float("nan"),
        "fleet_wall_s": wall,
        # CPU of the vehicle process(es) while the fleet flew, in cores (1.0 = one core busy).
        "vehicle_cpu_cores": cpu / wall if wall > 0 else float("nan"),
        # Per vehicle-second of simulated flight [ms]: what holds under load (the cores above
        # are what the machine gave; a starved fleet also flies fewer vehicle-seconds).
        "vehicle_cpu_ms_per_vehicle_s": (
            1e3 * cpu / (n * wall * float(np.mean(speeds))) if wall > 0 and speeds else float("nan")
        ),
        # The same for the ground (this process: every flight's thread).
        "ground_cpu_cores": ground_cpu / wall if wall > 0 else float("nan"),
        # sim.fleet only: its longest physics pass over all vehicles and its longest oversleep.
        "fleet_longest_pass_ms": fleet_ms[0],
        "fleet_longest_oversleep_ms": fleet_ms[1],
    }
    row["real_time"] = bool(
        row["completed"] == n
        and row["missed_heartbeats"] == 0
        and row["resyncs"] == 0
        and min(speeds, default=0.0) >= 0.99 * speed
    )
    return row


def idle_row(arch: str, n: int, rate: float, seconds: float, out: Path) -> dict:
    """CPU of N vehicles standing on the ground (streams and physics only, no flight): the cost
    of an architecture itself, much less dependent on the machine's load than a flight row."""
    base = _free_block(n)
    socks = []
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        socks.append(s)
    procs = _start(arch, n, base, 1.0, rate, out, True)
    received = 0
    try:
        _wait_ready(procs, 120.0 + 15.0 * n)
        time.sleep(1.0)
        cpu0, t0 = sum(_cpu_s(p.pid) for p, _err in procs), time.monotonic()
        while time.monotonic() - t0 < seconds:
            for s in socks:
                with contextlib.suppress(BlockingIOError):
                    while True:
                        s.recv(65535)
                        received += 1
            time.sleep(0.05)
        wall = time.monotonic() - t0
        cpu = sum(_cpu_s(p.pid) for p, _err in procs) - cpu0
    finally:
        speeds, resyncs, _ = _stop(procs)
        for s in socks:
            s.close()
    return {
        "arch": arch,
        "n": n,
        "vehicle_cpu_cores": cpu / wall,
        "messages_per_s": received / wall,
        "speed_min": min(speeds) if speeds else float("nan"),
        "resyncs": resyncs,
        "load_1min": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="1,2,5,10", help="fleet sizes, comma-separated")
    ap.add_argument(
        "--arch",
        default=",".join(ARCHS),
        help=f"architectures, comma-separated: {', '.join(ARCHS)}",
    )
    ap.add_argument("--rate", type=float, default=500.0, help="physics rate, Hz")
    ap.add_argument("--smoke", action="store_true", help="one vehicle per architecture at 4x")
    ap.add_argument(
        "--same-session",
        action="store_true",
        help="start the vehicles in this process's session (they then share its CPU share "
        "under autogroup; the default gives them their own, as fly does)",
    )
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    ap.add_argument(
        "--idle",
        type=float,
        default=0.0,
        metavar="S",
        help="instead of flights: CPU of each fleet standing on the ground for S seconds",
    )
    args = ap.parse_args()
    counts = [1] if args.smoke else [int(c) for c in args.counts.split(",")]
    speed = 4.0 if args.smoke else 1.0
    archs = [a.strip() for a in args.arch.split(",") if a.strip()]
    bad = [a for a in archs if a not in ARCHS]
    if bad or not archs:
        ap.error(f"--arch: unknown architecture(s) {bad}; use {', '.join(ARCHS)}")
    console = Console(width=150)
    load_before = os.getloadavg()
    if args.idle > 0:
        _idle_table(console, archs, counts, args, load_before)
        return
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        out = Path(tmp)
        plan = _short_plan(out / "short.json")
        for n in counts:
            for arch in archs:
                console.print(f"[dim]{arch} N={n}: starting ...[/]")
                row = run_row(arch, n, speed, args.rate, plan, out, not args.same_session)
                row["load_1min"] = os.getloadavg()[0]
                rows.append(row)
                console.print(
                    f"[dim]{arch} N={n}: {row['completed']}/{n} flights, speed min "
                    f"{row['speed_min']:.3f}, missed hb {row['missed_heartbeats']}, resyncs "
                    f"{row['resyncs']}, setpoint p99 {row['setpoint_p99_ms']:.2f} ms, load "
                    f"{row['load_1min']:.2f}, CPU {row['vehicle_cpu_cores']:.2f}/"
                    f"{row['ground_cpu_cores']:.2f} cores ("
                    f"{row['vehicle_cpu_ms_per_vehicle_s']:.1f} ms per vehicle-s), fleet longest "
                    "pass/oversleep "
                    f"{row['fleet_longest_pass_ms']:.1f}/{row['fleet_longest_oversleep_ms']:.1f}"
                    " ms[/]"
                )
    base = {r["arch"]: r for r in rows if r["n"] == min(counts)}
    table = Table(
        title=f"Fleet at {args.rate:g} Hz physics, speed {speed:g}, vehicles in "
        f"{'the bench' if args.same_session else 'their own'} session (load average before "
        f"{load_before[0]:.2f}/{load_before[1]:.2f}/{load_before[2]:.2f}, "
        f"{os.cpu_count()} CPUs)"
    )
    for col in (
        "arch",
        "N",
        "flights ok",
        "speed min/mean",
        "missed hb",
        "resyncs",
        "setpoint p99 [ms]",
        "p99 vs N=1",
        "CPU vehicles/ground [cores]",
        "vehicle CPU per vehicle-s [ms]",
        "speed min vs threads",
        "load 1 min",
        "real time",
    ):
        table.add_column(col, justify="right")
    threads_at = {r["n"]: r for r in rows if r["arch"] == "threads"}
    for r in rows:
        b = base[r["arch"]]["setpoint_p99_ms"]
        t = threads_at.get(r["n"])
        vs_threads = (
            f"{r['speed_min'] / t['speed_min']:.3f}x"
            if t is not None and t is not r and t["speed_min"] > 0
            else "-"
        )
        table.add_row(
            r["arch"],
            str(r["n"]),
            f"{r['completed']}/{r['n']}",
            f"{r['speed_min']:.3f}/{r['speed_mean']:.3f}",
            str(r["missed_heartbeats"]),
            str(r["resyncs"]),
            f"{r['setpoint_p99_ms']:.2f}",
            f"{r['setpoint_p99_ms'] / b:.2f}x" if b > 0 else "-",
            f"{r['vehicle_cpu_cores']:.2f}/{r['ground_cpu_cores']:.2f}",
            f"{r['vehicle_cpu_ms_per_vehicle_s']:.1f}",
            vs_threads,
            f"{r['load_1min']:.2f}",
            "yes" if r["real_time"] else "NO",
        )
    console.print(table)
    for r in rows:
        for e in r["errors"]:
            console.print(f"[yellow]{r['arch']} N={r['n']}: {e}[/]")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


def _idle_table(console: Console, archs: list, counts: list, args: Any, load: tuple) -> None:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        for n in counts:
            for arch in archs:
                rows.append(idle_row(arch, n, args.rate, args.idle, Path(tmp)))
                r = rows[-1]
                console.print(
                    f"[dim]{arch} N={n} idle: {r['vehicle_cpu_cores']:.3f} cores, "
                    f"{r['messages_per_s']:.0f} messages/s, load {r['load_1min']:.2f}[/]"
                )
    table = Table(
        title=f"Fleets standing on the ground, {args.rate:g} Hz physics, {args.idle:g} s each "
        f"(load average before {load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f}, "
        f"{os.cpu_count()} CPUs)"
    )
    for col in (
        "arch",
        "N",
        "CPU [cores]",
        "per vehicle [ms/s]",
        "vs threads",
        "messages/s",
        "speed min",
        "resyncs",
        "load 1 min",
    ):
        table.add_column(col, justify="right")
    threads_at = {r["n"]: r for r in rows if r["arch"] == "threads"}
    for r in rows:
        t = threads_at.get(r["n"])
        table.add_row(
            r["arch"],
            str(r["n"]),
            f"{r['vehicle_cpu_cores']:.3f}",
            f"{1e3 * r['vehicle_cpu_cores'] / r['n']:.1f}",
            f"{r['vehicle_cpu_cores'] / t['vehicle_cpu_cores']:.2f}x" if t else "-",
            f"{r['messages_per_s']:.0f}",
            f"{r['speed_min']:.3f}",
            str(r["resyncs"]),
            f"{r['load_1min']:.2f}",
        )
    console.print(table)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
