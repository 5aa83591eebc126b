"""``uavmission sim`` stopped by a burst of SIGTERMs: it stops, and its log is closed intact.

One stop can arrive as several SIGTERMs. ``uavmission fly`` has the kernel signal its built-in
vehicle when it dies (PR_SET_PDEATHSIG), and Linux sends that signal at every reparenting: a
SIGKILLed multi-threaded ground station hands the vehicle from thread to thread as they exit,
2 to 4 SIGTERMs over a few milliseconds. The vehicle used to restore the default handler before
closing its log (a late SIGTERM then killed it mid-close: no footer), and its handler set a
``threading.Event`` (a SIGTERM inside ``Event.wait``'s critical section deadlocked it). Here the
signals come as fast as this process can send them, for 0.2 s.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader


def test_a_burst_of_sigterms_stops_the_vehicle_with_its_log_closed(tmp_path: Path) -> None:
    log = tmp_path / "v.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission", "sim", "--udp", "127.0.0.1:9", "--gcs", "none",
         "--bind", "127.0.0.1:0", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()  # blocks until ready (or exit)
        assert line.startswith("ready"), line + proc.stderr.read()
        time.sleep(0.5)
        t_end = time.monotonic() + 0.2
        sent = 0
        while time.monotonic() < t_end and proc.poll() is None:
            try:
                os.kill(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                break
            sent += 1
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the vehicle hung after {sent} SIGTERMs") from None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    # Exit 0, or killed by a SIGTERM that came after the logs were closed and the default
    # handler was back; never killed before that, and never hung.
    assert proc.returncode in (0, -signal.SIGTERM), proc.stderr.read()
    with log.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None  # the footer and summary are there
        states = [m for _s, _c, m in reader.iter_messages(topics=["/uav/state"])]
    assert len(states) >= 20  # 0.5 s of ground truth at 50 Hz, at least
