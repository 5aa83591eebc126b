"""Benchmark: parameter download the MAVProxy way (MAVLink FTP first) against the built-in vehicle.

Run: ``.venv/bin/python bench/vehicle_ftp.py`` (about 40 s; ``--smoke``: about 10 s).

The client is pymavlink's own ``mavftp`` (MAVProxy's FTP module): ``getparams`` reads
``@PARAM/param.pck``. Figures, wall seconds, median of ``--runs``:

* ftp params: ``getparams`` until the parameter file is decoded (``process_ftp_reply``);
* NAK: an OpenFileRO of a path that is not served, until the NAK arrives (what lets a client fall
  back at once);
* param protocol: MAVProxy-style PARAM_REQUEST_LIST download (``tests/links/gcs_clients.py``),
  the fallback path;
* baseline, silent FTP peer: what an FTP request costs when nobody answers (the vehicle before
  issue 12): ``mavftp`` against a socket that never replies, until it gives up.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "links"))
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ["MAVLINK20"] = "1"

from gcs_clients import Gcs, download_params  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.mavftp import MAVFTP, FtpError  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from sim.autopilot import Autopilot, AutopilotConfig  # noqa: E402


def _nak_request(seq: int, path: bytes) -> bytes:
    import struct

    return (struct.pack("<HBBBBBBI", seq, 0, 4, len(path), 0, 0, 0, 0) + path).ljust(251, b"\0")


def run_vehicle(runs: int) -> dict[str, list[float]]:
    """FTP params, NAK latency and the param protocol against one vehicle."""
    out: dict[str, list[float]] = {"ftp params": [], "NAK": [], "param protocol": []}
    gcs = Gcs()
    ap = Autopilot(AutopilotConfig(links=(f"127.0.0.1:{gcs.port}",), speed=1.0))
    ap.start()
    try:
        gcs.wait_heartbeat()
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(runs):
                ftp = MAVFTP(gcs.conn, 1, 1)
                t0 = time.monotonic()
                ftp.cmd_getparams([f"{tmp}/p.parm", f"{tmp}/d.parm"])
                ret = ftp.process_ftp_reply("getparams", timeout=30)
                if ret.error_code != FtpError.Success:
                    raise SystemExit(f"FTP parameter download failed: {ret.error_code!r}")
                out["ftp params"].append(time.monotonic() - t0)
                t0 = time.monotonic()
                gcs.mav.file_transfer_protocol_send(0, 1, 1, _nak_request(40000 + i, b"/none"))
                while True:  # the NAK of this request (seq + 1), not a late reply of another
                    msg = gcs.recv(["FILE_TRANSFER_PROTOCOL"], 5.0)
                    if msg is None:
                        raise SystemExit("no NAK for an unserved path")
                    if bytes(msg.payload)[:2] == (40001 + i).to_bytes(2, "little"):
                        break
                out["NAK"].append(time.monotonic() - t0)
                t0 = time.monotonic()
                download_params(gcs, deadline_s=60.0)
                out["param protocol"].append(time.monotonic() - t0)
    finally:
        ap.stop()
        gcs.close()
    return out


def run_silent(timeout_s: float) -> float:
    """``getparams`` against a peer that never answers FTP: seconds until mavftp gives up."""
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    port = silent.getsockname()[1]
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=245, source_component=190, dialect="common"
    )
    try:
        ftp = MAVFTP(conn, 1, 1)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.monotonic()
            ftp.cmd_getparams([f"{tmp}/p.parm", f"{tmp}/d.parm"])
            ftp.process_ftp_reply("getparams", timeout=timeout_s)
            return time.monotonic() - t0
    finally:
        conn.close()
        silent.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--silent-timeout", type=float, default=12.0, help="baseline's FTP timeout")
    ap.add_argument("--smoke", action="store_true", help="one run, short baseline (CI)")
    args = ap.parse_args()
    runs = 1 if args.smoke else max(1, args.runs)
    timeout = 4.0 if args.smoke else args.silent_timeout
    figures = run_vehicle(runs)
    baseline = run_silent(timeout)
    table = Table(title=f"parameter download, MAVProxy style (median of {runs})")
    for col in ("path", "seconds", "vs silent FTP peer"):
        table.add_column(col)
    table.add_row("baseline: silent FTP peer (gives up)", f"{baseline:.3f}", "1.00")
    for name, values in figures.items():
        med = statistics.median(values)
        table.add_row(name, f"{med:.3f}", f"{med / baseline:.3f}")
    Console().print(table)


if __name__ == "__main__":
    main()
