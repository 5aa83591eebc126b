"""The MCAP writer works on its own thread: a disk that stalls must not stall the callers.

In issue 12's one-hour flight at 10x a flush of the vehicle's ground-truth log waited 3.2 and
3.5 wall s for the disk; the vehicle's io thread, logging a state sample behind it, waited as
long, and the whole simulator stood still. The disk's stall is reproduced by the one thing a
test can slow down: the writer's flush (wrapped to wait 1.5 s once, as the disk did), around
the real foxglove-sdk writer and a real file, read back with the official reader.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from links.log import McapLogger


class _SlowDisk:
    """The real writer, whose next flush waits ``stall_s`` first (a disk that stalls)."""

    def __init__(self, writer: Any, stall_s: float) -> None:
        self._writer = writer
        self.stall_s = stall_s
        self.flushing = threading.Event()

    def flush(self) -> None:
        if self.stall_s:
            self.flushing.set()
            time.sleep(self.stall_s)
            self.stall_s = 0.0
        self._writer.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._writer, name)


def _state(log: McapLogger, k: int) -> None:
    log.log_state(
        (10_000 + k) * 1_000_000,
        position_ned_m=(0.01 * k, 0.0, -1.0),
        velocity_ned_m_s=(1.0, 0.0, 0.0),
        attitude_q_wxyz=(1.0, 0.0, 0.0, 0.0),
        mode="OFFBOARD",
        armed=True,
    )


def test_logging_goes_on_while_a_flush_waits_for_the_disk(tmp_path: Path) -> None:
    path = tmp_path / "v.mcap"
    log = McapLogger(path, "vehicle", flush_period_s=0.05)
    slow = _SlowDisk(log._writer, 1.5)
    log._writer = slow  # the flush the writer thread makes next stalls
    _state(log, 0)
    assert slow.flushing.wait(5.0)
    worst = 0.0
    for k in range(1, 200):  # 50 Hz of vehicle samples, 0.4 s, during the stall
        t = time.monotonic()
        _state(log, k)
        worst = max(worst, time.monotonic() - t)
        time.sleep(0.002)
    log.close()
    # Generous for a loaded 2-core machine; before: the first call waited out the whole stall.
    assert worst < 0.5, worst
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        states = [m for _s, c, m in reader.iter_messages(topics=["/uav/state"])]
    assert len(states) == 200  # nothing lost: the queue waited for the disk
    assert [m.log_time for m in states] == [(10_000 + k) * 1_000_000 for k in range(200)]
