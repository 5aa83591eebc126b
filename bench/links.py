"""Benchmark of the ground-side links: setpoint jitter, MCAP throughput, replay, mission export.

Run: ``.venv/bin/python bench/links.py`` (about 2.5 minutes; ``--quick`` for a 10 s jitter run;
``--smoke`` runs every row on tiny inputs in seconds, for CI: the figures then mean nothing).

Each row is measured against a named baseline in the same run:

1. **Setpoint stream jitter** -- ``mission.ground.SetpointStreamer`` sending real
   SET_POSITION_TARGET_LOCAL_NED frames at 50 Hz over loopback UDP for 60 s; p50/p99/max of
   |period - 20 ms| at the sender and at the receiving socket. Baseline: the naive loop
   ``send(); time.sleep(0.02)`` (relative sleeps), which drifts. Target p99 < 5 ms.
2. **MCAP write throughput** -- ``links.log.McapLogger.log_mavlink`` on received MAVLink messages
   (decode to JSON, jsonschema'd channels, ``_raw`` frame, lz4 chunks, CRCs, indexes).
   Baseline: the official pure-Python ``mcap`` writer writing the same JSON payloads (encoding
   included). Target >= 50,000 messages/s.
3. **Replay at --speed max** -- ``links.replay.open_log`` + ``restream(speed=None)`` of a
   60 s flight-like log to a loopback UDP socket: frames/s and times real time.
   Baseline: real time (1x), and a bare ``sendto`` loop over the same frames (upper bound).
4. **Export of a 1,000-waypoint plan** -- ``mission.files.convert.mission_from_plan`` +
   ``export_text`` to QGC ``.plan`` and WPL 110, and reading both back. Baseline: pymavlink's
   ``mavwp.MAVWPLoader.save`` (MAVProxy's waypoint writer) on the same 1,000 items.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

REPO = Path(__file__).resolve().parents[1]
# Run as a script, bench/ is sys.path[0] and this file would shadow the ``links`` package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(REPO))

from links.codec import MavlinkCodec  # noqa: E402
from links.log import McapLogger  # noqa: E402
from links.logjson import mavlink_payload  # noqa: E402
from mission.ground import SetpointStreamer, period_error_stats  # noqa: E402


def _receiver(sock: socket.socket, stamps: list[float], stop: threading.Event) -> None:
    sock.settimeout(0.1)
    while not stop.is_set():
        try:
            sock.recv(2048)
        except TimeoutError:
            continue
        stamps.append(time.monotonic())


def _sp_msg(codec: MavlinkCodec, k: int):
    t = k * 0.02
    return codec.mav.set_position_target_local_ned_encode(
        int(t * 1000), 1, 1, 1, 0x0800, math.cos(t), math.sin(t), -1.0,
        -math.sin(t), math.cos(t), 0.0, -math.cos(t), -math.sin(t), 0.0, 0.0, 0.0,
    )  # fmt: skip


def bench_jitter(duration_s: float) -> list[tuple[str, dict[str, float]]]:
    """SetpointStreamer vs the naive sleep loop, each for ``duration_s``."""
    rows = []
    for name in ("SetpointStreamer (absolute deadlines)", "baseline: send(); sleep(0.02)"):
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.bind(("127.0.0.1", 0))
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dest = rx.getsockname()
        codec = MavlinkCodec(245, 190)
        recv_stamps: list[float] = []
        stop = threading.Event()
        th = threading.Thread(target=_receiver, args=(rx, recv_stamps, stop), daemon=True)
        th.start()
        counter = [0]

        def sample(counter=counter, codec=codec):
            counter[0] += 1
            return _sp_msg(codec, counter[0])

        def send(msg, codec=codec, tx=tx, dest=dest):
            tx.sendto(codec.encode(msg), dest)

        if name.startswith("SetpointStreamer"):
            st = SetpointStreamer(50.0, send, sample)
            st.start()
            time.sleep(duration_s)
            st.stop()
            send_times = st.send_times
        else:
            send_times = []
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end:
                send(sample())
                send_times.append(time.monotonic())
                time.sleep(0.02)
        time.sleep(0.2)
        stop.set()
        th.join()
        rx.close()
        tx.close()
        s = period_error_stats(send_times, 0.02)
        err = np.abs(np.diff(np.asarray(send_times)) - 0.02) * 1e3
        s["within_5ms_pct"] = float(np.mean(err < 5.0) * 100)
        r = period_error_stats(recv_stamps, 0.02)
        s["recv_p99_ms"] = r["p99_ms"]
        s["received"] = r["count"]
        rows.append((name, s))
    return rows


def _sample_messages():
    from pymavlink.dialects.v20 import common as m

    vehicle = m.MAVLink(None, srcSystem=1, srcComponent=1)
    raw = [
        m.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3),
        m.MAVLink_attitude_message(1000, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03),
        m.MAVLink_attitude_quaternion_message(1000, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]),
        m.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        m.MAVLink_global_position_int_message(1000, 473977420, 85455940, 489000, 1000, 1, 2, 3, 9),
        m.MAVLink_sys_status_message(
            0x3FFF, 0x3FFF, 0x3FFF, 500, 16000, 1500, 80, 0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        m.MAVLink_battery_status_message(
            0, 0, 0, 2500, [4000] * 10, 1500, 100, 36, 80, 0, 0, [0] * 4, 0, 0
        ),
        m.MAVLink_gps_raw_int_message(1000000, 3, 473977420, 85455940, 489000, 80, 120, 0, 0, 10),
    ]
    return [vehicle.decode(bytearray(x.pack(vehicle))) for x in raw]


def bench_mcap(n: int) -> list[tuple[str, float, float]]:
    """McapLogger.log_mavlink vs the pure-Python official writer: messages per wall second and
    per CPU second of this process (the latter does not depend on other load)."""
    from mcap.writer import CompressionType, Writer

    from links.logjson import mavlink_json_schema

    msgs = _sample_messages()
    out = []
    with tempfile.TemporaryDirectory() as d:
        log = McapLogger(Path(d) / "a.mcap", "ground")
        t, c = time.perf_counter(), time.process_time()
        for i in range(n):
            log.log_mavlink(msgs[i & 7], i * 1000)
        log.close()
        out.append(
            (
                "McapLogger.log_mavlink (foxglove-sdk writer)",
                n / (time.perf_counter() - t),
                n / (time.process_time() - c),
            )
        )
        with open(Path(d) / "b.mcap", "wb") as f:
            w = Writer(f, compression=CompressionType.LZ4, enable_data_crcs=True)
            w.start()
            chans = {}
            t, c = time.perf_counter(), time.process_time()
            for i in range(n):
                msg = msgs[i & 7]
                cls = type(msg)
                cid = chans.get(cls)
                if cid is None:
                    schema = mavlink_json_schema(cls)
                    sid = w.register_schema(
                        schema["title"], "jsonschema", json.dumps(schema).encode()
                    )
                    cid = chans[cls] = w.register_channel(f"/mavlink/{msg.get_type()}", "json", sid)
                data = json.dumps(mavlink_payload(msg), separators=(",", ":")).encode()
                w.add_message(cid, log_time=i * 1000, publish_time=i * 1000, data=data)
            w.finish()
            out.append(
                (
                    "baseline: official mcap.writer (pure Python)",
                    n / (time.perf_counter() - t),
                    n / (time.process_time() - c),
                )
            )
    return out


def _flight_like_log(path: Path, seconds: float) -> int:
    """A log with the telemetry mix of a flight (about 250 MAVLink messages per second)."""
    from pymavlink.dialects.v20 import common as m

    vehicle = m.MAVLink(None, srcSystem=1, srcComponent=1)

    def rx(x):
        return vehicle.decode(bytearray(x.pack(vehicle)))

    n = 0
    with McapLogger(path, "ground") as log:
        for k in range(int(seconds * 50)):
            t_ms = k * 20
            t = t_ms * 1e-3
            batch = [
                m.MAVLink_local_position_ned_message(t_ms, math.cos(t), math.sin(t), -2, 0, 0, 0),
                m.MAVLink_attitude_quaternion_message(t_ms, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]),
                m.MAVLink_attitude_message(t_ms, 0.0, 0.0, t % 3, 0, 0, 0),
                m.MAVLink_global_position_int_message(t_ms, 473977420, 85455940, 490000, 2000,
                                                      0, 0, 0, 0),
                m.MAVLink_highres_imu_message(t_ms * 1000, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 1000,
                                              0, 0, 0, 0),
            ]  # fmt: skip
            if k % 50 == 0:
                batch.append(m.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3))
            for x in batch:
                log.log_mavlink(rx(x), t_ms * 1_000_000)
                n += 1
    return n


def bench_replay(seconds: float) -> list[tuple[str, float, float]]:
    from links.replay import mavlink_frames, open_log, restream

    out = []
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "flight.mcap"
        _flight_like_log(path, seconds)
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        port = rx.getsockname()[1]
        t = time.perf_counter()
        log = open_log(path)
        stats = restream(log, f"127.0.0.1:{port}", speed=None)
        wall = time.perf_counter() - t
        out.append(
            (
                "links.replay open_log + restream(--speed max)",
                stats.frames / wall,
                stats.log_span_s / wall,
            )
        )
        frames = [raw for _t, raw in mavlink_frames(log)]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            t = time.perf_counter()
            for raw in frames:
                tx.sendto(raw, ("127.0.0.1", port))
            wall = time.perf_counter() - t
        out.append(("baseline: bare sendto loop (frames in memory)", len(frames) / wall,
                    stats.log_span_s / wall))  # fmt: skip
        out.append(("baseline: real time", stats.frames / stats.log_span_s, 1.0))
        rx.close()
    return out


def bench_export(n_wp: int) -> list[tuple[str, float, int]]:
    from pymavlink import mavwp
    from pymavlink.dialects.v20 import common as m

    from links.geo import PX4_SITL_HOME
    from mission.commands.files import export_text
    from mission.files.convert import mission_from_plan
    from mission.files.qgc_plan import read_plan_file
    from mission.files.wpl import read_wpl
    from mission.offline.plandoc import build_plan_document
    from mission.traj import TrajConfig
    from mission.types import Waypoints

    i = np.arange(n_wp)
    lane = i // 20
    along = np.where(lane % 2 == 0, i % 20, 19 - i % 20) * 5.0
    wps = np.column_stack([lane * 5.0, along, np.full(n_wp, -10.0)])
    doc, _ = build_plan_document(Waypoints(wps), TrajConfig(h_s=0.05, speed_m_s=5.0),
                                 baselines=False)  # fmt: skip
    out = []
    for fmt in ("plan", "waypoints"):
        t = time.perf_counter()
        mission = mission_from_plan(doc, PX4_SITL_HOME)
        text = export_text(mission, fmt)
        t_exp = time.perf_counter() - t
        t = time.perf_counter()
        back = read_plan_file(text) if fmt == "plan" else read_wpl(text)
        t_read = time.perf_counter() - t
        assert len(back.items) == len(mission.items)
        out.append((f"mission_from_plan + export_text ({fmt})", t_exp, len(text)))
        out.append((f"read back ({fmt})", t_read, len(mission.items)))
    loader = mavwp.MAVWPLoader()
    mission = mission_from_plan(doc, PX4_SITL_HOME)
    t = time.perf_counter()
    for seq, it in enumerate(mission.items):
        loader.add(
            m.MAVLink_mission_item_message(
                1, 1, seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3,
                it.param4, it.x_lat_deg, it.y_lon_deg, it.z_alt_m,
            )
        )  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        loader.save(os.path.join(d, "x.waypoints"))
        size = os.path.getsize(os.path.join(d, "x.waypoints"))
    out.append(("baseline: pymavlink mavwp add + save (WPL)", time.perf_counter() - t, size))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s jitter runs, smaller counts")
    ap.add_argument("--jitter-s", type=float, default=None, help="jitter run length (s)")
    ap.add_argument("--smoke", action="store_true", help="seconds-long run of every row, for CI")
    args = ap.parse_args()
    dur = args.jitter_s or (1.0 if args.smoke else 10.0 if args.quick else 60.0)
    con = Console(width=140)
    load = os.getloadavg()
    con.print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} (1 min) at start")

    con.print(f"[bold]1. setpoint stream at 50 Hz over loopback UDP, {dur:.0f} s each[/]")
    rows = bench_jitter(dur)
    t = Table(
        "sender", "sent", "rate Hz", "p50 ms", "p99 ms", "max ms", "recv p99 ms", "< 5 ms"
    )  # fmt: skip
    for name, s in rows:
        t.add_row(
            name,
            f"{s['count']:.0f}",
            f"{s['rate_hz']:.3f}",
            f"{s['p50_ms']:.3f}",
            f"{s['p99_ms']:.3f}",
            f"{s['max_ms']:.1f}",
            f"{s['recv_p99_ms']:.3f}",
            f"{s['within_5ms_pct']:.1f} %",
        )
    con.print(t)
    a, b = rows[0][1], rows[1][1]
    con.print(
        f"p99 period error {a['p99_ms']:.2f} ms (target < 5 ms: "
        f"{'met' if a['p99_ms'] < 5 else 'NOT met'}); rate error "
        f"{abs(a['rate_hz'] - 50) / 50 * 100:.3f} % vs baseline "
        f"{abs(b['rate_hz'] - 50) / 50 * 100:.3f} % (drift x"
        f"{abs(b['rate_hz'] - 50) / max(abs(a['rate_hz'] - 50), 1e-6):.0f})"
    )
    con.print(f"load average after: {os.getloadavg()[0]:.2f}")

    n = 2_000 if args.smoke else 50_000 if args.quick else 200_000
    con.print(f"[bold]2. MCAP write throughput, {n} MAVLink messages[/]")
    res = bench_mcap(n)
    t = Table("writer", "messages/s (wall)", "messages/CPU-s", "ratio (CPU)")
    for name, rate, cpu_rate in res:
        t.add_row(name, f"{rate:,.0f}", f"{cpu_rate:,.0f}", f"{cpu_rate / res[1][2]:.2f}x")
    con.print(t)
    con.print(
        f"target >= 50,000 msgs/s: wall {'met' if res[0][1] >= 50_000 else 'NOT met'} "
        f"(shared machine), per CPU second {'met' if res[0][2] >= 50_000 else 'NOT met'}"
    )

    secs = 2.0 if args.smoke else 20.0 if args.quick else 60.0
    con.print(f"[bold]3. replay of a {secs:.0f} s flight-like log at --speed max[/]")
    t = Table("re-streamer", "frames/s", "x real time")
    for name, fps, x in bench_replay(secs):
        t.add_row(name, f"{fps:,.0f}", f"{x:,.1f}")
    con.print(t)

    n_wp = 20 if args.smoke else 1000
    con.print(f"[bold]4. export of a {n_wp:,}-waypoint plan[/]")
    res4 = bench_export(n_wp)
    t = Table("step", "time ms", "bytes / items")
    for name, sec, size in res4:
        t.add_row(name, f"{sec * 1e3:.1f}", f"{size:,}")
    con.print(t)
    base = res4[-1][1]
    con.print(f"WPL export vs pymavlink mavwp: {res4[2][1] / base:.2f}x the time")


if __name__ == "__main__":
    main()
