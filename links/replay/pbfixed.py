"""CSV rows of protobuf messages many at once, for messages whose wire bytes share one *fixed
layout* (``foxglove.FrameTransform``, ``foxglove.PoseInFrame``: a Timestamp, strings, and
doubles in nested messages). The per-message path (``FromString``, a read of every field
through the runtime, ``csv.writer``) costs 12-18 us a message; this costs a few.

A *layout* is learned from one message of a channel: a walk of its wire records (tags and
lengths, in the spec's wire format) finds where each double's 8 bytes are, where the
Timestamp's varints are, and which bytes are structure (tags, lengths, string contents). Any
record this does not know (another field type, a repeated or unknown field, a field twice,
another wire type) refuses the layout. Another message of the same length has the same
layout when its structure bytes are the same and its varint bytes carry the same
continuation bits: parsing it then visits the same fields at the same offsets, record by
record, so its values are its doubles' bytes as little-endian float64 and its varints'
values, read with numpy for all of them at once.

Cells: a finite double is ``repr`` (what ``csv.writer`` writes of the float the row function
returns), a Timestamp is ``links.pbdict.timestamp_text`` (``ToJsonString``), and every other
column of the layout has the same cell in every message of it (it depends on structure bytes
only), taken from the per-message path's row of the first message. Before a layout is used,
the per-message path's row of a *probe* (the first message with every double made distinct
and every stamp moved) must be the same text as this one's; otherwise the layout is refused.
A message with a non-finite double or a stamp out of ``ToJsonString``'s range is left to the
per-message path (its cells are ``MessageToDict``'s words, or its error). ``tests/mission/
review/test_replay_pbfixed.py`` checks files against an independent reading (hypothesis).
"""

from __future__ import annotations

import csv
import io
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf import descriptor as _d

from links.pbdict import _cells, timestamp_text

_TIMESTAMP = "google.protobuf.Timestamp"
# Wire types (protobuf encoding spec).
_VARINT, _I64, _LEN = 0, 1, 2
_DOUBLE, _STRING, _MESSAGE = (
    _d.FieldDescriptor.TYPE_DOUBLE,
    _d.FieldDescriptor.TYPE_STRING,
    _d.FieldDescriptor.TYPE_MESSAGE,
)
# Seconds of 0001-01-01T00:00:00Z and 9999-12-31T23:59:59Z: ToJsonString's range.
_MIN_SECONDS, _MAX_SECONDS = -62135596800, 253402300799
_MAX_NANOS = 999_999_999
_MAX_LAYOUTS = 256  # per channel; beyond that no new layout is learned (per-message path)
_MAX_DEPTH = 16
_CARE_STRUCTURE, _CARE_VARINT, _CARE_VALUE = 0xFF, 0x80, 0x00

#: ``reference(data, time)``: the per-message path's (columns, CSV text) of one message's
#: row, or None when it does not write exactly one row.
Reference = Callable[[bytes, str], "tuple[tuple[str, ...], str] | None"]


class _Refuse(Exception):
    pass


