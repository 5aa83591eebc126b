"""Benchmark: `uavmission replay` on a 60 s flight log -- open, summary, re-stream at --speed max.

Run: ``.venv/bin/python bench/replay.py [--seconds 60]``

The log is written by the project's own logger (``links.log.McapLogger``: MAVLink json channels,
``/uav/state``, Foxglove channels, plan attached). Baseline, in the same run: pymavlink's
``mavutil`` reading the same frames from a ``.tlog`` and sending each ``get_msgbuf()`` over UDP,
which is what ``mavplayback.py`` does. :func:`replay_benchmark` returns the numbers for other
benchmarks (``bench/links.py``).
"""

from __future__ import annotations

import argparse
import os
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink's mavutil is imported (MAVLink 2)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _write_log(path: Path, seconds: float) -> list[bytes]:
    from pymavlink.dialects.v20 import common as mavlink

    from links.log import McapLogger

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames: list[bytes] = []
    with McapLogger(path, "ground", None, vehicle="bench") as log:
        for i in range(int(seconds * 50)):
            boot_ms = 20 * i
            msgs = [
                mavlink.MAVLink_local_position_ned_message(boot_ms, 0.01 * i, 0, -1, 0.5, 0, 0),
                mavlink.MAVLink_attitude_message(boot_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            ]
            if i % 50 == 0:
                msgs.append(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))
            for m in msgs:
                raw = m.pack(mav)
                log.log_mavlink(mavlink.MAVLink(None).decode(bytearray(raw)), raw=raw)
                frames.append(raw)
            log.log_state(
                boot_ms * 1_000_000,
                position_ned_m=[0.01 * i, 0.0, -1.0],
                velocity_ned_m_s=[0.5, 0.0, 0.0],
                attitude_q_wxyz=[1.0, 0.0, 0.0, 0.0],
                mode="OFFBOARD",
                armed=True,
                thrust_newton=14.7,
            )
    return frames


def _drain(sock: socket.socket, stop: threading.Event) -> None:
    sock.settimeout(0.1)
    while not stop.is_set():
        try:
            sock.recv(65535)
        except TimeoutError:
            pass


def replay_benchmark(seconds: float = 60.0) -> dict[str, float]:
    """Seconds for open, summary and max-speed re-stream of a ``seconds`` long log; baseline."""
    from pymavlink import mavutil

    from links import replay

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "flight.mcap"
        frames = _write_log(path, seconds)
        tlog = Path(tmp) / "flight.tlog"
        with open(tlog, "wb") as f:
            for i, raw in enumerate(frames):
                f.write(struct.pack(">Q", 1_767_225_600_000_000 + i * 6667) + raw)
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.bind(("127.0.0.1", 0))
        port = rx.getsockname()[1]
        stop = threading.Event()
        th = threading.Thread(target=_drain, args=(rx, stop), daemon=True)
        th.start()
        try:
            t0 = time.perf_counter()
            log = replay.open_log(path)
            out["open_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            replay.summarize(log)
            out["summary_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            stats = replay.restream(log, f"127.0.0.1:{port}", None)
            out["restream_s"] = time.perf_counter() - t0
            out["frames"] = float(stats.frames)
            out["log_span_s"] = stats.log_span_s
            t0 = time.perf_counter()
            tl = replay.open_log(tlog)
            replay.restream(tl, f"127.0.0.1:{port}", None)
            out["tlog_open_restream_s"] = time.perf_counter() - t0
            # Baseline: mavplayback's loop (mavutil reads the tlog, sends each frame).
            t0 = time.perf_counter()
            m = mavutil.mavlink_connection(str(tlog))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                while True:
                    msg = m.recv_match()
                    if msg is None:
                        break
                    tx.sendto(msg.get_msgbuf(), ("127.0.0.1", port))
            out["baseline_mavutil_s"] = time.perf_counter() - t0
        finally:
            stop.set()
            th.join(2)
            rx.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--smoke", action="store_true", help="CI: a 2 s log (seconds; figures moot)")
    args = ap.parse_args()
    if args.smoke:
        args.seconds = 2.0
    r = replay_benchmark(args.seconds)
    n = int(r["frames"])
    print(f"replay of a {args.seconds:g} s log ({n} MAVLink frames to re-stream)")
    print(f"{'step':<44}{'time [ms]':>11}{'frames/s':>12}{'x real time':>13}{'vs base':>9}")
    base = r["baseline_mavutil_s"]
    rows = [
        ("open MCAP (CRC-checked)", r["open_s"], None),
        ("summary", r["summary_s"], None),
        ("re-stream --speed max (decode + send)", r["restream_s"], base),
        ("open + re-stream the same frames as .tlog", r["tlog_open_restream_s"], base),
        ("baseline: mavutil read + send (mavplayback)", base, base),
    ]
    for name, t, b in rows:
        fps = f"{n / t:12,.0f}" if b is not None else " " * 12
        rt = f"{r['log_span_s'] / t:13,.0f}" if b is not None else " " * 13
        ratio = f"{b / t:8.2f}x" if b is not None else ""
        print(f"{name:<44}{t * 1e3:>11.1f}{fps}{rt}{ratio:>9}")


if __name__ == "__main__":
    main()
