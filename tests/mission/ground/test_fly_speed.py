"""The highest speed factor the CLI accepts (`fly --udp --speed 20`) flies, on the vehicle clock.

Before issue 12 every plan failed at 20x ("timed out after 5 s waiting for the vehicle to report
mode OFFBOARD"); then, with the waits on the vehicle clock, the ground's clock estimate ran
seconds ahead of an overloaded simulator and the trajectory was cut short (1.4 m RMS); then, on
a quiet machine, it reported "completed" over 0 tracking samples. Now the stream is on the
vehicle's clock (a vehicle-time grid of setpoints stamped with the instant they sample, which
the vehicle dates them at) and fly never reports success over nothing. Figures for every speed
are in ``bench/fly_impaired.py --speeds``; here: it completes, flies the whole trajectory, and
tracks within a generous bound.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from test_fly_builtin_vehicle import _json, _short_plan

pytestmark = pytest.mark.system


@pytest.mark.parametrize("speed", [20, 100])
def test_high_speed_factors_fly_the_whole_trajectory(tmp_path: Path, speed: int) -> None:
    """20 (the issue's) and 100 (the highest the CLI accepts: the vehicle cannot keep it and
    runs as fast as it can, which fly follows)."""
    plan = _short_plan(tmp_path / "short.json")
    out = subprocess.run(
        [sys.executable, "-m", "mission", "fly", str(plan), "--udp", "--speed", str(speed),
         "--log", str(tmp_path / "s20.mcap"), "--quiet"],
        cwd=tmp_path, capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    assert "outcome: completed (offboard, PX4)" in out.stdout
    m = re.search(r"RMS ([0-9.]+) m, max [0-9.]+ m over (\d+) samples", out.stdout)
    assert m, out.stdout
    assert float(m.group(1)) < 0.2, out.stdout  # about 50 mm measured; 12 mm at speed 1
    # The vehicle's own log: OFFBOARD for at least the trajectory's length of vehicle time.
    truth = _json(tmp_path / "s20-vehicle.mcap", "/uav/state")
    t_off = [s["t_s"] for s in truth if s["mode"] == "OFFBOARD"]
    from mission.files.planjson import read_plan

    duration = read_plan(plan, baselines=False).trajectory.duration_s
    assert t_off and t_off[-1] - t_off[0] >= duration, (t_off[-1] - t_off[0], duration)
