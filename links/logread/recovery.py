"""The recovery scan of an MCAP without summary (a logger killed with SIGKILL: no footer, maybe
half a chunk at the end): the official ``StreamReader`` walks the file once, every complete
chunk is CRC-checked and kept by offset and time range, and reading stops at the first
incomplete or corrupt record."""

from __future__ import annotations

import struct
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from links.errors import LogFormatError
from links.logread.chunks import _chunk_contents, _ChunkRef
from links.logread.logfile import MCAP_MAGIC, LogFile, _set_channel


def _scan_mcap(p: Path, allow_empty: bool = False) -> LogFile:
    """Recovery scan with the official StreamReader (chunks emitted whole, CRCs checked here)."""
    log = LogFile(path=p, kind="mcap", t0_ns=0, t_end_ns=0, message_count=0)
    schemas: dict[int, Schema] = {}
    pending: list[Channel] = []
    stop_reason = "the file ends before the footer"
    complete = False
    n_msgs = 0
    lo, hi = 2**64, -1
    with open(p, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        record_start = len(MCAP_MAGIC)
        try:
            for record in reader.records:
                # The generator yields right after a record: the file is at the next one.
                offset, record_start = record_start, f.tell()
                if isinstance(record, Chunk):
                    records = breakup_chunk(record, validate_crc=True)
                    s_list, c_list, c_lo, c_hi, cids, n_chunk = _chunk_contents(records)
                    for s in s_list:
                        schemas[s.id] = s
                    pending.extend(c_list)
                    if cids:
                        log._chunks.append(_ChunkRef(offset, c_lo, c_hi, frozenset(cids)))
                        n_msgs += n_chunk
                        lo, hi = min(lo, c_lo), max(hi, c_hi)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    pending.append(record)
                elif isinstance(record, Message):
                    log._loose.append((record.log_time, record.channel_id, bytes(record.data)))
                    n_msgs += 1
                    lo, hi = min(lo, record.log_time), max(hi, record.log_time)
                elif isinstance(record, Attachment):
                    log.attachments[record.name] = bytes(record.data)
                    log.attachment_types[record.name] = record.media_type
                elif isinstance(record, Metadata):
                    log.metadata[record.name] = dict(record.metadata)
            complete = True
        except EndOfFile:
            pass
        except CRCValidationError as err:
            stop_reason = f"CRC mismatch ({err})"
        except LogFormatError:
            raise
        except (McapError, struct.error, ValueError, RuntimeError) as err:
            # struct/lz4/zstd errors on a torn or corrupt record
            stop_reason = f"unreadable record ({type(err).__name__}: {err})"
        read_to = f.tell()
    for ch in pending:
        _set_channel(log, ch, schemas)
    if n_msgs == 0 and not allow_empty:
        raise LogFormatError(f"{p}: the log contains no messages")
    if n_msgs == 0:
        lo = hi = 0
    log.t0_ns, log.t_end_ns, log.message_count = lo, hi, n_msgs
    log.complete, log.valid_bytes = complete, record_start
    if not complete:
        log.recovered = True
        log.notes.append(
            f"recovered a truncated log: {stop_reason}; kept {n_msgs} messages from complete "
            f"chunks read linearly with mcap's StreamReader (CRCs checked), dropped the "
            f"incomplete tail after byte ~{read_to}"
        )
    else:
        log.notes.append("log has no summary section: read linearly (CRCs checked)")
    return log
