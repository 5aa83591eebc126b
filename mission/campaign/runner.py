"""One campaign mission, start to finish, as a pure function of (campaign, mission index).

Offline mode: map -> start/goal -> plan (``mission.plan.pipeline.plan_on_map``, or the given
waypoints through ``mission.traj.generate``) -> track the trajectory with the LGVI vehicle
(``sim.vehicle.Vehicle.track``) under wind, gusts and sensor noise -> one row of metrics.

Randomness: mission ``i`` owns ``SeedSequence(campaign.seed, spawn_key=(i,))``; its children seed
(0) the random map, (1) the start/goal draw, (2) the wind direction, (3) the vehicle's gusts and
(4) the sensor noise. Nothing else is random, so a row depends only on (campaign, i), never on
the executor, the worker or the order missions run in.

Sensor noise offline: the vehicle's position loop (eq. 25) acts on ``x_est - x_ref`` only, so an
estimate ``x + n`` tracking ``x_ref`` is exactly the truth tracking ``x_ref - n``. The noise is
therefore subtracted from the reference; tracking errors are always measured against the
noise-free reference. ``n`` is an estimator's error, not raw sensor samples: smooth stationary
noise with the given standard deviation and correlation time (``sensors.time_constant_s``,
default 0.2 s; ``smooth_noise``). White or first-order noise would be differentiated twice by the
attitude reference (Omegadot_d) and is no estimate a flight stack would hand its controller.

Failsafe events offline are the campaign's monitors (there is no autopilot in the offline loop):
``geofence`` (the centre left the room), ``collision`` (the body touched an obstacle or wall),
``tracking`` (position error above ``success.max_tracking_error_m``).
"""

from __future__ import annotations

import functools
import math
import os
import socket
import time
from typing import Any, cast

import numpy as np

from mission.campaign.config import Campaign, Condition, MapSource
from mission.campaign.geometry import path_clearance
from mission.errors import MissionError
from sim.errors import SimError

#: Columns that measure wall time or say where a row ran; everything else is deterministic.
NONDETERMINISTIC_COLUMNS = (
    "plan_time_s",
    "generate_time_s",
    "simulate_time_s",
    "mission_time_s",
    "mission_cpu_s",
    "worker",
    "node_id",
)


