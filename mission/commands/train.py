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
        init_from: Annotated[
            Path | None,
            typer.Option(help="warm start: begin from this model file's weights (version 1 or 2)"),
        ] = None,
        lr: Annotated[float, typer.Option(help="Adam learning rate")] = 5e-4,
        epsilon: Annotated[
            str, typer.Option(help="exploration probability, START-END (falls linearly)")
        ] = "1.0-0.03",
        exploration_fraction: Annotated[
            float, typer.Option(help="fraction of the steps over which epsilon falls")
        ] = 0.4,
        demos: Annotated[
            int, typer.Option(help="DQfD: training problems solved by the exact planner")
        ] = 0,
        demo_margin: Annotated[float, typer.Option(help="DQfD: large-margin loss margin")] = 0.5,
        demo_weight: Annotated[float, typer.Option(help="DQfD: large-margin loss weight")] = 1.0,
        val_size: Annotated[
            int, typer.Option(help="validation rooms: size (every third 1.5x, capped at 24)")
        ] = 16,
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
        from mission.plan.evaluation import (
            validation_problems,
            validation_reference,
            validation_summary,
        )
        from mission.plan.flown import load_segment_costs

        if steps < 1 or size < 6 or size > 64:
            raise InputError("--steps must be >= 1 and --size within 6..64")
        lo, hi = options.density_range(density)
        if out.suffix != ".pt":
            raise InputError(f"--out must name a .pt file, got {out}")
        eps = _pair(epsilon, "--epsilon")
        if not 0.0 < lr < 1.0 or not 0.0 <= exploration_fraction <= 1.0:
            raise InputError("--lr must lie in (0, 1) and --exploration-fraction in [0, 1]")
        if demos < 0 or demo_margin < 0.0 or demo_weight < 0.0 or not 6 <= val_size <= 64:
            raise InputError(
                "--demos, --demo-margin and --demo-weight must be >= 0, --val-size within 6..64"
            )
        init = ""
        sha = ""
        if init_from is not None:
            from mission.plan.dqn import file_sha256, load_model

            load_model(init_from)  # a missing or foreign file is a one-line ModelError
            init, sha = str(init_from), file_sha256(init_from)
        base = DqnConfig()
        cfg = replace(
            base,
            seed=seed,
            total_timesteps=steps,
            learning_starts=min(learning_starts, steps),
            eval_every=eval_every,
            eval_maps=eval_maps,
            learning_rate=lr,
            start_e=eps[0],
            end_e=eps[1],
            exploration_fraction=exploration_fraction,
            init_from=init,
            init_sha256=sha,
            demo_problems=demos,
            demo_margin=demo_margin,
            demo_weight=demo_weight,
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
        # The reference is the exact plan of each validation map (seconds, once).
        problems = validation_problems(eval_maps, val_size, (lo, hi), floating)
        console = Console()
        console.print(f"validation: {len(problems)} maps (seeds 500000..), exact plans ...")
        reference = validation_reference(problems, costs)

        def evaluate(net: object) -> dict[str, float]:
            return validation_summary(net, cfg, costs, problems, reference)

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
                        f"F / exact-plan F median {e['ratio_median']:.3f} "
                        f"p90 {e['ratio_p90']:.3f}, <= 1.05 {e['within_1_05']:.2f}, "
                        f"score {e['score']:.4f} (best so far is kept in {out})"
                    )

            def show_demos(tried: int, kept: int) -> None:
                if tried % 250 == 0 or tried == demos:
                    bar.console.print(f"demonstrations: {kept} kept of {tried} problems")

            if init:
                bar.console.print(f"warm start from {init} (sha256 {sha[:12]}...)")
                e = evaluate(_load(init))
                bar.console.print(
                    f"step 0 (warm-start model as saved): validation success "
                    f"{e['success_rate']:.3f}, F / exact-plan F median {e['ratio_median']:.3f} "
                    f"p90 {e['ratio_p90']:.3f}, score {e['score']:.4f}"
                )
            # The model file records the command that reproduces it, every option explicit.
            command = (
                f"uavmission train --size {size} --density {density} --steps {steps} "
                f"--seed {seed} --eval-every {eval_every} --eval-maps {eval_maps} "
                f"--learning-starts {cfg.learning_starts}"
                f"{' --room-jitter' if room_jitter else ''}{' --floating' if floating else ''}"
                f"{f' --init-from {init}' if init else ''} --lr {lr:g} --epsilon {epsilon} "
                f"--exploration-fraction {exploration_fraction:g} --demos {demos} "
                f"--demo-margin {demo_margin:g} --demo-weight {demo_weight:g} "
                f"--val-size {val_size} --out {out}"
            )
            train_dqn(
                cfg,
                costs,
                out,
                evaluate=evaluate,
                progress=show,
                resume=resume,
                demo_progress=show_demos,
                meta={"command": command},
            )
        console.print(f"model written to {out}")


def _pair(text: str, option: str) -> tuple[float, float]:
    """``"1.0-0.03"`` -> (1.0, 0.03); ``"0.05"`` -> (0.05, 0.05); both within [0, 1]."""
    try:
        parts = [float(x) for x in text.split("-")]
    except ValueError:
        raise InputError(
            f"{option} must be a number or START-END like 1.0-0.03, got {text!r}"
        ) from None
    if len(parts) > 2 or not all(0.0 <= x <= 1.0 for x in parts):
        raise InputError(f"{option} must be one or two numbers within 0..1, got {text!r}")
    return parts[0], parts[-1]


def _load(path: str) -> object:
    from mission.plan.dqn import load_model

    return load_model(path)[0]
