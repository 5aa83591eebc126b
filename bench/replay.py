"""Benchmark: `uavmission replay` on big logs -- messages/s and peak RSS against log size.

Run: ``.venv/bin/python bench/replay.py [--sizes 0.1,1,5] [--ops ...] [--base REF] [--smoke]``
(sizes in millions of messages; ``--smoke``: one 20k-message log, a few seconds).

The logs are written by the project's own logger (``links.log.McapLogger``) with the mix of a
flight: per 20 ms tick LOCAL_POSITION_NED and ATTITUDE (``/mavlink/*`` json) and a state sample
(``/uav/state``, ``/tf``, ``/uav/pose``); per second HEARTBEAT, SYS_STATUS, GLOBAL_POSITION_INT
(+ ``/uav/gps``) and the trail (a pose a minute, so it grows to ~330 poses in the 5 M log). They
are cached in ``$TMPDIR/uavmission-bench-replay-v1/`` (5 M messages take minutes to write;
delete the folder to regenerate). No plan is attached, so the summary does not include the
plan comparison (``mission.review.compare``).

Each operation runs in a fresh process, which reports its wall time, CPU time (its own plus its
worker processes') and peak RSS (``ru_maxrss`` of the process, and of its largest worker):

* ``baseline: mcap iter_messages`` -- the official ``mcap`` reader iterating every message in
  log-time order (``make_reader(f, validate_crcs=True).iter_messages()``), doing nothing else;
* ``read`` -- ``links.logread`` iterating every message (the one reading path);
* ``--summary`` -- ``mission.review.summarize`` + ``summary_text`` (what the command prints);
* ``--start/--end`` -- the summary of the 10 % window in the middle of the log (rate: messages
  in the window per second);
* ``--csv`` -- ``links.replay.write_csv`` of every channel, one process; ``--csv --jobs 2``:
  with two forked worker processes (CPU and RSS include them);
* ``--udp --speed max`` -- ``links.replay.restream`` of every MAVLink frame to a loopback socket.

``x base`` is messages/s over the baseline's on the same log in the same run. ``x prev``: over
the same operation of the previous implementation (``--base REF``, default ``main``: that
revision's ``links``/``mission`` exported with ``git archive`` and run by the same worker), in
the same run. Targets (issue 12): >= 100k messages/s and <= 400 MB RSS at >= 5 M messages.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Run as a script, bench/ is sys.path[0]; keep the repository's packages first.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(REPO))

CACHE = Path(tempfile.gettempdir()) / "uavmission-bench-replay-v1"
OPS = ("baseline", "read", "summary", "window", "csv", "csv2", "udp")
LABELS = {
    "baseline": "baseline: mcap iter_messages",
    "read": "read (links.logread)",
    "summary": "--summary",
    "window": "--start/--end (10 % window)",
    "csv": "--csv",
    "csv2": "--csv --jobs 2",
    "udp": "--udp --speed max",
}
#: Operations also run with the previous implementation (``--base``) for the ``x prev`` ratio.
PREV_OPS = ("summary", "window", "csv", "udp")


def write_log(path: Path, n_messages: int) -> int:
    """A flight-like log of about ``n_messages`` messages, written by McapLogger."""
    from pymavlink.dialects.v20 import common as m
    from rich.progress import Progress

    from links.log import McapLogger

    vehicle = m.MAVLink(None, srcSystem=1, srcComponent=1)

    def rx(x):  # packed by the vehicle, decoded by the ground: a real received message
        raw = x.pack(vehicle)
        return vehicle.decode(bytearray(raw)), raw

    part = path.with_suffix(".part")
    n = 0
    k = 0
    # A trail point per minute: the 1 Hz trail message stays small (the default 0.2 s would
    # make it 5000 poses after 17 minutes, dwarfing everything else in a 5-hour log).
    with (
        McapLogger(part, "ground", vehicle="bench", trail_period_s=60.0) as log,
        Progress(transient=True) as bar,
    ):
        task = bar.add_task(f"writing {path.name}", total=n_messages)
        while n < n_messages:
            t_ms = 10_000 + 20 * k
            t = k * 0.02
            x, y = 20 * math.cos(t / 60), 20 * math.sin(t / 60)
            batch = [
                m.MAVLink_local_position_ned_message(t_ms, x, y, -10, 0.3, -0.3, 0),
                m.MAVLink_attitude_message(t_ms, 0.01, -0.02, t % 3, 0, 0, 0),
            ]
            if k % 50 == 0:
                batch += [
                    m.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3),
                    m.MAVLink_sys_status_message(
                        0, 0, 0, 500, 16000, 1000, 80 - k // 100_000, 0, 0, 0, 0, 0, 0
                    ),
                    m.MAVLink_global_position_int_message(
                        t_ms, 473977420, 85455940, 500000, 10000, 0, 0, 0, 0
                    ),
                ]
            for msg in batch:
                decoded, raw = rx(msg)
                log.log_mavlink(decoded, raw=raw)
            log.log_state(
                t_ms * 1_000_000,
                position_ned_m=[x, y, -10.0],
                velocity_ned_m_s=[0.3, -0.3, 0.0],
                attitude_q_wxyz=[1.0, 0.0, 0.0, 0.0],
                mode="OFFBOARD",
                armed=True,
                thrust_newton=14.7,
                battery_remaining_pct=80.0,
                setpoint_position_ned_m=[x, y, -10.05],
                tracking_error_m=0.05,
            )
            k += 1
            if k % 500 == 0:
                n = sum(log.message_counts.values())
                bar.update(task, completed=n)
        n = sum(log.message_counts.values())
    part.replace(path)
    return n


def cached_log(n_messages: int) -> Path:
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"flight-{n_messages}.mcap"
    if not path.exists():
        t = time.perf_counter()
        write_log(path, n_messages)
        print(
            f"wrote {path} ({path.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t:.0f} s",
            file=sys.stderr,
        )
    return path


def _worker(op: str, path: Path) -> dict[str, float]:
    """Run one operation in this (fresh) process; messages handled, wall, CPU, peak RSS.

    Imports come first and are not timed (process start-up is not what is measured)."""
    # The CSV path imports google.protobuf: import it before the clock starts.
    from google.protobuf import descriptor_pool, json_format, message_factory  # noqa: F401
    from mcap.reader import make_reader

    from links import replay
    from mission import review

    t, c = time.perf_counter(), time.process_time()
    n = 0
    if op == "baseline":
        with open(path, "rb") as f:
            for _ in make_reader(f, validate_crcs=True).iter_messages(log_time_order=True):
                n += 1
    else:
        log = replay.open_log(path)
        if op == "read":
            for _ in log.iter_messages():
                n += 1
        elif op == "summary":
            s = review.summarize(log)
            review.summary_text(s)
            n = sum(c for _t, c, _r in s.messages_per_channel)
        elif op == "window":
            d = log.duration_s
            s = review.summarize(log, 0.45 * d, 0.55 * d)
            review.summary_text(s)
            n = sum(c for _t, c, _r in s.messages_per_channel)
        elif op in ("csv", "csv2"):
            with tempfile.TemporaryDirectory() as out:
                if op == "csv2":
                    replay.write_csv(log, out, jobs=2)
                else:
                    replay.write_csv(log, out)
            n = log.message_count or 0
        elif op == "udp":
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
                sink.bind(("127.0.0.1", 0))  # never read: the kernel drops what overflows
                stats = replay.restream(log, f"127.0.0.1:{sink.getsockname()[1]}", None)
            n = stats.frames
    wall = time.perf_counter() - t
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {
        "n": n,
        "wall_s": wall,
        "cpu_s": time.process_time() - c + kids.ru_utime + kids.ru_stime,
        "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "child_rss_mb": kids.ru_maxrss / 1024,
    }


def run_op(op: str, path: Path, tree: Path = REPO) -> dict[str, float]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, __file__, "--worker", op, str(path), str(tree)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    if out.returncode != 0:
        raise SystemExit(f"bench worker {op} failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout)


def export_tree(ref: str, into: Path) -> Path | None:
    """The packages of revision ``ref`` (``git archive``), or None when git cannot give it."""
    try:
        data = subprocess.run(
            ["git", "-C", str(REPO), "archive", ref, "links", "mission"],
            capture_output=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    subprocess.run(["tar", "-x", "-C", str(into)], input=data, check=True)
    return into


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="0.1,1,5", help="log sizes, millions of messages")
    ap.add_argument("--ops", default=",".join(OPS), help=f"subset of {','.join(OPS)}")
    ap.add_argument(
        "--base", default="main", help="previous implementation: a git revision, or a tree"
    )
    ap.add_argument("--smoke", action="store_true", help="one 20k-message log (seconds)")
    ap.add_argument("--worker", nargs=3, metavar=("OP", "PATH", "TREE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        sys.path.insert(0, args.worker[2])  # the implementation to measure
        print(json.dumps(_worker(args.worker[0], Path(args.worker[1]))))
        return
    from rich.console import Console
    from rich.table import Table

    sizes = [20_000] if args.smoke else [round(float(s) * 1e6) for s in args.sizes.split(",")]
    ops = [o for o in OPS if o in args.ops.split(",")]
    if "baseline" not in ops:
        ops.insert(0, "baseline")
    with tempfile.TemporaryDirectory() as tmp:
        prev = Path(args.base) if Path(args.base, "links").is_dir() else None
        prev = prev or export_tree(args.base, Path(tmp))
        if prev is None:
            print(f"note: cannot export {args.base!r} with git: no x prev column", file=sys.stderr)
        title = f"replay: messages/s and peak RSS vs log size (prev = {args.base})"
        table = Table(title=title)
        for col in (
            "log", "operation", "code", "messages", "wall s", "msg/s", "msg/CPU-s",
            "RSS MB", "x base", "x prev",
        ):  # fmt: skip
            table.add_column(
                col, justify="left" if col in ("log", "operation", "code") else "right"
            )
        for size in sizes:
            path = cached_log(size)
            base = None
            label = f"{size / 1e6:g} M ({path.stat().st_size / 1e6:.0f} MB)"
            for op in ops:
                runs = [("this", REPO)]
                if prev is not None and op in PREV_OPS:
                    runs.insert(0, ("prev", prev))
                prev_rate = None
                for code, tree in runs:
                    r = run_op(op, path, tree)
                    rate = r["n"] / r["wall_s"]
                    if op == "baseline":
                        base = rate
                    rss = f"{r['rss_mb']:.0f}"
                    if r["child_rss_mb"] > 0:
                        rss += f" + 2x{r['child_rss_mb']:.0f}"
                    table.add_row(
                        label,
                        LABELS[op],
                        code if op != "baseline" else "mcap",
                        f"{int(r['n']):,}",
                        f"{r['wall_s']:.2f}",
                        f"{rate:,.0f}",
                        f"{r['n'] / max(r['cpu_s'], 1e-9):,.0f}",
                        rss,
                        f"{rate / base:.2f}" if base else "",
                        f"{rate / prev_rate:.2f}" if prev_rate and code == "this" else "",
                    )
                    if code == "prev":
                        prev_rate = rate
                    print(f"{label} {op} {code}: {json.dumps(r)}", file=sys.stderr, flush=True)
        Console(width=170).print(table)


if __name__ == "__main__":
    main()
