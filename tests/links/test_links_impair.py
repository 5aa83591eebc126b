"""links.impair: the impairment relay against independent statistics (binomial bounds, delay
quantiles of the uniform jitter, ordering, duplicates, blackout windows) and determinism.

Every datagram carries its own sequence number and send time, so the receiving peer measures
loss, delay, reordering and duplication by itself; the relay's counters are then checked against
those measurements. Only loopback.
"""

from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter

import numpy as np
import pytest
from scipy import stats

from links.errors import AddressError
from links.impair import Impairment, ImpairmentRelay, parse_blackout, parse_duration

pytestmark = pytest.mark.system

_FMT = "<Id"  # sequence number, sender's monotonic send time


class Peer:
    """A UDP peer on loopback that records (seq, send time, receive time) of what it gets."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a loaded machine may not schedule the reader for a while: room for a few thousand
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.address = self.sock.getsockname()
        self.got: list[tuple[int, float, float]] = []
        self.last_sender: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except (TimeoutError, OSError):
                continue
            seq, sent = struct.unpack(_FMT, data[: struct.calcsize(_FMT)])
            self.last_sender = addr
            self.got.append((seq, sent, time.monotonic()))

    def send(self, seq: int, to: tuple[str, int]) -> float:
        t = time.monotonic()
        self.sock.sendto(struct.pack(_FMT, seq, t), to)
        return t

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()


@pytest.fixture
def peers():
    a, b = Peer(), Peer()
    yield a, b
    a.close()
    b.close()


def _pump(a: Peer, to: tuple[str, int], n: int, spacing_s: float = 0.0) -> list[float]:
    """Send n numbered datagrams; bursts of 20 when ``spacing_s`` is 0 (socket buffers)."""
    sent = []
    t_next = time.monotonic()
    for k in range(n):
        sent.append(a.send(k, to))
        if spacing_s > 0:
            t_next += spacing_s
            time.sleep(max(0.0, t_next - time.monotonic()))
        elif k % 20 == 19:
            time.sleep(0.005)
    return sent


def _settle(peer: Peer, relay: ImpairmentRelay, direction: str, quiet_s: float = 0.4) -> None:
    """Wait until the relay has nothing pending in ``direction`` and the peer went quiet."""
    end = time.monotonic() + 20.0
    last = -1
    while time.monotonic() < end:
        time.sleep(quiet_s)
        n = len(peer.got)
        if n == last and relay.counters(direction).pending == 0:  # type: ignore[arg-type]
            return
        last = n
    raise AssertionError("the relay did not settle")


def _binom_ok(k: int, n: int, p: float, alpha: float = 1e-6) -> bool:
    lo, hi = stats.binom.interval(1.0 - alpha, n, p)
    return lo <= k <= hi


def _relay(b: Peer, impair, seed: int = 7) -> ImpairmentRelay:
    return ImpairmentRelay("127.0.0.1:0", f"127.0.0.1:{b.address[1]}", impair, seed=seed)


def test_loss_rate_is_binomial_and_per_direction(peers) -> None:
    a, b = peers
    n, p = 3000, 0.2
    with _relay(b, {"to": Impairment(), "from": Impairment(loss=p)}) as r:
        _pump(a, r.listen_address, n)
        _settle(b, r, "to")
        seqs = [s for s, _, _ in b.got]
        assert sorted(seqs) == list(range(n))  # the "to" direction is clean
        out_addr = b.last_sender
        assert out_addr is not None
        _pump(b, out_addr, n)  # answers go back to peer A
        _settle(a, r, "from")
        got = [s for s, _, _ in a.got]
        assert len(set(got)) == len(got)
        assert _binom_ok(n - len(got), n, p), n - len(got)
        c_to, c_from = r.counters("to"), r.counters("from")
    assert (c_to.received, c_to.forwarded, c_to.dropped) == (n, n, 0)
    assert (c_from.received, c_from.forwarded, c_from.dropped) == (n, len(got), n - len(got))
    assert c_from.duplicated == c_from.reordered == c_from.send_errors == 0


def test_delay_and_jitter_follow_the_uniform_law_and_reorder(peers) -> None:
    a, b = peers
    delay, jitter, n = 0.030, 0.020, 300
    with _relay(b, Impairment(delay_s=delay, jitter_s=jitter)) as r:
        _pump(a, r.listen_address, n, spacing_s=0.01)
        _settle(b, r, "to")
        c = r.counters("to")
    seqs = [s for s, _, _ in b.got]
    assert sorted(seqs) == list(range(n))
    lat = np.array([t_recv - t_sent for _, t_sent, t_recv in b.got])
    # U(delay - jitter, delay + jitter) plus scheduling noise, which only adds: quantiles may be
    # late (generously, a loaded machine) but never early.
    for q in (0.1, 0.5, 0.9):
        expect = delay - jitter + 2 * jitter * q
        assert expect - 0.002 <= np.quantile(lat, q) <= expect + 0.015, (q, np.quantile(lat, q))
    assert lat.min() >= delay - jitter - 0.001
    # datagrams 10 ms apart with a 40 ms wide jitter: some overtake others
    seen_max, late = -1, 0
    for s in seqs:
        late += s < seen_max
        seen_max = max(seen_max, s)
    assert late > 0.1 * n
    assert c.reordered == late and c.delayed == n and c.forwarded == n


def test_fixed_delay_keeps_order(peers) -> None:
    a, b = peers
    with _relay(b, Impairment(delay_s=0.05)) as r:
        sent = _pump(a, r.listen_address, 100, spacing_s=0.005)
        _settle(b, r, "to")
        assert r.counters("to").reordered == 0
    assert [s for s, _, _ in b.got] == list(range(100))
    lat = np.array([t_recv - sent[s] for s, _, t_recv in b.got])
    assert lat.min() >= 0.049 and np.median(lat) < 0.05 + 0.015


def test_duplicates_are_binomial_and_counted(peers) -> None:
    a, b = peers
    n, p = 2000, 0.1
    with _relay(b, Impairment(duplicate=p)) as r:
        _pump(a, r.listen_address, n)
        _settle(b, r, "to")
        c = r.counters("to")
    counts = Counter(s for s, _, _ in b.got)
    assert set(counts) == set(range(n)) and max(counts.values()) == 2
    dups = sum(v - 1 for v in counts.values())
    assert _binom_ok(dups, n, p), dups
    assert c.duplicated == dups and c.forwarded == n


def test_explicit_reordering_swaps_neighbours(peers) -> None:
    a, b = peers
    n, p = 1000, 0.1
    # Spaced so each datagram has reached the relay before the next is sent.
    with _relay(b, Impairment(reorder=p)) as r:
        _pump(a, r.listen_address, n, spacing_s=0.002)
        _settle(b, r, "to")
        c = r.counters("to")
    seqs = [s for s, _, _ in b.got]
    assert sorted(seqs) == list(range(n))
    pos = {s: i for i, s in enumerate(seqs)}
    # every datagram is displaced by at most one place: swaps of neighbours only
    assert all(abs(pos[s] - s) <= 1 for s in range(n))
    swaps = sum(1 for s in range(n - 1) if pos[s] == pos[s + 1] + 1)
    # a datagram following a held one cannot itself be held: the hold rate of this two-state
    # chain is p / (1 + p)
    assert _binom_ok(swaps, n, p / (1 + p)), swaps
    assert c.reordered == swaps


def test_blackout_window_drops_everything_inside_it(peers) -> None:
    a, b = peers
    start, length = 0.6, 0.5
    with _relay(b, Impairment(blackouts=((start, length),))) as r:
        t0 = time.monotonic()
        sent = _pump(a, r.listen_address, 320, spacing_s=0.005)
        _settle(b, r, "to")
        c = r.counters("to")
    rel = np.array(sent) - t0  # relay clock starts just before t0
    arrived = {s for s, _, _ in b.got}
    margin = 0.03
    inside = [k for k, t in enumerate(rel) if start + margin < t < start + length - margin]
    outside = [k for k, t in enumerate(rel) if t < start - margin or t > start + length + margin]
    assert inside and outside
    assert not arrived & set(inside)
    assert set(outside) <= arrived
    assert c.dropped == c.dropped_blackout == 320 - len(arrived)
    assert len(inside) <= c.dropped_blackout <= len(inside) + 2 * margin / 0.005 + 2


def _fates(seed: int) -> list[int]:
    a, b = Peer(), Peer()
    try:
        imp = Impairment(loss=0.3, duplicate=0.2, reorder=0.1)
        with _relay(b, imp, seed=seed) as r:
            _pump(a, r.listen_address, 400, spacing_s=0.002)
            _settle(b, r, "to", quiet_s=0.3)
        return [s for s, _, _ in b.got]
    finally:
        a.close()
        b.close()


def test_same_seed_same_fates_other_seed_other_fates() -> None:
    one, two, other = _fates(11), _fates(11), _fates(12)
    assert one == two
    assert Counter(one) != Counter(other)


def test_bad_values_and_addresses() -> None:
    with pytest.raises(ValueError, match="loss"):
        Impairment(loss=1.5)
    with pytest.raises(ValueError, match="jitter_s"):
        Impairment(jitter_s=-0.01)
    with pytest.raises(ValueError, match="blackout"):
        Impairment(blackouts=((1.0, 0.0),))
    assert parse_duration("30ms", "d") == pytest.approx(0.03)
    assert parse_duration("0.5s", "d") == 0.5 and parse_duration("2", "d") == 2.0
    with pytest.raises(ValueError, match="duration"):
        parse_duration("fast", "--delay")
    assert parse_blackout("10+3") == (10.0, 3.0)
    assert parse_blackout("1s+500ms") == (1.0, 0.5)
    with pytest.raises(ValueError, match="START"):
        parse_blackout("10")
    with pytest.raises(AddressError, match="HOST:PORT"):
        ImpairmentRelay("127.0.0.1", "127.0.0.1:14540")
    with pytest.raises(AddressError, match="non-zero"):
        ImpairmentRelay("127.0.0.1:0", "127.0.0.1:0")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "mission", "relay", *args]


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--to", "127.0.0.1:9", "--loss", "2"], "--loss"),
        (["--to", "127.0.0.1:9", "--delay", "soon"], "--delay"),
        (["--to", "127.0.0.1:9", "--jitter", "1/2/3"], "--jitter"),
        (["--to", "127.0.0.1:9", "--blackout", "5"], "--blackout"),
        (["--to", "nowhere"], "HOST:PORT"),
    ],
)
def test_cli_bad_values_are_one_line(args: list[str], match: str) -> None:
    from typer.testing import CliRunner

    from mission.cli import app

    out = CliRunner().invoke(app, ["relay", *args])
    assert out.exit_code == 2, out.output
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], out.stderr
    assert "Traceback" not in out.output


def test_cli_relays_and_prints_counters_on_ctrl_c(peers) -> None:
    a, b = peers
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        _cli("--listen", f"127.0.0.1:{port}", "--to", f"127.0.0.1:{b.address[1]}",
             "--loss", "0/0.5", "--delay", "5ms", "--seed", "3"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stderr is not None
        assert "relay" in proc.stderr.readline()  # bound and running
        _pump(a, ("127.0.0.1", port), 200, spacing_s=0.002)
        end = time.monotonic() + 10
        while len(b.got) < 200 and time.monotonic() < end:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert sorted(s for s, _, _ in b.got) == list(range(200))
    to_line = next(line for line in out.splitlines() if line.startswith("to "))
    assert "received 200 forwarded 200 dropped 0" in to_line
    assert "Traceback" not in err
