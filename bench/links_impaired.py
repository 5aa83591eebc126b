"""Benchmark: mission upload/download and parameter download through the impairment relay.

Run: ``.venv/bin/python bench/links_impaired.py`` (about 2 minutes; ``--smoke``: seconds).

The built-in vehicle (``sim.autopilot``, speed 1) talks to a pymavlink ground station through
``links.impair.ImpairmentRelay`` with the same loss both ways, 0 to 30 %. The clients are
``tests/links/gcs_clients.py`` (QGC-style upload, MAVProxy-style windowed download and param
fetch with re-requests by index). Per loss rate: wall seconds and repeats of a 100-item upload,
its download and the full parameter download. Baseline: the same transfers at 0 % loss in the
same run (ratios). Target (issue 12): upload + download of 100 items at 20 % <= 15 s.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "links"))
os.environ.setdefault("OMP_NUM_THREADS", "1")

from gcs_clients import (  # noqa: E402
    Gcs,
    M,
    download_mission,
    download_params,
    item_int,
    upload_mission,
)
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from links.impair import Impairment, ImpairmentRelay  # noqa: E402
from sim.autopilot import Autopilot, AutopilotConfig  # noqa: E402


def _items(n: int) -> list:
    return [item_int(i, 473977420 + 900 * i, 85455940 + 1300 * (i % 2), 10.0 + i) for i in range(n)]


def run_one(loss: float, n_items: int, seed: int) -> dict[str, float]:
    """One vehicle + relay + GCS: upload, download, params; returns the figures."""
    gcs = Gcs()
    relay = ImpairmentRelay(
        "127.0.0.1:0", f"127.0.0.1:{gcs.port}", Impairment(loss=loss), seed=seed
    ).start()
    host, port = relay.listen_address
    ap = Autopilot(AutopilotConfig(links=(f"{host}:{port}",), speed=1.0))
    ap.start()
    try:
        gcs.wait_heartbeat()
        items = _items(n_items)
        up = upload_mission(gcs, items, deadline_s=120.0)
        ok_up = up.result == M.MAV_MISSION_ACCEPTED
        down = download_mission(gcs, deadline_s=120.0)
        intact = all(
            (a.seq, a.x, a.y, a.z, a.command) == (b.seq, b.x, b.y, b.z, b.command)
            for a, b in zip(items, down.items, strict=True)
        )
        got, par = download_params(gcs, deadline_s=120.0)
        c_to, c_from = relay.counters("to"), relay.counters("from")
        return {
            "loss": loss,
            "upload_s": up.seconds,
            "upload_rerequests": up.rerequests,
            "upload_requests": up.received,
            "upload_resends": up.retries,
            "download_s": down.seconds,
            "download_rerequests": down.retries,
            "mission_s": up.seconds + down.seconds,
            "intact": float(ok_up and intact),
            "params_s": par.seconds,
            "param_rerequests": par.retries,
            "params": len(got),
            "dropped_down": c_to.dropped / max(1, c_to.received),
            "dropped_up": c_from.dropped / max(1, c_from.received),
        }
    finally:
        ap.stop()
        relay.stop()
        gcs.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="0 and 20 %% loss, 20 items (seconds)")
    ap.add_argument("--items", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    losses = [0.0, 0.2] if args.smoke else [0.0, 0.05, 0.1, 0.2, 0.3]
    n = 20 if args.smoke else args.items
    console = Console(width=170)
    rows = []
    with console.status("transfers through the relay") as status:
        for loss in losses:
            status.update(f"loss {loss:.0%}: upload, download, params")
            rows.append(run_one(loss, n, args.seed))
    base = rows[0]
    t = Table(title=f"{n}-item mission and parameters through the relay (loss both ways)")
    for col in (
        "loss",
        "upload s",
        "requests seen (again)",
        "GCS resends",
        "download s",
        "dl re-req",
        "mission s (x 0 %)",
        "intact",
        "params s (x 0 %)",
        "param re-req",
        "measured drop dn/up",
    ):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(
            f"{r['loss']:.0%}",
            f"{r['upload_s']:.2f}",
            f"{r['upload_requests']:.0f} ({r['upload_rerequests']:.0f})",
            f"{r['upload_resends']:.0f}",
            f"{r['download_s']:.2f}",
            f"{r['download_rerequests']:.0f}",
            f"{r['mission_s']:.2f} (x{r['mission_s'] / base['mission_s']:.1f})",
            "yes" if r["intact"] else "NO",
            f"{r['params_s']:.2f} (x{r['params_s'] / base['params_s']:.1f})",
            f"{r['param_rerequests']:.0f}",
            f"{r['dropped_down']:.1%}/{r['dropped_up']:.1%}",
        )
    console.print(t)
    at20 = next((r for r in rows if r["loss"] == 0.2), None)
    if at20 is not None and n == 100:
        ok = at20["mission_s"] <= 15.0 and at20["intact"]
        console.print(
            f"  {'PASS' if ok else 'MISS'}  100 items up+down at 20 % <= 15 s: "
            f"{at20['mission_s']:.2f} s"
        )


if __name__ == "__main__":
    main()
