"""The plan's trajectory as the ground flies it: by time, whole in memory or streamed from disk.

Everything of the ground side that reads the trajectory (the setpoint streamer's sample, the
recorder's per-sample tracking error at the sample's own time, the offboard and mission
timings, the planned peak thrust of the summary, mission mode's path deviation, the frame
alignment) goes through :class:`PlanTrajectory`:

* :class:`WholeTrajectory`: a :class:`mission.types.Trajectory` in memory (plan.json
  versions 1 and 2, and every caller that builds a plan in memory);
* :class:`StreamedTrajectory`: a plan.json version 3 read forwards block after block
  (``mission.files.planstream.open_plan_stream``), holding a bounded window of decoded blocks.

The streamed window. The streamer samples ahead of the vehicle's clock (one uplink delay) and
the recorder measures each LOCAL_POSITION_NED at its own, older, ``time_boot_ms``; both ask
forwards in time. A loader thread decodes the next block while the flight is in the last one
read (~15 ms for 32 768 samples, once per 328 s of trajectory; never on the streamer's or the
rx thread), and blocks that end more than ``history_s`` of trajectory time before the newest
request are dropped. The
recorder's lag behind the streamer is wall latency times the speed factor in trajectory
seconds (``bench/fly_memory.py`` measures it: well under a second at --speed 100); the
default ``history_s`` of 60 s covers a 0.6 s wall lag at --speed 100. A request older than
the window is answered None and counted (:attr:`StreamedTrajectory.misses`): the recorder
skips that sample rather than compare it with the wrong setpoint. So the source holds at
most three blocks (the one behind within ``history_s``, the current one and the next; 1.6 MB
each, as float64 times and float32 series) whatever the plan's duration.

A block that cannot be read (the file truncated or corrupted after the header, which is only
found when the flight gets there) does not stop the setpoints: from then on the source answers
the last sample it had, at rest (zero velocity and acceleration), and sets :attr:`error`;
``mission.ground.offboard`` sees it, commands HOLD, lands and fails the flight with that one
line.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mission.errors import InputError
from mission.types import Trajectory

FloatArray = NDArray[np.float64]
Sample = tuple[FloatArray, FloatArray, FloatArray, float]

__all__ = ["PlanTrajectory", "StreamedTrajectory", "WholeTrajectory", "as_plan_trajectory"]

#: Trajectory seconds of decoded blocks kept behind the newest request (the recorder's lag).
HISTORY_S = 60.0
#: The series a flight reads (the others of a block are not decoded).
_KEYS = ("position", "velocity", "acceleration", "yaw")


class PlanTrajectory(Protocol):
    """What the ground reads of a trajectory (see the module docstring)."""

    @property
    def samples(self) -> int: ...
    @property
    def duration_s(self) -> float: ...
    @property
    def start(self) -> tuple[FloatArray, float]: ...
    @property
    def peak_thrust_newton(self) -> float: ...
    @property
    def max_speed_m_s(self) -> float: ...
    @property
    def error(self) -> str | None: ...
    def path_ned_m(self) -> FloatArray: ...
    def at(self, t_s: float) -> Sample | None: ...
    def shifted(self, shift_ned_m: FloatArray) -> PlanTrajectory: ...


class WholeTrajectory:
    """A :class:`Trajectory` held whole (``at`` is ``Trajectory.at``)."""

    def __init__(self, traj: Trajectory) -> None:
        self.trajectory = traj

    @property
    def samples(self) -> int:
        return int(self.trajectory.t_s.size)

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    @property
    def start(self) -> tuple[FloatArray, float]:
        t = self.trajectory
        return np.asarray(t.position_ned_m[0], dtype=np.float64), (
            float(t.yaw_rad[0]) if t.yaw_rad.size else 0.0
        )

    @property
    def peak_thrust_newton(self) -> float:
        th = self.trajectory.thrust_newton
        return float(np.max(th)) if th.size else math.nan

    @property
    def max_speed_m_s(self) -> float:
        v = np.asarray(self.trajectory.velocity_ned_m_s, dtype=np.float64)
        return float(np.max(np.linalg.norm(v, axis=1))) if v.size else 0.0

    @property
    def error(self) -> str | None:
        return None

    def path_ned_m(self) -> FloatArray:
        return np.asarray(self.trajectory.position_ned_m)

    def at(self, t_s: float) -> Sample | None:
        return self.trajectory.at(t_s)

    def shifted(self, shift_ned_m: FloatArray) -> WholeTrajectory:
        t = self.trajectory
        pos = (t.position_ned_m + shift_ned_m).astype(t.position_ned_m.dtype)
        return WholeTrajectory(replace(t, position_ned_m=pos))


def as_plan_trajectory(traj: Trajectory | PlanTrajectory) -> PlanTrajectory:
    """``traj`` as a :class:`PlanTrajectory` (a Trajectory is wrapped whole)."""
    return WholeTrajectory(traj) if isinstance(traj, Trajectory) else traj


@dataclass(frozen=True, slots=True)
class _Block:
    t: FloatArray  # float64
    p: NDArray[np.float32]
    v: NDArray[np.float32]
    a: NDArray[np.float32]
    yaw: NDArray[np.float32]


class _Window:
    """The decoded blocks of one stream (shared by a source and its shifted copies).

    A loader thread reads and decodes the next block while the flight is still in the last
    one (once a request reaches that block's first sample), so neither the streamer nor the
    rx thread decodes: a 32 768-sample block takes ~15 ms, which at --speed 100 would be
    1.5 s of the vehicle's clock without a setpoint. Only appending a decoded block, and
    dropping old ones, happen under the lock.
    """

    def __init__(self, blocks: Iterator[dict[str, Any]], history_s: float) -> None:
        self.lock = threading.Lock()
        self._cond = threading.Condition(self.lock)
        self.iter = blocks
        self.history_s = history_s
        self.blocks: deque[_Block] = deque()
        self.done = False
        self.closed = False
        self.error: str | None = None
        self.newest = -math.inf
        self.misses = 0
        self.loaded = 0
        self.peak_blocks = 0
        self.max_lag_s = 0.0  # the furthest a request fell behind the newest (trajectory s)
        self.last: _Block | None = None
        self._want = 1  # blocks the loader is asked to have read in all
        self._thread = threading.Thread(target=self._loader, name="plan-blocks", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the loader and close the file (the flight is over)."""
        with self._cond:
            self.closed = True
            self.done = True
            self._cond.notify_all()
        self._thread.join(timeout=2.0)
        if not self._thread.is_alive():
            close = getattr(self.iter, "close", None)
            if close is not None:
                close()

    def _loader(self) -> None:
        while True:
            with self._cond:
                while self.loaded >= self._want and not self.closed:
                    self._cond.wait()
                if self.closed:
                    return
            try:
                raw = next(self.iter)
                b = _Block(
                    np.asarray(raw["t"], dtype=np.float64),
                    np.asarray(raw["position"], dtype=np.float32),
                    np.asarray(raw["velocity"], dtype=np.float32),
                    np.asarray(raw["acceleration"], dtype=np.float32),
                    np.asarray(raw["yaw"], dtype=np.float32),
                )
                del raw
            except StopIteration:
                with self._cond:
                    self.done = True
                    self._cond.notify_all()
                return
            except InputError as err:
                with self._cond:
                    self.done = True
                    self.error = str(err)
                    self._cond.notify_all()
                return
            with self._cond:
                if b.t.size:
                    self.blocks.append(b)
                    self.last = b
                self.loaded += 1
                self._cond.notify_all()

    def _ask(self, count: int) -> None:
        if count > self._want:
            self._want = count
            self._cond.notify_all()

    def covering(self, t: float) -> tuple[_Block, int, _Block, int] | None:
        """(block, i, block, j) of the samples around ``t`` (j = i + 1 across blocks too);
        loads forwards as needed; None if ``t`` is older than the window."""
        if t > self.newest:
            self.newest = t
        elif self.newest - t > self.max_lag_s:
            self.max_lag_s = self.newest - t
        # One sample beyond t is needed to interpolate up to it (the next block's first): wait
        # for the loader only if it has not read that far yet (it normally has).
        while not self.done and (not self.blocks or self.blocks[-1].t[-1] <= t):
            self._ask(self.loaded + 1)
            self._cond.wait()
        # In the last block read: have the loader read the next one meanwhile.
        if not self.done and self.blocks and t >= self.blocks[-1].t[0]:
            self._ask(self.loaded + 1)
        # Drop a block once its successor starts at or before the history kept: no request
        # within the history needs its samples (never the last block).
        horizon = self.newest - self.history_s
        while len(self.blocks) > 1 and self.blocks[1].t[0] <= horizon:
            self.blocks.popleft()
        self.peak_blocks = max(self.peak_blocks, len(self.blocks))
        if not self.blocks:
            return None
        first = self.blocks[0]
        if t < first.t[0] and self.loaded > len(self.blocks):
            return None  # older than what is kept (before the first sample: clamped below)
        for k, b in enumerate(self.blocks):
            if t < b.t[-1] or k == len(self.blocks) - 1:
                i = int(np.searchsorted(b.t, t, side="right") - 1)
                if i < 0:
                    if k == 0:
                        return b, 0, b, 0
                    prev = self.blocks[k - 1]
                    return prev, prev.t.size - 1, b, 0
                if i < b.t.size - 1:
                    return b, i, b, i + 1
                # At (or clamped to) the last sample: its predecessor and it, weight 1, as
                # Trajectory.at does (whose yaw is then the predecessor's).
                if b.t.size >= 2:
                    return b, b.t.size - 2, b, b.t.size - 1
                if k > 0:
                    prev = self.blocks[k - 1]
                    return prev, prev.t.size - 1, b, 0
                return b, 0, b, 0
        return None  # pragma: no cover (the last block always answers)


class StreamedTrajectory:
    """A plan.json version 3 trajectory served by time from a bounded window of blocks (see
    the module docstring). ``at`` interpolates exactly as ``Trajectory.at`` does (linear,
    clamped to the plan's span), on the stored float32 values."""

    def __init__(self, stream: Any, *, history_s: float = HISTORY_S,
                 _window: _Window | None = None,
                 _shift: FloatArray | None = None) -> None:  # fmt: skip
        self._stream = stream
        self._summary = stream.summary
        self._window = (
            _window if _window is not None else _Window(stream.blocks(_KEYS), history_s)
        )
        self._shift = np.zeros(3) if _shift is None else np.asarray(_shift, dtype=np.float64)
        with self._window.lock:
            cov = self._window.covering(-math.inf)
            if cov is None or self._window.error is not None:
                raise InputError(self._window.error or f"{stream.path}: no trajectory samples")
            b = cov[0]
            self._start = (np.asarray(b.p[0], dtype=np.float64), float(b.yaw[0]))
            self._t_first = float(b.t[0])

    # ---- the summary the file carries --------------------------------------------------
    @property
    def samples(self) -> int:
        return int(self._summary.samples)

    @property
    def duration_s(self) -> float:
        return float(self._summary.t_end_s)

    @property
    def start(self) -> tuple[FloatArray, float]:
        p, yaw = self._start
        return p + self._shift, yaw

    @property
    def peak_thrust_newton(self) -> float:
        return float(self._summary.peak_thrust_newton)

    @property
    def max_speed_m_s(self) -> float:
        return float(self._summary.max_speed_m_s)

    @property
    def error(self) -> str | None:
        # Read without the lock (one attribute read is atomic): the session's thread polls this
        # in every wait loop, and a Ctrl-C landing between a lock's acquire and its ``with``
        # would leave the lock held and the streamer stopped (CPython, bpo-29988).
        return self._window.error

    @property
    def misses(self) -> int:
        """Requests older than the window (answered None)."""
        with self._window.lock:
            return self._window.misses

    @property
    def peak_blocks(self) -> int:
        """The most blocks held at once."""
        with self._window.lock:
            return self._window.peak_blocks

    def close(self) -> None:
        """Stop reading the file (the flight is over; idempotent)."""
        self._window.close()

    def stats_line(self) -> str:
        """What the window did, for the flight's log: blocks read and held, the furthest a
        request fell behind the newest one (the recorder behind the streamer, in trajectory
        seconds) and the requests older than the window."""
        w = self._window  # plain reads, no lock: called at the end, also after a Ctrl-C
        return (
            f"plan streamed: {w.loaded} blocks read of {self._summary.block_samples} "
            f"samples, at most {w.peak_blocks} held; requests up to {w.max_lag_s:.2f} s "
            f"behind the newest (history kept {w.history_s:g} s); {w.misses} older than "
            "the window"
        )

    def path_ned_m(self) -> FloatArray:
        """The simplified path (within ``trajectory.path.tolerance_m`` of every sample)."""
        return np.asarray(self._summary.path_ned_m, dtype=np.float64) + self._shift

    def shifted(self, shift_ned_m: FloatArray) -> StreamedTrajectory:
        """The same stream with every position moved by ``shift_ned_m`` (frame alignment);
        shares the window, so use one of the two."""
        return StreamedTrajectory(
            self._stream, _window=self._window, _shift=self._shift + np.asarray(shift_ned_m)
        )

    def at(self, t_s: float) -> Sample | None:
        """Position, velocity, acceleration and yaw at ``t_s`` (as ``Trajectory.at``); None
        if ``t_s`` is older than the window; after a read error, the last sample at rest."""
        t = min(max(float(t_s), self._t_first), self.duration_s)
        w = self._window
        with w.lock:
            if w.error is not None:
                return self._rest(w)
            cov = w.covering(t)
            if w.error is not None:
                return self._rest(w)
            if cov is None:
                w.misses += 1
                return None
            bi, i, bj, j = cov
        ti, tj = bi.t[i], bj.t[j]
        wt = (t - ti) / (tj - ti) if tj > ti else 0.0

        def lerp(x: NDArray[np.float32], y: NDArray[np.float32]) -> FloatArray:
            return np.asarray((1.0 - wt) * x[i].astype(np.float64) + wt * y[j].astype(np.float64))

        return (
            lerp(bi.p, bj.p) + self._shift,
            lerp(bi.v, bj.v),
            lerp(bi.a, bj.a),
            float(bi.yaw[i]),
        )

    def _rest(self, w: _Window) -> Sample:
        b = w.last
        assert b is not None
        zero = np.zeros(3)
        return np.asarray(b.p[-1], dtype=np.float64) + self._shift, zero, zero, float(b.yaw[-1])
