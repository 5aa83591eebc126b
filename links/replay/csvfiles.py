"""``replay --csv``: one CSV file per channel (:func:`write_csv`), written in log order from the
segments of :mod:`.builder`, a chunk at a time, in this process or in forked workers."""

from __future__ import annotations

import csv
import io
import itertools
import os
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from links.logread import BatchPlan, LogFile, LogMessage
from links.replay.builder import _CsvBuilder, _Part
from links.replay.rows import _csv_bytes


def _safe_name(topic: str) -> str:
    s = topic.strip("/").replace("/", "_")
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in s) or "root"


class _TopicCsv:
    """One channel's CSV file, written as segments come (rows that share columns, in log-time
    order). The header is the first segment's columns. A segment with other columns has its
    cells placed by column name; new columns make the file be rewritten once at the end with
    the union header (streamed, row by row), which is what a header over all rows means. The
    long layout (``links.pbdict.long_rows_function``) has fixed columns and never grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns: dict[str, None] = {}
        self.key: tuple[str, ...] = ()
        self.fh: IO[bytes] | None = None
        self.grew = False
        self.rows = 0

    def add(self, cols: tuple[str, ...], data: bytes, n: int) -> None:
        if self.fh is None:
            self.fh = open(self.path, "wb")
            self.columns = dict.fromkeys(cols)
            self.key = cols
            self.fh.write(_csv_bytes([list(cols)]))
        if cols == self.key or (self.grew and self.key[: len(cols)] == cols):
            # Short rows (written before the header grew) are padded by finish().
            self.fh.write(data)
        else:
            self._place(cols, data)
        self.rows += n

    def _place(self, cols: tuple[str, ...], data: bytes) -> None:
        for k in cols:
            if k not in self.columns:
                self.columns[k] = None
                self.grew = True  # the final header will name them
        self.key = tuple(self.columns)
        where = {k: i for i, k in enumerate(self.key)}
        idx = [where[k] for k in cols]
        width = len(self.key)
        out = []
        for r in csv.reader(io.StringIO(data.decode("utf-8"), newline="")):
            row = [""] * width  # as csv.DictWriter(restval="") writes a missing key
            for j, v in zip(idx, r, strict=True):
                row[j] = v
            out.append(row)
        assert self.fh is not None
        self.fh.write(_csv_bytes(out))

    def finish(self) -> None:
        if self.fh is None:
            return
        self.fh.close()
        if not self.grew:
            return
        tmp = self.path.with_suffix(".csv.tmp")
        os.replace(self.path, tmp)
        with (
            open(tmp, newline="", encoding="utf-8") as src,
            open(self.path, "w", newline="", encoding="utf-8") as dst,
        ):
            rd = csv.reader(src)
            w = csv.writer(dst)
            next(rd)  # the first segment's header
            w.writerow(list(self.columns))
            n = len(self.columns)
            w.writerows(r + [""] * (n - len(r)) for r in rd)  # as DictWriter pads them
        tmp.unlink()


# Worker processes (``jobs`` > 1): the log is inherited through fork, one builder per process.
_WORKER: dict[str, Any] = {}


def _worker_part(plan: BatchPlan) -> _Part:
    log = _WORKER["log"]
    builder = _WORKER.get("builder")
    if builder is None:
        builder = _WORKER["builder"] = _CsvBuilder(log)
        _WORKER["file"] = open(log.path, "rb")  # kept open for the worker's life
    return builder.batch(log.read_batch(plan, _WORKER["file"]))


def _parallel_parts(log: LogFile, plans: list[BatchPlan], jobs: int) -> Iterator[_Part]:
    """The parts of ``plans`` in order, made by ``jobs`` forked workers; at most 2 * jobs
    batches are in flight, so memory stays bounded whatever the log's size."""
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    _WORKER.clear()
    _WORKER["log"] = log
    try:
        with ctx.Pool(jobs) as pool:
            pending: deque[Any] = deque()
            it = iter(plans)
            for plan in itertools.islice(it, 2 * jobs):
                pending.append(pool.apply_async(_worker_part, (plan,)))
            while pending:
                part = pending.popleft().get()
                nxt = next(it, None)
                if nxt is not None:
                    pending.append(pool.apply_async(_worker_part, (nxt,)))
                yield part
    finally:
        _WORKER.clear()


