"""Recovery of an MCAP log whose writer was killed (``python -m links.log recover IN OUT``).

``links.log.McapLogger`` closes its open chunk and flushes the file every ``flush_period_s``, so
a SIGKILLed process leaves a file without a summary section that loses at most that much.
``recover_log`` reads such a file through ``links.logread`` (the official stream reader, CRCs
checked), keeps every complete chunk and record, and writes a complete, indexed copy with the
official writer.
"""

from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass
from importlib import metadata as _metadata
from pathlib import Path

from mcap.writer import CompressionType, Writer

from links.errors import LogFormatError

__all__ = ["VERSION", "RecoveryReport", "main", "recover_log"]

# The package version, in the header of every log written (the logger's and a recovered copy).
try:
    VERSION = _metadata.version("uavmission")
except _metadata.PackageNotFoundError:  # running from a bare checkout
    VERSION = "0+unknown"


@dataclass(frozen=True, slots=True)
class RecoveryReport:
    """What ``recover_log`` kept.

    ``complete`` is True when the source already had its footer (nothing was lost);
    ``lost_bytes`` is the size of the unreadable tail (a chunk cut by the kill).
    """

    messages: int
    channels: int
    attachments: int
    metadata: int
    complete: bool
    lost_bytes: int
    last_log_time_ns: int
    dropped_messages: int = 0  # complete messages whose channel definition was lost


def recover_log(src: str | Path, dst: str | Path) -> RecoveryReport:
    """Rewrite a (possibly truncated) MCAP log into a complete, indexed one.

    The source is read by the one reading path (``links.logread``: the official stream reader
    with CRC checks for a file without footer); every record up to the first incomplete or
    corrupt one is kept (a chunk is kept or dropped whole, so no message is half-kept), in file
    order, and the copy is written with the official writer.
    Raises ``LogFormatError`` if the source is not an MCAP file at all.
    """
    from links.logread import MCAP_MAGIC, open_log

    src = Path(src)
    dst = Path(dst)
    if src.resolve() == dst.resolve():
        raise LogFormatError("recover_log needs a different output path than its input")
    with open(src, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogFormatError(f"{src} is not an MCAP file (bad magic)")
    log = open_log(src, allow_empty=True)
    size = src.stat().st_size
    n_msgs = 0
    last_t = 0
    with open(dst, "wb") as out:
        w = Writer(out, compression=CompressionType.LZ4, enable_data_crcs=True)
        w.start(library=f"uavmission {VERSION} recover_log")
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        for sid, s in log._schema_records.items():
            schema_map[sid] = w.register_schema(s.name, s.encoding, s.data)
        for cid, c in log._channel_records.items():
            channel_map[cid] = w.register_channel(
                c.topic, c.message_encoding, schema_map.get(c.schema_id, 0), c.metadata
            )
        dropped = 0
        for cid, seq, t, pub, data in log.iter_file_order():
            if cid not in channel_map:
                dropped += 1  # a message whose channel record was lost with the tail
                continue
            w.add_message(channel_map[cid], log_time=t, publish_time=pub, data=data, sequence=seq)
            n_msgs += 1
            last_t = max(last_t, t)
        for name, data in log.attachments.items():
            media = log.attachment_types.get(name, "application/octet-stream")
            w.add_attachment(time.time_ns(), 0, name, media, data)
        for name, meta in log.metadata.items():
            w.add_metadata(name, meta)
        w.finish()
    return RecoveryReport(
        messages=n_msgs,
        channels=len(channel_map),
        attachments=len(log.attachments),
        metadata=len(log.metadata),
        complete=log.complete,
        lost_bytes=0 if log.complete else max(0, size - log.valid_bytes),
        last_log_time_ns=last_t,
        dropped_messages=dropped,
    )


def main(argv: list[str]) -> int:
    if len(argv) != 3 or argv[0] != "recover":
        print("usage: python -m links.log recover IN.mcap OUT.mcap", file=sys.stderr)
        return 2
    try:
        rep = recover_log(argv[1], argv[2])
    except (OSError, LogFormatError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    state = "complete (nothing lost)" if rep.complete else f"truncated, {rep.lost_bytes} B lost"
    if rep.dropped_messages:
        state += f"; {rep.dropped_messages} messages dropped (their channel was not in the file)"
    print(
        f"{argv[2]}: {rep.messages} messages on {rep.channels} channels, "
        f"{rep.attachments} attachments, {rep.metadata} metadata; source {state}"
    )
    return 0


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        sys.exit(main(sys.argv[1:]))
