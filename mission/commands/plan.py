"""``uavmission plan``: waypoints -> optimal trajectory (+ baselines) -> plan.json, table, plots.

The command parses, calls and prints. The work lives in its rooms:
:func:`mission.files.waypoints.load_waypoints_file` (``--waypoints``),
:mod:`mission.plan.mapplan` (``--map``/``--scenario``/``--random-map``),
:func:`mission.offline.plandoc.build_plan_document` (trajectories -> plan.json) and
:func:`mission.offline.figures.write_plan_figures` (``--plot``). This module keeps the rich
comparison table it prints (:func:`comparison_table`).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from mission.commands import options
from mission.errors import InputError
from mission.traj import TrajConfig, TrajectoryResult, TrajWeights

BASELINE_NAMES = ("cubic_spline_not_a_knot", "cubic_spline_clamped", "min_snap")
SHORT_NAMES = {
    "cubic_spline_not_a_knot": "spline not-a-knot",
    "cubic_spline_clamped": "spline clamped",
    "min_snap": "min-snap poly",
}


def comparison_table(results: list[TrajectoryResult]) -> Table:
    """The optimal trajectory against each baseline (rich table)."""
    table = Table(
        title="Trajectory comparison (same waypoints, times and samples; f = m|a - g e3|)"
    )
    for col in (
        "method",
        "peak f [N]",
        "∫f dt [Ns]",
        "∫(f-mg)²dt [N²s]",
        "max miss [mm]",
        "v_end [m/s]",
        "time [ms]",
        "feasible",
    ):
        table.add_column(  # escape: "[mm]" would otherwise be read as rich markup
            escape(col), justify="left" if col in ("method", "feasible") else "right"
        )
    for r in results:
        table.add_row(
            SHORT_NAMES.get(r.method, r.method),
            f"{r.peak_thrust_newton:.3f}",
            f"{r.energy_thrust_integral_ns:.2f}",
            f"{r.energy_hover_deviation:.3f}",
            f"{1e3 * r.max_miss_m:.4f}",
            f"{r.end_speed_m_s:.2e}",
            f"{1e3 * r.compute_time_s:.2f}",
            "yes" if r.feasible else "; ".join(f.kind for f in r.findings),
        )
    return table


def _parse_q(text: str | None) -> TrajWeights:
    base = TrajWeights()
    if text is None:
        return base
    try:
        vals = [float(v) for v in text.replace(";", ",").split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--q must be 4 (diagonal) or 16 (4x4) numbers, got {text!r}") from None
    if len(vals) == 4:
        return replace(base, q_diag=tuple(vals))  # type: ignore[arg-type]
    if len(vals) == 16:
        return replace(base, q_axis=tuple(tuple(vals[4 * i : 4 * i + 4]) for i in range(4)))
    raise InputError(f"--q must be 4 (diagonal) or 16 (4x4) numbers, got {len(vals)}")


def register(app: typer.Typer) -> None:
    """Add ``plan`` to the root app."""

    @app.command("plan")
    def plan(
        waypoints: Annotated[
            Path | None,
            typer.Option(
                "--waypoints",
                help='JSON {"waypoints": \\[\\[n,e,d],...], "times": \\[...]} or CSV n,e,d(,t).',
            ),
        ] = None,
        scenario: Annotated[
            str | None,
            typer.Option("--scenario", help="Built-in scenario's reference waypoints (indoor)."),
        ] = None,
        map_file: Annotated[
            Path | None, typer.Option("--map", help="Map file (JSON): plan waypoints on it.")
        ] = None,
        random_map_seed: Annotated[
            int | None, typer.Option("--random-map", help="Plan on the seeded random map.")
        ] = None,
        start: Annotated[
            str | None, typer.Option("--start", help="Start N,E,D in m (default: the map's).")
        ] = None,
        goal: Annotated[
            str | None, typer.Option("--goal", help="Goal N,E,D in m (default: the map's).")
        ] = None,
        planner: Annotated[
            str,
            typer.Option(
                "--planner", help="dqn | astar on a map; none = scenario reference waypoints."
            ),
        ] = "dqn",
        model: Annotated[
            Path | None, typer.Option("--model", help="DQN model file (default: shipped).")
        ] = None,
        h: Annotated[float, typer.Option("--h", help="Sample step h (s).")] = 0.01,
        speed: Annotated[
            float, typer.Option("--speed", help="Cruise speed of the time allocation (m/s).")
        ] = 2.0,
        accel: Annotated[
            float, typer.Option("--accel", help="Acceleration of the time allocation (m/s^2).")
        ] = 2.0,
        mass: Annotated[float, typer.Option("--mass", help="Vehicle mass (kg).")] = 1.5,
        q: Annotated[
            str | None,
            typer.Option("--q", help="Q per axis: 4 diagonal (p,v,a,j) or 16 numbers (4x4)."),
        ] = None,
        r: Annotated[float | None, typer.Option("--r", help="Snap weight R.")] = None,
        s: Annotated[float | None, typer.Option("--s", help="Waypoint weight S.")] = None,
        objective: Annotated[
            str,
            typer.Option(
                "--objective",
                help="peak: lower the peak thrust at no more snap energy (default); snap: the "
                "paper's Problem 2 with constant Q.",
            ),
        ] = "peak",
        free_end: Annotated[
            bool, typer.Option("--free-end", help="Paper's free end instead of terminal rest.")
        ] = False,
        stretch: Annotated[
            bool, typer.Option("--stretch", help="Stretch time until the vehicle limits hold.")
        ] = False,
        out: Annotated[Path, typer.Option("--out", help="plan.json to write.")] = Path("plan.json"),
        plot: Annotated[
            Path | None, typer.Option("--plot", help="Directory for the PNG figures.")
        ] = None,
        baselines: Annotated[
            bool,
            typer.Option("--baselines", help="Also compute and store the three baselines."),
        ] = False,
    ) -> None:
        """Generate the optimal trajectory through waypoints, compare baselines, write plan.json."""
        from mission.files.planjson import write_plan
        from mission.files.waypoints import load_waypoints_file
        from mission.offline.figures import write_plan_figures
        from mission.offline.plandoc import build_plan_document
        from mission.plan import mapplan
        from mission.scenarios import scenario_waypoints

        if planner not in ("dqn", "astar", "none"):
            raise InputError(f"--planner must be dqn, astar or none, got {planner!r}")
        if waypoints is not None and (scenario, map_file, random_map_seed) != (None, None, None):
            raise InputError("give --waypoints FILE or a map (--map/--scenario/--random-map)")
        spec = None
        if waypoints is None and not (scenario is not None and planner == "none"):
            spec = mapplan.resolve_map(map_file, scenario, random_map_seed)
        if waypoints is not None:
            wps = load_waypoints_file(waypoints)
        elif spec is None and scenario is not None:
            wps = scenario_waypoints(scenario)
        elif spec is None:
            raise InputError("give --waypoints FILE, --map FILE, --scenario indoor or --random-map")
        options.cruise_speed(speed)
        weights = _parse_q(q)
        if r is not None:
            weights = replace(weights, r=r)
        if s is not None:
            weights = replace(weights, s=s)
        config = TrajConfig(
            h_s=h,
            mass_kg=mass,
            speed_m_s=speed,
            accel_m_s2=accel,
            weights=weights,
            terminal_rest=not free_end,
            stretch_to_feasible=stretch,
            objective=objective,  # type: ignore[arg-type]  # validated by TrajConfig
        )
        config.validate()
        console = Console()
        if not console.is_terminal:
            console = Console(width=120)
        map_plan = None
        if spec is not None:
            if planner == "none":
                raise InputError("--planner none only applies to --scenario (reference waypoints)")
            map_plan = mapplan.plan_map_waypoints(
                spec,
                options.ned_point(start, "--start"),
                options.ned_point(goal, "--goal"),
                planner,
                model,
                config,
            )
            wps = map_plan.waypoints
            for line in map_plan.messages:
                console.print(line)
        doc, results = build_plan_document(
            wps,
            config,
            baselines=baselines,
            map_doc=map_plan.map_doc if map_plan else None,
            planner_doc=map_plan.planner_doc if map_plan else None,
        )
        if spec is not None:
            mapplan.reverify(spec, results[0].trajectory)
        console.print(comparison_table(results))
        opt = results[0]
        for f in opt.findings:
            console.print(f"[yellow]feasibility:[/] {f.message}")
        if opt.stretch_factor != 1.0:
            console.print(f"times stretched x{opt.stretch_factor:.3f} to meet the limits")
        path = write_plan(out, doc)
        console.print(f"wrote {path} ({opt.trajectory.t_s.size} samples, {len(wps)} waypoints)")
        if plot is not None:
            for p in write_plan_figures(plot, results, wps):
                console.print(f"wrote {p}")
            if spec is not None:
                p = mapplan.write_map_plot(plot, spec, results[0].trajectory, wps)
                console.print(f"wrote {p}")