def _varint(b: bytes, pos: int, end: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        if pos >= end or shift > 63:
            raise _Refuse
        c = b[pos]
        pos += 1
        v |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return v, pos


@dataclass(slots=True)
class _Wire:
    """Where the values of a sample message are (offsets in its bytes)."""

    care: bytearray  # per byte: _CARE_STRUCTURE, _CARE_VARINT or _CARE_VALUE
    doubles: dict[str, int]  # column (field path) -> offset of its 8 bytes
    stamps: dict[str, list[tuple[int, int] | None]]  # column -> [seconds, nanos] (offset, n)


def wire_layout(desc: Any, data: bytes) -> _Wire | None:
    """The layout of message ``data`` of type ``desc`` (None: not a fixed layout)."""
    w = _Wire(bytearray([_CARE_STRUCTURE]) * len(data), {}, {})
    try:
        _walk(desc, data, 0, len(data), "", w, 0)
    except _Refuse:
        return None
    return w


def _walk(desc: Any, b: bytes, pos: int, end: int, prefix: str, w: _Wire, depth: int) -> None:
    if depth > _MAX_DEPTH:
        raise _Refuse
    stamp = desc.full_name == _TIMESTAMP
    if stamp:
        w.stamps[prefix] = [None, None]
    elif desc.full_name.startswith("google.protobuf.") or desc.GetOptions().map_entry:
        raise _Refuse
    seen: set[int] = set()
    while pos < end:
        tag, pos = _varint(b, pos, end)
        number, wt = tag >> 3, tag & 7
        f = desc.fields_by_number.get(number)
        if f is None or number in seen or f.is_repeated:
            raise _Refuse  # unknown, repeated or merged fields: the per-message path
        seen.add(number)
        col = f"{prefix}.{f.name}" if prefix else f.name
        if stamp:
            if wt != _VARINT or number not in (1, 2):
                raise _Refuse
            start = pos
            _v, pos = _varint(b, pos, end)
            if pos - start > 9:  # 9 bytes hold 63 bits: exact in uint64, no wrap
                raise _Refuse
            for i in range(start, pos):
                w.care[i] = _CARE_VARINT
            w.stamps[prefix][number - 1] = (start, pos - start)
        elif f.type == _DOUBLE and wt == _I64:
            if pos + 8 > end:
                raise _Refuse
            for i in range(pos, pos + 8):
                w.care[i] = _CARE_VALUE
            w.doubles[col] = pos
            pos += 8
        elif wt == _LEN and f.type in (_STRING, _MESSAGE):
            n, pos = _varint(b, pos, end)
            if pos + n > end:
                raise _Refuse
            if f.type == _MESSAGE:
                _walk(f.message_type, b, pos, pos + n, col, w, depth + 1)
            pos += n  # a string's bytes are structure: the same text in every message
        else:
            raise _Refuse
    if pos != end:
        raise _Refuse


def fixed_type(desc: Any) -> bool:
    """Whether messages of type ``desc`` can have a fixed layout: it has a double, and holds
    only doubles, strings, Timestamps and singular messages of the same kind."""
    has_double = False

    def ok(d: Any, depth: int) -> bool:
        nonlocal has_double
        if depth > _MAX_DEPTH:
            return False
        if d.full_name == _TIMESTAMP:
            return True
        if d.full_name.startswith("google.protobuf.") or d.GetOptions().map_entry:
            return False
        for f in d.fields:
            if f.is_repeated:
                return False
            if f.type == _DOUBLE:
                has_double = True
            elif f.type == _MESSAGE:
                if not ok(f.message_type, depth + 1):
                    return False
            elif f.type != _STRING:
                return False
        return True

    return ok(desc, 0) and has_double


_BYTE8 = np.arange(8)
_EPOCH = len("1970-01-01T00:00:00")


class _Layout:
    """One learned layout: the byte mask that identifies it, where its values are, the row
    text function (arguments: the time, the doubles' texts, the stamps' texts) and the
    columns."""

    __slots__ = ("care", "cols", "doubles", "index", "is_double", "row", "stamps", "want")

    def __init__(
        self,
        data: bytes,
        wire: _Wire,
        doubles: list[int],
        stamps: list[tuple[tuple[int, int] | None, tuple[int, int] | None]],
        is_double: list[bool],
        row: Callable[..., str],
        cols: tuple[str, ...],
    ) -> None:
        self.is_double = is_double  # per value argument (column order): a double, or a stamp
        self.care = np.frombuffer(bytes(wire.care), dtype=np.uint8)
        self.want = np.frombuffer(data, dtype=np.uint8) & self.care
        self.doubles = doubles
        self.stamps = stamps
        self.row = row
        self.cols = cols
        self.index = -1  # in FixedRows.kept

    def matches(self, m: Any) -> Any:
        """Which rows of the byte matrix ``m`` (messages of this length) have this layout."""
        return ((m & self.care) == self.want).all(axis=1)

    def texts(self, m: Any, times: list[str]) -> tuple[list[str], Any]:
        """(row texts, good) of messages ``m`` of this layout. ``good``: finite doubles and
        stamps in range; the other messages' texts are meaningless (the caller drops them)."""
        n = len(m)
        good = np.ones(n, dtype=bool)
        doubles: list[list[str]] = []
        stamps: list[tuple[list[str], list[str]]] = []
        if self.doubles:
            at = (np.asarray(self.doubles)[:, None] + _BYTE8).ravel()
            bits = np.ascontiguousarray(m[:, at]).view("<u8")
            good &= np.isfinite(bits.view("<f8")).all(axis=1)
            doubles = _repr_texts(bits).T.tolist()
        for sec, nanos in self.stamps:
            s = _varints(m, sec).view(np.int64)
            ns = _varints(m, nanos)
            good &= (s >= _MIN_SECONDS) & (s <= _MAX_SECONDS) & (ns <= _MAX_NANOS)
            stamps.append(_stamp_texts(np.where(good, s, 0), np.where(good, ns, 0)))
        di, si = iter(doubles), iter(stamps)
        args: list[list[str]] = [times]
        for d in self.is_double:
            if d:
                args.append(next(di))
            else:
                args.extend(next(si))  # the date, the fraction
        return list(map(self.row, *args)), good


#: ``repr`` of doubles seen lately, keyed by their bits (not the float: 0.0 == -0.0). A pose
#: is logged twice a tick (``/tf``, ``/uav/pose``) and slow values repeat, while ``repr``
#: costs about 0.8 us a full-precision double; a lookup is a tenth of that.
_REPRS: dict[int, str] = {}
_REPRS_MAX = 1 << 16


def _repr_texts(bits: Any) -> Any:
    """An object array of ``repr`` of the doubles whose bits (uint64) are ``bits``, each
    distinct value formatted once."""
    u, inv = np.unique(bits, return_inverse=True)
    cache = _REPRS
    if len(cache) + len(u) > _REPRS_MAX:
        cache.clear()
    keys = u.tolist()
    missing = [k for k in keys if k not in cache]
    if missing:
        floats = np.array(missing, dtype=np.uint64).view("<f8").tolist()
        cache.update(zip(missing, map(repr, floats), strict=True))
    texts = np.array([cache[k] for k in keys], dtype=object)
    return texts[inv.reshape(bits.shape)]


_STAMP = 2  # a piece of _row_function: a Timestamp's cell, given as its date and fraction


def _row_function(pieces: list[str | int | None]) -> Callable[..., str]:
    """A function of the value cells' texts (``None`` pieces, in order; ``_STAMP``: two
    texts, a Timestamp's date and fraction, then ``Z``) that gives the row's CSV text: the
    cells joined by commas, ``\r\n`` at the end (``csv.writer``'s), with the other pieces as
    constant cells. An f-string: ~0.4 us a row, a third of ``str.format``."""
    args: list[str] = []
    consts: list[str] = []
    body: list[str] = []
    text = ""
    for i, p in enumerate(pieces):
        sep = "," if i else ""
        if p is None or p == _STAMP:
            if text or sep:
                consts.append(text + sep)
                body.append(f"{{k{len(consts) - 1}}}")
            text = ""
            for _ in range(1 if p is None else 2):
                args.append(f"a{len(args)}")
                body.append(f"{{{args[-1]}}}")
            if p == _STAMP:
                text = "Z"
        else:
            assert isinstance(p, str)
            text += sep + p
    consts.append(text + "\r\n")
    body.append(f"{{k{len(consts) - 1}}}")
    ks = [f"k{i}" for i in range(len(consts))]
    src = (
        f"def make({', '.join(ks)}):\n"
        f"    def row({', '.join(args)}):\n"
        f'        return f"{"".join(body)}"\n'
        f"    return row\n"
    )
    env: dict[str, Any] = {}
    exec(compile(src, "<csv fixed row>", "exec"), env)
    row: Callable[..., str] = env["make"](*consts)
    return row


def _varints(m: Any, slot: tuple[int, int] | None) -> Any:
    """The values of the varints at ``slot`` (offset, bytes) of every row of ``m`` (0 for
    a field not written, its default)."""
    v = np.zeros(len(m), dtype=np.uint64)
    if slot is not None:
        off, k = slot
        for i in range(k):
            v |= (m[:, off + i] & np.uint8(0x7F)).astype(np.uint64) << np.uint64(7 * i)
    return v


def _stamp_texts(s: Any, ns: Any) -> tuple[list[str], list[str]]:
    """The two parts of ``timestamp_text(s, ns)`` of each pair: that text is the date of the
    seconds, then the fraction of the nanos, then ``Z`` (``links.pbdict.timestamp_text``).
    A batch holds few distinct values of either, so each part is made once."""
    us, si = np.unique(s, return_inverse=True)
    un, ni = np.unique(ns.astype(np.int64), return_inverse=True)
    dates = np.array([timestamp_text(x, 0)[:-1] for x in us.tolist()], dtype=object)
    fracs = np.array([timestamp_text(0, x)[_EPOCH:-1] for x in un.tolist()], dtype=object)
    return dates[si].tolist(), fracs[ni].tolist()


class FixedRows:
    """The fixed-layout rows of one protobuf channel of message class ``cls`` (a
    :func:`fixed_type`). ``reference`` gives the per-message path's row of one message."""

    def __init__(self, cls: Any, reference: Reference) -> None:
        self.cls = cls
        self.reference = reference
        self.layouts: dict[int, list[_Layout]] = {}  # by message length
        self.kept: list[_Layout] = []  # every layout, in the order learned
        self.tries = 0

    def rows(self, buf: bytes, starts: Any, ends: Any, times: list[str]) -> tuple[Any, Any]:
        """(texts, layout) of the messages at ``buf[starts:ends]`` (``times``: their time
        cells): object array of each row's CSV text, and the index in :attr:`kept` of the
        layout whose columns it has, -1 for a message the per-message path must write."""
        n = len(starts)
        texts = np.empty(n, dtype=object)
        which = np.full(n, -1, dtype=np.int64)
        u8 = np.frombuffer(buf, dtype=np.uint8)
        lengths = ends - starts
        for length in np.unique(lengths).tolist():
            sel = np.flatnonzero(lengths == length)
            m = u8[starts[sel][:, None] + np.arange(length)]
            todo = np.ones(len(sel), dtype=bool)
            known = self.layouts.setdefault(length, [])
            k = 0
            while True:
                if k < len(known):
                    lay = known[k]
                else:
                    if self.tries >= _MAX_LAYOUTS:
                        break
                    self.tries += 1
                    j = int(np.flatnonzero(todo)[0])
                    got = self._learn(m[j].tobytes(), times[int(sel[j])])
                    if got is None:
                        todo[j] = False
                        if not todo.any():
                            break
                        continue
                    known.append(got)
                    self.kept.append(got)
                    lay = got
                k += 1
                hit = todo & lay.matches(m)
                if hit.any():
                    todo &= ~hit
                    where = sel[hit]
                    row_texts, good = lay.texts(m[hit], [times[i] for i in where.tolist()])
                    texts[where] = row_texts
                    which[where[good]] = lay.index
                    if not todo.any():
                        break
        return texts, which

    def _learn(self, data: bytes, t: str) -> _Layout | None:
        """The layout of ``data``, checked on two probes (module docstring), or None."""
        wire = wire_layout(self.cls.DESCRIPTOR, data)
        if wire is None:
            return None
        probes = [_probe(data, wire, 1), _probe(data, wire, 2)]
        refs = [self.reference(p, t) for p in probes]
        if refs[0] is None or refs[1] is None or refs[0][0] != refs[1][0]:
            return None
        cols = refs[0][0]
        if not set(cols).issuperset([*wire.doubles, *wire.stamps]) or cols[0] != "log_time_s":
            return None
        cells = _split_cells(refs[0][1], len(cols))
        if cells is None:
            return None
        doubles = [wire.doubles[c] for c in cols if c in wire.doubles]
        stamps = [(wire.stamps[c][0], wire.stamps[c][1]) for c in cols if c in wire.stamps]
        # The row's arguments: the time, then the values in column order. Every other cell
        # depends on structure bytes only: the same in every message of the layout.
        pieces: list[str | int | None] = [None]
        is_double: list[bool] = []
        for c, cell in zip(cols[1:], cells[1:], strict=True):
            if c in wire.doubles or c in wire.stamps:
                pieces.append(None if c in wire.doubles else _STAMP)
                is_double.append(c in wire.doubles)
            else:
                pieces.append(cell)
        lay = _Layout(data, wire, doubles, stamps, is_double, _row_function(pieces), cols)
        lay.index = len(self.kept)
        for p, ref in zip(probes, refs, strict=True):
            got, good = lay.texts(np.frombuffer(p, dtype=np.uint8)[None, :], [t])
            if ref is None or not good[0] or got[0] != ref[1]:
                return None
        return lay


def _split_cells(text: str, n: int) -> list[str] | None:
    """The cells of one CSV row as written (quotes kept), or None when ``text`` is not one
    row of ``n`` cells that reads back to itself."""
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if len(rows) != 1 or len(rows[0]) != n:
        return None
    cells = [_cells([v])[1:] for v in rows[0]]
    if ",".join(cells) + "\r\n" != text:
        return None
    return cells


def _probe(data: bytes, wire: _Wire, k: int) -> bytes:
    """``data`` with every double distinct from the others and from probe ``k``'s other
    values, and every stamp's low varint bits moved (continuation bits kept): a row in which
    a swapped column, or a cell taken as constant that is not, would show."""
    b = bytearray(data)
    for i, off in enumerate(wire.doubles.values()):
        struct.pack_into("<d", b, off, (-1.0) ** k * (1.5 + i + k / 3))
    for i, slot in enumerate(x for slots in wire.stamps.values() for x in slots):
        if slot is not None:
            off = slot[0]
            b[off] = (b[off] & 0x80) | ((b[off] & 0x7F) ^ ((2 * i + k) & 0x7F))
    return bytes(b)
