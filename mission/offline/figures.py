"""The paper's figures as PNG files (matplotlib, Agg backend, only when asked for).

* :func:`write_plan_figures` -- Fig. 3-like 3D and top views of the waypoints and every
  trajectory (``paths_3d.png``) and Fig. 6-like thrust profiles (``thrust.png``).
* :func:`write_tracking_figures` -- Fig. 4-6 of a simulated tracking run
  (:func:`mission.offline.tracking.simulate_plan`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mission.errors import InputError
from mission.traj import TrajectoryResult
from mission.types import Waypoints

__all__ = ["write_plan_figures", "write_tracking_figures"]

#: Display names of the runs of a plan (the optimal trajectory and its baselines).
LABELS = {
    "optimal": "optimal (paper)",
    "cubic_spline_not_a_knot": "cubic spline",
}


def write_plan_figures(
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


def write_tracking_figures(raw: dict[str, Any], out_dir: Path) -> list[Path]:
    """Fig. 4/5-like desired vs flown paths with the position error (one PNG per run) and a
    Fig. 6-like thrust figure (``fig6_thrust.png``), from :func:`simulate_plan`'s ``raw``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create plot directory {out_dir}: {err.strerror or err}") from None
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
        ax.set_title(f"{LABELS.get(name, name)}: desired vs flown")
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
        label = LABELS.get(name, name)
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
