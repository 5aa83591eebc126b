"""MAVLink telemetry logs (`.tlog`, as QGroundControl, MAVProxy and Mission Planner write them).

A tlog is a plain concatenation of records: an 8-byte **big-endian** uint64 Unix timestamp in
microseconds, then one complete raw MAVLink 1 or 2 frame (pymavlink ``mavutil.py``:
``struct.pack('>Q', usec) + msg.get_msgbuf()``). There is no header and no index.

Frames are decoded with pymavlink's MAVLink 2 ``common`` dialect (``MAVLink.decode`` checks the
CRC of each frame). Frames of message ids the dialect does not know are kept raw (they re-stream
byte for byte) under pymavlink's ``UNKNOWN_<id>``. A file that ends inside a record (a
killed writer) keeps every complete record; the cut is reported.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from links.errors import LogFormatError

__all__ = ["TlogRecord", "TlogScan", "read_tlog", "tlog_record"]

_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01


@dataclass(frozen=True, slots=True)
class TlogRecord:
    """One tlog record: Unix time in µs, the raw frame, and pymavlink's decoding (or None)."""

    time_unix_us: int
    raw: bytes
    msg: Any | None
    msg_name: str


@dataclass(frozen=True, slots=True)
class TlogScan:
    """All records of a tlog, plus what could not be read."""

    records: tuple[TlogRecord, ...]
    bad_frames: int
    truncated_bytes: int


def tlog_record(time_unix_us: int, raw: bytes) -> bytes:
    """The bytes of one tlog record (what a tlog writer appends)."""
    return struct.pack(">Q", int(time_unix_us)) + bytes(raw)


def _frame_length(buf: bytes, i: int) -> int | None:
    """Length of the frame starting at ``buf[i]``, or None if it is not a MAVLink start byte."""
    if i + 3 > len(buf):
        return -1
    magic = buf[i]
    if magic == _V2:
        n = 10 + buf[i + 1] + 2
        return n + (13 if buf[i + 2] & _SIGNED else 0)
    if magic == _V1:
        return 6 + buf[i + 1] + 2
    return None


def _iter_records(data: bytes) -> Iterator[tuple[int, bytes] | tuple[None, int]]:
    i = 0
    n = len(data)
    while i < n:
        if i + 8 > n:
            yield None, n - i
            return
        (usec,) = struct.unpack_from(">Q", data, i)
        length = _frame_length(data, i + 8)
        if length is None:
            raise LogFormatError(
                f"byte {i + 8}: 0x{data[i + 8]:02x} is not a MAVLink start byte (0xFD/0xFE); "
                "not a .tlog (8-byte big-endian µs timestamp + raw frame per record)"
            )
        if length < 0 or i + 8 + length > n:
            yield None, n - i
            return
        yield usec, data[i + 8 : i + 8 + length]
        i += 8 + length


def read_tlog(path: str | Path) -> TlogScan:
    """Read every record of a tlog; ``LogFormatError`` if the file is not one."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise LogFormatError(f"{p}: no such file") from None
    except OSError as err:
        raise LogFormatError(f"{p}: cannot read ({err.strerror})") from None
    if not data:
        raise LogFormatError(f"{p}: empty file, no MAVLink records")
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    records: list[TlogRecord] = []
    bad = 0
    truncated = 0
    try:
        for usec, frame in _iter_records(data):
            if usec is None:
                truncated = int(frame)  # type: ignore[arg-type]
                break
            raw = bytes(frame)  # type: ignore[arg-type]
            try:
                # Unknown ids come back as MAVLink_unknown ("UNKNOWN_<id>"): kept, re-sendable.
                msg = parser.decode(bytearray(raw))
            except mavlink.MAVError:
                bad += 1  # CRC or length mismatch: pymavlink rejects the frame
                continue
            name = msg.get_type()
            records.append(TlogRecord(int(usec), raw, msg, name))
    except LogFormatError as err:
        if not records:
            raise LogFormatError(f"{p}: {err}") from None
        truncated = -1  # garbage after valid records: stop there
    if not records:
        raise LogFormatError(f"{p}: no complete MAVLink record in the file")
    return TlogScan(tuple(records), bad, truncated)
