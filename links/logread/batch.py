"""Messages as they come out of the reader: :class:`LogMessage` (one message) and
:class:`MessageBatch` (one chunk, or a group of chunks overlapping in time, as arrays)."""

from __future__ import annotations

import base64
import json
from binascii import a2b_base64
from collections import Counter
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import numpy as np

from links.errors import LogFormatError
from links.logread.chunks import (
    _chunk_record,
    _ChunkRef,
    _Corrupt,
    _decompress,
    _index_entries,
    _message_fields,
    _message_offsets,
)


def raw_json_tail(data: bytes) -> bytes | None:
    """The ``_raw`` MAVLink frame of a json message whose last member it is (as the logger
    writes it), without decoding the rest; None for any other layout (a quote inside the
    tail, no ``_raw`` last, bad base64): then decode the message. ``a2b_base64`` in strict
    mode is what ``base64.b64decode(validate=True)`` calls for bytes."""
    i = data.rfind(b'"_raw":"')
    if i < 0 or not data.endswith(b'"}'):
        return None
    tail = data[i + 8 : -2]
    if b'"' in tail:
        return None
    try:
        return a2b_base64(tail, strict_mode=True)
    except ValueError:  # binascii.Error
        return None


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
            raw = raw_json_tail(self.data)
            if raw is not None:
                return raw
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

    ``log_time_ns`` (uint64) and ``channel_id`` (uint16) are arrays. The bytes stay in the
    decompressed chunk ``_buf`` until asked for: ``_ref`` is each Message record's offset in
    it (from the walk of a chunk read whole, or from its message index records), and the
    records asked for are checked (opcode, length, and channel and log time against the
    arrays) and sliced in one pass (:func:`links.logread.chunks._message_fields`). Unchunked
    messages have their bytes in ``_datas`` instead (``_ref`` indexes it). Either way ``_ref``
    grows with the position in the file, which sorts ties.
    """

    __slots__ = ("_buf", "_datas", "_ref", "_where", "channel_id", "log_time_ns")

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
        self._where = where

    def __len__(self) -> int:
        return int(self.log_time_ns.size)

    @staticmethod
    def concat(parts: list[MessageBatch]) -> MessageBatch:
        if any(p._datas is not None for p in parts):
            datas = [d for p in parts for d in p.datas(list(range(len(p))))]
            return MessageBatch(
                np.concatenate([p.log_time_ns for p in parts]),
                np.concatenate([p.channel_id for p in parts]),
                np.arange(len(datas), dtype=np.int64),
                datas,
                where=parts[0]._where,
            )
        shift = np.cumsum([0, *(len(p._buf) for p in parts[:-1])])
        return MessageBatch(
            np.concatenate([p.log_time_ns for p in parts]),
            np.concatenate([p.channel_id for p in parts]),
            np.concatenate([p._ref + k for p, k in zip(parts, shift, strict=True)]),
            None,
            b"".join(p._buf for p in parts),
            parts[0]._where,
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
        return self.datas([i])[0]

    def spans(self, idx: Any) -> tuple[Any, Any]:
        """(starts, ends) of the bytes of messages ``idx`` in the chunk (``buffer``), checked
        as :meth:`datas` checks them. Chunked batches only."""
        idx = np.asarray(idx, dtype=np.int64)
        refs = self._ref[idx]
        cids, times, starts, ends = _message_fields(self._buf, refs, self._where)
        if (cids != self.channel_id[idx]).any() or (times != self.log_time_ns[idx]).any():
            raise LogFormatError(
                f"{self._where}: a message index does not match its chunk: the file is corrupt"
            )
        return starts, ends

    @property
    def chunked(self) -> bool:
        """Whether the messages' bytes are in the chunk (``buffer``, :meth:`spans`)."""
        return self._datas is None

    @property
    def buffer(self) -> bytes:
        """The decompressed chunk(s) the messages' bytes are in (chunked batches)."""
        return self._buf

    def datas(self, idx: list[int] | Any) -> list[bytes]:
        """The bytes of messages ``idx``, in that order."""
        if self._datas is not None:
            datas = self._datas
            return [datas[r] for r in self._ref[idx].tolist()]
        starts, ends = self.spans(idx)
        buf = self._buf
        return [buf[a:b] for a, b in zip(starts.tolist(), ends.tolist(), strict=True)]

    def messages(
        self, channels: dict[int, tuple[str, str, str]], dropped: Counter[str] | None = None
    ) -> list[LogMessage]:
        """All messages of the batch as :class:`LogMessage` (unknown channels are dropped and
        counted in ``dropped``)."""
        new = tuple.__new__
        cls = LogMessage
        rows_l = list(
            zip(
                self.log_time_ns.tolist(),
                self.channel_id.tolist(),
                self.datas(np.arange(len(self))),
                strict=True,
            )
        )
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
    """One chunk's messages: through its message indexes (only the wanted channels), or every
    Message record found by walking the chunk's records. CRC-checked either way; the bytes
    are sliced out when asked for."""
    with _Corrupt(where):
        buf = _decompress(_chunk_record(f, ref.offset), where)
    if by_index:
        t, c, off = _index_entries(f, ref, ids, where)
        return MessageBatch(t, c, off, None, buf, where)
    off = _message_offsets(buf, where)
    c, t, _starts, _ends = _message_fields(buf, off, where)
    return MessageBatch(t, c, off, None, buf, where)
