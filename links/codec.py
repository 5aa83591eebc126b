"""MAVLink 2 (common dialect) frames <-> pymavlink messages, robustly; optional MAVLink 2 signing.

This is the only module that decodes MAVLink bytes. It is pure: no sockets, no threads. One
``MavlinkCodec`` belongs to one end of one link (its own system/component id and its own
outgoing sequence number); both the vehicle (``sim.autopilot``) and the ground side
(``mission.ground``) use it.

API (stable)::

    codec = MavlinkCodec(system_id=245, component_id=190)      # ground side
    frame = codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 4))   # bytes for one datagram
    for msg in codec.decode(datagram):      # never raises; rejected frames are counted
    codec.decode_stream(chunk)              # the same for a byte stream cut anywhere (serial)
        msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg.to_dict()
    codec.stats.as_dict()                   # counts of accepted and rejected frames, by reason
    mavlink.MAV_CMD_NAV_TAKEOFF             # the dialect module (constants, enums)

Robustness: every datagram is parsed with a fresh parser state, so a truncated frame at the end
of one datagram cannot corrupt the next one. A frame that fails its CRC is skipped by one byte
and the parser re-synchronises on the next start marker (as PX4's parser does), so a corrupted
frame never hides a valid one after it. Unknown message ids are dropped and counted.

Signing (MAVLink 2, HMAC-SHA256 truncated to 48 bits, pymavlink's implementation): with a key,
outgoing frames are signed and incoming frames must carry a valid signature; unsigned frames and
frames whose signature or timestamp is wrong are rejected and counted separately.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from links.errors import LinkError

__all__ = [
    "CodecStats",
    "MavlinkCodec",
    "decode_param_value",
    "encode_param_value",
    "load_signing_key",
    "mavlink",
]

#: Seconds between the Unix epoch and the MAVLink signing epoch (2015-01-01T00:00:00Z).
_SIGNING_EPOCH_UNIX_S = 1420070400.0
_V2_MARKER = mavlink.PROTOCOL_MARKER_V2
_V1_MARKER = mavlink.PROTOCOL_MARKER_V1


def _impossible_v2_header(data: bytes, start: int) -> bool:
    """A v2 start marker whose incompat_flags has a bit other than "signed": not a frame."""
    return (
        len(data) > start + 2
        and data[start] == _V2_MARKER
        and (data[start + 2] & ~mavlink.MAVLINK_IFLAG_SIGNED) != 0
    )


class SigningKeyError(LinkError):
    """A signing key file is missing or unusable."""

    exit_code = 2


def load_signing_key(path: str | Path) -> bytes:
    """Read a MAVLink 2 signing key (32 bytes) from a file.

    The file may hold the 32 raw key bytes, or the key as 64 hexadecimal characters, or any
    other text, which is taken as a passphrase and hashed with SHA-256 (MAVProxy's
    ``signing setup <passphrase>`` convention).

    Raises
    ------
    SigningKeyError
        If the file cannot be read or is empty.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise SigningKeyError(
            f"cannot read signing key file {p}: {err.strerror}; pass an existing file"
        ) from None
    if len(raw) == 32:
        return raw
    text = raw.strip()
    if not text:
        raise SigningKeyError(f"signing key file {p} is empty; put 32 bytes or a passphrase in it")
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    return hashlib.sha256(text).digest()


def signing_timestamp_now() -> int:
    """The current MAVLink signing timestamp: units of 10 µs since 2015-01-01 UTC."""
    return int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000)


#: struct formats placing each integer param_type bit for bit in the 4 bytes of a float32.
_BYTEWISE_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B3x",
    mavlink.MAV_PARAM_TYPE_INT8: "<b3x",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H2x",
    mavlink.MAV_PARAM_TYPE_INT16: "<h2x",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def encode_param_value(value: float | int, param_type: int) -> float:
    """Encode a parameter value into PARAM_VALUE/PARAM_SET's float field, bytewise (PX4).

    Integer types are placed bit for bit in the float (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_
    BYTEWISE``), so an INT32 of 1 travels as the float whose bits are 0x00000001. Known limit:
    an INT32 whose bits form a float32 *signalling* NaN (e.g. -4194305) is quieted by Python's
    double-precision float and does not survive; no parameter of this project uses such values.
    """
    if param_type == mavlink.MAV_PARAM_TYPE_REAL32:
        return float(value)
    fmt = _BYTEWISE_FORMATS.get(param_type)
    if fmt is None:
        raise ValueError(f"unsupported MAVLink param_type {param_type}")
    return float(struct.unpack("<f", struct.pack(fmt, int(value)))[0])


