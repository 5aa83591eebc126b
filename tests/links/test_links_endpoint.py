"""links.url, links.transport.open_endpoint and links.serial_port: one URL grammar, one endpoint
interface, bytes framed by pymavlink's parser (CRC-checked) whichever the transport."""

from __future__ import annotations

import os
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from links.codec import MavlinkCodec
from links.errors import AddressError
from links.serial_port import SerialEndpoint, SerialPortError
from links.transport import UdpEndpoint, open_endpoint
from links.url import looks_like_url, parse_destination, parse_url

_KINDS = ["HEARTBEAT", "STATUSTEXT", "LOCAL_POSITION_NED", "COMMAND_ACK"]


def _frames(kinds: list[int]) -> list[bytes]:
    codec = MavlinkCodec(1, 1)
    mav = codec.mav
    makers = [
        lambda: mav.heartbeat_encode(2, 12, 129, 393216, 4),
        lambda: mav.statustext_encode(6, b"hello serial"),
        lambda: mav.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        lambda: mav.command_ack_encode(400, 0),
    ]
    return [codec.encode(makers[k]()) for k in kinds]


# Noise that is mostly start markers and the header bytes that follow them: a stray 0xFD/0xFE
# announcing a length that swallows the next real frame is what a length-cutting framer loses.
_noise = st.lists(
    st.one_of(st.sampled_from([0xFD, 0xFE, 0x00, 0x01, 0x09, 0xFF]), st.integers(0, 255)),
    max_size=24,
).map(bytes)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    st.lists(st.tuples(st.integers(0, 3), _noise), min_size=1, max_size=10),
    st.lists(st.integers(1, 40), min_size=1, max_size=30),
)
def test_stream_decoding_keeps_every_frame_among_stray_start_markers(pieces, cuts) -> None:
    """Valid frames interleaved with noise full of stray 0xFD/0xFE, cut anywhere: every frame
    comes out, intact and in order, and nothing else."""
    frames = _frames([k for k, _n in pieces])
    stream = b"".join(noise + f for (_k, noise), f in zip(pieces, frames, strict=True))
    rx = MavlinkCodec(245, 190)
    got = []
    pos = i = 0
    while pos < len(stream):
        step = cuts[i % len(cuts)]
        got += rx.decode_stream(stream[pos : pos + step])
        pos += step
        i += 1
    # A stray marker near the end may still wait for the length it announces (<= 280 bytes);
    # a link keeps talking, and 14 heartbeats (294 bytes) later it has been decided.
    flush = _frames([0] * 14)
    for f in flush:
        got += rx.decode_stream(f)
    assert [m.get_msgbuf() for m in got] == [*frames, *flush]
    assert [m.get_type() for m in got[: len(frames)]] == [_KINDS[k] for k, _n in pieces]


@settings(max_examples=15, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 3), _noise), min_size=1, max_size=8))
def test_serial_endpoint_over_a_pty_yields_every_frame_among_noise(pieces) -> None:
    """The same through a real pseudo-terminal and the pyserial endpoint (the kernel's tty layer
    merges and splits the writes as it likes)."""
    frames = _frames([k for k, _n in pieces])
    stream = b"".join(noise + f for (_k, noise), f in zip(pieces, frames, strict=True))
    frames += _frames([0] * 14)  # the link keeps talking (see the property above)
    stream += b"".join(frames[len(pieces) :])
    master, slave = os.openpty()
    try:
        with open_endpoint(f"serial://{os.ttyname(slave)}:115200") as ep:
            assert isinstance(ep, SerialEndpoint)
            rx = MavlinkCodec(245, 190)
            for k in range(0, len(stream), 29):
                os.write(master, stream[k : k + 29])
            got = []
            deadline = time.monotonic() + 5.0
            while len(got) < len(frames) and time.monotonic() < deadline:
                chunk = ep.recv(timeout_s=0.2)
                if chunk is not None:
                    got += ep.decode(rx, chunk[0])
            assert [m.get_msgbuf() for m in got] == frames
            # and the other way: what the endpoint sends arrives byte for byte
            assert ep.send(frames[0]) == 1
            back = b""
            while len(back) < len(frames[0]):
                back += os.read(master, 4096)
            assert back == frames[0]
    finally:
        os.close(master)
        os.close(slave)


