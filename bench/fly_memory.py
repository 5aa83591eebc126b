"""Benchmark: what ``fly`` holds of its plan -- the load step alone and the first minutes of flight.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python bench/fly_memory.py`` (about 6 minutes; ``--smoke``:
a 1-minute survey, the load step only, seconds). Baseline: ``git main`` (``--base REF``)
extracted with ``git archive`` and run in the same run, on the plan *its* ``plan`` writes
(version 2: one encoded array a series, read whole into a float32 flight copy); this branch
on the plan it writes (version 3: blocks, streamed).

Plans: the lawnmower surveys of ``bench/plan_scale.py`` (``survey_waypoints``) of about 1, 15
and 60 minutes, ``plan --speed 5``; planned once per code and cached under
``/tmp/uavmission-fly-memory/`` (keyed by the code's plan.json writer and the waypoints).

* Load: a child process imports fly's modules, resets its peak RSS (``/proc/self/clear_refs``),
  runs ``mission.commands.fly._load_plan`` (and one sample of the trajectory), and reports the
  RSS it keeps (after ``gc.collect``) and its peak above the RSS before the load.
* Flight (``--flight``, default the 60-minute plan): ``fly PLAN --udp --speed K`` against the
  built-in vehicle for ``--wall`` seconds of wall time, then Ctrl-C (fly holds and lands). The
  ground process's (not the vehicle's) RSS is sampled every 0.25 s; the table gives its RSS
  when the trajectory starts (the status line's first ``trajectory`` phase), at the end of the
  window, the growth between them, the peak (VmHWM) and the trajectory seconds flown. The
  flight's log says how far the recorder fell behind the streamer (``plan streamed: ...``).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

# plan_scale by its path: bench/ on sys.path would shadow the ``links`` package (bench/links.py)
_spec = importlib.util.spec_from_file_location(
    "plan_scale", Path(__file__).resolve().parent / "plan_scale.py"
)
assert _spec is not None and _spec.loader is not None
plan_scale = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plan_scale)
_extract_main, _rss_kb = plan_scale._extract_main, plan_scale._rss_kb
run_plan, survey_waypoints = plan_scale.run_plan, plan_scale.survey_waypoints

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
CACHE = Path("/tmp/uavmission-fly-memory")
#: name -> (north length, east width, spacing) of the survey (plan --speed 5).
SURVEYS = {
    "1 min": (100.0, 40.0, 20.0),
    "15 min": (400.0, 200.0, 20.0),
    "60 min": (400.0, 800.0, 20.0),
}

_LOAD = r"""
import gc, json, sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import mission.commands.fly as fly, mission.ground, mission.review.scene, mission.files.planjson
import mission.ground.flight
def status():
    out = {}
    for line in open("/proc/self/status"):
        k, _, v = line.partition(":")
        if k in ("VmRSS", "VmHWM"):
            out[k] = int(v.split()[0]) / 1024
    return out
gc.collect()
before = status()["VmRSS"]
open("/proc/self/clear_refs", "w").write("5")  # reset VmHWM to the current RSS
t0 = time.perf_counter()
plan = fly._load_plan(Path(sys.argv[2]))
traj = plan.trajectory
sample = traj.at(1.0)
dt = time.perf_counter() - t0
gc.collect()
time.sleep(0.3)  # a streamed plan's loader thread reads the next block meanwhile
after = status()
print(json.dumps({"load_s": dt, "held_mb": after["VmRSS"] - before,
                  "peak_mb": after["VmHWM"] - before, "kind": type(traj).__name__}))
"""


_READ_LOG = r"""
import re, sys
from links.logread import open_log
for m in open_log(sys.argv[1]).iter_messages(topics=["/log"]):
    hit = re.search(r"plan streamed: [^\x00-\x1f\"]*", m.data.decode(errors="replace"))
    if hit:
        print(hit.group(0))
