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

LOCAL_RAY = "local"


@campaign_app.command("run")
def run_cmd(
    campaign_file: Annotated[Path, typer.Argument(help="Campaign TOML (see docs/campaigns.md).")],
    workers: Annotated[
        int | None, typer.Option("--workers", "-j", help="Worker processes (default: all cores).")
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            is_flag=False,
            flag_value=LOCAL_RAY,
            help="Run on Ray: `--ray` starts a local Ray, `--ray=ADDRESS` joins a cluster.",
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Run a campaign, or resume it: missions already in OUT are not run again."""
    from mission.campaign.config import load_campaign
    from mission.campaign.run import run_campaign

    if ray is not None and serial:
        raise CampaignError("--ray and --serial exclude each other; pick one")
    campaign = load_campaign(campaign_file)
    out_dir = out if out is not None else Path("campaigns") / campaign.name
    executor = "ray" if ray is not None else ("serial" if serial else "pool")
    address = None if ray in (None, LOCAL_RAY) else ray
    summary = run_campaign(
        campaign,
        out_dir,
        executor=executor,
        workers=workers,
        ray_address=address,
        chunk=chunk,
        progress=not quiet,
        limit=limit,
    )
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
