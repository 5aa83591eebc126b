"""``replay --summary``: what a flight log says, against its plan (one streamed pass).

Figures: distance flown, modes, the logged tracking error, the deviation from the planned path
and the time-aligned error against the plan (``mission.review.compare``), thrust and its
integrals, battery and electrical energy, messages per channel, and what the reading dropped.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from links.errors import LogFormatError
from links.logread import LogFile
from mission.review.compare import (
    align_to_plan,
    distance_to_polyline,
    planned_trajectory_from_plan_json,
)
from mission.review.track import TRACKING_MODES, extract_track, tracking_mask

__all__ = ["Summary", "summarize", "summary_text"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Summary:
    """What ``replay --summary`` prints."""

    path: str
    kind: str
    recovered: bool
    notes: tuple[str, ...]
    duration_s: float
    window_s: tuple[float, float]
    distance_m: float | None
    position_source: str
    modes: tuple[tuple[float, str], ...]
    tracking_rms_m: float | None
    tracking_max_m: float | None
    path_deviation_rms_m: float | None
    path_deviation_max_m: float | None
    plan_time_offset_s: float | None  # when the plan's t = 0 was, in log seconds
    plan_error_rms_m: float | None  # |p(t) - plan(t - offset)|
    plan_error_max_m: float | None
    thrust_mean_newton: float | None
    thrust_max_newton: float | None
    thrust_rms_newton: float | None
    thrust_impulse_newton_s: float | None
    thrust_squared_integral_n2_s: float | None
    battery_used_pct: float | None
    electrical_energy_j: float | None  # integral of battery V * I (SYS_STATUS)
    plan_compare_s: tuple[float, float] | None  # first/last sample compared with the plan
    messages_per_channel: tuple[tuple[str, int, float], ...]  # topic, count, rate Hz
    has_plan: bool
    metadata: dict[str, dict[str, str]]
    dropped: tuple[tuple[str, int], ...] = ()  # what the reading dropped, by reason

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


def summarize(
    log: LogFile,
    start_s: float | None = None,
    end_s: float | None = None,
    planned_path_ned_m: FloatArray | None = None,
    planned_t_s: FloatArray | None = None,
) -> Summary:
    """Summary of the log (or of [start_s, end_s] seconds from its first message), in one
    streamed pass (``mission.review.track``): memory grows with the samples kept, not the log.

    The plan defaults to the ``plan.json`` attachment. Two error measures: the logged tracking
    error (distance to the setpoint of the moment, as the flight computed it) and the deviation
    from the planned path (distance to the nearest point of the planned trajectory, which needs
    no clock alignment between plan and log).
    """
    track, stats = extract_track(log, start_s, end_s)
    if not stats.counts or stats.first_ns is None or stats.last_ns is None:
        raise LogFormatError(
            f"{log.path}: no messages between --start {start_s} and --end {end_s} (the log spans "
            f"0..{log.duration_s:.3f} s)"
        )
    if planned_path_ned_m is None and "plan.json" in log.attachments:
        got = planned_trajectory_from_plan_json(log.attachments["plan.json"])
        if got is not None:
            planned_t_s, planned_path_ned_m = got
    p = track.position_ned_m
    mask = tracking_mask(track)
    pm, tm = p[mask], track.t_s[mask]
    offset = plan_rms = plan_max = None
    if planned_path_ned_m is not None and planned_t_s is not None and len(pm) > 1:
        offset, plan_err = align_to_plan(tm, pm, planned_t_s, planned_path_ned_m)
        plan_rms, plan_max = float(np.sqrt(np.mean(plan_err**2))), float(np.max(plan_err))
    distance = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else None
    dev_rms = dev_max = None
    if planned_path_ned_m is not None and len(pm):
        dev = distance_to_polyline(pm, planned_path_ned_m)
        dev_rms, dev_max = float(np.sqrt(np.mean(dev**2))), float(np.max(dev))
    er = track.tracking_error_m
    th, th_t = track.thrust_newton, track.thrust_t_s
    counts = stats.counts
    span = max((stats.last_ns - stats.first_ns) * 1e-9, 1e-9)
    t_lo = (stats.first_ns - log.t0_ns) * 1e-9
    t_hi = (stats.last_ns - log.t0_ns) * 1e-9
    return Summary(
        path=str(log.path),
        kind=log.kind,
        recovered=log.recovered,
        notes=tuple(log.notes),
        duration_s=span,
        window_s=(t_lo, t_hi),
        distance_m=distance,
        position_source=track.source if len(p) else "none",
        modes=track.modes,
        tracking_rms_m=float(np.sqrt(np.mean(er**2))) if er.size else None,
        tracking_max_m=float(np.max(er)) if er.size else None,
        path_deviation_rms_m=dev_rms,
        path_deviation_max_m=dev_max,
        plan_time_offset_s=offset,
        plan_error_rms_m=plan_rms,
        plan_error_max_m=plan_max,
        thrust_mean_newton=float(np.mean(th)) if th.size else None,
        thrust_max_newton=float(np.max(th)) if th.size else None,
        thrust_rms_newton=float(np.sqrt(np.mean(th**2))) if th.size else None,
        thrust_impulse_newton_s=_trapz(th, th_t) if th.size > 1 else None,
        thrust_squared_integral_n2_s=_trapz(th**2, th_t) if th.size > 1 else None,
        battery_used_pct=float(track.battery_pct[0] - track.battery_pct[-1])
        if track.battery_pct.size
        else None,
        electrical_energy_j=_trapz(track.power_w, track.power_t_s)
        if track.power_w.size > 1
        else None,
        plan_compare_s=(float(tm[0]), float(tm[-1]))
        if planned_path_ned_m is not None and len(tm)
        else None,
        messages_per_channel=tuple(
            (t, c, stats.rate_hz(t))
            for t, c in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
        ),
        has_plan=planned_path_ned_m is not None,
        metadata=dict(log.metadata),
        dropped=tuple(sorted((k, v) for k, v in log.dropped.items() if v)),
    )


def _trapz(y: FloatArray, t: FloatArray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if y.size > 1 else 0.0


def summary_text(s: Summary) -> str:
    """A plain-text rendering of a summary (the CLI prints a rich version of the same)."""
    buf = io.StringIO()

    def f(v: float | None, unit: str, digits: int = 3) -> str:
        return "n/a" if v is None else f"{v:.{digits}f} {unit}"

    print(f"log: {s.path} ({s.kind}{', recovered' if s.recovered else ''})", file=buf)
    for n in s.notes:
        print(f"note: {n}", file=buf)
    print(
        f"duration: {s.duration_s:.3f} s (window {s.window_s[0]:.3f}..{s.window_s[1]:.3f} s)",
        file=buf,
    )
    print(f"distance flown: {f(s.distance_m, 'm')} (from {s.position_source})", file=buf)
    print("modes: " + (", ".join(f"{t:.2f}s {m}" for t, m in s.modes) or "n/a"), file=buf)
    print(
        f"tracking error (logged, vs setpoint): rms {f(s.tracking_rms_m, 'm')}, "
        f"max {f(s.tracking_max_m, 'm')}",
        file=buf,
    )
    plan = "" if s.has_plan else " (no plan.json in the log)"
    if s.plan_compare_s is not None:
        print(
            f"plan comparison over {s.plan_compare_s[0]:.2f}..{s.plan_compare_s[1]:.2f} s "
            f"(samples in {'/'.join(sorted(TRACKING_MODES))}, or all if none)",
            file=buf,
        )
    print(
        f"deviation from planned path: rms {f(s.path_deviation_rms_m, 'm')}, "
        f"max {f(s.path_deviation_max_m, 'm')}{plan}",
        file=buf,
    )
    print(
        f"tracking error vs the plan (time-aligned, plan t=0 at "
        f"{f(s.plan_time_offset_s, 's')}): rms {f(s.plan_error_rms_m, 'm')}, "
        f"max {f(s.plan_error_max_m, 'm')}",
        file=buf,
    )
    print(
        f"thrust: mean {f(s.thrust_mean_newton, 'N')}, max {f(s.thrust_max_newton, 'N')}, "
        f"rms {f(s.thrust_rms_newton, 'N')}",
        file=buf,
    )
    print(
        f"energy: thrust impulse {f(s.thrust_impulse_newton_s, 'N s')}, integral of thrust^2 "
        f"{f(s.thrust_squared_integral_n2_s, 'N^2 s', 1)}, electrical "
        f"{f(s.electrical_energy_j, 'J', 1)}, battery used "
        f"{f(s.battery_used_pct, '%', 1)}",
        file=buf,
    )
    for reason, n in s.dropped:
        print(f"dropped: {n} {reason}", file=buf)
    print("messages per channel:", file=buf)
    for topic, count, rate in s.messages_per_channel:
        print(f"  {topic:<40} {count:>8}  {rate:8.2f} Hz", file=buf)
    return buf.getvalue()
