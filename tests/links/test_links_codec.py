"""links.codec and links.transport: robust decoding, signing, bytewise params, UDP peers."""

from __future__ import annotations

import os
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from links.codec import MavlinkCodec, decode_param_value, encode_param_value, load_signing_key
from links.codec import mavlink as mav
from links.errors import AddressError
from links.transport import UdpEndpoint, parse_url


def _cmd(codec: MavlinkCodec, command: int = 400, p1: float = 1.0) -> bytes:
    return codec.encode(codec.mav.command_long_encode(1, 1, command, 0, p1, 0, 0, 0, 0, 0, 0))


def test_round_trip_keeps_fields_ids_and_sequence() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(245, 190)
    frames = [tx.encode(tx.mav.heartbeat_encode(2, 12, 129, 50593792, 4, 3)) for _ in range(3)]
    msgs = [m for f in frames for m in rx.decode(f)]
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 3
    assert [m.get_seq() for m in msgs] == [0, 1, 2]
    assert msgs[0].get_srcSystem() == 1 and msgs[0].get_srcComponent() == 1
    assert msgs[0].custom_mode == 50593792 and msgs[0].base_mode == 129
    assert frames[0][0] == mav.PROTOCOL_MARKER_V2


def test_truncated_bad_crc_and_unknown_id_are_counted_and_do_not_hide_good_frames() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(245, 190)
    good = _cmd(tx)
    bad = bytearray(_cmd(tx))
    bad[12] ^= 0x5A  # payload byte: CRC no longer matches
    unknown = bytearray(_cmd(tx))
    unknown[7], unknown[8], unknown[9] = 0x99, 0x99, 0x00  # msgid 39321 is not in common
    got = rx.decode(bytes(bad) + good + bytes(unknown) + good[:9])
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]
    s = rx.stats
    assert (s.bad_crc, s.unknown_id, s.truncated, s.accepted) == (1, 1, 1, 1)


def test_truncation_does_not_leak_into_next_datagram() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(245, 190)
    good = _cmd(tx)
    assert rx.decode(good[:15]) == []
    assert [m.get_type() for m in rx.decode(good)] == ["COMMAND_LONG"]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_decode_never_raises_on_arbitrary_bytes(data: bytes) -> None:
    rx = MavlinkCodec(1, 1)
    out = rx.decode(data)
    assert isinstance(out, list)
    assert rx.stats.other_errors == 0


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_int32_params_are_bytewise(value: int) -> None:
    bits = value & 0xFFFFFFFF
    # A float32 signalling-NaN pattern is quieted by Python's float (a double): the one documented
    # loss of bytewise encoding in Python (e.g. -4194305). Every other INT32 survives exactly.
    if (bits >> 23) & 0xFF == 0xFF and bits & 0x7FFFFF and not bits & 0x400000:
        return
    wire = encode_param_value(value, mav.MAV_PARAM_TYPE_INT32)
    assert struct.pack("<f", wire) == struct.pack("<i", value)
    assert decode_param_value(wire, mav.MAV_PARAM_TYPE_INT32) == value


def test_signing_rejects_unsigned_wrong_key_and_replay(tmp_path) -> None:
    key = os.urandom(32)
    keyfile = tmp_path / "k.key"
    keyfile.write_bytes(key)
    assert load_signing_key(keyfile) == key
    (tmp_path / "hex.key").write_text(key.hex())
    assert load_signing_key(tmp_path / "hex.key") == key
    vehicle = MavlinkCodec(1, 1, signing_key=key)
    good_gcs = MavlinkCodec(245, 190, signing_key=key)
    plain_gcs = MavlinkCodec(245, 190)
    evil_gcs = MavlinkCodec(245, 191, signing_key=os.urandom(32))
    signed = _cmd(good_gcs)
    assert signed[2] & mav.MAVLINK_IFLAG_SIGNED
    assert [m.get_type() for m in vehicle.decode(signed)] == ["COMMAND_LONG"]
    assert vehicle.decode(_cmd(plain_gcs)) == []
    assert vehicle.decode(_cmd(evil_gcs)) == []
    assert vehicle.decode(signed) == []  # replayed: timestamp not newer
    s = vehicle.stats
    assert (s.accepted, s.unsigned_rejected, s.bad_signature) == (1, 1, 2)
    # and the vehicle's own frames verify on the ground side
    hb = vehicle.encode(vehicle.mav.heartbeat_encode(2, 12, 1, 0, 3, 3))
    assert [m.get_type() for m in good_gcs.decode(hb)] == ["HEARTBEAT"]


def test_url_parsing() -> None:
    assert parse_url("udpin://0.0.0.0:14540").mode == "udpin"
    u = parse_url("127.0.0.1:14550")
    assert (u.mode, u.host, u.port) == ("udpout", "127.0.0.1", 14550)
    for bad in ("tcp://1.2.3.4:5", "127.0.0.1", "udpin://x:abc", "h:70000", "udpout://h:0"):
        with pytest.raises(AddressError):
            parse_url(bad)


def test_udp_endpoints_learn_peers_over_one_socket() -> None:
    with UdpEndpoint.open("udpin://127.0.0.1:0") as ground:
        port = ground.local_address[1]
        with UdpEndpoint.open(f"udpout://127.0.0.1:{port}") as vehicle:
            assert ground.peers() == []
            assert vehicle.send(b"hello") == 1
            got = ground.recv(timeout_s=2.0)
            assert got is not None and got[0] == b"hello"
            assert got[1] == vehicle.local_address
            assert ground.peers() == [vehicle.local_address]
            ground.send(b"answer")
            back = vehicle.recv(timeout_s=2.0)
            assert back is not None and back[0] == b"answer"
            # a third party that talks to the vehicle is answered too
            with UdpEndpoint.open(f"udpout://127.0.0.1:{vehicle.local_address[1]}") as other:
                other.send(b"hi")
                assert vehicle.recv(timeout_s=2.0) is not None
                assert vehicle.send(b"both") == 2
                assert other.recv(timeout_s=2.0) is not None
    with UdpEndpoint.open("udpin://127.0.0.1:0") as a, pytest.raises(AddressError):
        UdpEndpoint.open(f"udpin://127.0.0.1:{a.local_address[1]}")
