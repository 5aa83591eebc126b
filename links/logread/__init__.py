"""The one reading path for flight logs: MCAP (indexed or truncated) and MAVLink ``.tlog``.

Every consumer (``replay`` summaries, CSV, plots, re-streaming, crash recovery, the ground-truth
line of ``fly``) reads through :func:`open_log` and :meth:`LogFile.iter_messages`, which streams:
at most the chunks that overlap in time are held in memory, never the whole log. The conventions
of the files are those of ``docs/logs.md``.

* **Indexed MCAP** (footer + summary): the official ``mcap`` ``SeekingReader`` reads the summary
  (schemas, channels, statistics, chunk indexes) and the attachments and metadata through their
  indexes. Messages are read chunk by chunk through the chunk index: chunks outside the time
  window, or (by their message index) without a wanted topic, are never read.
* **Truncated or unindexed MCAP** (a logger killed with SIGKILL: no summary, no footer, maybe
  half a chunk at the end): the official ``StreamReader`` walks the file once at open, with
  ``emit_chunks=True``; every complete chunk is decompressed once to check its CRC and to pick up
  the schemas and channels it carries, and its offset and time range are kept (a few dozen bytes
  per chunk). Reading stops at the first incomplete or corrupt record; everything before it is
  kept, and ``recovered`` / ``notes`` say what was dropped. From then on the chunks are read
  exactly as for an indexed file.
* **tlog** (``links.tlog``): streamed record by record; channels ``/mavlink/<NAME>`` with
  ``log_time`` = the record's Unix µs timestamp, the same shape as an MCAP's MAVLink channels.

The ``mcap`` library reads the summary, the Chunk records, and for the recovery scan and a
faithful copy every record (``breakup_chunk``, ``StreamReader``). Inside a decompressed chunk
the Message and Message Index records are read as arrays over the spec's fixed fields
(``chunks``: the library's per-record parsers cost about 5 us a message, more than the rest
of ``--summary``), checked against the library's parsers record by record in
``tests/mission/review/test_replay_records.py``. A chunk is walked whole (every Message
record found) when a caller takes every message (``--csv``, ``read``); when it filters topics
or takes few messages' bytes (``lazy``: ``--summary`` counts every message and decodes the
state channel), the chunk's message index records give the log times, channels and record
offsets. Either way a message's bytes are sliced out only when asked for, after its record is
checked (opcode, length, and channel and log time against the index entry). Chunk CRCs are
checked on every chunk read (``zlib.crc32`` of the decompressed records, as the spec defines).

Messages come out in ``log_time`` order, ties in file order: a chunk's messages are sorted
(stable), and chunks whose time ranges overlap are read as one batch and sorted the same way.
The summary of a whole log takes its counts and first/last times from the Statistics record and
the message indexes (:meth:`LogFile.channel_extents`) and reads only the channels it decodes.
Memory is
bounded by the largest group of mutually overlapping chunks (one or two with the project's
logger, whose chunks are cut by time).

The package: :mod:`.opening` (``open_log``: the summary of an indexed MCAP, a tlog's first
record), :mod:`.recovery` (the scan of a killed MCAP), :mod:`.logfile` (``LogFile``: batch
plans, the whole-log channel extents, the tlog stream), :mod:`.batch` (``LogMessage``,
``MessageBatch``) and :mod:`.chunks` (a chunk's decompression, CRC and records).
"""

from links.logread.batch import LogMessage, MessageBatch
from links.logread.logfile import MCAP_MAGIC, BatchPlan, LogFile
from links.logread.opening import open_log

__all__ = ["MCAP_MAGIC", "BatchPlan", "LogFile", "LogMessage", "MessageBatch", "open_log"]
