"""The setpoint streamer: one thread sending at a fixed rate on absolute deadlines.

Its only shared state is the record of send instants, which it alone appends to; readers take
:meth:`SetpointStreamer.stats` (a copy) once it has stopped or while it runs (the thread writes
an instant into its slot before it counts it, and a copy leaves out the slot it may overwrite
next).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

__all__ = ["SEND_TIMES_KEPT", "SetpointStreamer", "period_error_stats"]

#: Send instants kept for the period statistics (the p99 is over the most recent ones).
SEND_TIMES_KEPT = 100_000


class SetpointStreamer:
    """Sends a setpoint at a fixed rate from its own thread, on absolute deadlines (no drift).

    ``rate_hz`` is a number, or a callable read at every tick (the period then follows it).

    ``sample()`` returns the message to send (or None to skip); it is called at each tick. The
    period statistics of the actual send instants are kept for the summary and the benchmark.
    Deadlines are absolute (``t0 + k T``), so a late tick is followed by a short one and the
    mean rate stays exact; the period error left is the OS scheduler's wake-up latency (tens of
    microseconds on an idle machine, up to a time slice when every core is busy).
    """

    def __init__(
        self,
        rate_hz: float | Callable[[], float],
        send: Callable[[Any], None],
        sample: Callable[[], Any],
    ):
        # A callable rate is read at every tick: the offboard stream follows the rate the
        # vehicle's clock really runs at (its setpoint rate is on the vehicle's clock).
        self._rate = rate_hz if callable(rate_hz) else None
        self.period_s = 1.0 / float(rate_hz() if callable(rate_hz) else rate_hz)
        self._send = send
        self.sample = sample
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="setpoints", daemon=True)
        # The most recent send instants, in a ring allocated once (an hour's stream is not kept
        # whole, and a deque of floats grew by 3 MB over the first 100 000 sends of a long
        # flight); the count and the first instant of the whole stream are kept apart.
        self._ring = np.empty(SEND_TIMES_KEPT, dtype=np.float64)
        self.sent = 0
        self._first_send: float | None = None
        self.errors: list[BaseException] = []

    def start(self) -> None:
        """Start streaming."""
        self._thread.start()

    def stop(self) -> None:
        """Stop streaming (returns once the thread has ended)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)

    @property
    def running(self) -> bool:
        """True while the thread streams."""
        return self._thread.is_alive() and not self._stop.is_set()

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            wait = next_t - time.monotonic()
            if wait > 0.0 and self._stop.wait(wait):
                break
            t_send = time.monotonic()
            try:
                msg = self.sample()
                if msg is not None:
                    self._send(msg)
                    self._ring[self.sent % SEND_TIMES_KEPT] = t_send
                    self.sent += 1
                    if self._first_send is None:
                        self._first_send = t_send
            except Exception as err:  # a broken sample must not die silently
                self.errors.append(err)
                return
            if self._rate is not None:
                self.period_s = 1.0 / max(float(self._rate()), 1e-3)
            next_t += self.period_s
            # Suspended (or, on the vehicle's clock, late by more than two ticks: a burst of
            # setpoints sampling the same instant tells the vehicle nothing): do not burst.
            slack = 2 * self.period_s if self._rate is not None else max(10 * self.period_s, 0.25)
            if time.monotonic() - next_t > slack:
                next_t = time.monotonic()

    @property
    def send_times(self) -> np.ndarray:
        """The most recent send instants (monotonic s, at most SEND_TIMES_KEPT), oldest first
        (a copy; once the ring has wrapped, its oldest slot is left out)."""
        n = self.sent  # read once: the streaming thread may send meanwhile
        if n <= SEND_TIMES_KEPT:
            return self._ring[:n].copy()
        k = n % SEND_TIMES_KEPT
        # Slot k (the oldest) is the next one written: left out, it cannot come back newer.
        return np.concatenate((self._ring[k + 1 :], self._ring[:k]))

    def stats(self) -> tuple[int, float, float]:
        """(count, mean rate in Hz, p99 of |period - nominal| in ms) of the sends so far."""
        t = self.send_times
        n, first = self.sent, self._first_send
        if t.size < 3 or first is None:
            return int(n), math.nan, math.nan
        d = np.diff(t)
        # A variable rate (a stream on the vehicle's clock, sending when its instant is due):
        # judged against its own mean period.
        nominal = self.period_s if self._rate is None else float(np.mean(d))
        err = np.abs(d - nominal) * 1e3
        rate = (n - 1) / (t[-1] - first) if t[-1] > first else math.nan
        return int(n), float(rate), float(np.percentile(err, 99))


def period_error_stats(send_times: Iterable[float], period_s: float) -> dict[str, float]:
    """p50/p99/max of |actual period - nominal| in ms, and the mean rate (for the benchmark)."""
    t = np.asarray(list(send_times), dtype=np.float64)
    d = np.diff(t)
    err = np.abs(d - period_s) * 1e3
    return {
        "count": float(t.size),
        "rate_hz": float((t.size - 1) / (t[-1] - t[0])),
        "p50_ms": float(np.percentile(err, 50)),
        "p99_ms": float(np.percentile(err, 99)),
        "max_ms": float(err.max()),
    }
