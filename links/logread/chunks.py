r"""MCAP chunks and the records in them: where a chunk is, its decompression and CRC check, and
the Message records in its bytes (all of them, or those its message index records point at).

The mcap library reads the Chunk record (``Chunk.read``), the summary and, for the recovery
scan and a faithful copy, every record (``breakup_chunk``). Inside a decompressed chunk the
Message and Message Index records are read as arrays (numpy over the spec's fixed fields: the
library's per-record parsers cost about 5 us a message, ten times the rest of ``--summary``):
``tests/mission/review/test_replay_records.py`` checks them against the library's parsers,
record by record, on varied logs (compressions, chunks of several channels, schema and channel
records inside chunks, empty and large messages, a killed log). Errors of the library, of the
decompressors and of the layout become one-line ``LogFormatError``\ s.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Literal

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk

from links.errors import LogFormatError


@dataclass(frozen=True, slots=True)
class _ChunkRef:
    """Where a chunk is and what it may hold (from the chunk index, or the recovery scan)."""

    offset: int  # of the chunk record's opcode byte
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None  # None: unknown (no message index)
    index_offset: int = 0  # file offset of the chunk's message index records (0: none)
    index_length: int = 0
    index_offsets: tuple[tuple[int, int], ...] = ()  # (channel id, its message index's offset)


def _decompress(chunk: Chunk, where: Path) -> bytes:
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    else:
        raise LogFormatError(f"{where}: chunk compression {chunk.compression!r} is not supported")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(chunk.uncompressed_crc, zlib.crc32(data), chunk)
    return bytes(data)


class _Corrupt:
    """Turns what the mcap library and the decompressors raise on a bad chunk into one line."""

    def __init__(self, where: Path) -> None:
        self.where = where

    def __enter__(self) -> None:
        return None

    def __exit__(self, typ: Any, err: Any, tb: Any) -> Literal[False]:
        if err is None or isinstance(err, LogFormatError):
            return False
        if isinstance(err, CRCValidationError):
            raise LogFormatError(f"{self.where}: CRC check failed ({err}): the file is corrupt")
        if isinstance(err, McapError | EndOfFile | struct.error | ValueError | RuntimeError):
            # lz4/zstd raise RuntimeError / ValueError subclasses on corrupt compressed data.
            raise LogFormatError(
                f"{self.where}: unreadable MCAP chunk ({err or type(err).__name__}): the file "
                "is corrupt"
            ) from None
        return False


def _chunk_record(f: BinaryIO, offset: int) -> Chunk:
    f.seek(offset + 1 + 8)  # the record's opcode and length
    return Chunk.read(ReadDataStream(f))


def _chunk_records(f: BinaryIO, offset: int, where: Path) -> list[Any]:
    """Every record of the chunk at ``offset``: the mcap library's ``breakup_chunk`` (CRC
    checked)."""
    with _Corrupt(where):
        return breakup_chunk(_chunk_record(f, offset), validate_crc=True)


# The layout of a Message record (MCAP spec, "Message" op 0x05): opcode u8, record length u64,
# then channel_id u16, sequence u32, log_time u64, publish_time u64 and the data to the end.
_MESSAGE = int(Opcode.MESSAGE)
_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
_CHANNEL_AT, _LOG_TIME_AT, _DATA_AT = 9, 15, 31
_FIELDS = 22  # channel_id .. publish_time
_U64 = struct.Struct("<Q").unpack_from
_U16_U32 = struct.Struct("<HI").unpack_from
_BYTE8 = np.arange(8)


def _gather(u8: Any, at: Any, dtype: str) -> Any:
    """The little-endian integers of ``dtype`` starting at byte offsets ``at`` of ``u8``."""
    width = np.dtype(dtype).itemsize
    return u8[at[:, None] + _BYTE8[:width]].view(dtype).ravel()


def _message_offsets(buf: bytes, where: Path | None) -> Any:
    """The offsets of the Message records of a decompressed chunk, in file order.

    The record framing (opcode, u64 length) is walked once, as ``breakup_chunk`` does; the
    fields of the messages are then read for all of them at once (:func:`_message_fields`).
    ``tests/mission/review/test_replay_records.py`` checks this against the mcap library's
    own parsers record by record. A record that runs past the chunk, or a Message record
    shorter than its fields, is a one-line ``LogFormatError``."""
    u64 = _U64
    offs: list[int] = []
    add = offs.append
    pos, end = 0, len(buf)
    try:
        while pos < end:
            if buf[pos] == _MESSAGE:
                add(pos)
            pos += 9 + u64(buf, pos + 1)[0]
    except struct.error:  # fewer than 8 bytes left for a length
        pos = end + 1
    if pos != end:
        raise LogFormatError(f"{where}: a chunk's records are cut: the file is corrupt")
    return np.array(offs, dtype=np.int64)


def _message_fields(buf: bytes, offs: Any, where: Path | None) -> tuple[Any, Any, Any, Any]:
    """(channel ids, log times, data starts, data ends) of the Message records at ``offs``,
    checked: a Message opcode, a length that holds the fields and stays inside the chunk."""
    u8 = np.frombuffer(buf, dtype=np.uint8)
    n = u8.size
    if offs.size == 0:
        z = np.zeros(0, np.int64)
        return np.zeros(0, np.uint16), np.zeros(0, np.uint64), z, z
    if int(offs.min()) < 0 or int(offs.max()) + _DATA_AT > n or (u8[offs] != _MESSAGE).any():
        raise LogFormatError(
            f"{where}: a message index does not match its chunk: the file is corrupt"
        )
    length = _gather(u8, offs + 1, "<u8")
    if (length < _FIELDS).any() or (length > n).any():
        raise LogFormatError(f"{where}: a message record is cut: the file is corrupt")
    ends = offs + 9 + length.astype(np.int64)
    if int(ends.max()) > n:
        raise LogFormatError(f"{where}: a message record is cut: the file is corrupt")
    return (
        _gather(u8, offs + _CHANNEL_AT, "<u2"),
        _gather(u8, offs + _LOG_TIME_AT, "<u8"),
        offs + _DATA_AT,
        ends,
    )


def _index_entries(
    f: BinaryIO, ref: _ChunkRef, ids: frozenset[int] | None, where: Path
) -> tuple[Any, Any, Any]:
    """(log times, channel ids, record offsets) of the chunk's wanted channels, from its
    message index records (spec: "Message Index" op 0x07: channel_id u16, then a u32 byte
    count of (log_time u64, offset u64) pairs), reached through the chunk index's
    per-channel offsets. Read as arrays; checked against the library's ``MessageIndex.read``
    in ``tests/mission/review/test_replay_records.py``."""
    f.seek(ref.index_offset)
    block = f.read(ref.index_length)
    times, cids, offs = [], [], []
    for cid, off in ref.index_offsets:
        if ids is not None and cid not in ids:
            continue
        p = off - ref.index_offset
        try:
            if p < 0 or block[p] != _MESSAGE_INDEX:
                raise ValueError("not a message index record")
            length = _U64(block, p + 1)[0]
            rec_cid, nbytes = _U16_U32(block, p + 9)
        except (IndexError, struct.error, ValueError):
            raise LogFormatError(f"{where}: a message index is cut or corrupt") from None
        if rec_cid != cid or nbytes % 16 or 6 + nbytes > length or p + 15 + nbytes > len(block):
            raise LogFormatError(f"{where}: a message index is cut or corrupt")
        if nbytes:
            a = np.frombuffer(block, dtype="<u8", count=nbytes // 8, offset=p + 15).reshape(-1, 2)
            times.append(a[:, 0])
            offs.append(a[:, 1].astype(np.int64))  # an offset >= 2**63 turns negative: refused
            cids.append(np.full(len(a), cid, dtype=np.uint16))
    if not times:
        return np.zeros(0, np.uint64), np.zeros(0, np.uint16), np.zeros(0, np.int64)
    return np.concatenate(times), np.concatenate(cids), np.concatenate(offs)


def _chunk_contents(
    records: list[Any],
) -> tuple[list[Schema], list[Channel], int, int, set[int], int]:
    """Schemas, channels, time range, channel ids and message count of a chunk's records."""
    schemas: list[Schema] = []
    channels: list[Channel] = []
    lo, hi = 2**64, -1
    cids: set[int] = set()
    n = 0
    for r in records:
        if type(r) is Message:
            t = r.log_time
            lo, hi = min(lo, t), max(hi, t)
            cids.add(r.channel_id)
            n += 1
        elif type(r) is Schema:
            schemas.append(r)
        elif type(r) is Channel:
            channels.append(r)
    return schemas, channels, lo, hi, cids, n
