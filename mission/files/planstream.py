"""plan.json version 3 read forwards: the header, then the trajectory's blocks one at a time.

Split from :mod:`mission.files.planjson` (the format, its writer and its whole-file reader), which
this module's validation reuses: :func:`open_plan_stream` gives a :class:`PlanStream` whose header
is checked exactly as :func:`~mission.files.planjson.read_plan` checks it, and
:func:`read_plan_header` reads only what comes before the first block. Parsing is ijson's
(yajl's C backend). See docs/plan-format.md, "Version 3".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.errors import InputError
from mission.files.planjson import (
    VERSION,
    FloatArray,
    PlanHeader,
    _array,
    _check_version,
    _number,
    block_arrays,
    header_from_dict,
    read_plan,
)

__all__ = ["PlanStream", "TrajectorySummary", "open_plan_stream", "read_plan_header"]


@dataclass(frozen=True, slots=True)
class TrajectorySummary:
    """What a version 3 trajectory says before its first block (:func:`trajectory_to_dict`)."""

    samples: int
    block_samples: int
    t_end_s: float
    peak_thrust_newton: float
    max_speed_m_s: float
    waypoint_indices: NDArray[np.int64]
    path_ned_m: FloatArray
    path_tolerance_m: float


class PlanStream:
    """A version 3 plan.json read forwards: the header and the trajectory's summary at once,
    then the trajectory's blocks one at a time (:meth:`blocks`), each validated and decoded
    when it is reached; nothing before it is kept. Made by :func:`open_plan_stream`.

    The file stays open until the last block has been read or :meth:`close`; parsing is
    ijson's (yajl's C backend), which reads it in 64 kB pieces. A file that breaks after the
    header (truncated, malformed, a block out of order) raises :class:`InputError` from
    :meth:`blocks` when the reader gets there.
    """

    def __init__(self, path: Path, fh: Any, events: Any, header: PlanHeader,
                 summary: TrajectorySummary) -> None:  # fmt: skip
        self.path = path
        self.header = header
        self.summary = summary
        self._fh = fh
        self._events = events
        self._started = False

    def close(self) -> None:
        """Close the file (idempotent)."""
        self._fh.close()

    def blocks(self, keys: Sequence[str] | None = None) -> Any:
        """Yield each block as ``{"t", "position", ..., "yaw"}`` float64 arrays, in order;
        once only. ``keys``: decode only ``t`` and these series (see :func:`block_arrays`)."""
        if self._started:
            raise RuntimeError("the blocks of a PlanStream are read once")
        self._started = True
        where = f"{self.path}: trajectory.blocks"
        seen, last_t, i = 0, -math.inf, 0
        try:
            for ev, val in self._events:
                if ev == "end_array":
                    break
                raw = _build(ev, val, self._events)
                block = block_arrays(raw, f"trajectory.blocks[{i}]", keys)
                del raw
                t = block["t"]
                if t.size and t[0] <= last_t:
                    raise InputError(
                        f"plan.json: trajectory.blocks[{i}].t does not follow block {i - 1}"
                    )
                seen += t.size
                if seen > self.summary.samples:
                    raise InputError(
                        f"plan.json: trajectory has more than {self.summary.samples} samples"
                    )
                last_t = float(t[-1]) if t.size else last_t
                i += 1
                yield block
            else:
                raise InputError("plan.json: the file ends inside trajectory.blocks")
            if seen != self.summary.samples:
                raise InputError(
                    f"plan.json: trajectory has {seen} samples in its blocks, says "
                    f"{self.summary.samples}"
                )
        except _json_errors() as err:
            raise InputError(
                f"{where}: {_json_reason(err)}; re-write the plan with uavmission plan"
            ) from None
        finally:
            self.close()


def _json_errors() -> tuple[type[BaseException], ...]:
    import ijson

    return (ijson.JSONError, OSError, UnicodeDecodeError)


def _json_reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    reason = text[0] if text else type(err).__name__
    if "incomplete" in reason.lower() or "premature" in reason.lower():
        return f"the file is truncated ({reason})"
    return f"not valid JSON ({reason})"


def _build(event: str, value: Any, events: Any) -> Any:
    """One JSON value from its first event and the rest of the event stream."""
    if event not in ("start_map", "start_array"):
        if event in ("end_map", "end_array", "map_key"):
            raise InputError(f"plan.json: unexpected {event} where a value belongs")
        return value
    import ijson

    builder = ijson.ObjectBuilder()
    builder.event(event, value)
    depth = 1
    for ev, val in events:
        builder.event(ev, val)
        if ev in ("start_map", "start_array"):
            depth += 1
        elif ev in ("end_map", "end_array"):
            depth -= 1
            if depth == 0:
                return builder.value
    raise InputError("plan.json: the file ends inside a value")


def _skip(event: str, events: Any) -> None:
    if event not in ("start_map", "start_array"):
        return
    depth = 1
    for ev, _val in events:
        if ev in ("start_map", "start_array"):
            depth += 1
        elif ev in ("end_map", "end_array"):
            depth -= 1
            if depth == 0:
                return
    raise InputError("plan.json: the file ends inside a value")


def open_plan_stream(path: str | Path) -> PlanStream | None:
    """Open a plan.json for forward streaming; None if it is version 1 or 2 (whose trajectory
    need not come last: read it with :func:`read_plan`).

    Reads the header keys (validated as :func:`read_plan` does, the baselines skipped unread)
    and the trajectory's summary up to its ``blocks``; :class:`InputError` (one line) if the
    file is missing, malformed or truncated before the first block.
    """
    import ijson

    p = Path(path)
    try:
        fh = open(p, "rb")
    except FileNotFoundError:
        raise InputError(f"plan file not found: {p}") from None
    except OSError as err:
        raise InputError(f"cannot read plan file {p}: {err.strerror or err}") from None
    ok = False
    try:
        events = iter(ijson.basic_parse(fh, use_float=True))
        obj: dict[str, Any] = {}
        traj: dict[str, Any] = {}
        first = next(events, (None, None))
        if first[0] != "start_map":
            raise InputError(f"{p}: plan.json's top level must be a JSON object")
        for ev, key in events:
            if ev == "end_map":
                raise InputError(f"{p}: plan.json has no trajectory (version 3 keeps it last)")
            ev, val = next(events)
            if key == "trajectory":
                break
            if key == "baselines":
                _skip(ev, events)
                continue
            obj[key] = _build(ev, val, events)
            if key == "version" and obj[key] != VERSION:
                _check_version(obj[key])
                return None
        else:
            raise InputError(f"{p}: plan.json ends before its trajectory")
        if ev != "start_map":
            raise InputError(f"{p}: plan.json trajectory must be an object")
        header = header_from_dict(obj)
        for ev, key in events:
            if ev != "map_key":
                raise InputError(f"{p}: plan.json trajectory has no blocks")
            ev, val = next(events)
            if key == "blocks":
                if ev != "start_array":
                    raise InputError(f"{p}: plan.json trajectory.blocks must be a list")
                break
            traj[key] = _build(ev, val, events)
        else:
            raise InputError(f"{p}: plan.json ends inside its trajectory")
        summary = _summary_from_dict(traj, header)
        ok = True
        return PlanStream(p, fh, events, header, summary)
    except StopIteration:
        raise InputError(f"{p}: plan.json is truncated; re-write it with uavmission plan") from None
    except _json_errors() as err:
        raise InputError(f"{p}: {_json_reason(err)}; re-write it with uavmission plan") from None
    finally:
        if not ok:
            fh.close()


def read_plan_header(path: str | Path) -> PlanHeader:
    """The header of a plan.json (everything but its dense series): version 3 read up to its
    first block (the rest of the file is not read), older versions read whole."""
    stream = open_plan_stream(path)
    if stream is not None:
        stream.close()
        return stream.header
    doc = read_plan(path, baselines=False)
    return PlanHeader(
        version=2,
        waypoints_ned_m=doc.waypoints_ned_m,
        waypoint_times_s=doc.waypoint_times_s,
        waypoint_indices=doc.waypoint_indices,
        h_s=doc.h_s,
        mass_kg=doc.mass_kg,
        gravity_m_s2=doc.gravity_m_s2,
        weights=doc.weights,
        initial_state_ned=doc.initial_state_ned,
        terminal_rest=doc.terminal_rest,
        metrics=doc.metrics,
        origin=doc.origin,
        generator=doc.generator,
        map=doc.map,
        planner=doc.planner,
    )


def _summary_from_dict(traj: dict[str, Any], header: PlanHeader) -> TrajectorySummary:
    if traj.get("layout") != "blocks":
        raise InputError("plan.json: a version 3 trajectory has layout 'blocks'")
    for key in ("samples", "block_samples"):
        v = traj.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise InputError(f"plan.json: trajectory.{key} must be a positive integer")
    vals = {}
    for key in ("t_end_s", "peak_thrust_newton", "max_speed_m_s"):
        v = traj.get(key)
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
            raise InputError(f"plan.json: trajectory.{key} must be a finite number")
        vals[key] = float(v)
    path_obj = traj.get("path")
    if not isinstance(path_obj, dict):
        raise InputError("plan.json: trajectory.path must be an object")
    path = _array(path_obj, "position", "trajectory.path", 3)
    if path.shape[0] < 1:
        raise InputError("plan.json: trajectory.path.position is empty")
    tol = _number(path_obj, "tolerance_m", positive=False)
    wpi = traj.get("waypoint_indices")
    try:
        idx = header.waypoint_indices if wpi is None else np.asarray(wpi, dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError("plan.json: trajectory.waypoint_indices must be integers") from None
    n = int(traj["samples"])
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise InputError(f"plan.json: trajectory.waypoint_indices outside the {n} samples")
    return TrajectorySummary(
        samples=n,
        block_samples=int(traj["block_samples"]),
        t_end_s=vals["t_end_s"],
        peak_thrust_newton=vals["peak_thrust_newton"],
        max_speed_m_s=vals["max_speed_m_s"],
        waypoint_indices=idx,
        path_ned_m=path,
        path_tolerance_m=tol,
    )
