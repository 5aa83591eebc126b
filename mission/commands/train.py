"""``uavmission train``: train the DQN waypoint planner on random maps (paper Sec. II-B)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mission.commands import options
from mission.errors import InputError


def register(app: typer.Typer) -> None:
    """Add the ``train`` command to the root app."""

    @app.command()
    def train(
        size: Annotated[int, typer.Option(help="random map size (cells along N and E)")] = 16,
        density: Annotated[
            str, typer.Option(help="blocked fraction, or a range low-high")
        ] = "0.1-0.25",
        steps: Annotated[int, typer.Option(help="environment steps to train for")] = 300_000,
        seed: Annotated[int, typer.Option(help="seed of everything random")] = 1,
        out: Annotated[Path, typer.Option(help="model file to write")] = Path("dqn.pt"),
        resume: Annotated[bool, typer.Option(help="continue from OUT.ckpt")] = False,
        eval_every: Annotated[
            int, typer.Option(help="steps between held-out evaluations")
        ] = 25_000,
        eval_maps: Annotated[int, typer.Option(help="held-out maps per evaluation")] = 50,
        learning_starts: Annotated[int, typer.Option(help="steps before learning starts")] = 5_000,
        room_jitter: Annotated[
            bool, typer.Option(help="vary room proportions (N, E in 5/8..1 of size, height 5..)")
        ] = False,
        floating: Annotated[
            bool, typer.Option(help="a third of the obstacles float in the air")
        ] = False,
    ) -> None:
        """Train the DQN planner on seeded random maps, with held-out evaluation and checkpoints."""
        from dataclasses import replace

        from rich.console import Console
        from rich.progress import (
            BarColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from mission.plan.dqn import DqnConfig, TrainProgress
        from mission.plan.dqn import train as train_dqn
        from mission.plan.evaluation import validation_problems, validation_summary
        from mission.plan.flown import load_segment_costs

        if steps < 1 or size < 6 or size > 64:
            raise InputError("--steps must be >= 1 and --size within 6..64")
        lo, hi = options.density_range(density)
        if out.suffix != ".pt":
            raise InputError(f"--out must name a .pt file, got {out}")
        base = DqnConfig()
        cfg = replace(
            base,
            seed=seed,
            total_timesteps=steps,
            learning_starts=min(learning_starts, steps),
            eval_every=eval_every,
            eval_maps=eval_maps,
            world=replace(
                base.world,
                size=size,
                density_min=lo,
                density_max=hi,
                room_jitter=room_jitter,
                floating=floating,
            ),
        )
        costs = load_segment_costs()
        # Validation (chooses the checkpoint `out` keeps): map seeds 500000.. (never drawn in
        # training, disjoint from the benchmark's seeds 0.. and from the indoor room).
        problems = validation_problems(eval_maps, size, (lo, hi), floating)
        console = Console()

        def evaluate(net: object) -> dict[str, float]:
            return validation_summary(net, cfg, costs, problems)

        columns = (
            TextColumn("[bold]train"),
            BarColumn(),
            TextColumn("{task.completed:>7.0f}/{task.total:.0f} steps"),
            TextColumn("ep {task.fields[episodes]}  succ {task.fields[succ]:.2f}"),
            TextColumn(
                "loss {task.fields[loss]:.4f}  eps {task.fields[eps]:.2f}"
                "  {task.fields[rate]:.0f}/s"
            ),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        )
        with Progress(*columns, console=console, transient=False) as bar:
            task = bar.add_task(
                "train", total=steps, episodes=0, succ=0.0, loss=float("nan"), eps=1.0, rate=0.0
            )

            def show(p: TrainProgress) -> None:
                bar.update(
                    task,
                    completed=p.global_step,
                    episodes=p.episodes,
                    succ=p.success_rate,
                    loss=p.loss,
                    eps=p.epsilon,
                    rate=p.steps_per_s,
                )
                if p.eval is not None:
                    e = p.eval
                    bar.console.print(
                        f"step {p.global_step}: validation success {e['success_rate']:.3f}, "
                        f"F / straight-line F median {e['ratio_median']:.3f} "
                        f"p90 {e['ratio_p90']:.3f}, score {e['score']:.4f} "
                        f"(best so far is kept in {out})"
                    )

            train_dqn(cfg, costs, out, evaluate=evaluate, progress=show, resume=resume)
        console.print(f"model written to {out}")
