"""Messages as they come out of the reader: :class:`LogMessage` (one message) and
:class:`MessageBatch` (one chunk, or a group of chunks overlapping in time, as arrays)."""

from __future__ import annotations

import base64
import json
from collections import Counter
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import numpy as np

from links.errors import LogFormatError
from links.logread.chunks import (
    _chunk_messages,
    _chunk_record,
    _ChunkRef,
    _Corrupt,
    _decompress,
    _index_entries,
    _MemoryStream,
    _message_at,
)


class LogMessage(NamedTuple):
    """One logged message: log time (ns), topic, schema name, encoding and its bytes.

    ``payload`` is set for tlog messages (pymavlink's fields + ``_raw``); MCAP json messages are
    decoded on demand by :meth:`decoded`. A tuple (not a dataclass): millions are made per log.
    """

    log_time_ns: int
    topic: str
    schema_name: str
    encoding: str
    data: bytes
    payload: dict[str, Any] | None = None

    def decoded(self) -> dict[str, Any] | None:
        """The message as a dict (json channels and tlog), or None for binary encodings."""
        if self.payload is not None:
            return self.payload
        if self.encoding == "json":
            try:
                obj = json.loads(self.data)
            except ValueError:
                return None
            return obj if isinstance(obj, dict) else {"value": obj}
        return None

    def raw_mavlink(self) -> bytes | None:
        """The raw MAVLink frame of a ``/mavlink/*`` message, or None."""
        if not self.topic.startswith("/mavlink/"):
            return None
        if self.encoding == "mavlink":
            return self.data
        if self.encoding == "json":
            # The logger writes ``_raw`` last: take it without decoding the whole payload. Any
            # other layout (a quote inside the tail) takes the JSON path below.
            data = self.data
            i = data.rfind(b'"_raw":"')
            if i >= 0 and data.endswith(b'"}'):
                tail = data[i + 8 : -2]
                if b'"' not in tail:
                    try:
                        return base64.b64decode(tail, validate=True)
                    except ValueError:
                        pass
        d = self.decoded()
        raw = None if d is None else d.get("_raw")
        if isinstance(raw, bytes):
            return raw
        if isinstance(raw, str):
            try:
                return base64.b64decode(raw, validate=True)
            except ValueError:
                return None
        return None