def mission_seed_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """The seed sequence of mission ``index`` of a campaign with seed ``seed``."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


def condition_of(campaign: Campaign, index: int) -> tuple[Condition, int]:
    """(condition, repetition) of mission ``index`` (interleaved over conditions)."""
    conds = _conditions(campaign)
    return conds[index % len(conds)], index // len(conds)


@functools.lru_cache(maxsize=8)
def _conditions(campaign: Campaign) -> list[Condition]:
    return campaign.conditions


@functools.lru_cache(maxsize=32)
def _fixed_map(source: MapSource) -> Any:
    from mission.maps import indoor_map, load_map, random_map

    if source.kind == "scenario":
        return indoor_map()  # the one built-in map scenario (the waypoint set is "indoor" too)
    if source.kind == "file":
        return load_map(source.path)
    return random_map(int(source.random_seed or 0), size=source.size, density=source.density)


def _map_for(source: MapSource, ss: np.random.SeedSequence) -> tuple[Any, int | None]:
    if source.kind == "random" and source.random_seed is None:
        from mission.maps import random_map

        seed = int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))
        return random_map(seed, size=source.size, density=source.density), seed
    return _fixed_map(source), source.random_seed


@functools.lru_cache(maxsize=8)
def _free_cells(spec: Any) -> tuple[Any, Any, Any]:
    """(free cell indices, connected-component labels, free cell centres) of a map: the same
    for every mission on a fixed map, so computed once per map (a random map per mission is a
    new key each time)."""
    from mission.maps.grid import connected_components

    blocked = spec.blocked()
    free = np.argwhere(~blocked)
    out = (free, connected_components(blocked), np.asarray(spec.cell_center(free)))
    for arr in out:
        arr.flags.writeable = False  # shared by every mission on the map
    return out


def _draw_start_goal(spec: Any, min_sep_m: float, ss: np.random.SeedSequence) -> tuple[Any, Any]:
    """Two free, connected cell centres at least ``min_sep_m`` apart (seeded)."""
    rng = np.random.default_rng(ss)
    free, comp, centres = _free_cells(spec)
    if len(free) < 2:
        raise MissionError("the map has fewer than two free cells")
    for _ in range(50):
        i = int(rng.integers(len(free)))
        same = comp[tuple(free.T)] == comp[tuple(free[i])]
        far = same & (np.linalg.norm(centres - centres[i], axis=1) >= min_sep_m)
        idx = np.flatnonzero(far)
        if idx.size:
            j = int(idx[int(rng.integers(idx.size))])
            return centres[i].copy(), centres[j].copy()
    raise MissionError(
        f"no connected pair of free cells {min_sep_m:g} m apart; lower start_goal.min_separation_m"
    )


def _traj_config(campaign: Campaign, cond: Condition, mass_kg: float) -> Any:
    import dataclasses

    from mission.traj import Objective, TrajConfig

    cfg = TrajConfig(mass_kg=mass_kg, speed_m_s=cond.speed_m_s)
    if cond.objective is not None and "objective" in {f.name for f in dataclasses.fields(cfg)}:
        # config.py accepted only the values of the generator's ``Objective``.
        cfg = dataclasses.replace(cfg, objective=cast(Objective, cond.objective))
    return cfg


def _generate(waypoints: Any, cfg: Any, objective: str | None) -> Any:
    import dataclasses
    import inspect

    from mission.traj import Objective, generate

    if objective is not None and "objective" not in {f.name for f in dataclasses.fields(cfg)}:
        if "objective" in inspect.signature(generate).parameters:
            return generate(waypoints, cfg, objective=cast(Objective, objective))
    return generate(waypoints, cfg)


def _wind_vector(speed: float, direction_deg: float) -> tuple[float, float, float]:
    """Wind *from* ``direction_deg`` (meteorological, clockwise from north) -> NED velocity."""
    th = math.radians(direction_deg)
    return (-speed * math.cos(th), -speed * math.sin(th), 0.0)


def _base_row(campaign: Campaign, index: int, cond: Condition, rep: int) -> dict[str, Any]:
    return {
        "index": index,
        "condition_id": cond.index,
        "condition": cond.label(),
        "repetition": rep,
        "campaign_seed": campaign.seed,
        "mode": cond.mode,
        "map": cond.map.label,
        "map_kind": cond.map.kind,
        "map_seed": None,
        "map_size": cond.map.size if cond.map.kind == "random" else None,
        "map_density": cond.map.density if cond.map.kind == "random" else None,
        "planner": cond.planner,
        "planner_used": None,
        "fallback_reason": None,
        "objective": cond.objective,
        "speed_m_s": cond.speed_m_s,
        "airframe": cond.airframe,
        "rate_hz": campaign.rate_hz,
        "wind_speed_m_s": cond.wind_speed_m_s,
        "wind_direction_deg": None,
        "wind_n_m_s": None,
        "wind_e_m_s": None,
        "gust_std_m_s": cond.gust_std_m_s,
        "gust_time_constant_s": campaign.gust_time_constant_s,
        "position_noise_std_m": cond.position_noise_std_m,
        "velocity_noise_std_m_s": cond.velocity_noise_std_m_s,
        "vehicle_seed": None,
        "noise_seed": None,
        "start_n_m": None,
        "start_e_m": None,
        "start_d_m": None,
        "goal_n_m": None,
        "goal_e_m": None,
        "goal_d_m": None,
        "n_waypoints": None,
        "success": False,
        "failure_reason": None,
        "failsafe_events": 0,
        "failsafe_kinds": "",
        "min_clearance_m": None,
        "min_obstacle_distance_m": None,
        "min_wall_distance_m": None,
        "nearest_geometry": None,
        "tracking_rms_m": None,
        "tracking_max_m": None,
        "final_error_m": None,
        "peak_thrust_n": None,
        "planned_peak_thrust_n": None,
        "energy_n2_s": None,
        "impulse_n_s": None,
        "flight_time_s": None,
        "plan_time_s": None,
        "generate_time_s": None,
        "simulate_time_s": None,
        "mission_time_s": None,
        "mission_cpu_s": None,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "node_id": None,
    }


def run_mission(campaign: Campaign, index: int, node_id: str | None = None) -> dict[str, Any]:
    """Fly mission ``index`` of ``campaign`` and return its row (never raises for mission errors).

    A mission that cannot be planned or flown is a row with ``success = False`` and the reason.
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    cond, rep = condition_of(campaign, index)
    row = _base_row(campaign, index, cond, rep)
    row["node_id"] = node_id if node_id is not None else f"local:{socket.gethostname()}"
    ss_map, ss_sg, ss_wind, ss_vehicle, ss_noise = mission_seed_sequence(
        campaign.seed, index
    ).spawn(5)
    try:
        _offline(campaign, cond, row, ss_map, ss_sg, ss_wind, ss_vehicle, ss_noise)
    except (MissionError, SimError) as err:  # one failed row, not a dead campaign
        row["success"] = False
        row["failure_reason"] = row["failure_reason"] or f"{type(err).__name__}: {err}"
    except Exception as err:  # a bug met by one draw in thousands: keep it, keep going
        row["success"] = False
        first = str(err).splitlines()[0] if str(err) else ""
        row["failure_reason"] = f"internal error: {type(err).__name__}: {first}"
    row["mission_time_s"] = time.perf_counter() - t_start
    row["mission_cpu_s"] = time.process_time() - cpu_start
    return row