def test_udp_endpoint_decodes_datagrams_with_the_same_interface() -> None:
    frames = _frames([0, 2])
    with open_endpoint("udpin://127.0.0.1:0") as ground:
        assert isinstance(ground, UdpEndpoint)
        with open_endpoint(f"127.0.0.1:{ground.local_address[1]}") as vehicle:
            vehicle.send(b"".join(frames))
            got = ground.recv(timeout_s=2.0)
            assert got is not None
            msgs = ground.decode(MavlinkCodec(245, 190), got[0])
            assert [m.get_msgbuf() for m in msgs] == frames


def test_one_url_grammar() -> None:
    assert parse_url("udpin://0.0.0.0:14540").mode == "udpin"
    u = parse_url("127.0.0.1:14550")
    assert (u.mode, u.host, u.port) == ("udpout", "127.0.0.1", 14550)
    assert parse_url("127.0.0.1:14550", bare="udpin").mode == "udpin"
    # MAVSDK's legacy udp://: with a host it sends there, without one it listens everywhere.
    assert str(parse_url("udp://10.1.2.3:14550")) == "udpout://10.1.2.3:14550"
    assert str(parse_url("udp://:14540")) == "udpin://0.0.0.0:14540"
    s = parse_url("serial:///dev/ttyUSB0:921600")
    assert (s.mode, s.device, s.baud) == ("serial", "/dev/ttyUSB0", 921600)
    assert parse_url("serial:///dev/ttyACM0").baud == 57600
    assert parse_url("serial://ttyUSB0:9600").device == "ttyUSB0"  # a relative path
    for bad in (
        "tcp://1.2.3.4:5",
        "127.0.0.1",
        "udpin://x:abc",
        "h:70000",
        "udpout://h:0",
        "udpin://:14540",
        "serial://:57600",
        "serial:///dev/ttyUSB0:fast",
    ):
        with pytest.raises(AddressError):
            parse_url(bad)
    assert parse_destination("udp:10.0.0.1:14550") == ("10.0.0.1", 14550)
    assert parse_destination("udpout://h:1") == ("h", 1)
    assert parse_destination(":14550") == ("127.0.0.1", 14550)
    for bad in ("127.0.0.1", "h:0", "udpin://h:5"):
        with pytest.raises(AddressError):
            parse_destination(bad)
    assert looks_like_url("127.0.0.1:14540") and looks_like_url("serial:///dev/ttyUSB0:57600")
    assert not looks_like_url("plan.json") and not looks_like_url("runs/plan")


def test_serial_errors_are_one_line() -> None:
    with pytest.raises(SerialPortError, match="cannot open serial device /dev/nonexistent-tty"):
        open_endpoint("serial:///dev/nonexistent-tty:57600")
    with pytest.raises(AddressError, match="serial port, not UDP"):
        UdpEndpoint.open("serial:///dev/ttyUSB0:57600")


def test_a_frame_inside_a_false_frame_that_ends_the_datagram_is_found() -> None:
    """A stray v1 marker whose announced length covers a real frame and ends exactly at the end
    of the datagram: pymavlink drops its buffer there; the codec must still re-scan it."""
    frame = _frames([0])[0]
    fake_len = len(frame) + 2 - 8  # 0xFE, len, then the real frame is the rest of the fake one
    datagram = bytes([0xFE, fake_len]) + frame
    assert len(datagram) == 8 + fake_len
    rx = MavlinkCodec(245, 190)
    assert [m.get_msgbuf() for m in rx.decode(datagram)] == [frame]
    assert rx.stats.bad_crc == 1
