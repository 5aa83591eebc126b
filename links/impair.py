"""A UDP relay that misbehaves on purpose: seeded loss, delay, jitter, duplication, reordering
and blackouts, per direction, between two UDP peers (a ground station and a vehicle).

Topology::

    peer A  --->  listen (bound here)  --[impair "to"]-->    out socket  --->  peer B (--to)
    peer A  <---  listen               <--[impair "from"]--  out socket  <---  peer B

The relay binds ``listen``; whoever sends to it first is peer A (the last sender wins, as a
MAVLink UDP endpoint learns its peer). Everything from A goes out of a second, ephemeral socket
to ``to`` (peer B); everything B answers to that socket goes back to A. Either side may be the
one that talks first, so the relay fits both ``fly`` (udpin, the vehicle sends first) and a
ground station that sends first (udpout).

Impairments, decided per datagram and per direction (:class:`Impairment`):

* ``loss`` -- drop with this probability (independent, Bernoulli).
* ``delay_s`` and ``jitter_s`` -- each copy is sent ``delay_s + U(-jitter_s, +jitter_s)`` after
  it arrived (clipped at 0). Jitter larger than the spacing of datagrams reorders them.
* ``duplicate`` -- with this probability a second copy is sent (with its own jitter draw).
* ``reorder`` -- with this probability a datagram is held back and released right after the
  next datagram of the same direction (or after ``reorder_hold_s`` if none comes): an explicit
  swap, independent of jitter.
* ``blackouts`` -- ``(start_s, duration_s)`` windows on the relay's clock (seconds since
  :meth:`ImpairmentRelay.start`) during which every datagram arriving is dropped.

Determinism: each direction draws from its own ``numpy`` generator seeded with
``(seed, direction)``, a fixed number of draws per datagram, so the n-th datagram of a direction
meets the same fate in every run with the same seed, whatever the timing. Only blackouts depend
on the clock (they are windows of time by definition).

API::

    with ImpairmentRelay("127.0.0.1:0", "127.0.0.1:14540", Impairment(loss=0.2), seed=1) as r:
        r.listen_address          # give this to peer A
        r.counters("to"), r.counters("from")   # DirectionCounters (forwarded, dropped, ...)

Only the two sockets are touched: no MAVLink parsing, so it relays anything.
"""

from __future__ import annotations

import contextlib
import heapq
import math
import selectors
import socket
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

from links.errors import AddressError
from links.transport import Address, parse_url

__all__ = [
    "DIRECTIONS",
    "DirectionCounters",
    "Impairment",
    "ImpairmentRelay",
    "parse_blackout",
    "parse_duration",
]

Direction = Literal["to", "from"]
#: "to": datagrams from peer A (at ``listen``) towards ``to``; "from": the answers back.
DIRECTIONS: tuple[Direction, Direction] = ("to", "from")
_MAX_DATAGRAM = 65535
#: Draws per datagram (loss, duplicate, reorder, jitter of the copy, jitter of the duplicate):
#: always all five, so the fate of datagram n does not depend on the fates before it.
_DRAWS = 5


@dataclass(frozen=True, slots=True)
class Impairment:
    """What one direction does to its datagrams (see the module docstring)."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_hold_s: float = 0.2
    blackouts: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability within 0..1, got {v!r}")
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number of seconds >= 0, got {v!r}")
        for start, length in self.blackouts:
            if not (math.isfinite(start) and math.isfinite(length) and start >= 0 and length > 0):
                raise ValueError(
                    f"a blackout needs start >= 0 and duration > 0 s, got ({start}, {length})"
                )

    def in_blackout(self, t_s: float) -> bool:
        """Whether relay time ``t_s`` falls in one of the blackout windows."""
        return any(start <= t_s < start + length for start, length in self.blackouts)


@dataclass(slots=True)
class DirectionCounters:
    """What happened to the datagrams of one direction.

    ``received`` = ``forwarded`` + ``dropped`` + ``pending`` (originals); ``duplicated`` counts
    the extra copies sent; ``dropped_blackout`` is the part of ``dropped`` due to blackouts;
    ``delayed`` counts copies sent with a delay > 0; ``reordered`` counts datagrams sent after
    one that arrived later than they did (whatever the cause: jitter or explicit reordering);
    ``send_errors`` counts copies the OS refused.
    """

    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    dropped_blackout: int = 0
    duplicated: int = 0
    delayed: int = 0
    reordered: int = 0
    send_errors: int = 0
    pending: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for printing and logs)."""
        return asdict(self)


