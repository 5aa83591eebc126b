"""Replay of flight logs (MCAP or MAVLink ``.tlog``): CSV per channel and UDP re-streaming.

Reading is :mod:`links.logread` (the one reading path: streamed, through the MCAP index and
chunks, with the stream reader for truncated logs); this package only writes what it reads:
CSV files per channel (:mod:`.csvfiles`, from the rows of :mod:`.builder` and :mod:`.rows`),
and the raw MAVLink frames re-sent over UDP (:mod:`.udp`). What a log *means* (summaries, the
plan comparison, plots) lives in ``mission.review``. Conventions: ``docs/logs.md``.
"""

from links.logread import LogFile, LogMessage, open_log
from links.replay.csvfiles import auto_jobs, write_csv
from links.replay.udp import RestreamStats, iter_mavlink_frames, mavlink_frames, restream

__all__ = [
    "LogFile",
    "LogMessage",
    "ReplayLog",
    "RestreamStats",
    "auto_jobs",
    "iter_mavlink_frames",
    "mavlink_frames",
    "open_log",
    "restream",
    "write_csv",
]

#: The name this module used for an open log before reading was streamed.
ReplayLog = LogFile