def _offline(
    campaign: Campaign,
    cond: Condition,
    row: dict[str, Any],
    ss_map: np.random.SeedSequence,
    ss_sg: np.random.SeedSequence,
    ss_wind: np.random.SeedSequence,
    ss_vehicle: np.random.SeedSequence,
    ss_noise: np.random.SeedSequence,
) -> None:
    from mission.errors import InputError, PlanningError
    from mission.types import Waypoints
    from sim.airframes import load_airframe
    from sim.vehicle import Vehicle
    from sim.vehicle_types import Disturbances

    airframe = load_airframe(cond.airframe)
    direction = campaign.wind_direction_deg
    if direction is None:
        direction = float(np.random.default_rng(ss_wind).uniform(0.0, 360.0))
    wind = _wind_vector(cond.wind_speed_m_s, direction)
    row["wind_direction_deg"] = direction
    row["wind_n_m_s"], row["wind_e_m_s"] = wind[0], wind[1]
    vehicle_seed = int(ss_vehicle.generate_state(1, np.uint32)[0])
    row["vehicle_seed"] = vehicle_seed
    row["noise_seed"] = int(ss_noise.generate_state(1, np.uint32)[0])

    spec, map_seed = _map_for(cond.map, ss_map)
    row["map_seed"] = map_seed
    if campaign.start_goal.draw == "random":
        start, goal = _draw_start_goal(spec, campaign.start_goal.min_separation_m, ss_sg)
    else:
        if spec.start_ned_m is None or spec.goal_ned_m is None:
            raise InputError(
                f"map {cond.map.label} has no start/goal; set [start_goal] draw = \"random\""
            )
        start, goal = np.asarray(spec.start_ned_m), np.asarray(spec.goal_ned_m)
    if cond.planner == "waypoints":
        start, goal = np.asarray(campaign.waypoints[0]), np.asarray(campaign.waypoints[-1])
    row["start_n_m"], row["start_e_m"], row["start_d_m"] = (float(v) for v in start)
    row["goal_n_m"], row["goal_e_m"], row["goal_d_m"] = (float(v) for v in goal)

    cfg = _traj_config(campaign, cond, airframe.mass_kg)
    t0 = time.perf_counter()
    try:
        if cond.planner == "waypoints":
            result = _generate(
                Waypoints(np.asarray(campaign.waypoints, dtype=np.float64)), cfg, cond.objective
            )
            row["planner_used"] = "waypoints"
            row["n_waypoints"] = len(campaign.waypoints)
            row["plan_time_s"] = time.perf_counter() - t0
        else:
            from mission.plan.pipeline import plan_on_map

            plan = plan_on_map(
                spec, start, goal, cond.planner, model_path=campaign.model, traj_config=cfg
            )
            result = plan.result
            row["planner_used"] = plan.planner
            row["fallback_reason"] = plan.fallback_reason
            row["n_waypoints"] = len(plan.waypoints)
            row["plan_time_s"] = plan.latency_s
    except (InputError, PlanningError) as err:
        row["plan_time_s"] = time.perf_counter() - t0
        row["failure_reason"] = f"planning: {err}"
        raise
    row["generate_time_s"] = float(result.compute_time_s)
    traj = result.trajectory
    row["planned_peak_thrust_n"] = float(np.max(traj.thrust_newton))
    if cond.mode == "sitl":
        from mission.campaign.sitl import fly_sitl

        t1 = time.perf_counter()
        fly_sitl(campaign, cond, row, spec, traj, goal, wind, vehicle_seed)
        row["simulate_time_s"] = time.perf_counter() - t1
        return

    t1 = time.perf_counter()
    dist = Disturbances(
        wind_ned_m_s=wind,
        gust_std_m_s=cond.gust_std_m_s,
        gust_time_constant_s=campaign.gust_time_constant_s,
    )
    vehicle = Vehicle(airframe, campaign.rate_hz, dist, seed=vehicle_seed, gravity_m_s2=9.81)
    h = 1.0 / campaign.rate_hz
    n = math.floor((traj.t_s[-1] - traj.t_s[0]) / h + 1e-9)
    tk = traj.t_s[0] + h * np.arange(n + 1)

    def at(arr: Any, times: Any) -> Any:
        return np.stack([np.interp(times, traj.t_s, arr[:, i]) for i in range(3)], axis=1)

    ref_p = at(traj.position_ned_m, tk)
    ref_v = at(traj.velocity_ned_m_s, tk)
    ref_a = at(traj.acceleration_ned_m_s2, tk)
    yaw = np.interp(tk, traj.t_s, traj.yaw_rad) if traj.yaw_rad.size == traj.t_s.size else None
    cmd_p, cmd_v = ref_p, ref_v
    if cond.position_noise_std_m > 0.0 or cond.velocity_noise_std_m_s > 0.0:
        noise = smooth_noise(
            np.random.default_rng(ss_noise), (2, tk.size, 3), h, campaign.noise_time_constant_s
        )
        # The estimate x + n tracking x_ref is the truth tracking x_ref - n (module docstring).
        cmd_p = ref_p - cond.position_noise_std_m * noise[0]
        cmd_v = ref_v - cond.velocity_noise_std_m_s * noise[1]
        cmd_p[0], cmd_v[0] = ref_p[0], ref_v[0]  # the vehicle starts at rest on the true start
    res = vehicle.track(tk, cmd_p, cmd_v, ref_a, yaw)
    row["simulate_time_s"] = time.perf_counter() - t1

    flown = np.vstack([ref_p[:1], res.position_ned_m])
    pos_err = np.linalg.norm(res.position_ned_m - ref_p[1:], axis=1)
    dt = np.diff(res.t_s, prepend=tk[0])
    row["tracking_rms_m"] = float(np.sqrt(np.mean(pos_err**2)))
    row["tracking_max_m"] = float(np.max(pos_err))
    row["final_error_m"] = float(np.linalg.norm(res.position_ned_m[-1] - goal))
    row["peak_thrust_n"] = float(np.max(res.thrust_newton))
    row["energy_n2_s"] = float(np.sum(res.thrust_newton**2 * dt))
    row["impulse_n_s"] = float(np.sum(res.thrust_newton * dt))
    row["flight_time_s"] = float(res.t_s[-1] - tk[0])

    judge(campaign, row, spec, flown)