class MessageBatch:
    """Messages of one chunk (or a group of overlapping chunks), sorted by log time (stable).

    ``log_time_ns`` (uint64) and ``channel_id`` (uint16) are arrays. The bytes are either the
    mcap library's parsed ``Message`` data (a chunk read whole: ``_datas``, ``_ref`` indexes
    it) or still in the decompressed chunk (read through its message indexes: ``_ref`` is the
    record's offset in ``_buf``, parsed by the library's ``Message.read`` when asked for). In
    both cases ``_ref`` grows with the position in the file, which sorts ties.
    """

    __slots__ = ("_bio", "_buf", "_datas", "_ref", "_where", "channel_id", "log_time_ns")

    def __init__(
        self,
        log_time_ns: Any,
        channel_id: Any,
        ref: Any,
        datas: list[bytes] | None,
        buf: bytes = b"",
        where: Path | None = None,
    ) -> None:
        self.log_time_ns = log_time_ns
        self.channel_id = channel_id
        self._ref = ref
        self._datas = datas
        self._buf = buf
        self._bio: _MemoryStream | None = None
        self._where = where

    def __len__(self) -> int:
        return int(self.log_time_ns.size)

    @staticmethod
    def concat(parts: list[MessageBatch]) -> MessageBatch:
        if any(p._datas is None for p in parts) and any(p._datas is not None for p in parts):
            parts = [p._parsed() for p in parts]
        lazy = parts[0]._datas is None
        sizes = [len(p._buf) if lazy else len(p._datas or ()) for p in parts[:-1]]
        shift = np.cumsum([0, *sizes])
        return MessageBatch(
            np.concatenate([p.log_time_ns for p in parts]),
            np.concatenate([p.channel_id for p in parts]),
            np.concatenate([p._ref + k for p, k in zip(parts, shift, strict=True)]),
            None if lazy else [d for p in parts for d in (p._datas or ())],
            b"".join(p._buf for p in parts) if lazy else b"",
            parts[0]._where,
        )

    def _parsed(self) -> MessageBatch:
        """The same messages with their bytes parsed (index-read -> whole-read form)."""
        if self._datas is not None:
            return self
        datas = [self.data(i) for i in range(len(self))]
        return MessageBatch(
            self.log_time_ns, self.channel_id, np.arange(len(datas), dtype=np.int64), datas
        )

    def select(
        self, ids: frozenset[int] | None, t0_ns: int, windowed: bool, lo_s: float, hi_s: float
    ) -> MessageBatch:
        """Keep the wanted channels and the window, then sort by (log time, file position)."""
        keep = None
        if ids is not None:
            keep = np.isin(self.channel_id, np.fromiter(ids, dtype=np.uint16, count=len(ids)))
        if windowed:
            # The same float expression as a per-message check: (t - t0) * 1e-9 in [lo, hi].
            rel = (self.log_time_ns.astype(np.int64) - np.int64(t0_ns)) * 1e-9
            w = (rel >= lo_s) & (rel <= hi_s)
            keep = w if keep is None else keep & w
        t, c, r = self.log_time_ns, self.channel_id, self._ref
        if keep is not None:
            t, c, r = t[keep], c[keep], r[keep]
        order = np.lexsort((r, t))
        return MessageBatch(t[order], c[order], r[order], self._datas, self._buf, self._where)

    def data(self, i: int) -> bytes:
        """The bytes of message i."""
        ref = int(self._ref[i])
        if self._datas is not None:
            return self._datas[ref]
        stream = self._bio
        if stream is None:
            stream = self._bio = _MemoryStream(self._buf)
        stream.seek(ref)
        msg = _message_at(stream, self._where)
        if msg.channel_id != self.channel_id[i] or msg.log_time != self.log_time_ns[i]:
            raise LogFormatError(
                f"{self._where}: a message index does not match its chunk: the file is corrupt"
            )
        return msg.data

    def datas(self, idx: list[int]) -> list[bytes]:
        """The bytes of messages ``idx`` (one pass: what :meth:`data` does for each)."""
        refs = self._ref[idx].tolist()
        if self._datas is not None:
            datas = self._datas
            return [datas[r] for r in refs]
        stream = self._bio
        if stream is None:
            stream = self._bio = _MemoryStream(self._buf)
        seek, where = stream.seek, self._where
        out = []
        for r, c, t in zip(
            refs, self.channel_id[idx].tolist(), self.log_time_ns[idx].tolist(), strict=True
        ):
            seek(r)
            msg = _message_at(stream, where)
            if msg.channel_id != c or msg.log_time != t:
                raise LogFormatError(
                    f"{where}: a message index does not match its chunk: the file is corrupt"
                )
            out.append(msg.data)
        return out

    def messages(
        self, channels: dict[int, tuple[str, str, str]], dropped: Counter[str] | None = None
    ) -> list[LogMessage]:
        """All messages of the batch as :class:`LogMessage` (unknown channels are dropped and
        counted in ``dropped``)."""
        new = tuple.__new__
        cls = LogMessage
        if self._datas is not None:
            datas = self._datas
            rows = zip(
                self.log_time_ns.tolist(),
                self.channel_id.tolist(),
                [datas[r] for r in self._ref.tolist()],
                strict=True,
            )
        else:
            rows = zip(
                self.log_time_ns.tolist(),
                self.channel_id.tolist(),
                self.datas(list(range(len(self)))),
                strict=True,
            )
        rows_l = list(rows)
        try:
            # One comprehension per chunk: far cheaper than a generator step per message.
            return [new(cls, (t, *channels[c], d, None)) for t, c, d in rows_l]
        except KeyError:
            pass
        out = []
        for t, c, d in rows_l:
            ch = channels.get(c)
            if ch is None:
                if dropped is not None:
                    dropped["messages on a channel the file never defines"] += 1
                continue
            out.append(new(cls, (t, *ch, d, None)))
        return out


def _loose_batch(loose: list[tuple[int, int, bytes]]) -> MessageBatch:
    return MessageBatch(
        np.array([t for t, _c, _d in loose], dtype=np.uint64),
        np.array([c for _t, c, _d in loose], dtype=np.uint16),
        np.arange(len(loose), dtype=np.int64),
        [d for _t, _c, d in loose],
    )


def _chunk_batch(
    f: BinaryIO, ref: _ChunkRef, where: Path, by_index: bool, ids: frozenset[int] | None
) -> MessageBatch:
    """One chunk's messages: through its message indexes (records parsed on demand), or every
    record parsed by the mcap library's ``breakup_chunk``. CRC-checked either way."""
    if not by_index:
        msgs = _chunk_messages(f, ref.offset, where)
        n = len(msgs)
        return MessageBatch(
            np.fromiter((m.log_time for m in msgs), dtype=np.uint64, count=n),
            np.fromiter((m.channel_id for m in msgs), dtype=np.uint16, count=n),
            np.arange(n, dtype=np.int64),
            [m.data for m in msgs],
            where=where,
        )
    with _Corrupt(where):
        buf = _decompress(_chunk_record(f, ref.offset), where)
    t, c, off = _index_entries(f, ref, ids, where)
    return MessageBatch(t, c, off, None, buf, where)
