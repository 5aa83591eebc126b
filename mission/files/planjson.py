"""plan.json: the project's versioned, self-describing exchange format for a planned trajectory.

Layout (versions 1 and 2; all positions local NED in metres, SI units, ``null`` for absent values)::

    {"format": "uavmission.plan", "version": 1, "frame": "local_ned",
     "origin": null | {"lat_deg", "lon_deg", "alt_amsl_m"},
     "waypoints": [[n, e, d], ...], "waypoint_times_s": [...], "waypoint_indices": [...],
     "h_s": 0.01, "mass_kg": 1.5, "gravity_m_s2": 9.81,
     "weights": {"Q": 12x12, "Q_axis": 4x4, "R": 3x3, "S": 3x3, "terminal": 12x12,
                 "state_order": "[b(3), v(3), a(3), z(3)]", "cost": "..."},
     "initial_state": {"position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2",
                       "jerk_ned_m_s3"},
     "terminal_rest": true,
     "trajectory": {"t": [...], "position": [[...]], "velocity", "acceleration", "jerk", "snap",
                    "thrust": [...], "thrust_direction": [[...]], "yaw": [...]},
     "metrics": {...},
     "baselines": {"cubic_spline_not_a_knot": {"trajectory": {...}, "metrics": {...}}, ...},
     "generator": {...}, "map": {...} (optional), "planner": {...} (optional)}

Every dense series of a ``trajectory`` (t, position, ..., yaw) is either a JSON list (version 1,
and allowed in version 2) or an encoded array object (``links.dense``: base64 of little-endian
float32 or float64, with dtype, shape, byte shuffle and zlib): ``t`` always float64, the other
series float32 by default -- the precision of the MAVLink setpoints that carry them
(SET_POSITION_TARGET_LOCAL_NED fields are float), 0.06 mm at 1 km -- or float64 with
``precision="float64"`` (exact round trip). A one-hour survey is ~10 MB instead of ~500 MB of
text. Baselines are stored only when the plan has them (``plan --baselines``).

Version 3 (what :func:`write_plan` writes): the same keys, ``trajectory`` **last**, and each
trajectory ``{"layout": "blocks", "samples", "block_samples", "t_end_s",
"peak_thrust_newton", "max_speed_m_s", "waypoint_indices", "path": {"tolerance_m",
"position"}, "blocks": [{"t": ..., "position": ..., ..., "yaw": ...}, ...]}``: the series in
blocks of :data:`BLOCK_SAMPLES` samples, after what a reader needs before the first block
(the duration, the peaks, and a Douglas-Peucker simplified path within
:data:`PATH_TOLERANCE_M` of every sample). So a forward reader (:func:`open_plan_stream`,
ijson) has the whole header before the first block and then decodes one block at a time:
``fly`` flies a plan holding a few blocks, not the plan (``mission.ground.plansource``).
See docs/plan-format.md.

:func:`write_plan` and :func:`read_plan` are symmetric; ``read_plan`` validates everything it
reads and raises :class:`mission.errors.InputError` with a one-line message otherwise; it reads
versions 1, 2 and 3 into the same in-memory types, and skips decoding the baselines with
``baselines=False``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from links import dense
from mission import __version__
from mission.errors import InputError
from mission.types import GeoOrigin, Trajectory, Waypoints

if TYPE_CHECKING:
    from mission.traj import TrajConfig, TrajectoryResult

FloatArray = NDArray[np.float64]

FORMAT = "uavmission.plan"
VERSION = 3
#: Versions :func:`plan_from_dict` reads (1: JSON lists only; 2: one encoded array a series;
#: 3: the series in time blocks, the trajectory last).
READABLE_VERSIONS = (1, 2, 3)
#: Samples per block of a version 3 trajectory (328 s at h = 0.01 s; 1.6 MB as fly keeps it,
#: ~0.9 MB of text): the unit a streaming reader holds and decodes at once. Smaller blocks
#: compress worse (a survey's repeated legs stop falling in one zlib stream): the one-hour
#: survey's file is 18.4 MB at 4 096, 13.4 MB at 16 384, 10.0 MB at 32 768 (v2: 7.6 MB).
BLOCK_SAMPLES = 32768
#: Tolerance of the simplified path stored beside the blocks (``trajectory.path``): every sample
#: lies within it of the stored polyline (Douglas-Peucker), which the scene and mission mode's
#: path deviation use instead of every sample.
PATH_TOLERANCE_M = 0.01
FRAME = "local_ned"
#: ``precision`` of the written series: None keeps JSON lists (in-memory use, small plans).
PRECISIONS = {"float32": "<f4", "float64": "<f8"}

_TRAJ_KEYS = (
    ("t", "t_s", 1),
    ("position", "position_ned_m", 3),
    ("velocity", "velocity_ned_m_s", 3),
    ("acceleration", "acceleration_ned_m_s2", 3),
    ("jerk", "jerk_ned_m_s3", 3),
    ("snap", "snap_ned_m_s4", 3),
    ("thrust", "thrust_newton", 1),
    ("thrust_direction", "thrust_direction_ned", 3),
)


@dataclass(frozen=True, slots=True)
class PlanBaseline:
    """A comparison trajectory stored beside the optimal one (same sampling and thrust formula)."""

    trajectory: Trajectory
    metrics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class PlanDocument:
    """Everything in a plan.json (see the module docstring for the on-disk layout).

    Attributes
    ----------
    waypoints_ned_m : (k, 3).
    waypoint_times_s : (k,) due times.
    waypoint_indices : (k,) sample indices m_j.
    h_s, mass_kg, gravity_m_s2 : sampling step and the thrust's mass and gravity.
    weights : {"Q", "Q_axis", "R", "S", "terminal", ...} as nested lists (JSON-ready).
    initial_state_ned : (4, 3) rows p, v, a, j at t = 0.
    terminal_rest : whether v = a = j = 0 was demanded at the end.
    trajectory : the optimal trajectory samples.
    metrics : scalar figures of the optimal trajectory.
    baselines : name -> PlanBaseline.
    origin : WGS-84 origin of the local frame, or None.
    generator : free-form description of how it was produced (solver, timing, version).
    map, planner : optional content added by the planner.
    """

    waypoints_ned_m: FloatArray
    waypoint_times_s: FloatArray
    waypoint_indices: NDArray[np.int64]
    h_s: float
    mass_kg: float
    gravity_m_s2: float
    weights: dict[str, Any]
    initial_state_ned: FloatArray
    terminal_rest: bool
    trajectory: Trajectory
    metrics: dict[str, Any] = field(default_factory=dict)
    baselines: dict[str, PlanBaseline] = field(default_factory=dict)
    origin: GeoOrigin | None = None
    generator: dict[str, Any] = field(default_factory=dict)
    map: dict[str, Any] | None = None
    planner: dict[str, Any] | None = None


def _finite_or_none(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite_or_none(v) for v in x]
    if isinstance(x, np.generic):
        return _finite_or_none(x.item())
    if isinstance(x, np.ndarray):
        return _finite_or_none(x.tolist())
    return x


def _series(values: FloatArray, precision: str | None, key: str) -> Any:
    if precision is None:
        return values.tolist()
    if precision not in PRECISIONS:
        raise InputError(f"plan precision must be float32 or float64, got {precision!r}")
    # sample times stay float64: 1e-7 relative of an hour is 0.4 ms, more than a sample's jitter
    return dense.encode(values, "<f8" if key == "t" else PRECISIONS[precision])


def _all_series(traj: Trajectory) -> list[tuple[str, FloatArray]]:
    out = [(key, np.asarray(getattr(traj, attr))) for key, attr, _ in _TRAJ_KEYS]
    out.append(("yaw", np.asarray(traj.yaw_rad)))
    return out


def simplified_path(points_ned_m: FloatArray, tolerance_m: float = PATH_TOLERANCE_M) -> FloatArray:
    """The vertices of ``points_ned_m`` (K, 3) Douglas-Peucker keeps at ``tolerance_m``: every
    point lies within ``tolerance_m`` of the polyline through the kept ones (first and last
    always kept, and every :data:`BLOCK_SAMPLES`-th, so each block's stretch stands alone).

    Compiled (numba, cached): in numpy the recursion's ~13 000 small segment evaluations of the
    one-hour survey cost 0.7 s of call overhead; compiled, a few milliseconds.
    """
    pts = np.ascontiguousarray(points_ned_m, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] <= 2:
        return pts.copy()
    return pts[_douglas_peucker(pts, float(tolerance_m), BLOCK_SAMPLES)]


def _douglas_peucker(pts: FloatArray, tol: float, block: int) -> NDArray[np.bool_]:
    from mission.files._dp import douglas_peucker_keep

    return douglas_peucker_keep(pts, tol, block)


def trajectory_to_dict(
    traj: Trajectory, precision: str | None = None, *, block_samples: int | None = None
) -> dict[str, Any]:
    """The ``trajectory`` object of plan.json (keys t, position, ..., thrust_direction, yaw).

    ``precision`` None: JSON lists; "float32"/"float64": encoded arrays (module docstring).
    ``block_samples``: the version 3 layout: the series in blocks of that many samples, after a
    summary a streaming reader needs before the first block (samples, end time, peak thrust,
    peak speed, the simplified path); requires a ``precision``.
    """
    if block_samples is None:
        out: dict[str, Any] = {key: _series(v, precision, key) for key, v in _all_series(traj)}
        out["waypoint_indices"] = traj.waypoint_indices.tolist()
        return out
    if precision is None or block_samples < 1:
        raise InputError("a blocked trajectory needs a precision and block_samples >= 1")
    n = int(traj.t_s.size)
    thrust = np.asarray(traj.thrust_newton)
    speed = np.linalg.norm(np.asarray(traj.velocity_ned_m_s, dtype=np.float64), axis=1)
    series = _all_series(traj)
    return {
        "layout": "blocks",
        "samples": n,
        "block_samples": int(block_samples),
        "t_end_s": float(traj.t_s[-1]) if n else None,
        "peak_thrust_newton": float(np.max(thrust)) if thrust.size else None,
        "max_speed_m_s": float(np.max(speed)) if speed.size else None,
        "waypoint_indices": traj.waypoint_indices.tolist(),
        "path": {
            "tolerance_m": PATH_TOLERANCE_M,
            "position": dense.encode(simplified_path(traj.position_ned_m), "<f8"),
        },
        "blocks": [
            {key: _series(v[lo : lo + block_samples], precision, key) for key, v in series}
            for lo in range(0, max(n, 1), block_samples)
        ],
    }


def _array(obj: dict[str, Any], key: str, where: str, tail: int | None) -> FloatArray:
    if key not in obj:
        raise InputError(f"plan.json: {where} lacks key {key!r}")
    try:
        arr = dense.as_array(obj[key])
    except ValueError as err:
        if dense.is_encoded(obj[key]):
            raise InputError(f"plan.json: {where}.{key}: {err}") from None
        raise InputError(f"plan.json: {where}.{key} is not a numeric array") from None
    except TypeError:
        raise InputError(f"plan.json: {where}.{key} is not a numeric array") from None
    want_ndim = 1 if tail in (None, 1) else 2
    if arr.ndim != want_ndim or (want_ndim == 2 and arr.shape[1] != tail):
        shape = "(K,)" if want_ndim == 1 else f"(K, {tail})"
        raise InputError(f"plan.json: {where}.{key} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"plan.json: {where}.{key} contains NaN, inf or null")
    return arr


_TAILS = {key: tail for key, _attr, tail in _TRAJ_KEYS} | {"yaw": None}


def block_arrays(
    block: Any, where: str, keys: Sequence[str] | None = None
) -> dict[str, FloatArray]:
    """The series of one block of a version 3 trajectory, validated (shapes, one length,
    finite, t strictly increasing within the block), keyed by their JSON names; only ``t``
    and ``keys`` if given (the others are neither decoded nor checked)."""
    if not isinstance(block, dict):
        raise InputError(f"plan.json: {where} must be an object")
    want = list(_TAILS) if keys is None else ["t", *(k for k in keys if k != "t")]
    out = {}
    for key in want:
        if key not in _TAILS:
            raise ValueError(f"unknown trajectory series {key!r}")
        out[key] = _array(block, key, where, _TAILS[key])
    n = out["t"].shape[0]
    for key, arr in out.items():
        if arr.shape[0] != n:
            raise InputError(f"plan.json: {where}.{key} has {arr.shape[0]} rows, t has {n}")
    if n > 1 and np.any(np.diff(out["t"]) <= 0.0):
        raise InputError(f"plan.json: {where}.t must be strictly increasing")
    return out


def _joined_blocks(obj: dict[str, Any], where: str) -> dict[str, Any]:
    blocks = obj.get("blocks")
    if not isinstance(blocks, list) or not blocks:
        raise InputError(f"plan.json: {where}.blocks must be a non-empty list")
    parts = [block_arrays(b, f"{where}.blocks[{i}]") for i, b in enumerate(blocks)]
    joined: dict[str, Any] = {
        key: np.concatenate([p[key] for p in parts]) for key in parts[0]
    }
    n = obj.get("samples")
    if joined["t"].shape[0] != n:
        raise InputError(
            f"plan.json: {where} has {joined['t'].shape[0]} samples in its blocks, says {n!r}"
        )
    joined["waypoint_indices"] = obj.get("waypoint_indices")
    return joined


def trajectory_from_dict(
    obj: Any, where: str, mass_kg: float, gravity_m_s2: float, indices: NDArray[np.int64]
) -> Trajectory:
    """Parse and validate a ``trajectory`` object (all arrays of one length, t increasing)."""
    if not isinstance(obj, dict):
        raise InputError(f"plan.json: {where} must be an object")
    if obj.get("layout") == "blocks":
        obj = _joined_blocks(obj, where)
    arrays = {attr: _array(obj, key, where, tail) for key, attr, tail in _TRAJ_KEYS}
    n = arrays["t_s"].shape[0]
    if n < 1:
        raise InputError(f"plan.json: {where}.t is empty")
    for key, attr, _ in _TRAJ_KEYS:
        if arrays[attr].shape[0] != n:
            rows = arrays[attr].shape[0]
            raise InputError(f"plan.json: {where}.{key} has {rows} rows, t has {n}")
    if n > 1 and np.any(np.diff(arrays["t_s"]) <= 0.0):
        raise InputError(f"plan.json: {where}.t must be strictly increasing")
    has_yaw = obj.get("yaw") is not None and not (isinstance(obj["yaw"], list) and not obj["yaw"])
    yaw = _array(obj, "yaw", where, None) if has_yaw else np.zeros(n)
    if yaw.shape != (n,) or not np.all(np.isfinite(yaw)):
        raise InputError(f"plan.json: {where}.yaw must be {n} finite numbers")
    wpi = obj.get("waypoint_indices")
    idx = indices if wpi is None else np.asarray(wpi, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise InputError(f"plan.json: {where}.waypoint_indices outside the {n} samples")
    return Trajectory(
        **arrays,
        waypoint_indices=idx,
        mass_kg=mass_kg,
        gravity_m_s2=gravity_m_s2,
        yaw_rad=yaw,
    )


def plan_to_dict(
    doc: PlanDocument, *, precision: str | None = None, block_samples: int | None = None
) -> dict[str, Any]:
    """The JSON object of a plan document (series as lists, or encoded with ``precision``; in
    blocks of ``block_samples``, version 3, see :func:`trajectory_to_dict`).

    The trajectory is the last key (after the baselines, the generator, the map and the
    planner): a forward streaming reader (:func:`open_plan_stream`) has the whole header when
    it reaches the first block.
    """
    out: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "frame": FRAME,
        "origin": None
        if doc.origin is None
        else {
            "lat_deg": doc.origin.lat_deg,
            "lon_deg": doc.origin.lon_deg,
            "alt_amsl_m": doc.origin.alt_amsl_m,
        },
        "waypoints": np.asarray(doc.waypoints_ned_m).tolist(),
        "waypoint_times_s": np.asarray(doc.waypoint_times_s).tolist(),
        "waypoint_indices": np.asarray(doc.waypoint_indices).tolist(),
        "h_s": doc.h_s,
        "mass_kg": doc.mass_kg,
        "gravity_m_s2": doc.gravity_m_s2,
        "weights": doc.weights,
        "initial_state": {
            "position_ned_m": doc.initial_state_ned[0].tolist(),
            "velocity_ned_m_s": doc.initial_state_ned[1].tolist(),
            "acceleration_ned_m_s2": doc.initial_state_ned[2].tolist(),
            "jerk_ned_m_s3": doc.initial_state_ned[3].tolist(),
        },
        "terminal_rest": bool(doc.terminal_rest),
        "metrics": doc.metrics,
        "baselines": {
            name: {
                "trajectory": trajectory_to_dict(
                    b.trajectory, precision, block_samples=block_samples
                ),
                "metrics": b.metrics,
            }
            for name, b in doc.baselines.items()
        },
        "generator": doc.generator,
    }
    if block_samples is None:
        out["version"] = 2
    if doc.map is not None:
        out["map"] = doc.map
    if doc.planner is not None:
        out["planner"] = doc.planner
    out = _finite_or_none(out)
    # The blocks hold only encoded arrays (no non-finite number to map): not walked again.
    traj = trajectory_to_dict(doc.trajectory, precision, block_samples=block_samples)
    out["trajectory"] = traj if block_samples is not None else _finite_or_none(traj)
    return out


def write_plan(
    path: str | Path,
    doc: PlanDocument,
    *,
    precision: str = "float32",
    block_samples: int = BLOCK_SAMPLES,
) -> Path:
    """Write ``doc`` as plan.json version 3 (UTF-8, strict JSON: non-finite numbers become null;
    series encoded at ``precision`` in blocks of ``block_samples``, the trajectory last; see
    the module docstring)."""
    p = Path(path)
    obj = plan_to_dict(doc, precision=precision, block_samples=block_samples)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n", "utf-8")
    except OSError as err:
        raise InputError(f"cannot write plan file {p}: {err.strerror or err}") from None
    return p


def _number(obj: dict[str, Any], key: str, positive: bool = True) -> float:
    val = obj.get(key)
    if not isinstance(val, int | float) or isinstance(val, bool) or not math.isfinite(val):
        raise InputError(f"plan.json: {key!r} must be a finite number")
    if positive and val <= 0:
        raise InputError(f"plan.json: {key!r} must be > 0, got {val}")
    return float(val)


@dataclass(frozen=True, slots=True)
class PlanHeader:
    """Everything of a plan.json but its dense series: what a streaming reader has before the
    first block (:func:`open_plan_stream`). Fields as in :class:`PlanDocument`; ``version``:
    3 for a streamed file, 2 for an older one read whole (:func:`read_plan_header`)."""

    version: int
    waypoints_ned_m: FloatArray
    waypoint_times_s: FloatArray
    waypoint_indices: NDArray[np.int64]
    h_s: float
    mass_kg: float
    gravity_m_s2: float
    weights: dict[str, Any]
    initial_state_ned: FloatArray
    terminal_rest: bool
    metrics: dict[str, Any] = field(default_factory=dict)
    origin: GeoOrigin | None = None
    generator: dict[str, Any] = field(default_factory=dict)
    map: dict[str, Any] | None = None
    planner: dict[str, Any] | None = None


def header_from_dict(obj: Any) -> PlanHeader:
    """Validate and parse every key of a plan.json object but ``trajectory`` and
    ``baselines``."""
    if not isinstance(obj, dict):
        raise InputError("plan.json: top level must be a JSON object")
    if obj.get("format") != FORMAT:
        raise InputError(f"plan.json: 'format' must be {FORMAT!r}, got {obj.get('format')!r}")
    _check_version(obj.get("version"))
    if obj.get("frame") != FRAME:
        raise InputError(f"plan.json: 'frame' must be {FRAME!r}, got {obj.get('frame')!r}")
    h = _number(obj, "h_s")
    mass = _number(obj, "mass_kg")
    g = _number(obj, "gravity_m_s2")
    wps = _array(obj, "waypoints", "plan", 3)
    k = wps.shape[0]
    if k < 1:
        raise InputError("plan.json: 'waypoints' is empty")
    times = _array(obj, "waypoint_times_s", "plan", None)
    try:
        idx = np.asarray(obj.get("waypoint_indices"), dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError("plan.json: 'waypoint_indices' must be integers") from None
    if times.shape != (k,) or idx.shape != (k,):
        raise InputError(f"plan.json: waypoint_times_s and waypoint_indices need {k} entries")
    weights = obj.get("weights")
    if not isinstance(weights, dict) or not {"Q", "R", "S"} <= set(weights):
        raise InputError("plan.json: 'weights' must be an object with Q, R and S")
    init = obj.get("initial_state")
    if not isinstance(init, dict):
        raise InputError("plan.json: 'initial_state' must be an object")
    x0 = np.vstack(
        [
            _array({"v": [init.get(key)]}, "v", f"initial_state.{key}", 3)
            for key in (
                "position_ned_m",
                "velocity_ned_m_s",
                "acceleration_ned_m_s2",
                "jerk_ned_m_s3",
            )
        ]
    )
    if not isinstance(obj.get("terminal_rest"), bool):
        raise InputError("plan.json: 'terminal_rest' must be true or false")
    origin = None
    if obj.get("origin") is not None:
        o = obj["origin"]
        try:
            origin = GeoOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_amsl_m"]))
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"plan.json: bad 'origin' ({err})") from None
    for opt in ("map", "planner"):
        if obj.get(opt) is not None and not isinstance(obj[opt], dict):
            raise InputError(f"plan.json: {opt!r} must be an object")
    return PlanHeader(
        version=int(obj["version"]),
        waypoints_ned_m=wps,
        waypoint_times_s=times,
        waypoint_indices=idx,
        h_s=h,
        mass_kg=mass,
        gravity_m_s2=g,
        weights=weights,
        initial_state_ned=x0,
        terminal_rest=obj["terminal_rest"],
        metrics=dict(obj.get("metrics") or {}),
        origin=origin,
        generator=dict(obj.get("generator") or {}),
        map=obj.get("map"),
        planner=obj.get("planner"),
    )


def _check_version(version: Any) -> None:
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        raise InputError(
            f"plan.json: version {version!r} is not supported (this reader: "
            f"{', '.join(map(str, READABLE_VERSIONS))}); upgrade uavmission"
        )


def plan_from_dict(obj: Any, *, baselines: bool = True) -> PlanDocument:
    """Validate and parse a plan.json object (the inverse of :func:`plan_to_dict`).

    ``baselines=False`` leaves the baselines out (not decoded, not validated): what a reader
    that only flies or shows the optimal trajectory needs.
    """
    head = header_from_dict(obj)
    mass, g, idx = head.mass_kg, head.gravity_m_s2, head.waypoint_indices
    traj = trajectory_from_dict(obj.get("trajectory"), "trajectory", mass, g, idx)
    base_obj = (obj.get("baselines") or {}) if baselines else {}
    if not isinstance(base_obj, dict):
        raise InputError("plan.json: 'baselines' must be an object")
    parsed_baselines: dict[str, PlanBaseline] = {}
    for name, b in base_obj.items():
        if not isinstance(b, dict):
            raise InputError(f"plan.json: baselines.{name} must be an object")
        bt = trajectory_from_dict(b.get("trajectory"), f"baselines.{name}.trajectory", mass, g, idx)
        parsed_baselines[name] = PlanBaseline(bt, dict(b.get("metrics") or {}))
    return PlanDocument(
        waypoints_ned_m=head.waypoints_ned_m,
        waypoint_times_s=head.waypoint_times_s,
        waypoint_indices=idx,
        h_s=head.h_s,
        mass_kg=mass,
        gravity_m_s2=g,
        weights=head.weights,
        initial_state_ned=head.initial_state_ned,
        terminal_rest=head.terminal_rest,
        trajectory=traj,
        metrics=head.metrics,
        baselines=parsed_baselines,
        origin=head.origin,
        generator=head.generator,
        map=head.map,
        planner=head.planner,
    )


def read_plan(path: str | Path, *, baselines: bool = True) -> PlanDocument:
    """Read and validate a plan.json; :class:`InputError` (one line) on anything malformed.

    ``baselines=False``: see :func:`plan_from_dict`.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"plan file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read plan file {p}: {err}") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{p} is not JSON: {err.msg} at line {err.lineno}") from None
    return plan_from_dict(obj, baselines=baselines)


