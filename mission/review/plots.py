"""``replay --plot``: PNG plots of a flight log (3D path vs plan, error, thrust), with matplotlib.

The numbers come from the same streamed pass as the summary (``mission.review.track``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from links.logread import LogFile
from mission.review.compare import (
    align_to_plan,
    distance_to_polyline,
    planned_trajectory_from_plan_json,
)
from mission.review.track import extract_track, tracking_mask

__all__ = ["write_plots"]

FloatArray = NDArray[np.float64]


def write_plots(
    log: LogFile,
    out_dir: str | Path,
    start_s: float | None = None,
    end_s: float | None = None,
    planned_path_ned_m: FloatArray | None = None,
    planned_t_s: FloatArray | None = None,
) -> list[Path]:
    """PNG plots: 3D path vs plan, error over time, thrust over time (those the log allows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    track, _ = extract_track(log, start_s, end_s)
    if planned_path_ned_m is None and "plan.json" in log.attachments:
        got = planned_trajectory_from_plan_json(log.attachments["plan.json"])
        if got is not None:
            planned_t_s, planned_path_ned_m = got
    written: list[Path] = []
    p = track.position_ned_m

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    if planned_path_ned_m is not None:
        q = planned_path_ned_m
        ax.plot(q[:, 1], q[:, 0], -q[:, 2], "--", color="tab:orange", label="plan")
    if len(p):
        ax.plot(p[:, 1], p[:, 0], -p[:, 2], color="tab:blue", label=f"flown ({track.source})")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_zlabel("up [m]")
    ax.set_title("path: flown vs planned")
    ax.legend(loc="upper left")
    written.append(out / "path3d.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    if track.tracking_error_m.size:
        ax.plot(track.error_t_s, track.tracking_error_m, label="error to setpoint (logged)")
    if planned_path_ned_m is not None and len(p):
        ax.plot(
            track.t_s,
            distance_to_polyline(p, planned_path_ned_m),
            label="deviation from planned path",
        )
    ax.set_xlabel("time since log start [s]")
    ax.set_ylabel("error [m]")
    ax.set_title("tracking error")
    ax.grid(True, alpha=0.3)
    mask = tracking_mask(track)
    if planned_path_ned_m is not None and planned_t_s is not None and mask.sum() > 1:
        tau, e = align_to_plan(track.t_s[mask], p[mask], planned_t_s, planned_path_ned_m)
        ax.plot(track.t_s[mask], e, label=f"error vs plan (plan t=0 at {tau:.2f} s)")
    if ax.lines:
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no error data in this log", ha="center", transform=ax.transAxes)
    written.append(out / "error.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    if track.thrust_newton.size:
        ax.plot(track.thrust_t_s, track.thrust_newton, color="tab:red")
    else:
        ax.text(0.5, 0.5, "no thrust in this log", ha="center", transform=ax.transAxes)
    ax.set_xlabel("time since log start [s]")
    ax.set_ylabel("thrust [N]")
    ax.set_title("thrust")
    ax.grid(True, alpha=0.3)
    written.append(out / "thrust.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written
