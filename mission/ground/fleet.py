"""Fleets: several flights at once, each one :func:`mission.ground.flight.fly` in its own thread.

Nothing of a flight changes: each keeps its own link, setpoint streamer, recorder, summary and
MCAP log (one complete single-flight log per vehicle, so ``replay``, ``review`` and Foxglove read
each one as they read any flight). This module only starts the flights together, waits for all
of them, and turns Ctrl-C into a fleet-wide hold-and-land:

* Ctrl-C reaches the main thread only (Python delivers signals there). The main thread then sets
  a fleet stop event; every flight's ``watchdog`` (called by the session in each wait loop)
  raises ``KeyboardInterrupt`` once inside that flight's thread, which is exactly what ``fly``
  does on a single Ctrl-C: HOLD, LAND, wait for the disarm, ``FlightInterrupted``. A second
  Ctrl-C raises it once more in every flight (landing commanded, not waited for).
* A flight that fails (no vehicle, arming refused, link lost) ends alone: the others go on.

The live status line of a single flight would interleave N times on one terminal, so the
flights run without it and the fleet reports phase changes through ``on_phase`` instead.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from links.errors import AddressError
from links.transport import Endpoint, UdpEndpoint
from mission.errors import FlightError, InputError, MissionError
from mission.ground.flight import fly
from mission.ground.types import FlightInterrupted, FlightOptions, FlightPlan, FlightSummary

__all__ = ["FleetFlight", "FleetResult", "bind_port_block", "fly_fleet"]


@dataclass(frozen=True)
class FleetFlight:
    """One flight of a fleet: which vehicle (``url``/``endpoint``), what plan, which log.

    ``name`` labels the flight in progress lines and results (e.g. ``sysid 2``);
    ``watchdog`` and ``startup_allowance_s`` are passed to :func:`fly` (a child vehicle process
    that died; its import time).
    """

    url: str
    plan: FlightPlan
    log_path: Path
    name: str
    endpoint: Endpoint | None = None
    vehicle_description: str = ""
    watchdog: Callable[[], None] | None = None
    startup_allowance_s: float = 0.0


@dataclass(frozen=True)
class FleetResult:
    """How one flight of the fleet ended: the summary (None if nothing was measured), the
    one-line error (None if it completed) and its exit code (0 completed, 1 failed, 130
    interrupted, 2 bad input)."""

    flight: FleetFlight
    summary: FlightSummary | None
    error: str | None
    exit_code: int

    @property
    def ok(self) -> bool:
        return self.error is None


class _Interrupts:
    """Fleet-wide Ctrl-C, raised once per flight per Ctrl-C from that flight's watchdog."""

    def __init__(self) -> None:
        self.count = 0
        self._lock = threading.Lock()

    def press(self) -> None:
        with self._lock:
            self.count += 1

    def watchdog(self, inner: Callable[[], None] | None) -> Callable[[], None]:
        seen = 0

        def check() -> None:
            nonlocal seen
            if self.count > seen:
                seen = self.count
                raise KeyboardInterrupt
            if inner is not None:
                inner()

        return check


def fly_fleet(
    flights: Sequence[FleetFlight],
    options: FlightOptions | None = None,
    *,
    on_phase: Callable[[FleetFlight, str], None] | None = None,
    on_result: Callable[[FleetResult], None] | None = None,
) -> list[FleetResult]:
    """Fly every flight concurrently (one thread each); return their results in order.

    ``options`` apply to every flight (the live status line is turned off, see the module
    docstring). ``on_phase(flight, phase)`` is called from the flights' threads at each phase
    change, ``on_result`` as each flight ends. Never raises for one flight's failure; a
    ``KeyboardInterrupt`` in the caller's thread lands the whole fleet (see the module
    docstring) and the results say ``interrupted``.
    """
    if not flights:
        raise ValueError("a fleet needs at least one flight")
    logs = [str(Path(f.log_path).resolve()) for f in flights]
    if len(set(logs)) != len(logs):
        raise InputError("two flights of the fleet write the same log; give each its own --log")
    opts = dataclasses.replace(options or FlightOptions(), status=False)
    opts.validate()
    interrupts = _Interrupts()
    results: list[FleetResult | None] = [None] * len(flights)
    done = [threading.Event() for _ in flights]

    def run(i: int, flight: FleetFlight) -> None:
        measured: list[FlightSummary] = []
        try:
            summary = fly(
                flight.url,
                flight.plan,
                flight.log_path,
                opts,
                endpoint=flight.endpoint,
                vehicle_description=flight.vehicle_description,
                on_summary=measured.append,
                watchdog=interrupts.watchdog(flight.watchdog),
                startup_allowance_s=flight.startup_allowance_s,
                on_phase=None if on_phase is None else (lambda p: on_phase(flight, p)),
            )
            res = FleetResult(flight, summary, None, 0)
        except FlightInterrupted as err:
            res = FleetResult(flight, measured[-1] if measured else None, str(err), 130)
        except MissionError as err:
            res = FleetResult(flight, measured[-1] if measured else None, str(err), err.exit_code)
        except KeyboardInterrupt:
            # A fleet Ctrl-C that reached this flight outside fly()'s own handler (between
            # its phases' waits): the flight stopped where it was.
            res = FleetResult(
                flight, measured[-1] if measured else None, "interrupted (Ctrl-C)", 130
            )
        except Exception as err:  # one flight's bug must not take the others' landing down
            res = FleetResult(
                flight, measured[-1] if measured else None, f"{type(err).__name__}: {err}", 1
            )
        results[i] = res
        if on_result is not None:
            on_result(res)

    def run_and_mark(i: int, flight: FleetFlight) -> None:
        try:
            run(i, flight)
        finally:
            done[i].set()

    threads = [
        threading.Thread(target=run_and_mark, args=(i, f), name=f"fleet-{f.name}", daemon=True)
        for i, f in enumerate(flights)
    ]
    for t in threads:
        t.start()
    # Wait on the flights' own "done" events, not Thread.join: a Ctrl-C that interrupts join()
    # can leave is_alive() False for a thread still flying (CPython gh-90882, seen on 3.11).
    while not all(d.is_set() for d in done):
        try:
            while not all(d.is_set() for d in done):
                time.sleep(0.05)
        except KeyboardInterrupt:
            interrupts.press()
    return [
        r if r is not None else FleetResult(f, None, "its thread ended without a result", 1)
        for r, f in zip(results, flights, strict=True)
    ]


def bind_port_block(n: int) -> list[UdpEndpoint]:
    """N ground endpoints on consecutive loopback ports (``sim --count`` sends to base + i),
    bound and held, so no other program can take them before the vehicles speak."""
    for _ in range(200):
        first = UdpEndpoint.open("udpin://127.0.0.1:0")
        base = first.local_address[1]
        eps = [first]
        try:
            for port in range(base + 1, base + n):
                eps.append(UdpEndpoint.open(f"udpin://127.0.0.1:{port}"))
            return eps
        except AddressError:
            for ep in eps:
                ep.close()
    raise FlightError(f"no {n} consecutive free UDP ports on 127.0.0.1 for the fleet")