def weights_document(config: TrajConfig, result: TrajectoryResult | None = None) -> dict[str, Any]:
    """All weights, in the paper's 12-state form and per axis (self-describing plan.json).

    With ``result``, ``S_per_waypoint`` and ``terminal`` are the penalties actually used after
    the generator's per-waypoint adaptation (``TrajConfig.adapt_penalties``).
    """
    w = config.weights
    q_axis = w.q_matrix()
    s_t = np.zeros((4, 4))
    if config.terminal_rest:
        s_t_val = w.s_terminal if result is None else result.terminal_penalty
        s_t = np.diag([0.0, s_t_val, s_t_val, s_t_val])
    s_each = None
    if result is not None:
        s_each = result.waypoint_penalties.tolist() or [w.s] * len(result.miss_m)
    eye3 = np.eye(3)
    return {
        "state_order": "x = [b(3), v(3), a(3), z(3)] (NED position, velocity, acceleration, jerk)",
        "cost": "J = h sum_{i=0}^{N} 1/2 (x'Qx + u'Ru) + 1/2 sum_j (C x_mj - y_j)' S (C x_mj - y_j)"
        " + 1/2 x_N' terminal x_N (u = snap; terminal weighs v, a, j towards rest)",
        "Q": np.kron(q_axis, eye3).tolist(),
        "Q_axis": q_axis.tolist(),
        "R": (w.r * eye3).tolist(),
        # JSON has no inf: a hard constraint (S = inf, eq. 10) is null plus a flag
        "S": (w.s * eye3).tolist() if np.isfinite(w.s) else None,
        "S_hard": not np.isfinite(w.s),
        "terminal": np.kron(s_t, eye3).tolist() if np.all(np.isfinite(s_t)) else None,
        "terminal_hard": not np.all(np.isfinite(s_t)),
        "s_terminal": w.s_terminal,
        "S_per_waypoint": s_each,
        "adapt_penalties": config.adapt_penalties,
        "miss_tolerance_m": config.miss_tolerance_m,
    }


