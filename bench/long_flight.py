"""Benchmark: a long offboard flight (a lawnmower survey), the built-in vehicle at a speed factor.

Run: ``.venv/bin/python bench/long_flight.py --speed 10`` (a one-hour survey: 6 minutes of
wall time if the vehicle keeps 10x, about 25 on a loaded 2-core machine where it keeps ~2.5x);
``--smoke``: a 2-leg survey at speed 4 (about a minute); ``--legs N --speed K`` in between.

``uavmission plan`` plans the survey (``bench/plan_scale.py``'s generator, 400 m legs 20 m apart
at 30 m, ``plan --speed 5``); this process then flies it as ``uavmission fly PLAN --udp --speed
K`` does (``mission.ground.fly``, the built-in vehicle as a child process), after setting the
vehicle's BAT1_CAPACITY to ``--battery-mah`` (25 Ah: the default 5 Ah is empty after ~21
minutes, and the vehicle falls). Sampled every second from /proc: the vehicle's CPU share and
RSS, and the ground's (this process's) RSS. Reported: outcome and tracking (fly's summary),
the vehicle's CPU and memory, **RSS growth after warm-up** (last sample vs the sample at 20 %
of the flight; target <= 10 %), **missed heartbeats** (gaps between received HEARTBEATs over
1.5 s of vehicle time, from the ground log), and whether both logs close intact (the official
MCAP reader, summary and CRCs). Baseline: the warm-up sample of each process (ratios).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(REPO))
os.environ.setdefault("OMP_NUM_THREADS", "1")
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

PY = sys.executable


def _survey_waypoints(*args: float, **kw: float) -> list[list[float]]:
    """``bench/plan_scale.py``'s generator (loaded by path: bench/links.py would shadow links)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("plan_scale", REPO / "bench" / "plan_scale.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.survey_waypoints(*args, **kw)
TICK = os.sysconf("SC_CLK_TCK")


