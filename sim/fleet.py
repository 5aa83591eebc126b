"""A fleet of vehicles on two shared threads: one physics thread, one io thread for all.

Each :class:`sim.autopilot.Autopilot` alone runs two threads: physics at ``rate_hz`` and an io
thread whose ``select`` wakes every 2 ms. N vehicles in one interpreter then wake about
N × 1,000 times a second and fight for one GIL; on a loaded 2-core machine each wake-up waits for
the scheduler, and 10 vehicles stopped keeping real time (``docs/fleets.md``). PX4 SITL runs one
process per instance, each with its own work queues; here the same effect (a fixed number of
wake-ups, whatever N) comes from one scheduler per fleet:

* **physics**: one thread calls every vehicle's :meth:`sim.runner.PhysicsRunner.lockstep_pass`
  (the same per-vehicle pass as the vehicle's own thread: its own clock, step, navigator tick,
  resync, and its lockstep: no further than ``IO_LAG_MAX_S`` past its last io pass and, at a
  speed factor > 1 in OFFBOARD, waiting for the next setpoint, bounded), then sleeps until the
  earliest vehicle's next step is due. A runner steps when it is within half a step of its
  time, so vehicles whose steps fall close together are stepped in one wake-up: about one or
  two wake-ups per physics period, not N;
* **io**: one thread waits with one ``select`` on every link of every vehicle, hands each
  waiting datagram to its own vehicle (:meth:`sim.autopilot.Autopilot.io_pass`) and runs every
  vehicle's housekeeping (streams, heartbeats, mission timer, truth log) every ``io_period_s``,
  the period of the vehicle's own io thread.

Every vehicle stays its own MAVLink endpoint (its own sockets, system id, parameters, clock and
counters); only the threads are shared. ``uavmission sim --count N`` uses this.
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

from sim.emitters import GEODETIC_STREAMS, prefetch_geodetic

if TYPE_CHECKING:
    from sim.autopilot import Autopilot
    from sim.link import VehicleLink

__all__ = ["FleetScheduler"]

#: The io thread's housekeeping period [s]: that of a vehicle's own io thread.
IO_PERIOD_S = 0.002
#: The longest the physics thread sleeps at a time (a stop is seen within it).
MAX_SLEEP_S = 0.01


class FleetScheduler:
    """Runs several :class:`Autopilot` on one physics thread and one io thread.

    Use ``with FleetScheduler(vehicles):`` or :meth:`start` / :meth:`stop`. The vehicles must not
    be started by themselves: :meth:`start` starts each one's clock without its threads.
    Errors of one vehicle are counted in its own ``stats()``, as with its own threads; an error
    of the scheduler itself is counted in :attr:`errors` (last one in :attr:`last_error`) and the
    loop goes on.
    """

    def __init__(self, vehicles: Sequence[Autopilot], *, io_period_s: float = IO_PERIOD_S) -> None:
        if not vehicles:
            raise ValueError("a fleet needs at least one vehicle")
        if not io_period_s > 0:
            raise ValueError(f"io_period_s must be positive, got {io_period_s}")
        self.vehicles = tuple(vehicles)
        self.io_period_s = float(io_period_s)
        self.errors = 0
        self.last_error = ""
        #: Wake-ups of each thread since start (for the bench and the tests).
        self.physics_wakeups = 0
        self.io_wakeups = 0
        #: The longest physics pass over all vehicles, and the longest the physics thread woke
        #: after it asked to [s]: where a vehicle's lateness comes from (its own steps, or the
        #: machine not running the thread).
        self.longest_physics_pass_s = 0.0
        self.longest_oversleep_s = 0.0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start every vehicle's clock (links opened if not yet), then the two threads."""
        if self._threads:
            raise RuntimeError("the fleet is already running")
        self._stop.clear()
        for ap in self.vehicles:
            ap.start(threads=False)
        for target, name in ((self._physics_loop, "fleet-physics"), (self._io_loop, "fleet-io")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Stop the threads, then every vehicle (its truth log drained, sockets closed);
        idempotent."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        for ap in self.vehicles:
            ap.stop()

    def __enter__(self) -> FleetScheduler:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        """Both threads alive."""
        return bool(self._threads) and all(t.is_alive() for t in self._threads)

    def _count(self, where: str, err: Exception) -> None:
        self.errors += 1
        self.last_error = f"{where}: {type(err).__name__}: {err}"

    # ------------------------------------------------------------------ physics thread
    def _physics_loop(self) -> None:
        runners = [ap.runner for ap in self.vehicles]
        stop = self._stop
        clock = time.monotonic
        while not stop.is_set():
            self.physics_wakeups += 1
            t0 = clock()
            delay = MAX_SLEEP_S
            for runner in runners:
                try:
                    # The vehicle's own lockstep, as on its own thread: one navigator tick at
                    # most, none while it waits for its io pass or (speed > 1, OFFBOARD) for
                    # its offboard stream. A waiting vehicle holds only its own clock.
                    delay = min(delay, runner.lockstep_pass())
                except Exception as err:  # the pass counts its own step errors; this is a bug
                    self._count("physics", err)
            t1 = clock()
            self.longest_physics_pass_s = max(self.longest_physics_pass_s, t1 - t0)
            if delay > 0:
                stop.wait(delay)
                self.longest_oversleep_s = max(self.longest_oversleep_s, clock() - t1 - delay)
            else:
                time.sleep(0)  # behind: let the io thread in between ticks (it waits on the GIL)

    # ------------------------------------------------------------------ io thread
    def _io_loop(self) -> None:
        stop = self._stop
        period = self.io_period_s
        next_housekeeping = time.monotonic()
        while not stop.is_set():
            self.io_wakeups += 1
            # Rebuilt each pass: a vehicle can open a link at any time (Autopilot.add_link).
            owner: dict[VehicleLink, Autopilot] = {}
            for ap in self.vehicles:
                for link in ap.links:
                    owner[link] = ap
            timeout = max(0.0, next_housekeeping - time.monotonic())
            try:
                ready, _, _ = select.select(list(owner), [], [], timeout)
            except (OSError, ValueError):  # a link closed under us: the next pass rebuilds
                ready = []
            now = time.monotonic()
            housekeeping = now >= next_housekeeping
            if housekeeping:
                next_housekeeping += period
                if next_housekeeping < now:  # late (a loaded machine): no burst of passes
                    next_housekeeping = now + period
            if housekeeping and len(self.vehicles) > 1:
                self._prefetch_geodetic()
            waiting: dict[Autopilot, list[VehicleLink]] = {}
            for link in ready:
                waiting.setdefault(owner[link], []).append(link)
            for ap in self.vehicles:
                links = waiting.get(ap)
                if links is None and not housekeeping:
                    continue
                try:
                    ap.io_pass(links or [], housekeeping=housekeeping)
                except Exception as err:  # io_pass never raises; a bug must not stop the fleet
                    self._count("io", err)

    def _prefetch_geodetic(self) -> None:
        # The vehicles of a fleet step together, so their position streams fall due in the
        # same pass: one pymap3d call for all of them instead of one each (pymap3d costs per
        # call, ~0.2 ms, and was 14 % of a flying fleet's CPU). Values are unchanged
        # (``sim.emitters.prefetch_geodetic``); a slot sent late, with an older snapshot,
        # just converts its own.
        due = []
        for ap in self.vehicles:
            snap = ap.runner.snap
            if ap.streams.any_due(GEODETIC_STREAMS, snap.t_s):
                due.append(snap)
        if len(due) > 1:
            try:
                prefetch_geodetic(due)
            except Exception as err:  # an optimisation: the emitters convert on their own
                self._count("io", err)
