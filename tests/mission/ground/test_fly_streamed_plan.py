"""A plan.json version 3 whose blocks break mid-flight (the file truncated after its header):
``fly`` streams it, keeps the vehicle flying on the last sample read, puts it in HOLD, lands,
and fails with one line; against the REAL built-in vehicle over loopback UDP."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_fly_builtin_vehicle import _json

pytestmark = pytest.mark.system


def test_truncation_found_mid_flight_holds_and_lands(tmp_path: Path) -> None:
    import numpy as np

    from mission.files.planjson import document_from_result, write_plan
    from mission.traj import TrajConfig, generate
    from mission.types import Waypoints

    wps = np.array([[0.0, 0.0, -1.0], [1.5, 0.5, -1.2], [2.5, 0.0, -1.0]])
    config = TrajConfig(speed_m_s=1.5, accel_m_s2=1.5)
    doc = document_from_result(Waypoints(wps), config, generate(Waypoints(wps), config))
    full = write_plan(tmp_path / "full.json", doc, block_samples=40)
    data = full.read_bytes()
    plan = tmp_path / "cut.json"
    plan.write_bytes(data[: int(len(data) * 0.6)])  # the header and about half the blocks
    out = subprocess.run(
        [sys.executable, "-m", "mission", "fly", str(plan), "--udp", "--speed", "2",
         "--log", str(tmp_path / "cut.mcap"), "--quiet"],
        cwd=tmp_path, capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    text = out.stdout + out.stderr
    assert out.returncode == 1, text
    assert "Traceback" not in text
    assert "truncated" in text and "held at the last sample read, landed and disarmed" in text
    truth = _json(tmp_path / "cut-vehicle.mcap", "/uav/state")
    modes = [s["mode"] for s in truth]
    assert "OFFBOARD" in modes and "HOLD" in modes[modes.index("OFFBOARD") :], sorted(set(modes))
    assert not truth[-1]["armed"]
