"""Benchmark of the built-in vehicle on MAVLink (``uavmission sim``), as a user runs it.

    .venv/bin/python bench/mavlink.py [--duration 60] [--speeds 1,2,4,8,16,32]

(``--smoke``: 3 s at speed 1 and one 2 s sweep step at 4x, for CI; the figures then mean nothing.)

At speed 1 for ``--duration`` seconds of wall time, with the vehicle hovering in HOLD and
LOCAL_POSITION_NED requested at 50 Hz (SET_MESSAGE_INTERVAL), a pymavlink client measures:

* heartbeat and position stream periods (median, p99, p99 error against the nominal period,
  late slots = wall-clock gaps counted in whole nominal periods), and position samples lost
  (slots of the vehicle clock, ``time_boot_ms``, that never arrived);
* the **baseline** of period jitter: a bare 50 Hz ``time.sleep`` loop in its own process,
  running during the same window (the OS scheduler's floor on this machine at that moment);
* command round-trip latency (COMMAND_LONG REQUEST_MESSAGE -> COMMAND_ACK), against the
  **baseline** of a minimal pymavlink responder that ACKs immediately, measured in the same run;
* the time of a 100-item MISSION_ITEM_INT upload (COUNT -> ACK), median of 3;
* CPU use of the vehicle process (utime + stime from /proc over the window).

Then the fastest ``--speed`` at which the physics still keeps up (sim time advances at >= 97 %
of speed × wall time, no resync) while hovering. Targets (issue 5): no missed heartbeat, position
p99 period error < 5 ms, 100-item upload < 1 s, vehicle CPU < 50 % of one core at 500 Hz.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

M = mavutil.mavlink
REPO = Path(__file__).resolve().parents[1]


def _conn() -> tuple[object, int]:
    c = mavutil.mavlink_connection(
        "udpin:127.0.0.1:0", source_system=245, source_component=190, dialect="common"
    )
    return c, int(c.port.getsockname()[1])


def _start_vehicle(port: int, speed: float, duration: float | None = None) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "mission",
        "sim",
        "--udp",
        f"127.0.0.1:{port}",
        "--gcs",
        "none",
        "--bind",
        "127.0.0.1:0",
        "--speed",
        f"{speed:g}",
    ]
    if duration is not None:
        cmd += ["--duration", f"{duration:g}"]
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    line = proc.stdout.readline()
    if not line.startswith("ready"):
        proc.kill()
        raise SystemExit(f"vehicle did not start: {line!r}")
    return proc


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def _wait(c, mtype: str, timeout: float, cond=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type=mtype, blocking=True, timeout=max(0.01, end - time.monotonic()))
        if m is not None and (cond is None or cond(m)):
            return m
    raise SystemExit(f"no {mtype} within {timeout} s")


def _command(c, command: int, *p: float, timeout: float = 3.0):
    params = list(p) + [0.0] * (7 - len(p))
    c.mav.command_long_send(1, 1, command, 0, *params)
    return _wait(c, "COMMAND_ACK", timeout, lambda m: m.command == command)


def _takeoff(c, height: float = 5.0) -> None:
    _wait(c, "HEARTBEAT", 10.0)
    c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", height, M.MAV_PARAM_TYPE_REAL32)
    _wait(c, "PARAM_VALUE", 3.0)
    assert _command(c, 400, 1).result == 0
    assert _command(c, 22, *[math.nan] * 7).result == 0
    _wait(c, "LOCAL_POSITION_NED", 30.0, lambda m: m.z < -(height - 0.3))


def _upload(c, n: int) -> float:
    t0 = time.perf_counter()
    c.mav.mission_count_send(1, 1, n, 0)
    while True:
        m = c.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=5)
        if m is None:
            raise SystemExit("mission upload stalled")
        if m.get_type() == "MISSION_ACK":
            if m.type != 0:
                raise SystemExit(f"mission upload refused: {m.type}")
            return time.perf_counter() - t0
        c.mav.mission_item_int_send(
            1,
            1,
            m.seq,
            6,
            16,
            int(m.seq == 0),
            1,
            0.0,
            1.0,
            0.0,
            math.nan,
            473977420 + 50 * m.seq,
            85455940,
            10.0,
            0,
        )


def _periods(times: list[float], nominal_s: float) -> dict[str, float]:
    d = np.diff(np.asarray(times))
    missed = int(np.sum(np.maximum(np.round(d / nominal_s) - 1, 0)))
    return {
        "n": len(times),
        "median_ms": float(np.median(d) * 1e3),
        "p99_ms": float(np.percentile(d, 99) * 1e3),
        "p99_err_ms": float(np.percentile(np.abs(d - nominal_s), 99) * 1e3),
        "max_ms": float(d.max() * 1e3),
        "missed": missed,
    }


def _echo_baseline(n: int = 40) -> list[float]:
    """RTT of COMMAND_LONG -> COMMAND_ACK against a minimal pymavlink responder thread."""
    client, port = _conn()
    server = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="common"
    )
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            m = server.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if m is not None:
                server.mav.command_ack_send(m.command, 0, 0, 0, 245, 190)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    server.mav.heartbeat_send(2, 12, 0, 0, 3)  # let the client learn the server's address
    _wait(client, "HEARTBEAT", 3.0)
    rtts = []
    for _ in range(n):
        t0 = time.perf_counter()
        _command(client, 512, 242)
        rtts.append(time.perf_counter() - t0)
        time.sleep(0.02)
    stop.set()
    th.join(timeout=2)
    client.close()
    server.close()
    return rtts


_SLEEP_LOOP = """
import json, sys, time
seconds = float(sys.argv[1]); times = []; nxt = time.monotonic(); end = nxt + seconds
while nxt < end:
    nxt += 0.02
    d = nxt - time.monotonic()
    if d > 0:
        time.sleep(d)
    times.append(time.monotonic())
