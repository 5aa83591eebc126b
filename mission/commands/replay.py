"""``uavmission replay LOG``: summary, plots, CSV and UDP re-streaming of an MCAP or tlog.

Reading, CSV and re-streaming are ``links`` (``links.logread``, ``links.replay``); the summary, the
plan comparison and the plots are ``mission.review``. This command validates the stored plan
(``mission.review.planned_trajectory``) and wires the options. With no action option it prints
the summary. Every pass over the log is streamed (``docs/logs.md``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from mission.commands import options
from mission.errors import InputError

__all__ = ["register"]


def _planned(log: Any) -> tuple[Any, Any]:
    """(t_s, positions) of the plan's trajectory from the ``plan.json`` attachment, validated.

    An attachment ``mission.files.planjson`` rejects is dropped (no plan comparison, a note).
    """
    from mission.review import planned_trajectory

    data = log.attachments.get("plan.json")
    if data is None:
        return None, None
    try:
        return planned_trajectory(data)
    except InputError as err:
        print(
            f"note: the attached plan.json is not usable ({err}); no plan comparison",
            file=sys.stderr,
        )
        del log.attachments["plan.json"]
        return None, None


def register(app: typer.Typer) -> None:
    """Add ``replay`` to the root app."""

    @app.command("replay")
    def replay_cmd(
        log_files: Annotated[
            list[Path],
            typer.Argument(
                help="An MCAP log (fly --log) or a .tlog; several (a fleet's logs) for --summary",
                metavar="LOG...",
            ),
        ],
        summary: Annotated[bool, typer.Option("--summary", help="Print the summary.")] = False,
        plot: Annotated[Path | None, typer.Option(help="Write PNG plots into this folder.")] = None,
        csv: Annotated[Path | None, typer.Option(help="Write one CSV per channel here.")] = None,
        udp: Annotated[
            str | None,
            typer.Option(help="Re-stream the logged MAVLink to HOST:PORT (e.g. 127.0.0.1:14550)."),
        ] = None,
        speed: Annotated[
            str, typer.Option(help="Re-stream speed factor 0.1..100, or max (no pacing).")
        ] = "1",
        start: Annotated[
            float | None, typer.Option(help="Window start, s after the first message.")
        ] = None,
        end: Annotated[
            float | None, typer.Option(help="Window end, s after the first message.")
        ] = None,
        as_json: Annotated[
            bool, typer.Option("--json", help="Print the summary as JSON instead of text.")
        ] = False,
        jobs: Annotated[
            int,
            typer.Option(
                min=0,
                max=64,
                help="Worker processes for --csv (MCAP): chunks in parallel. 0 (default): "
                "the cores the load average leaves free, 1 to 4.",
            ),
        ] = 0,
    ) -> None:
        """Summarise, plot, export or re-stream a flight log (MCAP or MAVLink .tlog)."""
        from links import replay
        from mission import review

        rate = options.playback_speed(speed)
        if start is not None and end is not None and end < start:
            raise InputError(f"--end {end} is before --start {start}")
        if len(log_files) > 1:
            if plot is not None or csv is not None or udp is not None:
                raise InputError(
                    "--plot, --csv and --udp take one log; several logs are for --summary/--json"
                )
            _summaries(log_files, start, end, as_json)
            return
        log = replay.open_log(log_files[0])
        for n in log.notes:
            print(f"note: {n}", file=sys.stderr)
        plan_t, plan_p = _planned(log)
        do_summary = summary or as_json or (plot is None and csv is None and udp is None)
        if do_summary:
            s = review.summarize(log, start, end, plan_p, plan_t)
            if as_json:
                print(json.dumps(s.as_dict(), indent=2, default=list))
            else:
                print(review.summary_text(s), end="")
        if plot is not None:
            from mission.review.plots import write_plots

            files = write_plots(log, plot, start, end, plan_p, plan_t)
            print(f"plots: {', '.join(str(f) for f in files)}")
        if csv is not None:
            files = _write_csv(replay, log, csv, start, end, jobs or replay.auto_jobs())
            print(f"csv: {len(files)} files in {csv}")
        if udp is not None:
            _restream(replay, log, udp, rate, start, end)
        if not do_summary:
            for reason, n in sorted(log.dropped.items()):
                if n:
                    print(f"note: dropped {n} {reason}", file=sys.stderr)


def _summaries(paths: list[Path], start: float | None, end: float | None, as_json: bool) -> None:
    """The summary of each log in turn (a fleet flight: one log per vehicle), headed by its
    path; ``--json`` prints one list."""
    from links import replay
    from mission import review

    docs = []
    for path in paths:
        log = replay.open_log(path)
        for n in log.notes:
            print(f"note: {path.name}: {n}", file=sys.stderr)
        plan_t, plan_p = _planned(log)
        s = review.summarize(log, start, end, plan_p, plan_t)
        if as_json:
            docs.append({"log": str(path), **s.as_dict()})
        else:
            print(f"== {path}")
            print(review.summary_text(s), end="")
    if as_json:
        print(json.dumps(docs, indent=2, default=list))


def _write_csv(
    replay: Any, log: Any, out: Path, start: float | None, end: float | None, jobs: int
) -> list[Path]:
    """``--csv`` with a progress bar on stderr (chunks written)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn

    console = Console(stderr=True)
    with Progress(
        TextColumn("[bold]csv[/] {task.fields[where]}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} chunks"),
        console=console,
        transient=not console.is_terminal,
    ) as progress:
        task = progress.add_task("csv", total=None, where=str(out))

        def report(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        files: list[Path] = replay.write_csv(log, out, start, end, jobs=jobs, progress=report)
    return files


def _restream(
    replay: object,
    log: object,
    udp: str,
    rate: float | None,
    start: float | None,
    end: float | None,
) -> None:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn

    console = Console(stderr=True)
    with Progress(
        TextColumn("[bold]replay[/] {task.fields[where]}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} frames, log t = {task.fields[t]:.1f} s"),
        console=console,
        transient=not console.is_terminal,
    ) as progress:
        task = progress.add_task("replay", total=None, where=udp, t=0.0)

        def report(sent: int, total: int, t_s: float) -> None:
            progress.update(task, completed=sent, total=total, t=t_s)

        stats = replay.restream(log, udp, rate, start, end, progress=report)  # type: ignore[attr-defined]
    speed = "max" if rate is None else f"{rate:g}x"
    print(
        f"re-streamed {stats.frames} MAVLink frames ({stats.bytes_sent} bytes, "
        f"{stats.log_span_s:.2f} s of log) to {udp} in {stats.wall_s:.2f} s at {speed}"
    )
