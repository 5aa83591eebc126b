"""``replay --udp``: the logged MAVLink frames re-sent to a UDP address, paced by log time,
read as they are sent."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from links.errors import AddressError, LogFormatError
from links.logread import LogFile, LogMessage
from links.logread.batch import raw_json_tail
from links.url import parse_destination


@dataclass(frozen=True, slots=True)
class RestreamStats:
    """What a re-stream sent: frames, bytes, the log time span covered and the wall time."""

    frames: int
    bytes_sent: int
    log_span_s: float
    wall_s: float


def iter_mavlink_frames(
    log: LogFile, start_s: float | None = None, end_s: float | None = None
) -> Iterator[tuple[int, bytes]]:
    """(log_time_ns, raw frame) of every ``/mavlink/*`` message in the window, in log-time
    order, streamed (the ``/mavlink_tx`` channels of what the ground sent are not included)."""
    for frames in _frame_batches(log, start_s, end_s):
        yield from frames


_NO_RAW = "/mavlink messages without a raw frame (not re-sent)"


def _frame_batches(
    log: LogFile, start_s: float | None, end_s: float | None
) -> Iterator[list[tuple[int, bytes]]]:
    """:func:`iter_mavlink_frames` a chunk at a time. MCAP: the MAVLink channels' records are
    reached through the message indexes, their bytes sliced out of the chunk and the frame
    taken from each without building a message object (the json tail as
    ``LogMessage.raw_mavlink`` takes it; any other layout goes through it)."""
    if log.kind != "mcap":
        out = []
        for m in log.iter_messages(None, start_s, end_s):
            raw = m.raw_mavlink()
            if raw is not None:
                out.append((m.log_time_ns, raw))
            elif m.topic.startswith("/mavlink/"):
                log.dropped[_NO_RAW] += 1
            if len(out) >= 4096:
                yield out
                out = []
        yield out
        return
    chans = log._channels
    topics = [t for t in log.topics() if t.startswith("/mavlink/")]
    for batch in log.iter_batches(topics, start_s, end_s, lazy=True):
        out = []
        add = out.append
        times = batch.log_time_ns.tolist()
        cids = batch.channel_id.tolist()
        for t, c, d in zip(times, cids, batch.datas(np.arange(len(batch))), strict=True):
            topic, schema, enc = chans[c]
            raw = raw_json_tail(d) if enc == "json" else None
            if raw is None:
                raw = LogMessage(t, topic, schema, enc, d).raw_mavlink()
                if raw is None:
                    log.dropped[_NO_RAW] += 1
                    continue
            add((t, raw))
        yield out


def mavlink_frames(
    log: LogFile, start_s: float | None = None, end_s: float | None = None
) -> list[tuple[int, bytes]]:
    """:func:`iter_mavlink_frames` as a list (small logs and tests; ``restream`` streams)."""
    return list(iter_mavlink_frames(log, start_s, end_s))


def restream(
    log: LogFile,
    address: str,
    speed: float | None = 1.0,
    start_s: float | None = None,
    end_s: float | None = None,
    progress: Callable[[int, int | None, float], None] | None = None,
) -> RestreamStats:
    """Send the logged MAVLink frames to a UDP address, paced by log time / ``speed``.

    ``speed=None`` sends as fast as possible (``--speed max``). Frame i leaves at
    ``wall0 + (t_i - t_0) / speed``; a late frame leaves at once (no catch-up bursts beyond the
    backlog). Frames are read as they are sent, never all at once. ``progress(sent, total,
    log_t_s)`` is called about 10 times a second (``total`` is the log's MAVLink message count
    when the file says it, else None).
    """
    if speed is not None and not (speed > 0 and math.isfinite(speed)):
        raise AddressError(f"--speed must be a positive number or 'max', got {speed}")
    host, port = parse_destination(address)
    total = _mavlink_total(log) if start_s is None and end_s is None else None
    t_first = t_last = None
    sent = nbytes = 0
    last_report = 0.0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        wall0 = time.perf_counter()
        send, dest, clock = sock.sendto, (host, port), time.perf_counter
        for frames in _frame_batches(log, start_s, end_s):
            if not frames:
                continue
            if t_first is None:
                t_first = frames[0][0]
                wall0 = clock()
            try:
                if speed is None:
                    # As fast as possible: only the sending is per frame; counts and progress
                    # go per chunk.
                    for _t, raw in frames:
                        send(raw, dest)
                    sent += len(frames)
                    nbytes += sum(len(raw) for _t, raw in frames)
                    t_last = frames[-1][0]
                    if progress is not None and clock() - last_report >= 0.1:
                        last_report = clock()
                        progress(sent, total, (t_last - log.t0_ns) * 1e-9)
                    continue
                for t_ns, raw in frames:
                    delay = wall0 + (t_ns - t_first) * 1e-9 / speed - clock()
                    if delay > 0:
                        time.sleep(delay)
                    send(raw, dest)
                    sent += 1
                    nbytes += len(raw)
                    t_last = t_ns
                    if progress is not None:
                        now = clock()
                        if now - last_report >= 0.1:
                            last_report = now
                            progress(sent, total, (t_ns - log.t0_ns) * 1e-9)
            except OSError as err:
                raise AddressError(f"cannot send to {host}:{port}: {err.strerror}") from None
        wall = clock() - wall0
    if t_first is None or t_last is None:
        raise LogFormatError(
            f"{log.path}: no MAVLink frames to re-stream (no /mavlink/* channel with _raw in the "
            "selected window)"
        )
    if progress is not None:
        progress(sent, sent, (t_last - log.t0_ns) * 1e-9)
    return RestreamStats(sent, nbytes, (t_last - t_first) * 1e-9, wall)


def _mavlink_total(log: LogFile) -> int | None:
    counts = log._topic_counts
    if counts is None:
        return None
    return sum(n for t, n in counts.items() if t.startswith("/mavlink/"))
