"""Benchmark: ``uavmission plan`` on long lawnmower surveys -- wall time, peak RSS, file size.

Run: ``.venv/bin/python bench/plan_scale.py`` (about 2 minutes; ``--smoke``: a 2-minute survey,
seconds; ``--full`` also runs the baseline on the one-hour survey, which needs several GB).

Surveys (``survey_waypoints``): boustrophedon legs along north, ``spacing`` apart, at 30 m,
planned with ``plan --speed 5`` (trapezoidal time allocation, 2 m/s^2):

* 16 min: 400 x 200 m, 20 m spacing, 22 waypoints (the issue's case);
* 60 min: 400 x 800 m, 20 m spacing, 82 waypoints.

Baseline: the same command from ``git main`` (or ``--base REF``; ``--base 7e54c95`` is main
before plan.json version 2) extracted with ``git archive`` into a temporary directory, in the
same run. Each plan runs in its own process after one untimed warm-up run
(numba's cache, imports); peak RSS is the child's ``ru_maxrss`` (``os.wait4``). A run whose RSS
passes ``--rss-cap`` is stopped and reported as such. CPU seconds (user + system of the child)
are the figure to compare on a shared machine; wall seconds are the target's unit. Targets
(issue 12): the one-hour survey in <= 10 s, <= 500 MB, plan file <= 20 MB.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable


def survey_waypoints(
    length_n_m: float, width_e_m: float, spacing_m: float, alt_m: float = 30.0
) -> list[list[float]]:
    """Lawnmower waypoints (NED): legs of ``length_n_m`` along north, ``spacing_m`` apart east."""
    legs = round(width_e_m / spacing_m) + 1
    out: list[list[float]] = []
    for k in range(legs):
        a, b = (0.0, length_n_m) if k % 2 == 0 else (length_n_m, 0.0)
        out += [[a, k * spacing_m, -alt_m], [b, k * spacing_m, -alt_m]]
    return out


def _rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_plan(code_dir: Path, wp_file: Path, out: Path, cap_mb: float) -> dict[str, float]:
    """One ``plan`` in a child process: wall s, peak RSS MB (or capped), file MB."""
    cmd = [
        PY,
        "-c",
        "import sys; sys.path.insert(0, sys.argv[1]); sys.argv = ['uavmission'] + sys.argv[2:];"
        " from mission.cli import main; main()",
        str(code_dir),
        "plan",
        "--waypoints",
        str(wp_file),
        "--speed",
        "5",
        "--out",
        str(out),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(code_dir)}
    t0 = time.monotonic()
    proc = subprocess.Popen(
        cmd, cwd=code_dir, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    capped = False
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if _rss_kb(proc.pid) > cap_mb * 1024:
            proc.kill()
            capped = True
            _, status, usage = os.wait4(proc.pid, 0)
            break
        time.sleep(0.05)
    wall = time.monotonic() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
    err = proc.stderr.read().decode() if proc.stderr else ""
    if not capped and proc.returncode != 0:
        raise SystemExit(f"plan failed in {code_dir}: {err.strip()[-300:]}")
    return {
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "rss_mb": usage.ru_maxrss / 1024,
        "file_mb": out.stat().st_size / 1e6 if out.exists() and not capped else float("nan"),
        "capped": float(capped),
    }


def _extract_main(dest: Path, base: str = "main") -> str | None:
    """``git <base>`` (or origin/main) into ``dest/main``; None where the clone has neither."""
    for ref in (base, "origin/main"):
        got = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", ref], capture_output=True, text=True
        )
        if got.returncode == 0:
            break
    else:
        return None
    archive = dest / "main.tar"
    with archive.open("wb") as f:
        subprocess.run(["git", "-C", str(REPO), "archive", ref], stdout=f, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(dest / "main", filter="data")
    return f"{ref} {got.stdout.strip()}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a 2-minute survey only (seconds)")
    ap.add_argument("--full", action="store_true", help="also the baseline at 60 min (GBs)")
    ap.add_argument("--rss-cap", type=float, default=2500.0, help="stop a run above this MB")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--base", default="main", help="git ref of the baseline (e.g. 7e54c95: before plan.json v2)"
    )
    args = ap.parse_args()
    console = Console(width=140)
    cases = {"2 min": (200.0, 40.0, 20.0)} if args.smoke else {}
    if not args.smoke:
        cases = {"16 min": (400.0, 200.0, 20.0), "60 min": (400.0, 800.0, 20.0)}
    rows = []
    with tempfile.TemporaryDirectory(prefix="plan_scale_") as tmp:
        tmpd = Path(tmp)
        rev = _extract_main(tmpd, args.base)
        codes = [("this branch", REPO)]
        if rev is None:
            console.print("no main branch in this clone: no baseline rows")
        else:
            codes.insert(0, ("base", tmpd / "main"))
        warm = tmpd / "warm.json"
        warm.write_text(json.dumps({"waypoints": survey_waypoints(20.0, 10.0, 10.0)}))
        with console.status("planning") as status:
            for label, code in codes if not args.smoke else ():  # smoke: figures not warmed
                status.update(f"warm-up: {label}")
                run_plan(code, warm, tmpd / "w.json", args.rss_cap)
            for name, (ln, we, sp) in cases.items():
                wp = tmpd / f"{name.replace(' ', '')}.json"
                wps = survey_waypoints(ln, we, sp)
                wp.write_text(json.dumps({"waypoints": wps}))
                for label, code in codes:
                    if label == "base" and name == "60 min" and not args.full:
                        continue
                    status.update(f"{name}: {label}")
                    r = run_plan(code, wp, tmpd / f"out-{label[:4]}-{len(wps)}.json", args.rss_cap)
                    rows.append({"survey": name, "waypoints": len(wps), "code": label, **r})
    t = Table(title=f"plan --speed 5 on lawnmower surveys (baseline: {rev}, same run)")
    cols = ("survey", "wps", "code", "wall s", "CPU s", "peak RSS MB", "plan file MB", "vs base")
    for col in cols:
        t.add_column(col, justify="right")
    for r in rows:
        base = next(
            (b for b in rows if b["survey"] == r["survey"] and b["code"] == "base"), None
        )
        ratio = ""
        if base is not None and r["code"] != "base" and not base["capped"]:
            ratio = (
                f"CPU /{base['cpu_s'] / r['cpu_s']:.1f}, RSS /{base['rss_mb'] / r['rss_mb']:.1f}"
                f", file /{base['file_mb'] / r['file_mb']:.0f}"
            )
        elif base is not None and base["capped"] and r["code"] != "base":
            ratio = "base stopped at the RSS cap"
        cap = " (stopped: cap)" if r["capped"] else ""
        t.add_row(
            r["survey"],
            str(r["waypoints"]),
            r["code"],
            f"{r['wall_s']:.2f}",
            f"{r['cpu_s']:.2f}",
            f"{r['rss_mb']:.0f}{cap}",
            f"{r['file_mb']:.2f}",
            ratio,
        )
    console.print(t)
    hour = next((r for r in rows if r["survey"] == "60 min" and r["code"] != "base"), None)
    if hour is not None:
        for what, ok, val in (
            ("60 min plans in <= 10 s", hour["wall_s"] <= 10.0, f"{hour['wall_s']:.2f} s"),
            ("60 min peak RSS <= 500 MB", hour["rss_mb"] <= 500.0, f"{hour['rss_mb']:.0f} MB"),
            ("60 min plan file <= 20 MB", hour["file_mb"] <= 20.0, f"{hour['file_mb']:.2f} MB"),
        ):
            console.print(f"  {'PASS' if ok else 'MISS'}  {what}: {val}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
