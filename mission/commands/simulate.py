"""``uavmission simulate PLAN.json``: track a plan's trajectory with the built-in quadrotor.

Tracks the optimal trajectory (and every baseline the plan holds, e.g. the cubic spline) from
the first sample at rest, prints tracking and thrust metrics, optionally writes the paper's
Fig. 4-6 as PNGs (``--plot DIR``) or prints the metrics as JSON (``--json``). The work is
:func:`mission.offline.tracking.simulate_plan` and
:func:`mission.offline.figures.write_tracking_figures`; this module parses and prints.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from mission.commands import options
from mission.errors import InputError


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` command to the root app."""

    @app.command("simulate")
    def simulate(
        plan: Annotated[Path, typer.Argument(help="plan.json written by `uavmission plan`.")],
        rate: Annotated[float, typer.Option("--rate", help="Physics/control rate [Hz].")] = 500.0,
        airframe: Annotated[
            str, typer.Option("--airframe", help="x500 | lee2010 | hummingbird | path.toml")
        ] = "x500",
        wind: Annotated[
            str | None, typer.Option("--wind", help="Constant wind N,E,D [m/s] (drag on).")
        ] = None,
        plot: Annotated[
            Path | None, typer.Option("--plot", help="Write Fig. 4-6 PNGs into this directory.")
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print metrics as JSON.")] = False,
    ) -> None:
        """Track the plan's trajectory (and its baselines) with the LGVI quadrotor."""
        from mission.offline.figures import LABELS, write_tracking_figures
        from mission.offline.tracking import simulate_plan

        if not (math.isfinite(rate) and 20.0 <= rate <= 20000.0):
            raise InputError(f"--rate must be between 20 and 20000 Hz, got {rate}")
        report, raw = simulate_plan(plan, rate, airframe, options.wind(wind))
        if plot is not None:
            report["plots"] = [str(p) for p in write_tracking_figures(raw, plot)]
        if as_json:
            typer.echo(json.dumps(report, indent=2))
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"{plan.name} on {report['airframe']} at {rate:g} Hz")
        table.add_column("metric")
        names = list(report["runs"])
        for name in names:
            table.add_column(LABELS.get(name, name), justify="right")
        rows = [
            ("RMS position error [mm]", "rms_position_error_m", 1e3),
            ("max position error [mm]", "max_position_error_m", 1e3),
            ("peak thrust [N]", "peak_thrust_newton", 1.0),
            ("planned peak thrust [N]", "planned_peak_thrust_newton", 1.0),
            ("mean thrust [N]", "mean_thrust_newton", 1.0),
            ("thrust energy ∫f² dt [N² s]", "thrust_energy_n2_s", 1.0),
            ("RMS attitude error [deg]", "rms_attitude_error_rad", 180.0 / math.pi),
            ("max attitude error [deg]", "max_attitude_error_rad", 180.0 / math.pi),
        ]
        for label, key, scale in rows:
            table.add_row(label, *(f"{report['runs'][n][key] * scale:.4g}" for n in names))
        console = Console()
        console.print(table)
        if "comparison" in report:
            c = report["comparison"]
            console.print(
                f"peak thrust optimal/spline = {c['peak_thrust_optimal_over_spline']:.4f}, "
                f"thrust energy optimal/spline = {c['thrust_energy_optimal_over_spline']:.4f}"
            )
        if report.get("wind_ned_m_s") and not report.get("airframe_has_drag", True):
            console.print(
                f"note: airframe {report['airframe']} has no drag coefficients, so wind has no "
                "effect; set rotor_drag_coefficient_n_s_m in an airframe TOML"
            )
        if report["airframe_mass_kg"] != report["plan_mass_kg"]:
            console.print(
                f"note: plan thrust computed for {report['plan_mass_kg']:g} kg, "
                f"airframe {report['airframe']} weighs {report['airframe_mass_kg']:g} kg"
            )
        for p in report.get("plots", []):
            console.print(f"wrote {p}")
