"""Campaign files (TOML) -> a typed, validated ``Campaign``; one-line errors name the bad key.

A campaign is a grid of *conditions* (the cartesian product of every list-valued axis below)
flown ``repetitions`` times each. Mission ``i`` flies condition ``i % n_conditions``, repetition
``i // n_conditions`` (interleaved, so a partial campaign already covers every condition), and all
its randomness comes from ``numpy.random.SeedSequence(seed, spawn_key=(i,))``. See
``docs/campaigns.md`` for the reference; a minimal file::

    name = "indoor_wind"
    seed = 7
    repetitions = 10

    [[maps]]
    scenario = "indoor"

    [planner]
    kind = "astar"

    [wind]
    speed_m_s = [0.0, 2.0, 4.0]
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mission.errors import InputError

MODES = ("offline", "sitl")
PLANNERS = ("dqn", "astar", "waypoints")
START_GOAL_DRAWS = ("map", "random")


class CampaignError(InputError):
    """A campaign file is malformed; the message names the offending key."""


@dataclass(frozen=True, slots=True)
class MapSource:
    """One entry of ``[[maps]]``: exactly one of a built-in scenario, a map file, a random map.

    ``random_seed`` None means a new random map per mission (seeded from the mission's stream).
    """

    kind: str  # "scenario" | "file" | "random"
    scenario: str = ""
    path: str = ""
    size: int = 12
    density: float = 0.15
    random_seed: int | None = None

    @property
    def label(self) -> str:
        """A short name for tables and the ``map`` column."""
        if self.kind == "scenario":
            return self.scenario
        if self.kind == "file":
            return Path(self.path).stem
        seed = "per-mission" if self.random_seed is None else str(self.random_seed)
        return f"random(size={self.size},density={self.density:g},seed={seed})"


@dataclass(frozen=True, slots=True)
class StartGoal:
    """``[start_goal]``: the map's own start and goal, or free cells drawn per mission."""

    draw: str = "map"
    min_separation_m: float = 3.0


@dataclass(frozen=True, slots=True)
class Success:
    """``[success]``: what makes a flown mission a success (besides planning and flying at all).

    Clearance is measured from the vehicle centre to the obstacles and walls; the vehicle body
    (``vehicle_radius_m`` of the map) must stay ``min_clearance_m`` clear of them.
    """

    max_tracking_error_m: float = 0.5
    min_clearance_m: float = 0.0
    max_final_error_m: float = 0.25


@dataclass(frozen=True, slots=True)
class Sitl:
    """``[sitl]``: how sitl-mode runs fly (the built-in MAVLink vehicle over loopback UDP)."""

    speed_factor: float = 4.0
    loss: float = 0.0
    timeout_s: float = 120.0


@dataclass(frozen=True, slots=True)
class Condition:
    """One point of the grid (everything a mission needs besides its random draws)."""

    index: int
    mode: str
    map: MapSource
    planner: str
    objective: str | None
    speed_m_s: float
    airframe: str
    wind_speed_m_s: float
    gust_std_m_s: float
    position_noise_std_m: float
    velocity_noise_std_m_s: float

    def label(self) -> str:
        """Human-readable identity of the condition (the ``condition`` column)."""
        parts = [
            self.map.label,
            self.planner,
            self.airframe,
            f"wind={self.wind_speed_m_s:g}",
            f"gust={self.gust_std_m_s:g}",
        ]
        if self.position_noise_std_m or self.velocity_noise_std_m_s:
            parts.append(f"noise={self.position_noise_std_m:g}/{self.velocity_noise_std_m_s:g}")
        if self.objective is not None:
            parts.append(f"objective={self.objective}")
        if self.mode != "offline":
            parts.append(self.mode)
        return " ".join(parts)


@dataclass(frozen=True, slots=True)
class Campaign:
    """A validated campaign file (see the module docstring and ``docs/campaigns.md``)."""

    name: str
    seed: int
    repetitions: int
    modes: tuple[str, ...]
    rate_hz: float
    maps: tuple[MapSource, ...]
    start_goal: StartGoal
    planners: tuple[str, ...]
    waypoints: tuple[tuple[float, float, float], ...]
    model: str | None
    objectives: tuple[str | None, ...]
    speeds_m_s: tuple[float, ...]
    airframes: tuple[str, ...]
    wind_speeds_m_s: tuple[float, ...]
    wind_direction_deg: float | None
    gust_stds_m_s: tuple[float, ...]
    gust_time_constant_s: float
    position_noise_stds_m: tuple[float, ...]
    velocity_noise_stds_m_s: tuple[float, ...]
    noise_time_constant_s: float = 0.2
    success: Success = field(default_factory=Success)
    sitl: Sitl = field(default_factory=Sitl)
    source: str = ""

    @property
    def conditions(self) -> list[Condition]:
        """The grid, in a fixed order (the last axis varies fastest)."""
        axes = itertools.product(
            self.modes,
            self.maps,
            self.planners,
            self.objectives,
            self.speeds_m_s,
            self.airframes,
            self.wind_speeds_m_s,
            self.gust_stds_m_s,
            self.position_noise_stds_m,
            self.velocity_noise_stds_m_s,
        )
        return [Condition(i, *combo) for i, combo in enumerate(axes)]

    @property
    def n_missions(self) -> int:
        """Total missions: conditions x repetitions."""
        return len(self.conditions) * self.repetitions

    def fingerprint(self) -> str:
        """SHA-256 of everything that determines the rows (not the name or source path),
        including the contents of the map, airframe and model files it names."""
        doc = asdict(self)
        doc.pop("source")
        doc.pop("name")
        files = [m.path for m in self.maps if m.kind == "file"]
        files += [a for a in self.airframes if a.endswith(".toml")]
        files += [self.model] if self.model else []
        doc["file_sha256"] = {
            f: hashlib.sha256(Path(f).read_bytes()).hexdigest() for f in files if Path(f).is_file()
        }
        text = json.dumps(doc, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()


# ---- parsing ------------------------------------------------------------------------------------

_TOP_KEYS = {
    "name",
    "seed",
    "repetitions",
    "mode",
    "rate_hz",
    "maps",
    "start_goal",
    "planner",
    "trajectory",
    "vehicle",
    "wind",
    "sensors",
    "success",
    "sitl",
}


def _fail(key: str, msg: str) -> CampaignError:
    return CampaignError(f"campaign key '{key}': {msg}")


def _table(doc: dict[str, Any], key: str, allowed: set[str]) -> dict[str, Any]:
    val = doc.get(key, {})
    if not isinstance(val, dict):
        raise _fail(key, "must be a table ([" + key + "])")
    unknown = sorted(set(val) - allowed)
    if unknown:
        raise _fail(f"{key}.{unknown[0]}", f"unknown key; valid keys of [{key}]: {sorted(allowed)}")
    return val


def _number(val: Any, key: str, lo: float, hi: float, integer: bool = False) -> float:
    if isinstance(val, bool) or not isinstance(val, int | float):
        raise _fail(key, f"must be a number, got {val!r}")
    if integer and not isinstance(val, int):
        raise _fail(key, f"must be an integer, got {val!r}")
    if not (math.isfinite(val) and lo <= val <= hi):
        raise _fail(key, f"must be in [{lo:g}, {hi:g}], got {val!r}")
    return float(val)


def _numbers(val: Any, key: str, lo: float, hi: float) -> tuple[float, ...]:
    """A number or a non-empty list of numbers (a grid axis)."""
    items = val if isinstance(val, list) else [val]
    if not items:
        raise _fail(key, "must be a number or a non-empty list of numbers")
    out = tuple(_number(v, f"{key}[{i}]" if isinstance(val, list) else key, lo, hi)
                for i, v in enumerate(items))
    if len(set(out)) != len(out):
        raise _fail(key, f"lists the same value twice: {list(out)}")
    return out


def _strings(val: Any, key: str, choices: tuple[str, ...] | None = None) -> tuple[str, ...]:
    items = val if isinstance(val, list) else [val]
    if not items or not all(isinstance(v, str) and v for v in items):
        raise _fail(key, "must be a string or a non-empty list of strings")
    if choices is not None:
        for v in items:
            if v not in choices:
                raise _fail(key, f"{v!r} is not one of {list(choices)}")
    if len(set(items)) != len(items):
        raise _fail(key, f"lists the same value twice: {items}")
    return tuple(items)


def _map_source(entry: Any, i: int, base: Path) -> MapSource:
    key = f"maps[{i}]"
    if not isinstance(entry, dict):
        raise _fail(key, "each [[maps]] entry must be a table")
    kinds = [k for k in ("scenario", "file", "random") if k in entry]
    if len(kinds) != 1:
        raise _fail(key, "give exactly one of scenario = \"indoor\", file = \"map.json\", "
                         "random = { size = 12, density = 0.15 }")
    unknown = sorted(set(entry) - {"scenario", "file", "random"})
    if unknown:
        raise _fail(f"{key}.{unknown[0]}", "unknown key; valid: scenario, file, random")
    kind = kinds[0]
    if kind == "scenario":
        from mission.scenarios import scenario_names

        name = entry["scenario"]
        if name not in scenario_names():
            raise _fail(f"{key}.scenario", f"unknown scenario {name!r}; choose {scenario_names()}")
        return MapSource("scenario", scenario=name)
    if kind == "file":
        p = entry["file"]
        if not isinstance(p, str) or not p:
            raise _fail(f"{key}.file", "must be a path string")
        path = Path(p) if Path(p).is_absolute() else base / p
        if not path.is_file():
            raise _fail(f"{key}.file", f"map file {str(path)!r} does not exist")
        from mission.maps import load_map

        try:
            load_map(path)
        except InputError as err:
            raise _fail(f"{key}.file", str(err)) from None
        return MapSource("file", path=str(path.resolve()))
    r = entry["random"]
    if not isinstance(r, dict):
        raise _fail(f"{key}.random", "must be a table like { size = 12, density = 0.15 }")
    unknown = sorted(set(r) - {"size", "density", "seed"})
    if unknown:
        raise _fail(f"{key}.random.{unknown[0]}", "unknown key; valid: size, density, seed")
    size = int(_number(r.get("size", 12), f"{key}.random.size", 6, 64, integer=True))
    density = _number(r.get("density", 0.15), f"{key}.random.density", 0.0, 0.6)
    seed = r.get("seed")
    if seed is not None:
        seed = int(_number(seed, f"{key}.random.seed", 0, 2**63 - 1, integer=True))
    return MapSource("random", size=size, density=density, random_seed=seed)


def parse_campaign(doc: dict[str, Any], base: Path = Path("."), source: str = "") -> Campaign:
    """Validate a parsed TOML document; raise ``CampaignError`` naming the first bad key."""
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise _fail(unknown[0], f"unknown top-level key; valid: {sorted(_TOP_KEYS)}")
    name = doc.get("name", Path(source).stem if source else "campaign")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\"):
        raise _fail("name", "must be a non-empty string without slashes")
    if "seed" not in doc:
        raise _fail("seed", "missing; every campaign needs an integer seed (e.g. seed = 1)")
    seed = int(_number(doc["seed"], "seed", 0, 2**63 - 1, integer=True))
    reps = int(_number(doc.get("repetitions", 1), "repetitions", 1, 10_000_000, integer=True))
    modes = _strings(doc.get("mode", "offline"), "mode", MODES)
    rate = _number(doc.get("rate_hz", 500.0), "rate_hz", 50.0, 5000.0)

    maps_doc = doc.get("maps", [{"scenario": "indoor"}])
    if not isinstance(maps_doc, list) or not maps_doc:
        raise _fail("maps", "must be a non-empty array of tables ([[maps]])")
    maps = tuple(_map_source(e, i, base) for i, e in enumerate(maps_doc))

    sg = _table(doc, "start_goal", {"draw", "min_separation_m"})
    draw = sg.get("draw", "map")
    if draw not in START_GOAL_DRAWS:
        raise _fail("start_goal.draw", f"must be one of {list(START_GOAL_DRAWS)}, got {draw!r}")
    sep = _number(sg.get("min_separation_m", 3.0), "start_goal.min_separation_m", 0.0, 1e4)
    start_goal = StartGoal(draw, sep)

    pl = _table(doc, "planner", {"kind", "waypoints", "model"})
    planners = _strings(pl.get("kind", "astar"), "planner.kind", PLANNERS)
    wps: tuple[tuple[float, float, float], ...] = ()
    if "waypoints" in pl:
        raw = pl["waypoints"]
        if not isinstance(raw, list) or len(raw) < 2:
            raise _fail("planner.waypoints", "must be a list of at least 2 [N, E, D] points")
        pts = []
        for j, p in enumerate(raw):
            if not isinstance(p, list) or len(p) != 3:
                raise _fail(f"planner.waypoints[{j}]", "must be [N, E, D] in metres")
            pts.append(tuple(_number(v, f"planner.waypoints[{j}]", -1e4, 1e4) for v in p))
        wps = tuple(pts)  # type: ignore[arg-type]
    if "waypoints" in planners and not wps:
        raise _fail("planner.waypoints", "planner kind 'waypoints' needs planner.waypoints")
    if wps and "waypoints" not in planners:
        raise _fail("planner.waypoints", "given, but planner.kind does not include 'waypoints'")
    model = pl.get("model")
    if model is not None:
        mp = Path(model) if Path(str(model)).is_absolute() else base / str(model)
        if not isinstance(model, str) or not mp.is_file():
            raise _fail("planner.model", f"DQN model file {str(mp)!r} does not exist")
        model = str(mp.resolve())

    tr = _table(doc, "trajectory", {"speed_m_s", "objective"})
    speeds = _numbers(tr.get("speed_m_s", 1.0), "trajectory.speed_m_s", 0.05, 20.0)
    objectives: tuple[str | None, ...] = (None,)
    if "objective" in tr:
        objectives = _strings(tr["objective"], "trajectory.objective")
        allowed = _check_objective_supported()
        for j, o in enumerate(objectives):
            if allowed and o not in allowed:
                raise _fail(
                    f"trajectory.objective[{j}]" if isinstance(tr["objective"], list)
                    else "trajectory.objective",
                    f"{o!r} is not one of {list(allowed)}",
                )

    ve = _table(doc, "vehicle", {"airframe"})
    airframes = _strings(ve.get("airframe", "x500"), "vehicle.airframe")
    from sim.airframes import load_airframe
    from sim.errors import AirframeError

    resolved = []
    for j, a in enumerate(airframes):
        ap = Path(a) if Path(a).is_absolute() else base / a
        target = str(ap.resolve()) if a.endswith(".toml") else a
        try:
            load_airframe(target)
        except AirframeError as err:
            raise _fail(f"vehicle.airframe[{j}]", str(err)) from None
        resolved.append(target)
    airframes = tuple(resolved)

    wi = _table(doc, "wind", {"speed_m_s", "direction_deg", "gust_std_m_s", "gust_time_constant_s"})
    wind = _numbers(wi.get("speed_m_s", 0.0), "wind.speed_m_s", 0.0, 30.0)
    direction = wi.get("direction_deg", "random")
    if direction == "random":
        direction = None
    else:
        direction = _number(direction, "wind.direction_deg", -360.0, 360.0)
    gusts = _numbers(wi.get("gust_std_m_s", 0.0), "wind.gust_std_m_s", 0.0, 10.0)
    gust_tc = _number(wi.get("gust_time_constant_s", 2.0), "wind.gust_time_constant_s", 0.01, 1e3)

    se = _table(doc, "sensors", {"position_noise_std_m", "velocity_noise_std_m_s",
                                 "time_constant_s"})
    noise_tc = _number(se.get("time_constant_s", 0.2), "sensors.time_constant_s", 0.005, 100.0)
    pos_noise = _numbers(se.get("position_noise_std_m", 0.0), "sensors.position_noise_std_m",
                         0.0, 1.0)
    vel_noise = _numbers(se.get("velocity_noise_std_m_s", 0.0), "sensors.velocity_noise_std_m_s",
                         0.0, 5.0)

    if "sitl" in modes:
        noise = (("position_noise_std_m", pos_noise), ("velocity_noise_std_m_s", vel_noise))
        for key, vals in noise:
            if any(v > 0 for v in vals):
                raise _fail(
                    f"sensors.{key}",
                    "estimator noise is offline-only (the sitl vehicle reports its own state); "
                    "set it to 0 or run the noisy conditions in an offline campaign",
                )

    su = _table(doc, "success", {"max_tracking_error_m", "min_clearance_m", "max_final_error_m"})
    success = Success(
        _number(su.get("max_tracking_error_m", 0.5), "success.max_tracking_error_m", 0.0, 100.0),
        _number(su.get("min_clearance_m", 0.0), "success.min_clearance_m", -10.0, 10.0),
        _number(su.get("max_final_error_m", 0.25), "success.max_final_error_m", 0.0, 100.0),
    )
    si = _table(doc, "sitl", {"speed_factor", "loss", "timeout_s"})
    sitl = Sitl(
        _number(si.get("speed_factor", 4.0), "sitl.speed_factor", 0.1, 50.0),
        _number(si.get("loss", 0.0), "sitl.loss", 0.0, 0.5),
        _number(si.get("timeout_s", 120.0), "sitl.timeout_s", 1.0, 3600.0),
    )
    return Campaign(
        name=name,
        seed=seed,
        repetitions=reps,
        modes=modes,
        rate_hz=rate,
        maps=maps,
        start_goal=start_goal,
        planners=planners,
        waypoints=wps,
        model=model,
        objectives=objectives,
        speeds_m_s=speeds,
        airframes=airframes,
        wind_speeds_m_s=wind,
        wind_direction_deg=direction,
        gust_stds_m_s=gusts,
        gust_time_constant_s=gust_tc,
        position_noise_stds_m=pos_noise,
        velocity_noise_stds_m_s=vel_noise,
        noise_time_constant_s=noise_tc,
        success=success,
        sitl=sitl,
        source=source,
    )


def _check_objective_supported() -> tuple[str, ...]:
    """``trajectory.objective`` passes through to the generator only if it takes one; returns
    the values it accepts (empty: not declared as a ``Literal``, anything goes)."""
    import dataclasses
    import inspect
    import typing

    from mission.traj import TrajConfig, generate

    fields = {f.name for f in dataclasses.fields(TrajConfig)}
    if "objective" in inspect.signature(generate).parameters or "objective" in fields:
        import mission.traj.config as traj_config

        literal = getattr(traj_config, "Objective", None)
        return tuple(str(v) for v in typing.get_args(literal)) if literal is not None else ()
    raise _fail(
        "trajectory.objective",
        "this version of mission.traj.generate has no 'objective' (remove the key)",
    )


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign TOML file (``CampaignError`` with one line if unusable)."""
    p = Path(path)
    if not p.is_file():
        raise CampaignError(f"campaign file {str(p)!r} does not exist")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise CampaignError(f"campaign file {str(p)!r} is not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise CampaignError(f"campaign file {str(p)!r} is not UTF-8 text") from None
    return parse_campaign(doc, base=p.resolve().parent, source=str(p))