def _proc(pid: int) -> tuple[float, float] | None:
    """(CPU seconds, RSS MB) of ``pid``, None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        cpu = (int(stat[11]) + int(stat[12])) / TICK
        rss = next(
            int(line.split()[1]) / 1024
            for line in Path(f"/proc/{pid}/status").read_text().splitlines()
            if line.startswith("VmRSS:")
        )
        return cpu, rss
    except (OSError, StopIteration, IndexError):
        return None


def _heartbeat_gaps(log: Path) -> tuple[int, float, bool]:
    """(missed heartbeats, largest gap in vehicle s, log intact) from the ground log."""
    from mcap.reader import make_reader

    times: list[float] = []
    t_boot = None
    try:
        with open(log, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            reader.get_summary()
            for _s, ch, m in reader.iter_messages(
                topics=["/mavlink/HEARTBEAT", "/mavlink/LOCAL_POSITION_NED"]
            ):
                if ch.topic.endswith("LOCAL_POSITION_NED"):
                    t_boot = json.loads(m.data)["time_boot_ms"] * 1e-3
                elif t_boot is not None:
                    times.append(t_boot)  # the vehicle time a heartbeat arrived at
        intact = True
    except Exception:  # a truncated or corrupt log is what this measures
        intact = False
    gaps = [b - a for a, b in itertools.pairwise(times)]
    missed = sum(int(g // 1.0) - 1 for g in gaps if g > 1.5)
    return missed, max(gaps, default=float("nan")), intact


def _fly(plan: Path, log: Path, speed: float, battery_mah: float, result: dict) -> None:
    """``uavmission fly PLAN --udp --speed K`` in this process (the ground whose RSS is
    sampled), after one PARAM_SET: BAT1_CAPACITY ``battery_mah`` (the default 5 Ah lasts
    ~20 minutes of flight; an hour on it ends with the battery empty and the vehicle falling)."""
    from links.codec import MavlinkCodec, mavlink
    from links.transport import UdpEndpoint
    from mission.commands.fly import BuiltinVehicle, _load_plan
    from mission.errors import FlightError
    from mission.ground import FlightOptions, fly

    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    vehicle = BuiltinVehicle(ep.local_address[1], speed, plan, log.parent, log.stem)
    result["vehicle_pid"] = vehicle.proc.pid
    codec = MavlinkCodec(245, 190)
    try:
        deadline = time.monotonic() + 120.0
        acked = False
        while not acked and time.monotonic() < deadline:
            got = ep.recv(timeout_s=0.2)
            if got is None:
                continue
            for msg in ep.decode(codec, got[0]):
                if msg.get_type() == "HEARTBEAT":
                    ep.send(codec.encode(codec.mav.param_set_encode(
                        1, 1, b"BAT1_CAPACITY", battery_mah, mavlink.MAV_PARAM_TYPE_REAL32)))
                elif msg.get_type() == "PARAM_VALUE" and msg.param_id == "BAT1_CAPACITY":
                    acked = abs(msg.param_value - battery_mah) < 1.0
        lines: list[str] = []
        try:
            s = fly(f"udpin://127.0.0.1:{ep.local_address[1]}", _load_plan(plan), log,
                    FlightOptions(clock_rate=speed, status=False), endpoint=ep,
                    on_summary=lambda x: lines.extend(x.lines()))  # fmt: skip
            del s
        except FlightError as err:
            lines.append(f"error: {err}")
        result["out"] = "\n".join(lines)
    finally:
        vehicle.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="2 legs at speed 4")
    ap.add_argument("--legs", type=int, default=41, help="survey legs (41: about one hour)")
    ap.add_argument("--speed", type=float, default=20.0, help="built-in vehicle speed factor")
    ap.add_argument("--battery-mah", type=float, default=25000.0,
                    help="BAT1_CAPACITY set first (an hour needs ~20 Ah)")  # fmt: skip
    args = ap.parse_args()
    legs, speed = (2, 4.0) if args.smoke else (args.legs, args.speed)
    work = Path(tempfile.mkdtemp(prefix="long-flight-"))
    wps = _survey_waypoints(400.0 if not args.smoke else 60.0, 20.0 * (legs - 1), 20.0,
                           alt_m=30.0 if not args.smoke else 5.0)  # fmt: skip
    (work / "wps.json").write_text(json.dumps({"waypoints": wps}))
    plan = work / "survey.json"
    subprocess.run(
        [PY, "-m", "mission", "plan", "--waypoints", str(work / "wps.json"), "--speed", "5",
         "--out", str(plan)],
        check=True, capture_output=True, cwd=work,
    )  # fmt: skip
    from mission.files.planjson import read_plan

    duration = read_plan(plan, baselines=False).trajectory.duration_s
    console = Console()
    console.print(f"survey: {legs} legs, {duration / 60:.1f} min of trajectory, speed {speed:g}")
    log = work / "flight.mcap"
    t0 = time.monotonic()
    # (wall s, vehicle CPU s, vehicle MB, ground MB): this process is the ground station.
    samples: list[tuple[float, float, float, float]] = []
    result: dict[str, object] = {}
    flight = threading.Thread(
        target=_fly, args=(plan, log, speed, args.battery_mah, result), daemon=True
    )
    flight.start()
    while flight.is_alive():
        time.sleep(1.0)
        g = _proc(os.getpid())
        vpid = result.get("vehicle_pid")
        v = _proc(vpid) if isinstance(vpid, int) else None
        if g and v:
            samples.append((time.monotonic() - t0, v[0], v[1], g[1]))
    out = str(result.get("out", ""))
    returncode = 0 if out.startswith("outcome: completed") else 1
    wall = time.monotonic() - t0
    missed, gap, intact = _heartbeat_gaps(log)
    vlog = work / "flight-vehicle.mcap"
    _m, _g, v_intact = _heartbeat_gaps(vlog) if vlog.exists() else (0, 0.0, False)
    t = Table(title=f"long flight: {duration / 60:.1f} min survey at speed {speed:g}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_column("vs warm-up", justify="right")
    outcome = next((ln for ln in out.splitlines() if ln.startswith("outcome")), out[-200:])
    track = next((ln for ln in out.splitlines() if ln.startswith("tracking")), "")
    t.add_row("outcome", outcome, "")
    t.add_row("tracking", track.replace("tracking error (vs plan, vehicle clock): ", ""), "")
    t.add_row("wall s", f"{wall:.0f}", "")
    if len(samples) >= 5:
        warm = samples[len(samples) // 5]
        last = samples[-1]
        cpu_share = (last[1] - warm[1]) / max(last[0] - warm[0], 1e-9)
        t.add_row("vehicle CPU (share of a core)", f"{cpu_share:.2f}", "")
        t.add_row("vehicle RSS MB", f"{last[2]:.0f}", f"{last[2] / warm[2]:.3f}x")
        t.add_row("ground RSS MB", f"{last[3]:.0f}", f"{last[3] / warm[3]:.3f}x")
        peak_v, peak_g = max(s[2] for s in samples), max(s[3] for s in samples)
        t.add_row("peak RSS MB (vehicle / ground)", f"{peak_v:.0f} / {peak_g:.0f}", "")
    t.add_row("missed heartbeats (gap > 1.5 s)", str(missed), f"largest gap {gap:.2f} s")
    t.add_row("logs intact (ground / vehicle)", f"{intact} / {v_intact}", "")
    console.print(t)
    if returncode != 0:
        console.print(out[-2000:])
        raise SystemExit(1)


if __name__ == "__main__":
    main()
