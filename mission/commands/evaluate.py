"""``uavmission evaluate``: the DQN planner against exact search on held-out random maps."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from mission.commands import options
from mission.errors import InputError


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` command to the root app."""

    @app.command()
    def evaluate(
        maps: Annotated[int, typer.Option(help="held-out random maps to plan on")] = 200,
        seed: Annotated[
            int, typer.Option(help="first map seed (all < 1000000: never trained on)")
        ] = 0,
        size: Annotated[int, typer.Option(help="random map size (cells along N and E)")] = 16,
        density: Annotated[
            str, typer.Option(help="blocked fraction, or a range low-high")
        ] = "0.1-0.25",
        model: Annotated[
            Path | None, typer.Option(help="DQN model file (default: shipped)")
        ] = None,
        no_pipeline: Annotated[bool, typer.Option(help="skip the trajectory pipeline")] = False,
        as_json: Annotated[
            bool, typer.Option("--json", help="print JSON instead of a table")
        ] = False,
    ) -> None:
        """DQN success without fallback, collisions, cost ratio to the exact optimum, latency."""
        from rich.console import Console
        from rich.progress import Progress

        from mission.plan.evaluation import evaluate_planners

        if maps < 1:
            raise InputError(f"--maps must be >= 1, got {maps}")
        lo, hi = options.density_range(density)
        console = Console(stderr=as_json)
        with Progress(console=console, transient=True) as bar:
            task = bar.add_task("evaluating", total=maps)
            result = evaluate_planners(
                maps,
                seed,
                size,
                (lo, hi),
                str(model) if model else None,
                pipeline=not no_pipeline,
                progress=lambda i, n: bar.update(task, completed=i),
            )
        if as_json:
            typer.echo(
                json.dumps(
                    {"maps": maps, "seed": seed, "size": size, "density": [lo, hi], **result}
                )
            )
            return
        console.print(
            render_table(result, f"{maps} held-out maps, seeds {seed}..{seed + maps - 1}")
        )


def render_table(result: dict[str, dict[str, float]], title: str) -> object:
    """A rich table of ``evaluate_planners`` output (also used by bench/planner.py)."""
    from rich.table import Table

    t = Table(title=title)
    for col in (
        "planner",
        "success",
        "collisions",
        "ratio median",
        "ratio p90",
        "<=1.05",
        "latency med ms",
        "p90 ms",
    ):
        t.add_column(col, justify="right")
    labels = {
        "exact": "exact (flown)",
        "dqn": "DQN alone (flown, no fallback)",
        "greedy": "greedy heuristic (flown)",
        "old": "previous A* + pruning (flown)",
        "pipeline": "DQN+fallback+trajectory",
    }
    for name, s in result.items():
        t.add_row(
            labels.get(name, name),
            f"{s['success_rate']:.3f}",
            f"{s['collisions']:.0f}",
            f"{s['ratio_median']:.3f}",
            f"{s['ratio_p90']:.3f}",
            f"{s['within_1_05']:.3f}",
            f"{s['latency_median_ms']:.1f}",
            f"{s['latency_p90_ms']:.1f}",
        )
    return t
