"""``uavmission simulate PLAN.json``: track a plan's trajectory with the built-in quadrotor.

Tracks the optimal trajectory (and every baseline the plan holds, e.g. the cubic spline) from
the first sample at rest, prints tracking and thrust metrics, optionally writes the paper's
Fig. 4-6 as PNGs (``--plot DIR``) or prints the metrics as JSON (``--json``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

import typer

from mission.errors import InputError

_LABELS = {
    "optimal": "optimal (paper)",
    "cubic_spline_not_a_knot": "cubic spline",
}


def _parse_wind(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise InputError(f"--wind must be three numbers N,E,D in m/s (e.g. 2,0,0), got {text!r}")
    return vals  # type: ignore[return-value]


def run_simulation(
    plan_path: Path,
    rate_hz: float = 500.0,
    airframe: str = "x500",
    wind_ned_m_s: tuple[float, float, float] | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Track a plan's trajectories; returns (JSON-ready report, name -> (trajectory, result))."""
    import numpy as np

    from mission.files.planjson import read_plan
    from sim.airframes import load_airframe
    from sim.vehicle import Disturbances, Vehicle

    if not (math.isfinite(rate_hz) and 20.0 <= rate_hz <= 20000.0):
        raise InputError(f"--rate must be between 20 and 20000 Hz, got {rate_hz}")
    plan = read_plan(plan_path)
    params = load_airframe(airframe)
    dist = Disturbances(wind_ned_m_s=wind_ned_m_s) if wind_ned_m_s is not None else None
    trajectories = {"optimal": plan.trajectory}
    trajectories.update({name: b.trajectory for name, b in plan.baselines.items()})
    runs: dict[str, Any] = {}
    raw: dict[str, Any] = {}
    for name, traj in trajectories.items():
        if traj.t_s.size < 2:
            raise InputError(f"plan.json: trajectory {name!r} has fewer than 2 samples")
        vehicle = Vehicle(
            params, rate_hz=rate_hz, disturbances=dist, gravity_m_s2=plan.gravity_m_s2
        )
        yaw = traj.yaw_rad if traj.yaw_rad.size == traj.t_s.size else None
        result = vehicle.track(
            traj.t_s,
            traj.position_ned_m,
            traj.velocity_ned_m_s,
            traj.acceleration_ned_m_s2,
            yaw,
        )
        metrics = result.metrics()
        metrics["planned_peak_thrust_newton"] = float(np.max(traj.thrust_newton))
        runs[name] = metrics
        raw[name] = (traj, result)
    report: dict[str, Any] = {
        "plan": str(plan_path),
        "airframe": params.name,
        "airframe_mass_kg": params.mass_kg,
        "plan_mass_kg": plan.mass_kg,
        "rate_hz": rate_hz,
        "wind_ned_m_s": list(wind_ned_m_s) if wind_ned_m_s else None,
        "airframe_has_drag": params.rotor_drag_coefficient_n_s_m > 0.0
        or params.body_drag_coefficient_n_s_m > 0.0,
        "runs": runs,
    }
    if "cubic_spline_not_a_knot" in runs:
        o, c = runs["optimal"], runs["cubic_spline_not_a_knot"]
        report["comparison"] = {
            "peak_thrust_optimal_over_spline": o["peak_thrust_newton"] / c["peak_thrust_newton"],
            "thrust_energy_optimal_over_spline": o["thrust_energy_n2_s"] / c["thrust_energy_n2_s"],
        }
    return report, raw


def _plot(raw: dict[str, Any], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for i, (name, (traj, res)) in enumerate(raw.items()):
        fig = plt.figure(figsize=(11, 4.5))
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        d, f = traj.position_ned_m, res.position_ned_m
        # Plot north, east, altitude (= -down) so "up" is up on the page.
        ax.plot(d[:, 1], d[:, 0], -d[:, 2], "k--", lw=1.5, label="desired")
        ax.plot(f[:, 1], f[:, 0], -f[:, 2], "r-", lw=1.0, label="flown")
        ax.set_xlabel("E [m]")
        ax.set_ylabel("N [m]")
        ax.set_zlabel("altitude [m]")
        ax.legend()
        ax.set_title(f"{_LABELS.get(name, name)}: desired vs flown")
        ax2 = fig.add_subplot(1, 2, 2)
        ax2.plot(res.t_s, res.position_error_m * 1e3)
        ax2.set_xlabel("t [s]")
        ax2.set_ylabel("position error [mm]")
        ax2.grid(True)
        fig.tight_layout()
        fig_no = 4 + min(i, 1)
        path = out_dir / f"fig{fig_no}_tracking_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, (traj, res) in raw.items():
        label = _LABELS.get(name, name)
        (line,) = ax.plot(res.t_s, res.thrust_newton, lw=1.2, label=f"{label}: flown")
        ax.plot(
            traj.t_s,
            traj.thrust_newton,
            "--",
            color=line.get_color(),
            lw=1.0,
            label=f"{label}: planned",
        )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("thrust magnitude f [N]")
    ax.set_title("Thrust profiles (paper Fig. 6)")
    ax.grid(True)
    ax.legend()
    fig.tight_layout()
    path = out_dir / "fig6_thrust.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written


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
        report, raw = run_simulation(plan, rate, airframe, _parse_wind(wind))
        if plot is not None:
            report["plots"] = [str(p) for p in _plot(raw, plot)]
        if as_json:
            typer.echo(json.dumps(report, indent=2))
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"{plan.name} on {report['airframe']} at {rate:g} Hz")
        table.add_column("metric")
        names = list(report["runs"])
        for name in names:
            table.add_column(_LABELS.get(name, name), justify="right")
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
