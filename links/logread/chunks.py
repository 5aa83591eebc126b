r"""MCAP chunks and the records in them: where a chunk is, its decompression and CRC check, and
the mcap library's record parsers over its bytes (whole, or through its message index records).

Every record is parsed by the ``mcap`` library (``Chunk.read``, ``Message.read``,
``MessageIndex.read``, ``breakup_chunk``). Inside a decompressed chunk the parsers read from
:class:`_MemoryStream`, which serves ``ReadDataStream``'s interface from memory. Errors of the
library and of the decompressors become one-line ``LogFormatError``\ s.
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
from mcap.records import Channel, Chunk, Message, MessageIndex, Schema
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


class _MemoryStream:
    """The reading interface of the mcap library's ``ReadDataStream`` (``read``, ``read1`` ..
    ``read8``, ``count``) over bytes in memory, for the library's record parsers
    (``Message.read``, ``MessageIndex.read``): the records are parsed by the library, this only
    hands it the bytes (``ReadDataStream`` over a ``BytesIO`` costs about 1.4x more a message:
    a CRC test, a length test and a file-like call per field). A read past the end raises
    ``EndOfFile``, as the library's stream does."""

    __slots__ = ("_b", "_n", "count")

    _u16 = struct.Struct("<H").unpack_from
    _u32 = struct.Struct("<I").unpack_from
    _u64 = struct.Struct("<Q").unpack_from

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self._b = data
        self._n = len(data)
        self.count = pos

    def seek(self, pos: int) -> None:
        self.count = pos

    def read(self, n: int) -> bytes:
        i = self.count
        j = i + n
        if j > self._n:
            raise EndOfFile()
        self.count = j
        return self._b[i:j]

    def read1(self) -> int:
        i = self.count
        if i >= self._n:
            raise EndOfFile()
        self.count = i + 1
        return self._b[i]

    def read2(self) -> int:
        i = self.count
        self.count = i + 2
        return int(self._u16(self._b, i)[0])

    def read4(self) -> int:
        i = self.count
        self.count = i + 4
        return int(self._u32(self._b, i)[0])

    def read8(self) -> int:
        i = self.count
        self.count = i + 8
        return int(self._u64(self._b, i)[0])


def _chunk_messages(f: BinaryIO, offset: int, where: Path) -> list[Message]:
    """The Message records of the chunk at ``offset``, parsed by the mcap library's
    ``Message.read`` (``breakup_chunk`` without its Schema/Channel records, which the summary
    already gave: about 20 % less work per message)."""
    with _Corrupt(where):
        chunk = _chunk_record(f, offset)
        data = _decompress(chunk, where)
        stream = _MemoryStream(data)
        read1, read8, skip, read = stream.read1, stream.read8, stream.read, Message.read
        end = len(data)
        out = []
        while stream.count < end:
            op = read1()
            length = read8()
            stop = stream.count + length
            if op == Opcode.MESSAGE:
                out.append(read(stream, length))  # type: ignore[arg-type]
                if stream.count != stop:  # a length shorter than the record's own fields
                    raise LogFormatError(f"{where}: a message record is cut: the file is corrupt")
            else:
                skip(length)
        if stream.count != end:
            raise LogFormatError(f"{where}: a chunk's records are cut: the file is corrupt")
        return out


def _message_at(stream: _MemoryStream, where: Path | None) -> Message:
    """The Message record at the stream's position (the mcap library's parser)."""
    try:
        op = stream.read1()
        length = stream.read8()
        end = stream.count + length
        if op != Opcode.MESSAGE:
            raise ValueError("not a message record")
        msg = Message.read(stream, length)  # type: ignore[arg-type]
    except (EndOfFile, struct.error, ValueError):
        raise LogFormatError(
            f"{where}: a message index does not match its chunk: the file is corrupt"
        ) from None
    if stream.count != end:  # the record's length and its fields disagree
        raise LogFormatError(f"{where}: a message record is cut: the file is corrupt")
    return msg


def _index_entries(
    f: BinaryIO, ref: _ChunkRef, ids: frozenset[int] | None, where: Path
) -> tuple[Any, Any, Any]:
    """(log times, channel ids, record offsets) of the chunk's wanted channels, from its
    message index records (the mcap library's ``MessageIndex.read``), reached through the
    chunk index's per-channel offsets."""
    f.seek(ref.index_offset)
    stream = _MemoryStream(f.read(ref.index_length))
    times, cids, offs = [], [], []
    try:
        for cid, off in ref.index_offsets:
            if ids is not None and cid not in ids:
                continue
            stream.seek(off - ref.index_offset)
            if stream.read1() != Opcode.MESSAGE_INDEX:
                raise ValueError("not a message index record")
            stream.read8()
            mi = MessageIndex.read(stream)  # type: ignore[arg-type]
            if mi.channel_id != cid:
                raise ValueError("message index of another channel")
            if mi.records:
                a = np.array(mi.records, dtype=np.uint64)
                times.append(a[:, 0])
                offs.append(a[:, 1].astype(np.int64))
                cids.append(np.full(len(a), cid, dtype=np.uint16))
    except (EndOfFile, struct.error, ValueError, OverflowError):
        raise LogFormatError(f"{where}: a message index is cut or corrupt") from None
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