"""


def _plan(code: Path, label: str, name: str, tmp: Path) -> Path:
    """The survey planned by ``code``'s ``plan`` (cached by its writer and the waypoints)."""
    wps = survey_waypoints(*SURVEYS[name])
    key = hashlib.sha1(
        (code / "mission/files/planjson.py").read_bytes() + json.dumps(wps).encode()
    ).hexdigest()[:12]
    out = CACHE / f"{name.replace(' ', '')}-{key}.json"
    if not out.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        wp = tmp / f"wp-{name.replace(' ', '')}.json"
        wp.write_text(json.dumps({"waypoints": wps}))
        part = out.with_suffix(".part")
        run_plan(code, wp, part, 4000.0)
        part.rename(out)
    return out


def load_step(code: Path, plan: Path) -> dict[str, float | str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(code)}
    got = subprocess.run(
        [PY, "-c", _LOAD, str(code), str(plan)], env=env, capture_output=True, text=True,
        cwd=code, timeout=600,
    )  # fmt: skip
    if got.returncode != 0:
        raise SystemExit(f"load failed ({code}): {got.stderr.strip()[-400:]}")
    return json.loads(got.stdout.strip().splitlines()[-1])


def _hwm_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def flight(code: Path, plan: Path, speed: float, wall_s: float, tmp: Path) -> dict[str, float]:
    """fly PLAN --udp --speed K for wall_s, then SIGINT; the ground's RSS over the flight."""
    log = tmp / f"fly-{os.getpid()}-{time.monotonic_ns()}.mcap"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(code)}
    cmd = [
        PY, "-c",
        "import sys; sys.path.insert(0, sys.argv[1]); sys.argv = ['uavmission'] + sys.argv[2:];"
        " from mission.cli import main; main()",
        str(code), "fly", str(plan), "--udp", "--speed", f"{speed:g}", "--log", str(log),
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    state = {"t_traj": None, "flown": 0.0}
    tail: list[str] = []
    pat = re.compile(r"\] (\w+)\s.*?$")
    tplus = re.compile(r"t\+\s*([0-9.]+)s")

    def read_status() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            tail.append(line.rstrip())
            del tail[:-4]
            m = pat.search(line)
            if m and m.group(1) == "trajectory":
                if state["t_traj"] is None:
                    state["t_traj"] = time.monotonic()
                k = tplus.search(line)
                if k:
                    state["flown"] = float(k.group(1))

    reader = threading.Thread(target=read_status, daemon=True)
    reader.start()
    t0 = time.monotonic()
    rss_at_start = rss_end = hwm = float("nan")
    while proc.poll() is None:
        now = time.monotonic()
        rss, peak = _rss_kb(proc.pid) / 1024, _hwm_mb(proc.pid)
        if rss > 0 and peak == peak:
            hwm = peak
            if state["t_traj"] is not None:
                # From the trajectory's start to the end of the window (or of the plan).
                if rss_at_start != rss_at_start:
                    rss_at_start = rss
                rss_end = rss
        if state["t_traj"] is not None and now - state["t_traj"] >= wall_s:
            break
        if now - t0 > wall_s + 300:
            break
        time.sleep(0.25)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # fly holds, lands and closes its log
    try:
        out, _ = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    outcome = next((ln for ln in (out or "").splitlines() if ln.startswith("outcome:")), "")
    # The log's "plan streamed: ..." line (this branch writes it), read by this repository's
    # reader in a child (bench/ on sys.path shadows the ``links`` package: bench/links.py).
    got = subprocess.run(
        [PY, "-c", _READ_LOG, str(log)], cwd=REPO, capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    lag = got.stdout.strip()
    if not lag and got.stderr:
        lag = f"(log not read: {got.stderr.strip()[-200:]})"
    return {
        "rss_start_mb": rss_at_start,
        "rss_end_mb": rss_end,
        "growth_mb": rss_end - rss_at_start,
        "peak_mb": hwm,
        "flown_s": state["flown"],
        "stream": lag,  # type: ignore[dict-item]
        "outcome": f"exit {proc.returncode}: {outcome or ' | '.join(tail)}",  # type: ignore[dict-item]
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="the 1-minute survey's load step only")
    ap.add_argument("--base", default="main", help="git ref of the baseline")
    ap.add_argument(
        "--flight", default="60 min", help="surveys to fly, comma-separated ('' = none)"
    )
    ap.add_argument("--speed", type=float, default=50.0, help="fly --speed (built-in vehicle)")
    ap.add_argument("--wall", type=float, default=60.0, help="wall seconds of trajectory flown")
    ap.add_argument("--no-base", action="store_true", help="this branch only (no baseline rows)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    console = Console(width=160)
    names = ["1 min"] if args.smoke else list(SURVEYS)
    rows: list[dict] = []
    frows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="fly_memory_") as tmp:
        tmpd = Path(tmp)
        rev = None if args.no_base else _extract_main(tmpd, args.base)
        codes = [("this branch", REPO)]
        if rev is None:
            console.print("no main branch in this clone: no baseline rows")
        else:
            codes.insert(0, ("base", tmpd / "main"))
        with console.status("measuring") as st:
            for name in names:
                for label, code in codes:
                    st.update(f"{name}: plan ({label})")
                    plan = _plan(code, label, name, tmpd)
                    st.update(f"{name}: load ({label})")
                    r = load_step(code, plan)
                    rows.append({"survey": name, "code": label, "file_mb":
                                 plan.stat().st_size / 1e6, **r})  # fmt: skip
            flights = [s.strip() for s in args.flight.split(",") if s.strip()]
            for name in flights if not args.smoke else ():
                for label, code in codes:
                    st.update(f"{name}: flight ({label}, --speed {args.speed:g})")
                    plan = _plan(code, label, name, tmpd)
                    f = flight(code, plan, args.speed, args.wall, tmpd)
                    frows.append({"survey": name, "code": label, **f})
    load = os.getloadavg()[0]
    t = Table(title=f"fly's plan load step (baseline: {rev}, same run; load {load:.1f})")
    cols = ("survey", "code", "plan file MB", "held", "load s", "held MB", "peak MB", "vs base")
    for col in cols:
        t.add_column(col, justify="right")
    for r in rows:
        b = next((x for x in rows if x["survey"] == r["survey"] and x["code"] == "base"), None)
        ratio = ""
        if b is not None and r is not b:
            ratio = f"held {b['held_mb'] / max(r['held_mb'], 0.1):.1f}x less, peak " + (
                f"{b['peak_mb'] / max(r['peak_mb'], 0.1):.1f}x less"
            )
        t.add_row(r["survey"], r["code"], f"{r['file_mb']:.2f}", r["kind"], f"{r['load_s']:.3f}",
                  f"{r['held_mb']:.1f}", f"{r['peak_mb']:.1f}", ratio)  # fmt: skip
    console.print(t)
    if frows:
        ft = Table(
            title=f"fly --udp --speed {args.speed:g}: the ground's RSS over (at most) "
            f"{args.wall:g} s of wall time of trajectory (load {os.getloadavg()[0]:.1f})"
        )
        for col in ("survey", "code", "RSS at start MB", "RSS end MB", "growth MB",
                    "peak MB", "trajectory s flown"):  # fmt: skip
            ft.add_column(col, justify="right")
        for r in frows:
            ft.add_row(
                r["survey"],
                r["code"],
                f"{r['rss_start_mb']:.1f}",
                f"{r['rss_end_mb']:.1f}",
                f"{r['growth_mb']:+.1f}",
                f"{r['peak_mb']:.1f}",
                f"{r['flown_s']:.0f}",
            )
        console.print(ft)
        for r in frows:
            console.print(f"  {r['survey']} {r['code']}: {r['outcome']}; {r['stream']}")
    if args.json:
        args.json.write_text(json.dumps({"load": rows, "flight": frows}, indent=2))


if __name__ == "__main__":
    main()
