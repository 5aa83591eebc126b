"""``uavmission plan``: waypoints -> optimal trajectory (+ baselines) -> plan.json, table, plots.

The pipeline is a set of plain functions so other commands (and the planner's additions to
``plan``) reuse it without going through the CLI:

* :func:`load_waypoints_file` -- JSON ``{"waypoints": [[n, e, d], ...], "times": [...]}`` or CSV
  (``n,e,d[,t]`` per line, optional header) -> :class:`mission.types.Waypoints`.
* :func:`build_plan_document` -- waypoints + :class:`TrajConfig` -> ``(PlanDocument, results)``
  with the optimal trajectory and the baselines.
* :func:`comparison_table`, :func:`write_plots` -- the rich table and the Fig. 3/Fig. 6 PNGs.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from mission.errors import InputError
from mission.files.planjson import document_from_result
from mission.traj import TrajConfig, TrajectoryResult, TrajWeights, generate
from mission.types import GeoOrigin, Waypoints

BASELINE_NAMES = ("cubic_spline_not_a_knot", "cubic_spline_clamped", "min_snap")
SHORT_NAMES = {
    "cubic_spline_not_a_knot": "spline not-a-knot",
    "cubic_spline_clamped": "spline clamped",
    "min_snap": "min-snap poly",
}


def _as_waypoints(points: Any, times: Any, where: str) -> Waypoints:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: waypoints must be a list of [n, e, d] numbers") from None
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise InputError(
            f"{where}: waypoints must be a non-empty list of [n, e, d] rows, got shape {p.shape}"
        )
    if not np.all(np.isfinite(p)):
        raise InputError(f"{where}: waypoints contain NaN or inf")
    t = None
    if times is not None:
        try:
            t = np.asarray(times, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where}: times must be a list of numbers (seconds)") from None
        if t.shape != (p.shape[0],):
            raise InputError(f"{where}: {t.size} times for {p.shape[0]} waypoints")
        if not np.all(np.isfinite(t)):
            raise InputError(f"{where}: times contain NaN or inf")
        if np.any(np.diff(t) <= 0.0):
            raise InputError(f"{where}: times must be strictly increasing")
    return Waypoints(p, t)


def load_waypoints_file(path: str | Path) -> Waypoints:
    """Read waypoints from JSON (``waypoints`` and optional ``times``) or CSV (n,e,d[,t])."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"waypoint file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read waypoint file {p}: {err}") from None
    stripped = text.lstrip()
    if p.suffix.lower() == ".json" or stripped.startswith(("{", "[")):
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as err:
            raise InputError(f"{p} is not valid JSON: {err.msg} at line {err.lineno}") from None
        if not isinstance(obj, dict) or "waypoints" not in obj:
            raise InputError(f'{p}: expected an object with a "waypoints" key ([[n, e, d], ...])')
        return _as_waypoints(obj["waypoints"], obj.get("times", obj.get("times_s")), str(p))
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{p}: empty file; give JSON or CSV rows n,e,d[,t]")
    try:
        [float(c) for c in rows[0]]
    except ValueError:
        rows = rows[1:]  # header
    if len({len(r) for r in rows}) > 1:
        raise InputError(f"{p}: CSV rows must all have 3 (n,e,d) or 4 (n,e,d,t) columns")
    try:
        table = np.array([[float(c) for c in r] for r in rows], dtype=np.float64)
    except ValueError:
        raise InputError(f"{p} is neither JSON nor numeric CSV (rows n,e,d[,t])") from None
    if table.ndim != 2 or table.shape[0] < 1 or table.shape[1] not in (3, 4):
        raise InputError(f"{p}: CSV rows must all have 3 (n,e,d) or 4 (n,e,d,t) columns")
    return _as_waypoints(table[:, :3], table[:, 3] if table.shape[1] == 4 else None, str(p))


