"""Stale, reordered and duplicated messages on both sides; the command retry protocol.

Oracles: the true send order (each message's index), numpy statistics of the dating error, and
a pymavlink peer on a real loopback socket that records what the ground sent.
"""

from __future__ import annotations

import socket
import threading

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from links.transport import UdpEndpoint
from mission.ground.link import VehicleLink
from mission.ground.ordering import SequenceOrder
from sim.offboard import SenderClock, SetpointOrder


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(10, 900),
    depth=st.floats(0.0, 20.0),
    dup=st.floats(0.0, 0.3),
    seed=st.integers(0, 2**31),
)
def test_only_messages_newer_than_every_accepted_one_are_taken(n, depth, dup, seed) -> None:
    """Frames of one type, displaced by up to ``depth`` places and duplicated: exactly the
    ones sent after every frame taken so far are taken (sequence wraps every 256)."""
    rng = np.random.default_rng(seed)
    arrival = np.arange(n) + rng.uniform(0.0, depth, n)
    idx = list(np.argsort(arrival, kind="stable"))
    copies = [i for i in idx for _ in range(2 if rng.random() < dup else 1)]
    order = SequenceOrder()
    taken, newest = [], -1
    expected = []
    for k, i in enumerate(copies):
        if i > newest:
            expected.append(i)
            newest = i
        if order.accept((1, 1), "HEARTBEAT", int(i) & 0xFF, k * 1e-3):
            taken.append(i)
    assert taken == expected


def test_after_a_silence_the_next_frame_is_new_whatever_its_sequence() -> None:
    order = SequenceOrder(resync_s=0.5)
    assert order.accept((1, 1), "HEARTBEAT", 10, 0.0)
    assert not order.accept((1, 1), "HEARTBEAT", 9, 0.01)  # late
    assert not order.accept((1, 1), "HEARTBEAT", 10, 0.02)  # duplicate
    assert order.accept((1, 1), "HEARTBEAT", 5, 3.0)  # 3 s later: the sender moved on
    assert order.accept((1, 1), "LOCAL_POSITION_NED", 4, 3.01)  # another type: its own newest
    assert order.stale == 2


def _setpoint(mav, t_ms: int):
    msg = mav.set_position_target_local_ned_encode(t_ms, 1, 1, 1, 0x0800, *([0.0] * 11))
    return mav.decode(bytearray(msg.pack(mav)))


def test_vehicle_drops_setpoints_sent_before_the_newest_applied() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    order = SetpointOrder()
    fresh = [order.fresh(_setpoint(mav, t)) for t in (100, 120, 110, 120, 140, 50_000, 30)]
    # 110 is late, the second 120 a duplicate; 30 after 50 000 is a restarted sender.
    assert fresh == [True, True, False, False, True, True, True]
    assert order.dropped == 2
    unstamped = SetpointOrder()
    assert all(unstamped.fresh(_setpoint(mav, 0)) for _ in range(3))  # a sender that never stamps


def test_sender_clock_takes_the_jitter_out_of_the_arrival_times() -> None:
    """50 Hz setpoints, 30 +- 20 ms late, the vehicle at 1x and 3x: dated by the sender's
    stamps, their spread around the true send instant shrinks below the jitter's (to 40-70 %
    of it: the least delay and the clocks' ratio are re-estimated as they go)."""
    for rate in (1.0, 3.0):
        rng = np.random.default_rng(3)
        sent = np.arange(0.0, 6.0, 0.02)  # sender seconds
        arrive = 100.0 + rate * sent + 0.03 + rng.uniform(-0.02, 0.02, sent.size)
        clock, kept = SenderClock(), []
        newest = -1.0
        for i in np.argsort(arrive):
            if sent[i] <= newest:
                continue  # dropped by SetpointOrder
            newest = sent[i]
            kept.append((rate * sent[i], arrive[i], clock.sent_at(round(sent[i] * 1e3), arrive[i])))
        k = np.array(kept)
        late = k[k[:, 0] > rate * 2.0]  # after the clocks' ratio is known
        raw = np.std(late[:, 1] - late[:, 0])
        dated = np.std(late[:, 2] - late[:, 0])
        assert raw > 0.008
        assert dated < 0.75 * raw, (rate, raw, dated)
        # The mean delay is kept (the ground compensates it), within 10 ms.
        assert abs(np.mean(late[:, 2] - late[:, 1])) < 0.01


def test_commands_are_resent_with_confirmation_incremented() -> None:
    """A vehicle (pymavlink on a real socket) that ignores the first two COMMAND_LONGs: the
    ground resends after its timeout with confirmation 0, 1, 2 and takes the third's ACK."""
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(0.1)
    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    link = VehicleLink(ep, None)
    link.start()
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    seen: list[int] = []
    stop = threading.Event()

    def serve() -> None:
        ground = ("127.0.0.1", ep.local_address[1])
        parser = mavlink2.MAVLink(None)
        while not stop.is_set():
            hb = mav.heartbeat_encode(2, 12, 0x81, 0, 4)
            vehicle.sendto(hb.pack(mav), ground)
            try:
                data, _ = vehicle.recvfrom(2048)
            except TimeoutError:
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_LONG":
                    seen.append(int(msg.confirmation))
                    if len(seen) == 3:
                        ack = mav.command_ack_encode(msg.command, 0, 0, 0, 245, 190)
                        vehicle.sendto(ack.pack(mav), ground)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        for _ in range(100):
            if link.target is not None:
                break
            threading.Event().wait(0.02)
        assert link.target == (1, 1)
        result = link.command_long(400, (1,), timeout_s=0.2)
    finally:
        stop.set()
        t.join(timeout=2)
        link.close()
        vehicle.close()
    assert result == 0
    assert seen == [0, 1, 2]
    assert not link.command_rtts_s  # a retried command's round trip is not taken (Karn)


def test_a_silence_is_measured_at_the_arrival_that_ends_it() -> None:
    """A pymavlink vehicle on a real socket sends heartbeats, falls silent for 0.8 s, then goes
    on: the ground keeps that gap (start, length) even though nobody polled during it, which
    is what lets fly name a blackout as long as its own timeout (issue 12)."""
    import time

    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ep = UdpEndpoint.open("udpin://127.0.0.1:0")
    link = VehicleLink(ep, None)
    link.start()
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    ground = ("127.0.0.1", ep.local_address[1])

    def beat(n: int) -> float:
        for _ in range(n):
            vehicle.sendto(mav.heartbeat_encode(2, 12, 0x81, 0, 4).pack(mav), ground)
            mav.seq = (mav.seq + 1) % 256  # pack() does not advance it (send() would)
            time.sleep(0.02)
        return time.monotonic()

    try:
        last_before = beat(10)
        assert link.last_gap() is None
        time.sleep(0.8)
        first_after = time.monotonic()
        beat(3)
        for _ in range(100):
            if link.last_gap() is not None:
                break
            time.sleep(0.01)
        gap = link.last_gap()
    finally:
        link.close()
        vehicle.close()
    assert gap is not None
    start, length = gap
    # The gap spans the sleep: it starts at (or just before) the last heartbeat before it and
    # ends at the first after it; the wall clock of this process is the oracle.
    assert last_before - 0.1 <= start <= last_before + 0.01
    assert first_after - last_before - 0.01 <= length <= first_after - last_before + 0.3