def decode_param_value(wire_value: float, param_type: int) -> float | int:
    """Inverse of :func:`encode_param_value`: the parameter's value from the float field."""
    if param_type == mavlink.MAV_PARAM_TYPE_REAL32:
        return float(wire_value)
    fmt = _BYTEWISE_FORMATS.get(param_type)
    if fmt is None:
        raise ValueError(f"unsupported MAVLink param_type {param_type}")
    # NaN bit patterns are legal integer encodings; struct keeps the payload bits.
    return int(struct.unpack(fmt, struct.pack("<f", wire_value))[0])


@dataclass(slots=True)
class CodecStats:
    """Counts of frames seen by :meth:`MavlinkCodec.decode`, by outcome (mutable counters)."""

    datagrams: int = 0
    accepted: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    truncated: int = 0
    garbage_bytes: int = 0
    unknown_id: int = 0
    unsigned_rejected: int = 0
    bad_signature: int = 0
    other_errors: int = 0

    @property
    def rejected(self) -> int:
        """Frames refused for any reason (garbage bytes between frames are not frames)."""
        return (
            self.bad_crc
            + self.bad_length
            + self.truncated
            + self.unknown_id
            + self.unsigned_rejected
            + self.bad_signature
            + self.other_errors
        )

    def as_dict(self) -> dict[str, int]:
        """A snapshot of the counters, plus ``rejected``."""
        d = {f.name: int(getattr(self, f.name)) for f in fields(self)}
        d["rejected"] = self.rejected
        return d