def judge(
    campaign: Campaign,
    row: dict[str, Any],
    spec: Any,
    flown: np.ndarray,
    extra_events: tuple[str, ...] = (),
) -> None:
    """Clearance of the flown path, the monitors (failsafe events) and the outcome of a row."""
    clr = path_clearance(spec, flown)
    row["min_clearance_m"] = clr.body_m
    row["min_obstacle_distance_m"] = clr.obstacle_m if math.isfinite(clr.obstacle_m) else None
    row["min_wall_distance_m"] = clr.wall_m
    row["nearest_geometry"] = clr.nearest

    events = list(extra_events)
    if clr.wall_m < 0.0:
        events.append("geofence")
    if clr.body_m < 0.0:
        events.append("collision")
    if row["tracking_max_m"] > campaign.success.max_tracking_error_m:
        events.append("tracking")
    row["failsafe_events"] = len(events)
    row["failsafe_kinds"] = ",".join(events)
    s = campaign.success
    if clr.body_m < s.min_clearance_m:
        row["failure_reason"] = (
            f"clearance {clr.body_m:.3f} m to {clr.nearest} below {s.min_clearance_m:g} m"
        )
    elif row["tracking_max_m"] > s.max_tracking_error_m:
        row["failure_reason"] = (
            f"tracking error {row['tracking_max_m']:.3f} m above {s.max_tracking_error_m:g} m"
        )
    elif row["final_error_m"] > s.max_final_error_m:
        row["failure_reason"] = (
            f"final error {row['final_error_m']:.3f} m above {s.max_final_error_m:g} m"
        )
    row["success"] = row["failure_reason"] is None


