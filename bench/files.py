"""Benchmark: export (and re-read) a 1,000-waypoint plan as QGC .plan and WPL 110 .waypoints.

Run: ``.venv/bin/python bench/files.py [--waypoints 1000] [--repeats 5]`` (``--smoke``: 20
waypoints, one repeat, for CI: proves the bench runs, its figures mean nothing).

Baseline, measured in the same run: pymavlink's ``mavwp.MAVWPLoader`` saving and loading the
same items (the code path MAVProxy's ``wp save`` / ``wp load`` uses). Other benchmarks call
:func:`export_benchmark` (``bench/links.py`` does, for the issue's table).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _best(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def make_plan(n_waypoints: int, seed: int = 7):
    """A plan.json document with ``n_waypoints`` (a 5 m random walk at 10-60 m altitude)."""
    from mission.files.planjson import document_from_result
    from mission.traj import TrajConfig, generate
    from mission.types import GeoOrigin, Waypoints

    rng = np.random.default_rng(seed)
    steps = rng.normal(size=(n_waypoints, 3)) * [5.0, 5.0, 0.5]
    wps = np.cumsum(steps, axis=0)
    wps[:, 2] = -np.clip(30.0 + wps[:, 2], 10.0, 60.0)
    cfg = TrajConfig(h_s=0.1, speed_m_s=5.0)
    res = generate(Waypoints(wps), cfg)
    return document_from_result(
        Waypoints(wps), cfg, res, origin=GeoOrigin(47.397742, 8.545594, 488.0)
    )


def export_benchmark(n_waypoints: int = 1000, repeats: int = 5) -> dict[str, float]:
    """Seconds (best of ``repeats``) for each step of exporting an ``n_waypoints`` plan.

    Keys: ``convert_s`` (NED -> WGS-84 mission items, pymap3d), ``plan_write_s``,
    ``waypoints_write_s``, ``plan_read_s``, ``waypoints_read_s``, and the baseline
    ``mavwp_save_s`` / ``mavwp_load_s`` (pymavlink, same items), plus ``items``.
    """
    from pymavlink import mavutil, mavwp

    from mission.commands.files import export_text
    from mission.files.convert import mission_from_plan
    from mission.files.qgc_plan import read_plan_file
    from mission.files.wpl import read_wpl

    doc = make_plan(n_waypoints)
    origin = doc.origin
    mission = mission_from_plan(doc, origin)
    out: dict[str, float] = {"items": float(len(mission.items))}
    out["convert_s"] = _best(lambda: mission_from_plan(doc, origin), repeats)
    plan_text = export_text(mission, "plan")
    wpl_text = export_text(mission, "waypoints")
    out["plan_write_s"] = _best(lambda: export_text(mission, "plan"), repeats)
    out["waypoints_write_s"] = _best(lambda: export_text(mission, "waypoints"), repeats)
    out["plan_read_s"] = _best(lambda: read_plan_file(plan_text), repeats)
    out["waypoints_read_s"] = _best(lambda: read_wpl(wpl_text), repeats)

    loader = mavwp.MAVWPLoader()
    mav = mavutil.mavlink
    for i, it in enumerate((None, *mission.items)):
        if it is None:
            w = mav.MAVLink_mission_item_message(
                0, 0, 0, 0, 16, 1, 1, 0, 0, 0, 0, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
            )
        else:
            w = mav.MAVLink_mission_item_message(
                0,
                0,
                i,
                it.frame,
                it.command,
                0,
                1,
                it.param1,
                it.param2,
                it.param3,
                0.0,
                it.x_lat_deg,
                it.y_lon_deg,
                it.z_alt_m,
            )
        loader.add(w)
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "base.waypoints")
        out["mavwp_save_s"] = _best(lambda: loader.save(path), repeats)
        out["mavwp_load_s"] = _best(lambda: mavwp.MAVWPLoader().load(path), repeats)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--waypoints", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--smoke", action="store_true", help="seconds-long run for CI")
    args = ap.parse_args()
    if args.smoke:
        args.waypoints, args.repeats = 20, 1
    r = export_benchmark(args.waypoints, args.repeats)
    n = int(r["items"])
    print(f"export of a {args.waypoints}-waypoint plan ({n} mission items), best of {args.repeats}")
    print(f"{'step':<34}{'time [ms]':>12}{'items/s':>14}{'vs mavwp':>10}")
    rows = [
        ("NED -> WGS-84 items (pymap3d)", r["convert_s"], None),
        ("write .plan", r["plan_write_s"], r["mavwp_save_s"]),
        ("write .waypoints", r["waypoints_write_s"], r["mavwp_save_s"]),
        ("read .plan", r["plan_read_s"], r["mavwp_load_s"]),
        ("read .waypoints", r["waypoints_read_s"], r["mavwp_load_s"]),
        ("baseline: mavwp save", r["mavwp_save_s"], r["mavwp_save_s"]),
        ("baseline: mavwp load", r["mavwp_load_s"], r["mavwp_load_s"]),
    ]
    for name, t, base in rows:
        ratio = "" if base is None else f"{base / t:9.2f}x"
        print(f"{name:<34}{t * 1e3:>12.2f}{n / t:>14,.0f}{ratio:>10}")
    total = r["convert_s"] + r["plan_write_s"]
    print(
        f"total export to .plan (convert + write): {total * 1e3:.1f} ms; "
        f"mavwp save of the same items: {r['mavwp_save_s'] * 1e3:.1f} ms"
    )


if __name__ == "__main__":
    main()