class MavlinkCodec:
    """One end of a MAVLink 2 link: encodes with its own ids and sequence, decodes robustly.

    Parameters
    ----------
    system_id, component_id
        This end's MAVLink identity (the vehicle is 1/1; a ground station e.g. 245/190).
    signing_key
        32-byte secret key; when given, outgoing frames are signed and unsigned or wrongly
        signed incoming frames are rejected (counted in ``stats``).
    link_id
        The signing link id written into outgoing signatures.
    """

    def __init__(
        self,
        system_id: int = 1,
        component_id: int = 1,
        *,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        if not (0 <= system_id <= 255 and 0 <= component_id <= 255):
            raise ValueError("system_id and component_id must be within 0..255")
        self.system_id = system_id
        self.component_id = component_id
        #: The pymavlink protocol object: use its ``*_encode`` methods to build messages.
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.stats = CodecStats()
        self.signing_enabled = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("a MAVLink 2 signing key has 32 bytes")
            self.mav.signing.secret_key = bytes(signing_key)
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp_now()
        # A separate parser object: decoding never touches the outgoing sequence number.
        self._rx = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._rx.robust_parsing = True
        if signing_key is not None:
            self._rx.signing.secret_key = bytes(signing_key)
            self._rx.signing.link_id = link_id
            self._rx.signing.timestamp = signing_timestamp_now()
        #: Bytes of an incomplete frame at the end of the last :meth:`decode_stream` chunk.
        self._stream_tail = b""

    # ------------------------------------------------------------------ encoding
    def encode(self, msg: Any) -> bytes:
        """Pack one pymavlink message as a MAVLink 2 frame with this end's ids and next seq."""
        if self.signing_enabled:
            # Keep the signing clock at least at wall time (pymavlink only increments it).
            now = signing_timestamp_now()
            if now > self.mav.signing.timestamp:
                self.mav.signing.timestamp = now
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(buf)

    def encode_many(self, msgs: Iterable[Any]) -> list[bytes]:
        """Pack several messages, one frame each (send each frame as its own datagram)."""
        return [self.encode(m) for m in msgs]

    # ------------------------------------------------------------------ decoding
    def decode(self, datagram: bytes | bytearray | memoryview) -> list[Any]:
        """Decode every valid frame in one datagram; never raises.

        Rejected frames (bad CRC, wrong length, truncated, unknown id, unsigned or wrongly
        signed while signing is on) are counted in :attr:`stats` and left out.
        """
        self.stats.datagrams += 1
        try:
            return self._decode(bytes(datagram), False)
        except Exception:  # the parser must never take the link down
            self.stats.other_errors += 1
            return []

    def decode_stream(self, chunk: bytes | bytearray | memoryview) -> list[Any]:
        """Decode a byte stream (a serial port) cut anywhere: the frames completed so far.

        The bytes of a frame not yet complete are kept for the next call. A start marker
        (0xFD/0xFE) inside noise announces a "frame" that then fails its CRC: the parser
        resumes one byte after that marker, so the real frames it overlapped are still found
        (the cost is latency: up to one announced length, <= 280 bytes, before it is decided).
        Never raises; rejections are counted as in :meth:`decode`.
        """
        data = self._stream_tail + bytes(chunk)
        try:
            return self._decode(data, True)
        except Exception:  # the parser must never take the link down
            self.stats.other_errors += 1
            self._stream_tail = b""
            return []

    def _decode(self, data: bytes, stream: bool) -> list[Any]:
        """The frames in ``data``; with ``stream``, an incomplete last frame is kept."""
        rx = self._rx
        buf = rx.buf = bytearray(data)
        rx.buf_index = 0
        rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False
        out: list[Any] = []
        tail = b""
        while rx.buf_len() > 0:
            start = rx.buf_index
            m = rx.parse_char(b"")
            if m is None:
                # Not enough bytes left for the frame the header announces.
                if stream and _impossible_v2_header(data, start):
                    # Decided now rather than after up to 280 more bytes: no such frame exists.
                    self.stats.bad_length += 1
                    rx.buf_index = start + 1
                    rx.expected_length = mavlink.HEADER_LEN_V1 + 2
                    continue
                if stream:
                    tail = data[start:]
                else:
                    self.stats.truncated += 1
                break
            kind = m.get_type()
            if kind == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                if reason == "Bad prefix":
                    # pymavlink empties its buffer when the garbage ran to the end of it.
                    end = rx.buf_index if rx.buf_index > start else len(data)
                    self.stats.garbage_bytes += end - start
                    rx.expected_length = mavlink.HEADER_LEN_V1 + 2
                    continue
                self._count_bad(reason, data, start)
                # Re-synchronise: the "frame" may have been a stray marker byte inside garbage or
                # a corrupted frame; restart one byte after its start so a valid frame within it
                # is still found. (pymavlink drops its buffer when a frame ends at its end.)
                rx.buf = buf
                rx.buf_index = start + 1
                rx.expected_length = mavlink.HEADER_LEN_V1 + 2
                continue
            if kind.startswith("UNKNOWN") or m.get_msgId() < 0:
                # Its CRC cannot be checked without the message's CRC_EXTRA: it may be garbage
                # that happens to hold a marker, so re-synchronise as after a bad frame.
                self.stats.unknown_id += 1
                rx.buf = buf
                rx.buf_index = start + 1
                rx.expected_length = mavlink.HEADER_LEN_V1 + 2
                continue
            self.stats.accepted += 1
            out.append(m)
        rx.buf = bytearray()
        rx.buf_index = 0
        if stream:
            self._stream_tail = tail
        return out

    def _count_bad(self, reason: str, data: bytes, start: int) -> None:
        if "CRC" in reason:
            self.stats.bad_crc += 1
        elif "signature" in reason:
            signed = (
                data[start] == _V2_MARKER
                and len(data) > start + 2
                and (data[start + 2] & mavlink.MAVLINK_IFLAG_SIGNED) != 0
            )
            if signed:
                self.stats.bad_signature += 1
            else:
                self.stats.unsigned_rejected += 1
        elif "length" in reason or "incompat_flags" in reason:
            self.stats.bad_length += 1
        else:
            self.stats.other_errors += 1