#: Most workers ``auto_jobs`` picks: past this the writing process (one thread) is the limit.
AUTO_JOBS_MAX = 4


def auto_jobs(cores: int | None = None, load: float | None = None) -> int:
    """Workers for ``--csv`` when the user does not say: the cores this process may use that
    the 1-minute load average leaves free, at least 1, at most ``AUTO_JOBS_MAX``.

    Why the load: on a quiet 2-core machine two workers turn a 5 M message log into CSV at
    1.5x one process's rate (139k against 90k msg/s), but on a machine whose cores are busy
    they were slower than one (47k against 63k), the parent and the workers competing for the
    same core (GNU make's ``-l`` limits its jobs by the load average for the same reason).
    ``cores``/``load`` default to ``os.sched_getaffinity`` and ``os.getloadavg``.
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1
        )
    if load is None:
        try:
            load = os.getloadavg()[0]
        except OSError:  # not available: count every core as busy but ours
            load = float(cores - 1)
    free = int(cores - load + 0.5)
    return max(1, min(free, cores, AUTO_JOBS_MAX))


def write_csv(
    log: LogFile,
    out_dir: str | Path,
    start_s: float | None = None,
    end_s: float | None = None,
    *,
    jobs: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """One CSV per channel: ``log_time_s`` (from the first message), then the flattened fields.

    Nested fields become ``a.b`` and ``arr[i]`` columns; the ``_raw`` MAVLink frame is left out
    (it is binary; re-stream it with ``--udp``). Protobuf channels are decoded with their
    embedded FileDescriptorSet; a type with one repeated list of messages
    (``foxglove.PosesInFrame``: ``/uav/trail``, ``/plan/path``) is written long, one row per
    element with its index (``docs/logs.md``). Streamed: one open file per channel, a chunk at
    a time. ``jobs`` > 1: chunks are turned into rows by that many forked processes (MCAP
    only), written here in order. Messages that cannot be decoded are counted in
    ``log.dropped`` (and a channel with none decoded gets no file and a note).
    ``progress(done, total)`` is called per batch.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, _TopicCsv] = {}
    seen: dict[str, str] = {}
    bad_schema: set[str] = set()
    notes: list[str] = []

    def take(part: _Part) -> None:
        for topic, enc in part.seen.items():
            seen.setdefault(topic, enc)
        log.dropped.update(part.dropped)
        bad_schema.update(part.bad_schema)
        for note in part.notes:
            if note not in notes:
                notes.append(note)
        for topic, segs in part.segments.items():
            if not segs:
                continue
            tc = files.get(topic)
            if tc is None:
                tc = files[topic] = _TopicCsv(out / f"{_safe_name(topic)}.csv")
            for cols, data, n in segs:
                tc.add(cols, data, n)

    builder = _CsvBuilder(log)
    if log.kind != "mcap":
        batch: list[LogMessage] = []
        for m in log.iter_messages(start_s=start_s, end_s=end_s):
            batch.append(m)
            if len(batch) >= 4096:
                take(builder.messages(batch))
                batch = []
        take(builder.messages(batch))
    else:
        plans = log.plan_batches(start_s=start_s, end_s=end_s)
        use = max(1, min(int(jobs), len(plans)))
        parts = (
            _parallel_parts(log, plans, use)
            if use > 1 and hasattr(os, "fork")
            else (builder.batch(log.read_batch(p)) for p in plans)
        )
        for i, part in enumerate(parts):
            take(part)
            if progress is not None:
                progress(i + 1, len(plans))
    log.notes.extend(n for n in notes if n not in log.notes)
    written = []
    for topic, enc in seen.items():
        tc = files.get(topic)
        if tc is None:
            if topic not in bad_schema:
                log.notes.append(f"{topic}: {enc} messages could not be decoded: no CSV")
            continue
        tc.finish()
        written.append(tc.path)
    return written
