"""``replay --udp``: the logged MAVLink frames re-sent to a UDP address, paced by log time,
read as they are sent."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from links.errors import AddressError, LogFormatError
from links.logread import LogFile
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
    topics = [t for t in log.topics() if t.startswith("/mavlink/")] if log.kind == "mcap" else None
    for m in log.iter_messages(topics, start_s, end_s):
        raw = m.raw_mavlink()
        if raw is not None:
            yield m.log_time_ns, raw
        elif m.topic.startswith("/mavlink/"):
            log.dropped["/mavlink messages without a raw frame (not re-sent)"] += 1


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
        t_ns = 0
        for t_ns, raw in iter_mavlink_frames(log, start_s, end_s):
            if t_first is None:
                t_first = t_ns
                wall0 = time.perf_counter()
            if speed is not None:
                due = wall0 + (t_ns - t_first) * 1e-9 / speed
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            try:
                sock.sendto(raw, (host, port))
            except OSError as err:
                raise AddressError(f"cannot send to {host}:{port}: {err.strerror}") from None
            sent += 1
            nbytes += len(raw)
            t_last = t_ns
            if progress is not None:
                now = time.perf_counter()
                if now - last_report >= 0.1:
                    last_report = now
                    progress(sent, total, (t_ns - log.t0_ns) * 1e-9)
        wall = time.perf_counter() - wall0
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
