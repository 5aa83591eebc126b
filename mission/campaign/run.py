"""Run (or resume) a campaign into a results directory, with a rich progress bar."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mission.campaign.config import Campaign, CampaignError
from mission.campaign.store import ResultStore

EXECUTORS = ("serial", "pool", "ray")


@dataclass(frozen=True, slots=True)
class RunSummary:
    """What one ``run_campaign`` call did."""

    out_dir: Path
    n_missions: int
    already_done: int
    ran: int
    succeeded: int
    elapsed_s: float

    @property
    def complete(self) -> bool:
        """Every mission of the campaign has a row."""
        return self.already_done + self.ran >= self.n_missions


def run_campaign(
    campaign: Campaign,
    out_dir: str | Path,
    executor: str = "pool",
    workers: int | None = None,
    ray_address: str | None = None,
    chunk: int = 1,
    progress: bool = True,
    limit: int | None = None,
    batch_rows: int = 200,
    batch_seconds: float = 5.0,
) -> RunSummary:
    """Run every mission of ``campaign`` that ``out_dir`` does not hold yet.

    ``limit`` caps how many missions this call runs (the rest stay for a later resume).
    """
    import time

    from mission.campaign import executors as ex

    if executor not in EXECUTORS:
        raise CampaignError(f"executor must be one of {list(EXECUTORS)}, got {executor!r}")
    if workers is not None and workers < 1:
        raise CampaignError(f"--workers must be >= 1, got {workers}")
    if batch_rows < 1:
        raise CampaignError(f"--flush-every must be >= 1, got {batch_rows}")
    if chunk < 1:
        raise CampaignError(f"--chunk must be >= 1, got {chunk}")
    store = ResultStore(Path(out_dir), campaign, batch_rows, batch_seconds)
    t0 = time.perf_counter()
    already = len(store.done)
    todo = [i for i in range(campaign.n_missions) if i not in store.done]
    if limit is not None:
        todo = todo[:limit]
    ran = succeeded = 0
    complete = False
    try:
        if todo:
            batches: Iterator[list[dict[str, Any]]]
            if executor == "serial":
                batches = ex.run_serial(campaign, todo, chunk)
            elif executor == "pool":
                batches = ex.run_pool(campaign, todo, workers, chunk)
            else:
                batches = ex.run_ray(campaign, todo, ray_address, workers, chunk)
            with _Progress(progress, campaign, already, len(todo)) as bar:
                for rows in batches:
                    for row in rows:
                        store.add(row)
                        ran += 1
                        succeeded += bool(row["success"])
                    bar.advance(len(rows), succeeded, ran)
        complete = len(store.done) >= campaign.n_missions
    finally:
        store.close(complete=complete)
    return RunSummary(
        Path(out_dir), campaign.n_missions, already, ran, succeeded, time.perf_counter() - t0
    )


class _Progress:
    """rich progress bar: missions done / total, missions per second, success so far, ETA."""

    def __init__(self, enabled: bool, campaign: Campaign, already: int, todo: int) -> None:
        self.enabled = enabled
        self.campaign = campaign
        self.already = already
        self.todo = todo
        self._progress: Any = None

    def __enter__(self) -> _Progress:
        if not self.enabled:
            return self
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TextColumn("{task.fields[ok]}"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            transient=False,
        )
        self._progress.start()
        self._task = self._progress.add_task(
            self.campaign.name,
            total=self.already + self.todo,
            completed=self.already,
            rate="",
            ok="",
        )
        import time

        self._t0 = time.perf_counter()
        return self

    def advance(self, n: int, succeeded: int, ran: int) -> None:
        if self._progress is None:
            return
        import time

        dt = max(time.perf_counter() - self._t0, 1e-9)
        self._progress.update(
            self._task,
            advance=n,
            rate=f"{ran / dt:.1f} missions/s",
            ok=f"{100.0 * succeeded / max(ran, 1):.0f}% ok",
        )

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()