def build_plan_document(
    waypoints: Waypoints,
    config: TrajConfig | None = None,
    *,
    baselines: bool = True,
    origin: GeoOrigin | None = None,
    map_doc: dict[str, Any] | None = None,
    planner_doc: dict[str, Any] | None = None,
    extra_generator: dict[str, Any] | None = None,
) -> tuple[Any, list[TrajectoryResult]]:
    """Generate the optimal trajectory and the baselines; package them as a ``PlanDocument``.

    Returns ``(document, results)`` with ``results[0]`` the optimal trajectory followed by the
    baselines (not-a-knot spline, clamped spline, min-snap) when ``baselines``.
    """
    from mission.traj.riccati import warm_up

    config = TrajConfig() if config is None else config
    warm_up()  # numba cache load / JIT stays out of the reported compute time
    opt = generate(waypoints, config)
    # Baselines use the (possibly stretched) times of the optimal trajectory so that all of
    # them pass the same waypoints at the same samples.
    same_times = Waypoints(waypoints.position_ned_m, opt.waypoint_times_s, waypoints.yaw_rad)
    base_cfg = replace(config, stretch_to_feasible=False)
    results = [opt]
    if baselines:
        from mission.traj import baselines as bl  # scipy.interpolate: only when asked for

        results += bl.all_baselines(same_times, base_cfg)
    generator = {
        "method": "discrete-time optimal trajectory (paper Section III), Riccati / banded KKT",
        "time_allocation": "given" if waypoints.times_s is not None else "trapezoidal",
        **(extra_generator or {}),
    }
    doc = document_from_result(
        waypoints,
        config,
        opt,
        baselines=results[1:],
        origin=origin,
        generator=generator,
        map_doc=map_doc,
        planner_doc=planner_doc,
    )
    return doc, results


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


def write_plots(
    out_dir: str | Path, results: list[TrajectoryResult], waypoints: Waypoints
) -> list[Path]:
    """Fig. 3-like 3D paths (``paths_3d.png``) and Fig. 6-like thrust profiles (``thrust.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create plot directory {out}: {err.strerror or err}") from None
    styles = {"optimal": "-", "cubic_spline_not_a_knot": "--", "cubic_spline_clamped": ":"}
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    wp = waypoints.position_ned_m
    for r in results:
        p = r.trajectory.position_ned_m
        ax.plot(p[:, 1], p[:, 0], -p[:, 2], styles.get(r.method, "-."), label=r.method, lw=1.4)
    ax.scatter(wp[:, 1], wp[:, 0], -wp[:, 2], color="k", s=25, label="waypoints")
    ax.set_xlabel("E [m]")
    ax.set_ylabel("N [m]")
    ax.set_zlabel("up = -D [m]")
    ax.set_title("Waypoints and trajectories (3D)")
    ax.legend(fontsize=7)
    ax2 = fig.add_subplot(1, 2, 2)
    for r in results:
        p = r.trajectory.position_ned_m
        ax2.plot(p[:, 1], p[:, 0], styles.get(r.method, "-."), label=r.method, lw=1.2)
    ax2.scatter(wp[:, 1], wp[:, 0], color="k", s=20, zorder=3)
    ax2.set_xlabel("E [m]")
    ax2.set_ylabel("N [m]")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_title("Top view")
    fig.tight_layout()
    paths = [out / "paths_3d.png", out / "thrust.png"]
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in results:
        ax.plot(
            r.trajectory.t_s,
            r.trajectory.thrust_newton,
            styles.get(r.method, "-."),
            label=f"{r.method} (peak {r.peak_thrust_newton:.2f} N)",
            lw=1.2,
        )
    hover = results[0].config.mass_kg * results[0].config.gravity_m_s2
    ax.axhline(hover, color="grey", lw=0.8, label="hover m g")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("thrust magnitude f [N]")
    ax.set_title("Thrust profiles (eq. 22)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(paths[1], dpi=120)
    plt.close(fig)
    return paths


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
        )
        console = Console()
        if not console.is_terminal:
            console = Console(width=120)
        map_plan = None
        if spec is not None:
            if planner == "none":
                raise InputError("--planner none only applies to --scenario (reference waypoints)")
            map_plan = mapplan.plan_map_waypoints(
                spec,
                mapplan.parse_point(start, "start"),
                mapplan.parse_point(goal, "goal"),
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
            for p in write_plots(plot, results, wps):
                console.print(f"wrote {p}")
            if spec is not None:
                p = mapplan.write_map_plot(plot, spec, results[0].trajectory, wps)
                console.print(f"wrote {p}")
