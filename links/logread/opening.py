"""Opening a log: an indexed MCAP through the official ``SeekingReader``'s summary, a tlog by
its first record; an MCAP without summary goes to the recovery scan (:mod:`.recovery`)."""

from __future__ import annotations

import struct
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader

from links.errors import LogFormatError
from links.logread.chunks import _ChunkRef
from links.logread.logfile import MCAP_MAGIC, LogFile, _set_channel
from links.logread.recovery import _scan_mcap
from links.tlog import TlogStream


def open_log(path: str | Path, *, allow_empty: bool = False) -> LogFile:
    """Open an MCAP or tlog file; ``LogFormatError`` (one line, exit 2) when it is not usable
    (``allow_empty``: an MCAP without messages is usable, for recovery)."""
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: no such file")
    if p.is_dir():
        raise LogFormatError(f"{p}: is a directory, expected an .mcap or .tlog file")
    if p.stat().st_size == 0:
        raise LogFormatError(f"{p}: empty file")
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head == MCAP_MAGIC:
        log = _open_mcap(p, allow_empty)
    elif p.suffix.lower() == ".tlog":
        log = _open_tlog(p)
    else:
        raise LogFormatError(
            f"{p}: not an MCAP file (bad magic) and not named .tlog; expected a log written by "
            "`uavmission fly --log` or a MAVLink .tlog"
        )
    return log


def _open_mcap(p: Path, allow_empty: bool = False) -> LogFile:
    with open(p, "rb") as f:
        try:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
        except (McapError, EndOfFile, struct.error, ValueError, OSError):
            summary = None  # no footer: a killed writer; take the recovery path
        if summary is None or not summary.chunk_indexes:
            return _scan_mcap(p, allow_empty)
        stats = summary.statistics
        if stats is not None and stats.message_count == 0 and not allow_empty:
            raise LogFormatError(f"{p}: the log contains no messages")
        log = LogFile(
            path=p,
            kind="mcap",
            t0_ns=min(ci.message_start_time for ci in summary.chunk_indexes),
            t_end_ns=max(ci.message_end_time for ci in summary.chunk_indexes),
            message_count=None if stats is None else stats.message_count,
            valid_bytes=p.stat().st_size,
        )
        for ch in summary.channels.values():
            _set_channel(log, ch, summary.schemas)
        if stats is not None:
            log._channel_counts = dict(stats.channel_message_counts)
            log._topic_counts = {}
            for cid, n in stats.channel_message_counts.items():
                topic = log._channels[cid][0] if cid in log._channels else "?"
                log._topic_counts[topic] = log._topic_counts.get(topic, 0) + n
        for ci in summary.chunk_indexes:
            log._chunks.append(
                _ChunkRef(
                    ci.chunk_start_offset,
                    ci.message_start_time,
                    ci.message_end_time,
                    frozenset(ci.message_index_offsets) or None,
                    min(ci.message_index_offsets.values(), default=0),
                    ci.message_index_length if ci.message_index_offsets else 0,
                    tuple(sorted(ci.message_index_offsets.items())),
                )
            )
        try:
            for a in reader.iter_attachments():
                log.attachments[a.name] = bytes(a.data)
                log.attachment_types[a.name] = a.media_type
            log.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, EndOfFile, struct.error, ValueError) as err:
            raise LogFormatError(f"{p}: unreadable attachment or metadata ({err})") from None
    return log


def _open_tlog(p: Path) -> LogFile:
    stream = TlogStream(p)
    first = stream.first_record()
    log = LogFile(
        path=p, kind="tlog", t0_ns=first.time_unix_us * 1000, t_end_ns=None, message_count=None
    )
    trunc = stream.trailing_garbage()
    if trunc:
        log.recovered = True
        log.notes.append(
            "the tlog ends inside a record (killed writer?): the partial record was dropped"
        )
    return log