def document_from_result(
    waypoints: Waypoints,
    config: TrajConfig,
    result: TrajectoryResult,
    *,
    baselines: Sequence[TrajectoryResult] = (),
    origin: GeoOrigin | None = None,
    generator: dict[str, Any] | None = None,
    map_doc: dict[str, Any] | None = None,
    planner_doc: dict[str, Any] | None = None,
) -> PlanDocument:
    """Package a generated trajectory (and optional baselines) as a self-describing plan.

    The one place a ``PlanDocument`` is assembled from ``mission.traj.generate`` output, so
    every writer of plan.json (``plan``, ``import``, ``fly``'s default plan) records the same
    weights, initial state and generator settings. ``generator`` adds or overrides keys of
    the generator block.
    """
    x0 = np.zeros((4, 3))
    if config.initial_state_ned is None:
        x0[0] = waypoints.position_ned_m[0]
    else:
        x0 = np.asarray(config.initial_state_ned, dtype=np.float64)
    gen: dict[str, Any] = {
        "uavmission_version": __version__,
        "solver": result.solver,
        "objective": result.objective or config.objective,
        "speed_m_s": config.speed_m_s,
        "accel_m_s2": config.accel_m_s2 if np.isfinite(config.accel_m_s2) else None,
        "min_segment_time_s": config.min_segment_time_s,
        "stretch_factor": result.stretch_factor,
        "findings": [f.message for f in result.findings],
        **(generator or {}),
    }
    return PlanDocument(
        waypoints_ned_m=np.asarray(waypoints.position_ned_m),
        waypoint_times_s=result.waypoint_times_s,
        waypoint_indices=result.trajectory.waypoint_indices,
        h_s=config.h_s,
        mass_kg=config.mass_kg,
        gravity_m_s2=config.gravity_m_s2,
        weights=weights_document(config, result),
        initial_state_ned=x0,
        terminal_rest=config.terminal_rest,
        trajectory=result.trajectory,
        metrics=result.metrics(),
        baselines={r.method: PlanBaseline(r.trajectory, r.metrics()) for r in baselines},
        origin=origin,
        generator=gen,
        map=map_doc,
        planner=planner_doc,
    )
