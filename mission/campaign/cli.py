"""The ``uavmission campaign`` command group: ``run`` and ``report``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mission.campaign.config import CampaignError

campaign_app = typer.Typer(
    help="Monte-Carlo campaigns: many missions under a grid of conditions, one Parquet row each.",
    no_args_is_help=True,
)


@campaign_app.command("run")
def run_cmd(
    campaign_file: Annotated[Path, typer.Argument(help="Campaign TOML (see docs/campaigns.md).")],
    workers: Annotated[
        int | None, typer.Option("--workers", "-j", help="Worker processes (default: all cores).")
    ] = None,
    ray: Annotated[
        bool, typer.Option("--ray", help="Run as Ray tasks on a local Ray started for the run.")
    ] = False,
    ray_address: Annotated[
        str | None,
        typer.Option(
            "--ray-address",
            metavar="ADDRESS",
            help="Run as Ray tasks on an existing cluster (host:port or ray://...); implies --ray.",
        ),
    ] = None,
    serial: Annotated[
        bool, typer.Option("--serial", help="Run in this process (debugging).")
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Results directory (default: campaigns/<name>)."),
    ] = None,
    chunk: Annotated[int, typer.Option("--chunk", help="Missions per task.")] = 2,
    limit: Annotated[
        int | None, typer.Option("--limit", help="Run at most this many missions now.")
    ] = None,
    flush_every: Annotated[
        int, typer.Option("--flush-every", help="Rows per Parquet part-file (a batch).")
    ] = 200,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Run a campaign, or resume it: missions already in OUT are not run again."""
    from mission.campaign.config import load_campaign
    from mission.campaign.run import run_campaign

    use_ray = ray or ray_address is not None
    if use_ray and serial:
        raise CampaignError("--ray and --serial exclude each other; pick one")
    campaign = load_campaign(campaign_file)
    out_dir = out if out is not None else Path("campaigns") / campaign.name
    executor = "ray" if use_ray else ("serial" if serial else "pool")
    try:
        summary = run_campaign(
            campaign,
            out_dir,
            executor=executor,
            workers=workers,
            ray_address=ray_address,
            chunk=chunk,
            progress=not quiet,
            limit=limit,
            batch_rows=flush_every,
        )
    except KeyboardInterrupt:
        typer.echo(
            f"interrupted: every finished mission is kept in {out_dir}; run the same command "
            "again to resume",
            err=True,
        )
        raise typer.Exit(130) from None
    state = "complete" if summary.complete else "incomplete (run again to resume)"
    rate = summary.ran / summary.elapsed_s if summary.elapsed_s > 0 else 0.0
    typer.echo(
        f"{summary.ran} missions run ({summary.succeeded} succeeded) in {summary.elapsed_s:.1f} s "
        f"({rate:.1f}/s), {summary.already_done} were already done; "
        f"{summary.already_done + summary.ran}/{summary.n_missions} {state}: {out_dir}"
    )


@campaign_app.command("report")
def report_cmd(
    results: Annotated[Path, typer.Argument(help="Results directory of `campaign run`.")],
    plots: Annotated[
        Path | None, typer.Option("--plots", help="Write PNG plots into this directory.")
    ] = None,
) -> None:
    """Print percentiles per condition; optionally write CDF and success-vs-wind PNGs."""
    from mission.campaign.report import print_report, write_plots
    from mission.campaign.store import load_results, read_manifest

    manifest = read_manifest(results)
    table = load_results(results)
    if table.num_rows == 0:
        raise CampaignError(f"{results} holds no finished missions yet; run the campaign first")
    print_report(table, manifest)
    if plots is not None:
        for p in write_plots(table, plots):
            typer.echo(f"wrote {p}")
