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

__all__ = ["TlogRecord", "TlogScan", "TlogStream", "read_tlog", "tlog_record"]

_V1, _V2 = 0xFE, 0xFD
_MAX_FRAME = 10 + 255 + 2 + 13  # MAVLink 2, signed, longest payload
_USEC = struct.Struct(">Q")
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


class TlogStream:
    """Records of a tlog read from the file as they come (never the whole file in memory).

    Iterating yields :class:`TlogRecord` in file order; afterwards ``bad_frames`` counts frames
    pymavlink rejected (CRC or length) and ``truncated_bytes`` the partial record at the end
    (``-1``: garbage after valid records). ``LogFormatError`` if the file is not a tlog.
    """

    _BLOCK = 1 << 20

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.bad_frames = 0
        self.truncated_bytes = 0
        try:
            size = self.path.stat().st_size
        except FileNotFoundError:
            raise LogFormatError(f"{self.path}: no such file") from None
        if size == 0:
            raise LogFormatError(f"{self.path}: empty file, no MAVLink records")

    def _frames(self) -> Iterator[tuple[int, bytes]]:
        """(µs, raw frame) of each complete record; sets ``truncated_bytes`` at the end."""
        self.truncated_bytes = 0
        try:
            f = open(self.path, "rb")
        except OSError as err:
            raise LogFormatError(f"{self.path}: cannot read ({err.strerror})") from None
        try:
            buf, i, base, eof = b"", 0, 0, False
            while True:
                if len(buf) - i < 8 + _MAX_FRAME and not eof:
                    more = f.read(self._BLOCK)
                    eof = not more
                    base += i
                    buf, i = buf[i:] + more, 0
                    continue
                if i >= len(buf):
                    return
                length = _frame_length(buf, i + 8) if i + 8 < len(buf) else -1
                if length is None:
                    raise LogFormatError(
                        f"byte {base + i + 8}: 0x{buf[i + 8]:02x} is not a MAVLink start byte "
                        "(0xFD/0xFE); not a .tlog (8-byte big-endian µs timestamp + raw frame "
                        "per record)"
                    )
                if length < 0 or i + 8 + length > len(buf):  # only at the end of the file
                    self.truncated_bytes = len(buf) - i
                    return
                (usec,) = _USEC.unpack_from(buf, i)
                yield usec, buf[i + 8 : i + 8 + length]
                i += 8 + length
        finally:
            f.close()

    def __iter__(self) -> Iterator[TlogRecord]:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        self.bad_frames = 0
        n = 0
        try:
            for usec, raw in self._frames():
                try:
                    # Unknown ids come back as MAVLink_unknown ("UNKNOWN_<id>"): kept, re-sendable.
                    msg = parser.decode(bytearray(raw))
                except mavlink.MAVError:
                    self.bad_frames += 1  # CRC or length mismatch: pymavlink rejects the frame
                    continue
                n += 1
                yield TlogRecord(usec, raw, msg, msg.get_type())
        except LogFormatError as err:
            if not n:
                raise LogFormatError(f"{self.path}: {err}") from None
            self.truncated_bytes = -1  # garbage after valid records: stop there
        if not n:
            raise LogFormatError(f"{self.path}: no complete MAVLink record in the file")

    def first_record(self) -> TlogRecord:
        """The first decodable record (``LogFormatError`` if there is none)."""
        for r in self:
            return r
        raise LogFormatError(f"{self.path}: no complete MAVLink record in the file")

    def trailing_garbage(self) -> int:
        """Bytes of an incomplete record at the end (-1: garbage after valid records); a
        framing-only pass over the file (no decoding)."""
        n = 0
        try:
            for _ in self._frames():
                n += 1
        except LogFormatError:
            if not n:
                raise LogFormatError(
                    f"{self.path}: no complete MAVLink record in the file"
                ) from None
            return -1
        return self.truncated_bytes


def read_tlog(path: str | Path) -> TlogScan:
    """Read every record of a tlog into memory; ``LogFormatError`` if the file is not one.

    For large files iterate :class:`TlogStream` instead (what ``replay`` does).
    """
    stream = TlogStream(path)
    records = tuple(stream)
    return TlogScan(records, stream.bad_frames, stream.truncated_bytes)