@dataclass(order=True, slots=True)
class _Pending:
    due: float
    order: int
    direction: Direction = field(compare=False)
    seq: int = field(compare=False)
    data: bytes = field(compare=False)
    copy: bool = field(compare=False)  # the duplicate, not the original
    arrived: float = field(compare=False)


def _addr(text: str, what: str) -> Address:
    try:
        url = parse_url(text if "://" in text else f"udpin://{text}")
    except AddressError as err:  # name the user's text, not the URL built from it
        raise AddressError(str(err).replace(repr(f"udpin://{text}"), repr(text))) from None
    return url.address if what == "listen" else (socket.gethostbyname(url.host), url.port)


class ImpairmentRelay:
    """The relay (see the module docstring); ``start``/``stop`` or use it as a context manager.

    Parameters
    ----------
    listen : "HOST:PORT" to bind (port 0: ephemeral, read :attr:`listen_address`).
    to : "HOST:PORT" of peer B.
    impair : the same :class:`Impairment` both ways, or a dict ``{"to": ..., "from": ...}``.
    seed : seeds both directions' decisions.
    """

    def __init__(
        self,
        listen: str,
        to: str,
        impair: Impairment | dict[str, Impairment] | None = None,
        *,
        seed: int = 0,
    ) -> None:
        if impair is None:
            impair = Impairment()
        if isinstance(impair, Impairment):
            self.impair: dict[Direction, Impairment] = dict.fromkeys(DIRECTIONS, impair)
        else:
            unknown = set(impair) - set(DIRECTIONS)
            if unknown:
                raise ValueError(f"directions are 'to' and 'from', got {sorted(unknown)}")
            self.impair = {d: impair.get(d, Impairment()) for d in DIRECTIONS}
        self.seed = int(seed)
        self._rng = {
            d: np.random.default_rng(np.random.SeedSequence([self.seed, i]))
            for i, d in enumerate(DIRECTIONS)
        }
        listen_addr = _addr(listen, "listen")
        self._to: Address = _addr(to, "to")
        if self._to[1] == 0:
            raise AddressError(f"bad address {to!r}: the relay's --to needs a non-zero port")
        self._listen = self._bind(listen_addr)
        loop = self._to[0].startswith("127.")
        try:
            self._out = self._bind(("127.0.0.1" if loop else "0.0.0.0", 0))
        except AddressError:
            self._listen.close()
            raise
        self.listen_address: Address = self._listen.getsockname()[:2]
        self._peer_a: Address | None = None
        self._counters = {d: DirectionCounters() for d in DIRECTIONS}
        self._seq = dict.fromkeys(DIRECTIONS, 0)
        self._max_sent_seq = dict.fromkeys(DIRECTIONS, -1)
        self._held: dict[Direction, _Pending | None] = dict.fromkeys(DIRECTIONS)
        self._queue: list[_Pending] = []
        self._order = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()

    @staticmethod
    def _bind(addr: Address) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(addr)
        except OSError as err:
            sock.close()
            raise AddressError(
                f"cannot bind UDP {addr[0]}:{addr[1]}: {err.strerror}; choose another port"
            ) from None
        sock.setblocking(False)
        return sock

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ImpairmentRelay:
        """Start relaying in a background thread; relay time (blackouts) starts now."""
        if self._thread is not None:
            return self
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="impairment-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close both sockets; datagrams still queued are discarded."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for sock in (self._listen, self._out):
            with contextlib.suppress(OSError):
                sock.close()

    def __enter__(self) -> ImpairmentRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def elapsed_s(self) -> float:
        """Relay time: seconds since :meth:`start` (the clock of the blackout windows)."""
        return time.monotonic() - self._t0

    @property
    def peer_a(self) -> Address | None:
        """The last sender to ``listen`` (where answers from ``to`` go)."""
        return self._peer_a

    def counters(self, direction: Direction) -> DirectionCounters:
        """A snapshot of one direction's counters."""
        with self._lock:
            return DirectionCounters(**self._counters[direction].as_dict())

    # ------------------------------------------------------------------ engine
    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listen, selectors.EVENT_READ, "to")
        sel.register(self._out, selectors.EVENT_READ, "from")
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                self._release_stale_holds(now)
                self._flush(now)
                timeout = 0.05
                if self._queue:
                    timeout = min(timeout, max(0.0, self._queue[0].due - now))
                for key, _ in sel.select(timeout):
                    self._drain(key.fileobj, key.data)  # type: ignore[arg-type]
        except OSError:
            if not self._stop.is_set():
                raise
        finally:
            sel.close()

    def _drain(self, sock: socket.socket, direction: Direction) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # ICMP port unreachable from an earlier send: the peer is not up yet
            now = time.monotonic()
            if direction == "to":
                self._peer_a = (str(addr[0]), int(addr[1]))
            elif (socket.gethostbyname(addr[0]), addr[1]) != self._to:
                continue  # only peer B talks to the out socket
            self._arrive(direction, data, now)

    def _arrive(self, direction: Direction, data: bytes, now: float) -> None:
        imp = self.impair[direction]
        u = self._rng[direction].random(_DRAWS)
        seq = self._seq[direction]
        self._seq[direction] = seq + 1
        c = self._counters[direction]
        with self._lock:
            c.received += 1
            if imp.in_blackout(now - self._t0):
                c.dropped += 1
                c.dropped_blackout += 1
                return
            if u[0] < imp.loss:
                c.dropped += 1
                return
            c.pending += 1
        copies = [(False, u[3])] + ([(True, u[4])] if u[1] < imp.duplicate else [])
        held = self._held[direction]
        mine: list[float] = []
        for is_copy, uj in copies:
            delay = max(0.0, imp.delay_s + (2.0 * uj - 1.0) * imp.jitter_s)
            item = _Pending(now + delay, self._next_order(), direction, seq, data, is_copy, now)
            if not is_copy and held is None and u[2] < imp.reorder:
                self._held[direction] = item  # released just after the next datagram
                continue
            heapq.heappush(self._queue, item)
            mine.append(item.due)
        if held is not None and mine:
            # The held datagram leaves right after this later one (same due time at the
            # earliest; the heap breaks ties by insertion order).
            self._held[direction] = None
            held.due = max(held.due, *mine)
            held.order = self._next_order()
            heapq.heappush(self._queue, held)

    def _release_stale_holds(self, now: float) -> None:
        for d in DIRECTIONS:
            held = self._held[d]
            if held is not None and now - held.due >= self.impair[d].reorder_hold_s:
                self._held[d] = None
                heapq.heappush(self._queue, held)

    def _next_order(self) -> int:
        self._order += 1
        return self._order

    def _flush(self, now: float) -> None:
        while self._queue and self._queue[0].due <= now:
            item = heapq.heappop(self._queue)
            self._send(item, now)

    def _send(self, item: _Pending, now: float) -> None:
        d = item.direction
        sock, dest = (self._out, self._to) if d == "to" else (self._listen, self._peer_a)
        c = self._counters[d]
        with self._lock:
            if item.copy:
                c.duplicated += 1
            else:
                c.forwarded += 1
                c.pending -= 1
                if item.seq < self._max_sent_seq[d]:
                    c.reordered += 1
                self._max_sent_seq[d] = max(self._max_sent_seq[d], item.seq)
            if item.due > item.arrived:
                c.delayed += 1
        if dest is None:
            with self._lock:
                c.send_errors += 1
            return
        try:
            sock.sendto(item.data, dest)
        except OSError:
            with self._lock:
                c.send_errors += 1


def parse_duration(text: str, what: str) -> float:
    """``"30ms"``, ``"0.03s"``, ``"2s"`` or a bare number of seconds -> seconds (>= 0).

    Raises ValueError with a one-line message naming ``what``.
    """
    t = text.strip().lower()
    scale = 1.0
    for suffix, s in (("ms", 1e-3), ("us", 1e-6), ("s", 1.0)):
        if t.endswith(suffix):
            t, scale = t[: -len(suffix)], s
            break
    try:
        v = float(t) * scale
    except ValueError:
        raise ValueError(f"{what} must be a duration like 30ms or 0.5s, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{what} must be a finite duration >= 0, got {text!r}")
    return v


def parse_blackout(text: str) -> tuple[float, float]:
    """``"START+DURATION"`` (each a duration, e.g. ``10+3`` or ``10s+500ms``) -> (start, length)."""
    start, sep, length = text.partition("+")
    if not sep:
        raise ValueError(
            f"--blackout must be START+DURATION (e.g. 10+3 or 10s+500ms), got {text!r}"
        )
    s = parse_duration(start, "--blackout start")
    d = parse_duration(length, "--blackout duration")
    if d <= 0:
        raise ValueError(f"--blackout duration must be > 0, got {text!r}")
    return (s, d)