def smooth_noise(
    rng: np.random.Generator, shape: tuple[int, int, int], h: float, tau: float
) -> np.ndarray:
    """Unit-variance, stationary, smooth random noise along axis 1 (correlation time ~ ``tau``).

    White noise through three cascaded first-order lags ``a = exp(-h / (tau / 3))``: a process
    twice differentiable in effect, like an estimator's error (a first-order Gauss-Markov process
    has a white derivative, which the attitude reference differentiates again). Scaled by the
    filter's exact stationary gain ``sqrt(sum g_k^2)`` and started stationary (warm-up dropped).
    """
    from scipy.signal import lfilter

    a = math.exp(-h / (tau / 3.0))
    b_poly = [(1.0 - a) ** 3]
    a_poly = np.convolve(np.convolve([1.0, -a], [1.0, -a]), [1.0, -a])
    warm = math.ceil(10.0 * tau / h)
    impulse = np.zeros(warm * 4 + 16)
    impulse[0] = 1.0
    gain = float(np.sqrt(np.sum(lfilter(b_poly, a_poly, impulse) ** 2)))
    w = rng.standard_normal((shape[0], shape[1] + warm, shape[2]))
    out = lfilter(b_poly, a_poly, w, axis=1)[:, warm:] / gain
    return np.asarray(out)


def warm_worker(campaign: Campaign | None = None) -> None:
    """Per-process one-offs before the first mission: numba caches, and torch + the DQN model
    if the campaign plans with it (seconds, once per worker, never inside a mission's timing)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from mission.traj.riccati import warm_up

    warm_up()
    import scipy.signal  # noqa: F401  (smooth_noise; ~1 s of imports, once per process)

    from sim.vehicle import Vehicle

    # The compiled closed loop loads from numba's cache on its first call (a few hundred ms).
    Vehicle("x500").track([0.0, 0.01], np.zeros((2, 3)) - [0.0, 0.0, 1.0])
    if campaign is not None and "dqn" in campaign.planners:
        from mission.plan.pipeline import load_planner_model

        load_planner_model(campaign.model)
    if campaign is not None:
        # Whatever else is lazy on a first mission (numba cache loads, imports; measured ~2 s of
        # CPU per worker after main's planner/trajectory changes) is paid here, not inside the
        # first timed mission: one untimed offline mission per planner, its row thrown away
        # (rows are pure functions of (campaign, index), so nothing recorded changes).
        seen: set[str] = set()
        for i, cond in enumerate(campaign.conditions):
            if cond.mode == "offline" and cond.planner not in seen:
                seen.add(cond.planner)
                run_mission(campaign, i)


def warm_process() -> None:
    """Campaign-independent one-offs: the compiled kernels of an offline mission, loaded by
    flying one untimed A* mission of the shipped example campaign (its row thrown away).

    Run in the pool's forkserver (``mission.campaign.preload``) so forked workers start warm;
    never raises (a failed warm-up only means each worker warms itself).
    """
    import dataclasses
    from pathlib import Path

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        from mission.campaign.config import load_campaign
        from mission.traj.riccati import warm_up
        from sim.vehicle import Vehicle

        warm_up()
        Vehicle("x500").track([0.0, 0.01], np.zeros((2, 3)) - [0.0, 0.0, 1.0])
        example = Path(__file__).resolve().parents[1] / "data/campaigns/indoor_wind.toml"
        campaign = dataclasses.replace(load_campaign(example), planners=("astar",))
        run_mission(campaign, 0)
    except Exception:  # an optimisation only: the workers warm themselves
        return