print(json.dumps(times))
"""


def _start_sleep_loop(seconds: float) -> subprocess.Popen:
    """The same baseline in its own process, run *during* the vehicle measurement."""
    return subprocess.Popen(
        [sys.executable, "-c", _SLEEP_LOOP, f"{seconds:g}"], stdout=subprocess.PIPE, text=True
    )


def measure_speed(speed: float, seconds: float = 6.0) -> tuple[float, bool]:
    """(achieved sim speed, kept up) while hovering at ``speed``."""
    c, port = _conn()
    proc = _start_vehicle(port, speed)
    try:
        _takeoff(c, 3.0)
        first = _wait(c, "ATTITUDE", 5.0)
        w0, s0 = time.monotonic(), first.time_boot_ms
        last = first
        end = w0 + seconds
        while time.monotonic() < end:
            m = c.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
            if m is not None:
                last = m
        achieved = (last.time_boot_ms - s0) * 1e-3 / (time.monotonic() - w0)
        return achieved, achieved >= 0.97 * speed
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        c.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="wall seconds at speed 1")
    ap.add_argument("--speeds", default="1,2,4,8,16,32,64", help="speed sweep")
    ap.add_argument("--smoke", action="store_true", help="seconds-long run for CI (figures moot)")
    args = ap.parse_args()
    sweep_s = 6.0
    if args.smoke:
        args.duration, args.speeds, sweep_s = 3.0, "4", 2.0
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"[bold]uavmission sim on MAVLink[/]: {args.duration:g} s at speed 1 ...")
    base = _echo_baseline()

    c, port = _conn()
    proc = _start_vehicle(port, 1.0)
    try:
        _takeoff(c, 2.0 if args.smoke else 5.0)
        assert _command(c, M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20000).result == 0
        hb_t, pos_t, rtts, pos_boot = [], [], [], []
        sleeper = _start_sleep_loop(args.duration)
        cpu0, w0 = _cpu_s(proc.pid), time.monotonic()
        next_cmd = w0 + 0.5
        end = w0 + args.duration
        pending: float | None = None
        while time.monotonic() < end:
            now = time.monotonic()
            if pending is None and now >= next_cmd:
                c.mav.command_long_send(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
                pending = time.perf_counter()
                next_cmd = now + 0.5
            m = c.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            t = time.monotonic()
            kind = m.get_type()
            if kind == "HEARTBEAT":
                hb_t.append(t)
            elif kind == "LOCAL_POSITION_NED":
                pos_t.append(t)
                pos_boot.append(m.time_boot_ms)
            elif kind == "COMMAND_ACK" and m.command == 512 and pending is not None:
                rtts.append(time.perf_counter() - pending)
                pending = None
        cpu = (_cpu_s(proc.pid) - cpu0) / (time.monotonic() - w0)
        import json

        sched = _periods(json.loads(sleeper.communicate(timeout=30)[0]), 0.02)
        uploads = [_upload(c, 100) for _ in range(3)]
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        c.close()

    hb = _periods(hb_t, 1.0)
    pos = _periods(pos_t, 0.02)
    table = Table(title=f"uavmission sim, speed 1, {args.duration:g} s, 500 Hz physics, hovering")
    for col in ("metric", "value", "target", "ok"):
        table.add_column(col)

    def row(name: str, value: str, target: str, ok: bool | None) -> None:
        table.add_row(name, value, target, "" if ok is None else ("yes" if ok else "NO"))

    row(
        "heartbeat period median / p99",
        f"{hb['median_ms']:.1f} / {hb['p99_ms']:.1f} ms",
        "1000 ms",
        None,
    )
    row(
        "heartbeats missed (max gap)",
        f"{hb['missed']} ({hb['max_ms']:.0f} ms)",
        "0",
        hb["missed"] == 0,
    )
    row(
        "position period median / p99",
        f"{pos['median_ms']:.2f} / {pos['p99_ms']:.2f} ms",
        "20 ms",
        None,
    )
    row(
        "position p99 period error",
        f"{pos['p99_err_ms']:.2f} ms",
        "< 5 ms",
        pos["p99_err_ms"] < 5.0,
    )
    row(
        "baseline: 50 Hz sleep loop (same time) p99 err",
        f"{sched['p99_err_ms']:.2f} ms (max {sched['max_ms']:.0f} ms)",
        f"ratio {pos['p99_err_ms'] / max(sched['p99_err_ms'], 1e-3):.1f}x",
        None,
    )
    row(
        "position late slots (wall gaps)",
        f"{pos['missed']} of {pos['n'] + pos['missed']}",
        "",
        None,
    )
    boot = np.unique(np.asarray(pos_boot))
    expected = int(np.rint((boot[-1] - boot[0]) / 20.0)) + 1
    row(
        "position samples lost (vehicle clock)",
        f"{expected - len(boot)} of {expected}",
        "0",
        expected - len(boot) <= 0,
    )
    med_rtt, base_rtt = statistics.median(rtts), statistics.median(base)
    row(
        "command RTT median / p99",
        f"{med_rtt * 1e3:.2f} / {np.percentile(rtts, 99) * 1e3:.2f} ms",
        "",
        None,
    )
    row(
        "baseline: pymavlink echo RTT",
        f"{base_rtt * 1e3:.2f} ms",
        f"ratio {med_rtt / base_rtt:.1f}x",
        None,
    )
    row(
        "100-item upload (median of 3)",
        f"{statistics.median(uploads) * 1e3:.0f} ms",
        "< 1 s",
        statistics.median(uploads) < 1.0,
    )
    row("vehicle CPU (one core = 100 %)", f"{cpu * 100:.0f} %", "< 50 %", cpu < 0.5)
    console.print(table)

    sweep = Table(title=f"fastest --speed that keeps up (hovering, {sweep_s:g} s each)")
    for col in ("--speed", "achieved", "keeps up"):
        sweep.add_column(col)
    fastest = 0.0
    for s in (float(x) for x in args.speeds.split(",")):
        achieved, ok = measure_speed(s, sweep_s)
        sweep.add_row(f"{s:g}", f"{achieved:.2f}", "yes" if ok else "NO")
        if not ok:
            break
        fastest = s
    console.print(sweep)
    console.print(f"fastest keeping-up speed: [bold]{fastest:g}x[/]")


if __name__ == "__main__":
    main()
