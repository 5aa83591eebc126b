"""The vehicle's MAVLink endpoint: a PX4-like quadrotor on UDP (``uavmission sim``).

Threads (so that I/O never stalls the physics and the physics never stalls I/O):

* **physics** — steps :class:`sim.vehicle.Vehicle` at ``rate_hz``, paced to wall clock ×
  ``speed``; every ``rate_hz / nav_rate_hz`` steps it runs the commander and the navigator and
  publishes an immutable :class:`Snapshot` for the emitters. It never touches a socket.
* **io** — waits on the link sockets; decodes datagrams (``links.codec``), dispatches each
  message to its handler (one per inbound message type), runs the mission protocol's retry
  timer, and the emitters (one per stream, each with its own interval per link). Events from
  the physics thread (STATUSTEXT, mode changes, mission progress) reach it through bounded
  deques.

Both hold one lock only for short, bounded work (a handler, a physics step).

Protocol behaviour follows ``shared/VEHICLE_PROTOCOL.md`` (what MAVSDK expects), checked against
PX4: identity 1/1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4 custom modes, heartbeat at 1 Hz and
on every mode or arming change, exactly one COMMAND_ACK per command message, ACK at acceptance,
unknown commands UNSUPPORTED, bytewise INT32 parameters, the INT mission protocol, offboard
setpoints per type_mask.
"""

from __future__ import annotations

import contextlib
import math
import select
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from links.codec import MavlinkCodec, decode_param_value, encode_param_value, mavlink
from links.geo import PX4_SITL_HOME, GeoOrigin, geodetic_to_ned, ned_to_geodetic
from links.messages import FlightMode, Setpoint
from links.transport import UdpEndpoint
from sim.battery import Battery
from sim.commander import (
    FORCE_MAGIC,
    Commander,
    Conditions,
    EventKind,
    LandedState,
    Result,
    Severity,
)
from sim.errors import SimError
from sim.flight_tasks import NavContext
from sim.geofence import Zone, breached, zones_from_items
from sim.mission_exec import (
    MissionItem,
    MissionProtocol,
    MissionState,
    Out,
    OutAck,
    OutCount,
    OutItem,
    OutRequest,
)
from sim.navigator import Navigator, extrapolate_pva
from sim.params import INT32, ParamTable
from sim.pathgen import PathGenerator

FloatArray = NDArray[np.float64]
M = mavlink

#: Capabilities MAVSDK checks (MISSION_INT among them) — VEHICLE_PROTOCOL.md §2.
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
#: PX4 version encoding major<<24 | minor<<16 | patch<<8 | type (255 = release): v1.15.0.
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)

#: Default stream rates in Hz per message (PX4 SITL's onboard-link magnitudes); 0 = off.
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 2.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 20.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 30.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 1.0,
    "ALTITUDE": 10.0,
    "VFR_HUD": 4.0,
    "MISSION_CURRENT": 1.0,
}
#: Messages REQUEST_MESSAGE can produce besides the streams.
ON_REQUEST = ("AUTOPILOT_VERSION", "HOME_POSITION", "MISSION_CURRENT")
_MSG_IDS: dict[str, int] = {
    name: getattr(M, f"MAVLINK_MSG_ID_{name}")
    for name in (*DEFAULT_RATES_HZ, *ON_REQUEST)
    if hasattr(M, f"MAVLINK_MSG_ID_{name}")
}
_MSG_NAMES = {v: k for k, v in _MSG_IDS.items()}

# SET_POSITION_TARGET type_mask bits.
_IGNORE_POS = (1, 2, 4)
_IGNORE_VEL = (8, 16, 32)
_IGNORE_ACC = (64, 128, 256)
_FORCE = 512
_IGNORE_YAW = 1024
_IGNORE_YAW_RATE = 2048


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """Everything ``uavmission sim`` can set.

    ``links`` are connection URLs (``links.transport``): by default the PX4 SITL pair, the API
    link to 14540 and the ground-station link to 14550; each is one bound socket that answers
    whoever talks to it.
    """

    links: tuple[str, ...] = ("127.0.0.1:14540", "127.0.0.1:14550")
    home: GeoOrigin = PX4_SITL_HOME
    airframe: str = "x500"
    rate_hz: float = 500.0
    speed: float = 1.0
    nav_rate_hz: float = 100.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    signing_key: bytes | None = None
    system_id: int = 1
    seed: int = 0
    truth_rate_hz: float = 50.0
    #: Where the vehicle stands at start (local NED, on the ground plane z = 0) and its heading.
    start_position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and 0.01 <= self.speed <= 100.0):
            raise SimError(f"--speed must be within [0.01, 100], got {self.speed}")
        if not (math.isfinite(self.rate_hz) and 50.0 <= self.rate_hz <= 5000.0):
            raise SimError(f"--rate must be within [50, 5000] Hz, got {self.rate_hz}")
        if not self.links:
            raise SimError("at least one link (--udp or --gcs) is needed")
        if not all(math.isfinite(v) and abs(v) < 1e5 for v in self.start_position_ned_m):
            raise SimError("the start position must be finite NED metres within 100 km")


@dataclass(frozen=True, slots=True)
class Snapshot:
    """The vehicle as the emitters see it (published by the physics thread, immutable)."""

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray
    attitude_q_wxyz: FloatArray
    angular_velocity_frd_rad_s: FloatArray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_newton: float
    thrust_fraction: float
    landed: bool
    landed_state: LandedState
    armed: bool
    mode: FlightMode
    failsafe: bool
    battery_voltage_v: float
    battery_cell_v: float
    battery_cells: int
    battery_current_a: float
    battery_consumed_mah: float
    battery_fraction: float
    battery_time_remaining_s: float
    home_ned_m: FloatArray
    setpoint_position_ned_m: FloatArray | None
    mission_seq: int
    mission_total: int
    mission_state: MissionState
    prearm_ok: bool


@dataclass(frozen=True, slots=True)
class TruthSample:
    """One ground-truth sample for ``--log`` (``/uav/state``)."""

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    attitude_q_wxyz: FloatArray
    mode: str
    armed: bool
    thrust_newton: float
    battery_remaining_pct: float
    setpoint_position_ned_m: FloatArray | None
    geodetic: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class _Cmd:
    """COMMAND_LONG and COMMAND_INT in one shape (x/y as degrees for both)."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float
    p6: float
    p7: float
    frame: int
    is_int: bool


@dataclass(slots=True)
class _Link:
    name: str
    endpoint: UdpEndpoint
    codec: MavlinkCodec
    interval_s: dict[str, float] = field(default_factory=dict)
    next_due_s: dict[str, float] = field(default_factory=dict)
    last_sent_t_s: dict[str, float] = field(default_factory=dict)
    last_heartbeat_wall_s: float = -1e9


def _euler_from_q(q: FloatArray) -> tuple[float, float, float]:
    """ZYX roll, pitch, yaw of a unit quaternion wxyz (FRD body in NED)."""
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _finite(x: float, default: float) -> float:
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else default


def _clamp_int(x: float, lo: int, hi: int) -> int:
    """Round and saturate into a MAVLink integer field (NaN -> 0: never raise in an emitter)."""
    if not math.isfinite(x):
        return 0 if math.isnan(x) else (hi if x > 0 else lo)
    return int(max(lo, min(hi, round(x))))


def _i32(x: float) -> int:
    return _clamp_int(x, -2147483647, 2147483647)


def _i16(x: float) -> int:
    return _clamp_int(x, -32767, 32767)


def _u16(x: float) -> int:
    return _clamp_int(x, 0, 65534)


class Autopilot:
    """The simulated PX4 vehicle with its MAVLink links.

    Parameters
    ----------
    config
        Links, home, airframe, rates, speed, wind, signing.
    path_generator
        Smooth-path generator injected by the composition root (None: built-in profile).
    truth_sink
        Called on the io thread with each :class:`TruthSample` (``--log``).
    vehicle_factory
        Builds the physics model; default ``sim.vehicle.Vehicle``.
    """

    def __init__(
        self,
        config: AutopilotConfig | None = None,
        *,
        path_generator: PathGenerator | None = None,
        truth_sink: Callable[[TruthSample], None] | None = None,
        vehicle_factory: Callable[..., Any] | None = None,
    ) -> None:
        self.config = cfg = config or AutopilotConfig()
        self.params = ParamTable()
        self.params.set("MAV_SYS_ID", cfg.system_id)
        self.system_id = cfg.system_id
        self.origin = cfg.home
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._truth_sink = truth_sink
        self._vehicle_factory = vehicle_factory or self._default_vehicle_factory
        # Compile (or load from numba's cache) the physics kernel before anything is timed.
        warm = self._make_vehicle((0.0, 0.0, -5.0), 0.0)
        warm.step(Setpoint.hold(np.array([0.0, 0.0, -5.0]), 0.0))
        start = tuple(float(v) for v in cfg.start_position_ned_m)
        self.vehicle = self._make_vehicle(start, float(cfg.start_yaw_rad))
        self.dt_s = float(self.vehicle.dt_s)
        self.commander = Commander(self.params)
        self.navigator = Navigator(self.commander, self.origin, path_generator)
        self.navigator.set_home(np.array(start))
        p = self.params
        self.battery = Battery(
            p.real("BAT1_CAPACITY"),
            int(p.get("BAT1_N_CELLS")),
            p.real("BAT1_V_CHARGED"),
            p.real("BAT1_V_EMPTY"),
        )
        self.mission = MissionProtocol(self._on_mission_changed)
        self._fence: list[Zone] = []
        self._outbox: list[tuple[_Link, Any, tuple[str, int] | None]] | None = None
        self._was_landed = True
        self._mission_state_seen = MissionState.NO_MISSION
        self._fence_breached = False
        self._links: list[_Link] = []
        self._statustext: deque[tuple[int, str]] = deque(maxlen=64)
        self._mission_reached: deque[int] = deque(maxlen=64)
        self._truth: deque[TruthSample] = deque(maxlen=1024)
        self._urgent: deque[str] = deque(maxlen=64)
        self._gains_dirty = False
        self._sp_vec = np.full(11, math.nan)
        self._sp_base_t_s = 0.0
        self._sp_extrapolate = False
        self._sp_ext_jerk = np.zeros(3)
        self._sp_ext_jerk_s = 0.0
        self._sp_ext_max_s = math.inf
        self._motors_on = False
        self._step_count = 0
        self._nav_every = max(1, round(cfg.rate_hz / cfg.nav_rate_hz))
        self._truth_every = max(1, round(cfg.rate_hz / cfg.truth_rate_hz))
        self._landed_state = LandedState.ON_GROUND
        self._last_mode = self.commander.mode
        self._last_armed = False
        self._last_mission_seq = -1
        self._last_mission_state = MissionState.NO_MISSION
        self.counters: dict[str, int] = {
            "handled": 0,
            "handler_errors": 0,
            "other_target": 0,
            "commands": 0,
            "acks": 0,
            "physics_steps": 0,
            "physics_late_steps": 0,
            "physics_resyncs": 0,
            "physics_errors": 0,
            "nav_errors": 0,
            "geofence_breaches": 0,
            "io_errors": 0,
        }
        self.last_handler_error: str = ""
        self._speed = cfg.speed
        self._wall0 = time.monotonic()
        self._state = self.vehicle.state
        self._sim_t = self._state.t_s
        self._snap = self._make_snapshot()
        #: Recent navigator-rate snapshots: a stream slot that the io thread reaches late is
        #: still sent with the sample of its own time (PX4 streams publish each estimate).
        self._snaps: deque[Snapshot] = deque([self._snap], maxlen=64)
        self._handlers: dict[str, Callable[[Any, _Link, tuple[str, int]], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "PING": self._on_ping,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item_int,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request_int,
            "MISSION_REQUEST": self._on_mission_request_int,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target_global_int,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
        }
        self._commands: dict[int, Callable[[_Cmd, Any], Result]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            M.MAV_CMD_DO_FLIGHTTERMINATION: self._cmd_flight_termination,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            M.MAV_CMD_MISSION_START: self._cmd_mission_start,
            M.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            M.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
        }

    # ================================================================== construction
    def _default_vehicle_factory(
        self, position_ned_m: tuple[float, float, float], yaw_rad: float
    ) -> Any:
        from sim.airframes import load_airframe
        from sim.control.gains import ControllerGains
        from sim.vehicle import Disturbances, Vehicle

        cfg = self.config
        airframe = load_airframe(cfg.airframe)
        dist = None
        if any(w != 0.0 for w in cfg.wind_ned_m_s) or cfg.gust_std_m_s > 0.0:
            dist = Disturbances(wind_ned_m_s=cfg.wind_ned_m_s, gust_std_m_s=cfg.gust_std_m_s)
        g0 = ControllerGains.for_airframe(airframe)
        m = airframe.mass_kg
        gains = g0
        with contextlib.suppress(Exception):
            from dataclasses import replace

            # Gains are clamped to their documented range (PX4 accepts any value on the wire).
            sp, sv = self.params.spec("SIM_POS_P"), self.params.spec("SIM_VEL_P")
            kp = min(max(self.params.real("SIM_POS_P"), sp.min_value), sp.max_value) * m
            kv = min(max(self.params.real("SIM_VEL_P"), sv.min_value), sv.max_value) * m
            gains = replace(g0, position_gain_n_m=(kp,) * 3, velocity_gain_n_s_m=(kv,) * 3)
        return Vehicle(
            airframe,
            rate_hz=cfg.rate_hz,
            disturbances=dist,
            seed=cfg.seed,
            position_ned_m=position_ned_m,
            yaw_rad=yaw_rad,
            gains=gains,
        )

    def _make_vehicle(self, position_ned_m: tuple[float, float, float], yaw_rad: float) -> Any:
        return self._vehicle_factory(position_ned_m, yaw_rad)

    def add_link(self, url: str, *, bind: str | None = None) -> _Link:
        """Open one more link (before :meth:`start`, or at any time)."""
        ep = UdpEndpoint.open(url, bind=bind)
        codec = MavlinkCodec(self.system_id, 1, signing_key=self.config.signing_key)
        link = _Link(url, ep, codec)
        for name, hz in DEFAULT_RATES_HZ.items():
            link.interval_s[name] = 1.0 / hz if hz > 0 else math.inf
            link.next_due_s[name] = 0.0
        with self._lock:
            self._links.append(link)
        return link

    @property
    def links(self) -> list[_Link]:
        return list(self._links)

    # ================================================================== lifecycle
    def start(self) -> None:
        """Open the configured links (if not yet) and start the physics and io threads."""
        if not self._links:
            for url in self.config.links:
                self.add_link(url)
        self._stop.clear()
        self._wall0 = time.monotonic() - self._sim_t / self._speed
        for target, name in ((self._physics_loop, "physics"), (self._io_loop, "mavlink-io")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Stop the threads and close the sockets (idempotent)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        self._drain_truth()
        for link in self._links:
            link.endpoint.close()

    def __enter__(self) -> Autopilot:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> dict[str, Any]:
        """Counters: handled messages, handler errors, physics timing, per-link codec stats."""
        out: dict[str, Any] = dict(self.counters)
        out["sim_time_s"] = self._sim_t
        out["mission_uploads"] = self.mission.completed
        out["mission_uploads_dropped"] = self.mission.dropped
        out["links"] = {
            link.name: {
                **link.codec.stats.as_dict(),
                "sent": link.endpoint.sent,
                "send_errors": link.endpoint.send_errors,
                "local": "{}:{}".format(*link.endpoint.local_address),
            }
            for link in self._links
        }
        return out

    # ================================================================== physics thread
    def _physics_loop(self) -> None:
        h = self.dt_s
        while not self._stop.is_set():
            now = time.monotonic()
            target_t = (now - self._wall0) * self._speed
            n = 0
            while self._sim_t + 0.5 * h < target_t and n < 200:
                try:
                    self.step_physics()
                except Exception as err:  # never let the physics thread die silently
                    self.counters["physics_errors"] += 1
                    self.last_handler_error = f"physics: {type(err).__name__}: {err}"
                    self._stop.wait(0.01)
                    break
                n += 1
            behind_s = target_t - self._sim_t
            if behind_s > 2.0 * h:
                self.counters["physics_late_steps"] += 1
            if behind_s > 0.25 * self._speed:
                # Cannot keep up: drop the debt instead of running faster than real time later.
                self.counters["physics_resyncs"] += 1
                self._wall0 = time.monotonic() - self._sim_t / self._speed
            next_wall = self._wall0 + (self._sim_t + h) / self._speed
            delay = next_wall - time.monotonic()
            if delay > 0:
                self._stop.wait(min(delay, 0.01))

    def step_physics(self) -> None:
        """One physics step (and, every ``nav_every`` steps, commander + navigator)."""
        with self._lock:
            if self._step_count % self._nav_every == 0:
                # The full state (fresh arrays) only at the navigator rate: reading it every
                # step made garbage whose collection stalled the loop.
                self._state = self.vehicle.state
                self._sim_t = self._state.t_s
                try:
                    self._nav_update()
                except (ValueError, ArithmeticError, IndexError) as err:
                    # A bug or an unforeseen input must not stop the physics: hold here.
                    self.counters["nav_errors"] += 1
                    self.last_handler_error = f"navigator: {type(err).__name__}: {err}"
                    self._nav_fallback_hold()
            sp = self._sp_vec
            if self._sp_extrapolate:
                # Between navigator updates, carry the setpoint along its own feed-forward
                # (p + v tau + a tau^2 / 2, v + a tau): a held setpoint makes R_d jump at every
                # update, and the differenced Omega_d spike (sim.navigator module docstring).
                sp = sp.copy()
                tau = min(self._sim_t - self._sp_base_t_s, self._sp_ext_max_s)
                sp[0:3], sp[3:6], sp[6:9] = extrapolate_pva(
                    sp[0:3], sp[3:6], sp[6:9], self._sp_ext_jerk, tau, self._sp_ext_jerk_s
                )
            try:
                self.vehicle.step_vector(sp, self._motors_on)
                self._sim_t += self.dt_s
            except SimError as err:
                self._physics_failure(err)
                self._state = self.vehicle.state
                self._sim_t = self._state.t_s
            self._step_count += 1
            self.counters["physics_steps"] += 1
            if self._step_count % self._truth_every == 0 and self._truth_sink is not None:
                self._state = self.vehicle.state
                self._truth.append(self._truth_sample())

    def _check_geofence(self, t_s: float) -> None:
        """PX4 geofence: on a breach (once per excursion) warn and run GF_ACTION."""
        s = self._state
        p = self.params
        if not self.commander.armed or s.landed:
            self._fence_breached = False
            return
        why = breached(
            self._fence,
            s.position_ned_m,
            self.navigator.home_ned_m,
            p.real("GF_MAX_HOR_DIST"),
            p.real("GF_MAX_VER_DIST"),
        )
        if why is None:
            self._fence_breached = False
            return
        if self._fence_breached:
            return
        self._fence_breached = True
        self.counters["geofence_breaches"] += 1
        self._statustext.append((Severity.CRITICAL, f"Geofence breached: {why}"))
        action = int(p.get("GF_ACTION"))
        target = {2: FlightMode.HOLD, 3: FlightMode.RTL, 5: FlightMode.LAND}.get(action)
        if target is not None:
            if target is self.commander.mode:
                self.navigator.reset_mode_task()  # e.g. a reposition in HOLD: stop here
            self.commander.force_mode(target, t_s)
        elif action == 4:
            self.commander.request_disarm(Conditions(landed=False), t_s, force=True)

    def _nav_fallback_hold(self) -> None:
        s = self._state
        if self.commander.armed and not s.landed:
            _, _, yaw = _euler_from_q(s.attitude_q_wxyz)
            self._sp_vec = self.vehicle.setpoint_vector(Setpoint.hold(s.position_ned_m, yaw))
            self._motors_on = True
            self._sp_extrapolate = False
            self.commander.force_mode(FlightMode.HOLD, s.t_s)

    def _physics_failure(self, err: Exception) -> None:
        self.counters["physics_errors"] += 1
        s = self._state
        self.vehicle = self._make_vehicle(
            (float(s.position_ned_m[0]), float(s.position_ned_m[1]), 0.0), 0.0
        )
        self._statustext.append((Severity.EMERGENCY, f"Physics failure: {err}"[:50]))
        self.commander.request_disarm(Conditions(landed=True), s.t_s, force=True)

    def _conditions(self, t_s: float) -> Conditions:
        return Conditions(
            landed=self._state.landed,
            home_valid=self.navigator.home_valid,
            global_position_valid=True,
            mission_valid=self.navigator.executor.valid,
            offboard_signal=self.navigator.offboard_signal(t_s),
            battery_fraction=self.battery.remaining_fraction,
        )

    def _nav_update(self) -> None:
        s = self._state
        t = s.t_s
        _, _, yaw = _euler_from_q(s.attitude_q_wxyz)
        cond = self._conditions(t)
        self.commander.update(cond, t)
        self._check_geofence(t)
        ctx = NavContext(
            t,
            s.position_ned_m,
            s.velocity_ned_m_s,
            yaw,
            s.landed,
            self.commander.armed,
            self.params,
        )
        out = self.navigator.update(ctx)
        sp = out.setpoint
        armed = self.commander.armed
        if sp is None or not armed:
            self._motors_on = False
            self._sp_vec = np.full(11, math.nan)
            self._sp_extrapolate = False
            if not armed and s.landed and self._gains_dirty:
                self._gains_dirty = False
                self.vehicle = self._make_vehicle(
                    (
                        float(s.position_ned_m[0]),
                        float(s.position_ned_m[1]),
                        float(s.position_ned_m[2]),
                    ),
                    yaw,
                )
        else:
            try:
                self._sp_vec = self.vehicle.setpoint_vector(sp)
                self._motors_on = True
            except SimError:
                # A client setpoint that commands nothing on some axis: hold instead.
                self._sp_vec = self.vehicle.setpoint_vector(Setpoint.hold(s.position_ned_m, yaw))
                self._motors_on = True
            self._sp_base_t_s = t
            v = self._sp_vec[3:6]
            a = self._sp_vec[6:9]
            self._sp_ext_jerk = np.zeros(3)
            self._sp_ext_jerk_s = 0.0
            self._sp_ext_max_s = math.inf
            period = 0.0
            if self.commander.mode is FlightMode.OFFBOARD:
                # An offboard setpoint: its jerk estimate for 1.5 stream periods, and nothing
                # past the age cap (sim.navigator); the controller is told the stream's period.
                jerk, self._sp_ext_jerk_s, self._sp_ext_max_s = (
                    self.navigator.offboard_extrapolation(t)
                )
                self._sp_ext_jerk = np.where(np.isfinite(a), jerk, 0.0)
                period = self.navigator.offboard_period_s
            if hasattr(self.vehicle, "reference_period_s"):
                self.vehicle.reference_period_s = period
            moving = np.isfinite(v) & ((v != 0.0) | (np.isfinite(a) & (a != 0.0)))
            self._sp_extrapolate = bool(moving.any() or self._sp_ext_jerk.any())
        self._landed_state = out.landed_state
        # PX4's land detector and navigator announce these events in STATUSTEXT.
        if s.landed != self._was_landed:
            self._was_landed = s.landed
            self._statustext.append(
                (Severity.INFO, "Landing detected" if s.landed else "Takeoff detected")
            )
        state = self.navigator.executor.state
        if state is MissionState.COMPLETE and self._mission_state_seen is not state:
            self._statustext.append((Severity.INFO, "Mission finished"))
        self._mission_state_seen = state
        for seq in out.mission.reached:
            self._mission_reached.append(seq)
        self.battery.step(self.dt_s * self._nav_every, s.thrust_newton, self._motors_on)
        self._snap = self._make_snapshot()
        self._snaps.append(self._snap)

    def _make_snapshot(self) -> Snapshot:
        s = self._state
        roll, pitch, yaw = _euler_from_q(s.attitude_q_wxyz)
        b = self.battery.reading()
        ex = self.navigator.executor
        fmax = 4.0 * 8.55
        with contextlib.suppress(Exception):
            fmax = float(self.vehicle.airframe.rotor_thrust_max_newton) * len(
                self.vehicle.airframe.rotor_positions_frd_m
            )
        sp_pos = self._sp_vec[0:3].copy() if self._motors_on else None
        cond = Conditions(
            landed=True, home_valid=self.navigator.home_valid, battery_fraction=b.remaining_fraction
        )
        prearm = cond.battery_fraction > self.params.real("BAT_CRIT_THR") and cond.home_valid
        return Snapshot(
            t_s=s.t_s,
            position_ned_m=s.position_ned_m,
            velocity_ned_m_s=s.velocity_ned_m_s,
            acceleration_ned_m_s2=s.acceleration_ned_m_s2,
            attitude_q_wxyz=s.attitude_q_wxyz,
            angular_velocity_frd_rad_s=s.angular_velocity_frd_rad_s,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            thrust_newton=s.thrust_newton,
            thrust_fraction=max(0.0, min(1.0, s.thrust_newton / fmax)),
            landed=s.landed,
            landed_state=self._landed_state,
            armed=self.commander.armed,
            mode=self.commander.mode,
            failsafe=self.commander.in_failsafe,
            battery_voltage_v=b.voltage_v,
            battery_cell_v=b.cell_voltage_v,
            battery_cells=b.n_cells,
            battery_current_a=b.current_a,
            battery_consumed_mah=b.consumed_mah,
            battery_fraction=b.remaining_fraction,
            battery_time_remaining_s=b.time_remaining_s,
            home_ned_m=self.navigator.home_ned_m.copy(),
            setpoint_position_ned_m=sp_pos,
            mission_seq=ex.current_seq,
            mission_total=len(ex.items),
            mission_state=ex.state,
            prearm_ok=prearm,
        )

    def _truth_sample(self) -> TruthSample:
        s = self._state
        lla = ned_to_geodetic(self.origin, s.position_ned_m)
        sp = self._sp_vec[0:3].copy() if self._motors_on else None
        return TruthSample(
            s.t_s,
            s.position_ned_m,
            s.velocity_ned_m_s,
            s.attitude_q_wxyz,
            self.commander.mode.name,
            self.commander.armed,
            s.thrust_newton,
            100.0 * self.battery.remaining_fraction,
            sp,
            (float(lla[0]), float(lla[1]), float(lla[2])),
        )

    # ================================================================== io thread
    def _io_loop(self) -> None:
        while not self._stop.is_set():
            links = self._links
            try:
                ready, _, _ = select.select([lk.endpoint for lk in links], [], [], 0.002)
            except (OSError, ValueError):
                ready = []
            for ep in ready:
                link = next((lk for lk in links if lk.endpoint is ep), None)
                if link is None:
                    continue
                for _ in range(256):  # bounded burst per link per pass
                    got = link.endpoint.recv(0.0)
                    if got is None:
                        break
                    self.handle_datagram(got[0], link, got[1])
            try:
                self._io_housekeeping()
            except Exception as err:  # heartbeats must not stop because one emitter failed
                self.counters["io_errors"] += 1
                self.last_handler_error = f"io: {type(err).__name__}: {err}"

    def _io_housekeeping(self) -> None:
        now_wall = time.monotonic()
        outs: list[Out] = []
        with self._lock:
            outs = self.mission.tick(now_wall)
            if any(isinstance(o, OutAck) for o in outs):
                self._statustext.append((Severity.WARNING, "Mission upload timed out"))
            events = list(self.commander.events)
            self.commander.events.clear()
        for o in outs:
            self._send_mission_out(o, None)
        for ev in events:
            if ev.kind is EventKind.STATUSTEXT:
                self._statustext.append((int(ev.severity), ev.text))
            else:
                self._urgent.append("HEARTBEAT")
        snap = self._snap
        if snap.mode is not self._last_mode or snap.armed != self._last_armed:
            self._last_mode, self._last_armed = snap.mode, snap.armed
            self._urgent.append("HEARTBEAT")
        if (
            snap.mission_seq != self._last_mission_seq
            or snap.mission_state is not self._last_mission_state
        ):
            self._last_mission_seq, self._last_mission_state = snap.mission_seq, snap.mission_state
            self._urgent.append("MISSION_CURRENT")
        while self._mission_reached:
            seq = self._mission_reached.popleft()
            self._broadcast(lambda c, s=seq: c.mav.mission_item_reached_encode(s))
        while self._urgent:
            name = self._urgent.popleft()
            self._broadcast(lambda c, n=name: self._build(n, c))
        while self._statustext:
            sev, text = self._statustext.popleft()
            self._broadcast(
                lambda c, sv=sev, tx=text: c.mav.statustext_encode(
                    sv, tx.encode("ascii", "replace")[:50], 0, 0
                )
            )
        self._run_streams(snap, now_wall)
        self._drain_truth()

    def _drain_truth(self) -> None:
        sink = self._truth_sink
        while self._truth:
            sample = self._truth.popleft()
            if sink is not None:
                try:
                    sink(sample)
                except Exception:  # the log must never stop the vehicle
                    self._truth_sink = sink = None

    def _run_streams(self, snap: Snapshot, now_wall: float) -> None:
        with self._lock:
            ring = tuple(self._snaps)
        t = snap.t_s
        for link in self._links:
            for name, interval in link.interval_s.items():
                if not math.isfinite(interval):
                    continue
                due = link.next_due_s.get(name, 0.0)
                heartbeat_wall_due = (
                    name == "HEARTBEAT" and now_wall - link.last_heartbeat_wall_s >= 1.0
                )
                if heartbeat_wall_due or name == "HEARTBEAT":
                    # Heartbeats: 1 Hz of vehicle time, and never more than 1 s of wall time
                    # apart (a slow vehicle clock must not look like a lost link).
                    if t + 1e-9 >= due or heartbeat_wall_due:
                        link.next_due_s[name] = (
                            due + interval if t - due < 5 * interval else t + interval
                        )
                        self._send(link, self._build(name, link.codec, snap))
                        link.last_heartbeat_wall_s = now_wall
                    continue
                sent = 0
                # Every slot due by now, each with the snapshot of its own time (late slots are
                # sent late rather than dropped; at most 8 per pass, then the phase restarts).
                while due <= t + 1e-9 and sent < 8:
                    sample = next((x for x in ring if x.t_s + 1e-9 >= due), snap)
                    if link.last_sent_t_s.get(name) != sample.t_s:
                        link.last_sent_t_s[name] = sample.t_s
                        msg = self._build(name, link.codec, sample)
                        if msg is not None:
                            self._send(link, msg)
                    due += interval
                    sent += 1
                if t - due > 8 * interval:
                    due = t + interval
                link.next_due_s[name] = due

    # ------------------------------------------------------------------ sending
    def _send(self, link: _Link, msg: Any, addr: tuple[str, int] | None = None) -> None:
        if self._outbox is not None:
            # Inside a handler (lock held): encode and send after the lock is released, so a
            # long reply (PARAM_REQUEST_LIST) never holds up the physics thread.
            self._outbox.append((link, msg, addr))
            return
        try:
            frame = link.codec.encode(msg)
        except Exception:
            self.counters["handler_errors"] += 1
            return
        if addr is None:
            if msg.get_type() == "HEARTBEAT":
                link.last_heartbeat_wall_s = time.monotonic()
            link.endpoint.send(frame)
        else:
            link.endpoint.send_to(frame, addr)

    def _broadcast(self, build: Callable[[MavlinkCodec], Any]) -> None:
        for link in self._links:
            msg = build(link.codec)
            if msg is not None:
                self._send(link, msg)

    # ------------------------------------------------------------------ inbound
    def handle_datagram(self, data: bytes, link: _Link, addr: tuple[str, int]) -> None:
        """Decode one datagram and handle each message in it; never raises."""
        for msg in link.codec.decode(data):
            self.handle_message(msg, link, addr)

    def handle_message(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        """Dispatch one decoded message to its handler; never raises (errors are counted)."""
        try:
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                return
            if msg.get_srcSystem() == 0:
                return  # sysid 0 is not a valid sender (MAVSDK ignores it too)
            ts = getattr(msg, "target_system", None)
            tc = getattr(msg, "target_component", None)
            if (ts is not None and ts not in (0, self.system_id)) or (
                tc is not None and tc not in (0, 1)
            ):
                self.counters["other_target"] += 1
                return
            self._outbox = []
            try:
                with self._lock:
                    self._current_link, self._current_addr = link, addr
                    handler(msg, link, addr)
            finally:
                outbox, self._outbox = self._outbox, None
                for lk, out, to in outbox:
                    self._send(lk, out, to)
            self.counters["handled"] += 1
        except Exception as err:  # a malformed message must never take the vehicle down
            self.counters["handler_errors"] += 1
            self.last_handler_error = f"{msg.get_type()}: {type(err).__name__}: {err}"

    @staticmethod
    def _peer(msg: Any) -> tuple[int, int]:
        return (int(msg.get_srcSystem()), int(msg.get_srcComponent()))

    # ------------------------------------------------------------------ simple handlers
    def _on_heartbeat(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        # Other GCS heartbeats are ignored; no failsafe on GCS loss while disarmed (PX4 NAV_DLL).
        return

    def _on_ping(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        if msg.target_system == 0:
            sysid, compid = self._peer(msg)
            self._send(
                link, link.codec.mav.ping_encode(msg.time_usec, msg.seq, sysid, compid), addr
            )

    # ------------------------------------------------------------------ commands
    def _on_command_long(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        cmd = _Cmd(
            int(msg.command),
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
            M.MAV_FRAME_GLOBAL,
            False,
        )
        self._dispatch_command(cmd, msg, link, addr)

    def _on_command_int(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        cmd = _Cmd(
            int(msg.command),
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.x * 1e-7,
            msg.y * 1e-7,
            msg.z,
            int(msg.frame),
            True,
        )
        self._dispatch_command(cmd, msg, link, addr)

    def _dispatch_command(self, cmd: _Cmd, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        self.counters["commands"] += 1
        handler = self._commands.get(cmd.command)
        after: list[Callable[[], None]] = []
        if handler is None:
            result = Result.UNSUPPORTED
        else:
            try:
                result = handler(cmd, after)
            except (ValueError, OverflowError, ArithmeticError):
                result = Result.DENIED
        sysid, compid = self._peer(msg)
        # Exactly one ACK per command message, from compid 1, addressed to the sender.
        self._send(
            link,
            link.codec.mav.command_ack_encode(cmd.command, int(result), 0, 0, sysid, compid),
            addr,
        )
        self.counters["acks"] += 1
        for fn in after:  # e.g. the message REQUEST_MESSAGE asked for, after its ACK
            fn()

    def _now(self) -> float:
        return self._sim_t

    def _cmd_arm_disarm(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        force = _finite(cmd.p2, 0.0) == FORCE_MAGIC
        cond = self._conditions(self._now())
        if _finite(cmd.p1, 0.0) >= 0.5:
            was = self.commander.armed
            res = self.commander.request_arm(cond, self._now(), force=force)
            if res is Result.ACCEPTED and not was:
                # PX4 sets home at arming and announces it.
                self.navigator.set_home(self._state.position_ned_m)
                self._snap = self._make_snapshot()
                self._urgent.append("HOME_POSITION")
            return res
        return self.commander.request_disarm(cond, self._now(), force=force)

    def _cmd_flight_termination(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        if _finite(cmd.p1, 0.0) >= 0.5:
            return self.commander.request_disarm(
                self._conditions(self._now()), self._now(), force=True
            )
        return Result.ACCEPTED

    def _cmd_takeoff(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        alt = cmd.p7
        if math.isfinite(alt):
            home_amsl = self.origin.alt_amsl_m - float(self.navigator.home_ned_m[2])
            if not 0.5 <= alt - home_amsl <= 1000.0:
                self._statustext.append((Severity.WARNING, "Takeoff denied: bad altitude"))
                return Result.DENIED
        self.navigator.takeoff_target_amsl_m = float(alt) if math.isfinite(alt) else None
        res = self.commander.request_mode(
            FlightMode.TAKEOFF, self._conditions(self._now()), self._now()
        )
        if res is Result.ACCEPTED:
            self.navigator.reset_mode_task()
        return res

    def _cmd_land(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        return self.commander.request_mode(
            FlightMode.LAND, self._conditions(self._now()), self._now()
        )

    def _cmd_rtl(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        return self.commander.request_mode(
            FlightMode.RTL, self._conditions(self._now()), self._now()
        )

    def _cmd_set_mode(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        base = int(_finite(cmd.p1, 0.0))
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Result.DENIED
        main = int(_finite(cmd.p2, 0.0))
        sub = int(_finite(cmd.p3, 0.0))
        if main == 4 and sub == 0:
            sub = 3  # PX4 maps plain AUTO to AUTO.LOITER
        mode = FlightMode.from_main_sub(main, sub)
        if mode is FlightMode.UNKNOWN:
            return Result.DENIED
        return self.commander.request_mode(mode, self._conditions(self._now()), self._now())

    def _cmd_reposition(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        if self._state.landed:
            self._statustext.append((Severity.WARNING, "Reposition denied: landed"))
            return Result.TEMPORARILY_REJECTED
        here = self._state.position_ned_m
        lla_here = ned_to_geodetic(self.origin, here)
        lat = (
            cmd.p5
            if math.isfinite(cmd.p5) and not (cmd.is_int and cmd.p5 == 0.0)
            else float(lla_here[0])
        )
        lon = (
            cmd.p6
            if math.isfinite(cmd.p6) and not (cmd.is_int and cmd.p6 == 0.0)
            else float(lla_here[1])
        )
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return Result.DENIED
        if math.isfinite(cmd.p7):
            alt = float(cmd.p7)
            if cmd.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                alt += self.origin.alt_amsl_m - float(self.navigator.home_ned_m[2])
        else:
            alt = float(lla_here[2])
        target = geodetic_to_ned(self.origin, (lat, lon, alt))
        if not np.all(np.isfinite(target)) or float(np.linalg.norm(target - here)) > 10000.0:
            return Result.DENIED
        speed = cmd.p1 if math.isfinite(cmd.p1) and cmd.p1 > 0 else None
        res = self.commander.request_mode(
            FlightMode.HOLD, self._conditions(self._now()), self._now()
        )
        if res is Result.ACCEPTED:
            yaw = (
                float(cmd.p4) if math.isfinite(cmd.p4) and abs(cmd.p4) <= 2 * math.pi else math.nan
            )
            self.navigator.reposition(target, speed, yaw)
        return res

    def _cmd_mission_start(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        ex = self.navigator.executor
        if not ex.valid:
            self._statustext.append((Severity.CRITICAL, "Mission start denied: no mission"))
            return Result.DENIED
        first = cmd.p1
        if math.isfinite(first) and 0 <= first < len(ex.items):
            ex.set_current(int(first))
        return self.commander.request_mode(
            FlightMode.MISSION, self._conditions(self._now()), self._now()
        )

    def _cmd_change_speed(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        speed = cmd.p2
        ex = self.navigator.executor
        if math.isfinite(speed) and speed > 0:
            ex.speed_override_m_s = min(max(float(speed), 0.5), self.params.real("MPC_XY_VEL_MAX"))
        elif math.isfinite(speed) and speed == -1:
            ex.speed_override_m_s = None
        elif not (math.isfinite(speed) and speed == -2):
            return Result.DENIED
        return Result.ACCEPTED

    def _cmd_set_home(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        if _finite(cmd.p1, 0.0) >= 0.5:
            self.navigator.set_home(self._state.position_ned_m)
        else:
            if not (math.isfinite(cmd.p5) and math.isfinite(cmd.p6) and math.isfinite(cmd.p7)):
                return Result.DENIED
            if not (-90 <= cmd.p5 <= 90 and -180 <= cmd.p6 <= 180):
                return Result.DENIED
            self.navigator.set_home(geodetic_to_ned(self.origin, (cmd.p5, cmd.p6, cmd.p7)))
        self._snap = self._make_snapshot()
        self._urgent.append("HOME_POSITION")
        return Result.ACCEPTED

    def _cmd_set_message_interval(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        msg_id = int(_finite(cmd.p1, -1.0))
        name = _MSG_NAMES.get(msg_id)
        if name is None or name not in DEFAULT_RATES_HZ:
            return Result.UNSUPPORTED
        us = _finite(cmd.p2, 0.0)
        if us == 0:
            hz = DEFAULT_RATES_HZ[name]
            interval = 1.0 / hz if hz > 0 else math.inf
        elif us < 0:
            interval = math.inf
        else:
            interval = max(us * 1e-6, 0.001)  # at most 1 kHz
        for link in self._links:  # PX4 applies it to the link it came on; we have few links
            if link is self._current_link:
                link.interval_s[name] = interval
                link.next_due_s[name] = self._now()
        return Result.ACCEPTED

    def _cmd_get_message_interval(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        msg_id = int(_finite(cmd.p1, -1.0))
        name = _MSG_NAMES.get(msg_id)
        if name is None or name not in DEFAULT_RATES_HZ:
            return Result.UNSUPPORTED
        link = self._current_link
        interval = link.interval_s.get(name, math.inf)
        us = -1 if not math.isfinite(interval) else round(interval * 1e6)
        addr = self._current_addr
        after.append(
            lambda: self._send(link, link.codec.mav.message_interval_encode(msg_id, us), addr)
        )
        return Result.ACCEPTED

    def _cmd_request_message(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        msg_id = int(_finite(cmd.p1, -1.0))
        name = _MSG_NAMES.get(msg_id)
        if name is None:
            return Result.UNSUPPORTED
        link, addr = self._current_link, self._current_addr
        snap = self._snap
        after.append(lambda: self._send_built(link, name, snap, addr))
        return Result.ACCEPTED

    def _cmd_request_capabilities(self, cmd: _Cmd, after: list[Callable[[], None]]) -> Result:
        link, addr = self._current_link, self._current_addr
        after.append(lambda: self._send_built(link, "AUTOPILOT_VERSION", self._snap, addr))
        return Result.ACCEPTED

    def _send_built(
        self, link: _Link, name: str, snap: Snapshot, addr: tuple[str, int] | None
    ) -> None:
        msg = self._build(name, link.codec, snap)
        if msg is not None:
            self._send(link, msg, addr)

    # The link and address of the message being handled (set by handle_message).
    _current_link: _Link
    _current_addr: tuple[str, int]

    # ------------------------------------------------------------------ parameters
    def _param_value(self, link: _Link, index: int) -> Any:
        spec = self.params.spec(index)
        value = encode_param_value(self.params.get(spec.name), spec.param_type)
        return link.codec.mav.param_value_encode(
            spec.name.encode("ascii"), value, spec.param_type, len(self.params), index
        )

    def _on_param_request_list(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        for i in range(len(self.params)):
            self._send(link, self._param_value(link, i), addr)

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _on_param_request_read(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        name = self._param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(self.params):
                self._send(link, self._param_value(link, int(msg.param_index)), addr)
            return
        if name in self.params:
            self._send(link, self._param_value(link, self.params.index_of(name)), addr)
        # Unknown name: no answer (PX4).

    def _on_param_set(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        name = self._param_name(msg.param_id)
        if name not in self.params:
            return
        spec = self.params.spec(name)
        wire_type = int(msg.param_type)
        if wire_type in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32):
            value = decode_param_value(float(msg.param_value), wire_type)
        else:
            value = float(msg.param_value)
        if spec.param_type == INT32 and wire_type == M.MAV_PARAM_TYPE_REAL32:
            value = float(msg.param_value)  # a client that sends ints as floats (not bytewise)
        if self.params.set(name, float(value)):
            if name in ("SIM_POS_P", "SIM_VEL_P"):
                self._gains_dirty = True
        # Echo the (new or unchanged) value with the parameter's own type, to every link.
        idx = self.params.index_of(name)
        for lk in self._links:
            self._send(lk, self._param_value(lk, idx), addr if lk is link else None)

    # ------------------------------------------------------------------ missions
    def _on_mission_changed(self, mission_type: int, items: list[MissionItem]) -> None:
        if mission_type == 0:
            self.navigator.executor.load(items)
            self._snap = self._make_snapshot()
            self._urgent.append("MISSION_CURRENT")
        elif mission_type == 1:
            self._fence, bad = zones_from_items(items, self.origin)
            self._fence_breached = False
            if bad:
                self._statustext.append((Severity.WARNING, f"Geofence: {bad} items ignored"))

    def _send_mission_out(self, out: Out, addr: tuple[str, int] | None) -> None:
        link = self._current_link if addr is not None else None
        for lk in [link] if link is not None else self._links:
            c = lk.codec.mav
            sysid, compid = out.peer
            if isinstance(out, OutRequest):
                msg = c.mission_request_int_encode(sysid, compid, out.seq, out.mission_type)
            elif isinstance(out, OutAck):
                msg = c.mission_ack_encode(sysid, compid, int(out.result), out.mission_type)
            elif isinstance(out, OutCount):
                msg = c.mission_count_encode(sysid, compid, out.count, out.mission_type)
            elif isinstance(out, OutItem):
                it = out.item
                msg = c.mission_item_int_encode(
                    sysid,
                    compid,
                    it.seq,
                    it.frame,
                    it.command,
                    it.current,
                    it.autocontinue,
                    it.param1,
                    it.param2,
                    it.param3,
                    it.param4,
                    it.x,
                    it.y,
                    it.z,
                    it.mission_type,
                )
            else:  # pragma: no cover
                continue
            self._send(lk, msg, addr)

    def _mission_reply(self, outs: list[Out], link: _Link, addr: tuple[str, int]) -> None:
        for o in outs:
            self._send_mission_out(o, addr)

    def _on_mission_count(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        outs = self.mission.on_count(
            self._peer(msg), int(msg.count), int(getattr(msg, "mission_type", 0)), time.monotonic()
        )
        self._mission_reply(outs, link, addr)

    @staticmethod
    def _item_from(msg: Any, x: int, y: int) -> MissionItem:
        return MissionItem(
            int(msg.seq),
            int(msg.frame),
            int(msg.command),
            int(msg.current),
            int(msg.autocontinue),
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            x,
            y,
            float(msg.z),
            int(getattr(msg, "mission_type", 0)),
        )

    def _on_mission_item_int(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        item = self._item_from(msg, int(msg.x), int(msg.y))
        self._mission_reply(
            self.mission.on_item(self._peer(msg), item, time.monotonic()), link, addr
        )

    def _on_mission_item(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        # The float variant (deprecated): degrees in x/y for global frames.
        glob = int(msg.frame) in (0, 3, 5, 6)
        x = _i32(_finite(msg.x, 0.0) * 1e7) if glob else _i32(_finite(msg.x, 0.0))
        y = _i32(_finite(msg.y, 0.0) * 1e7) if glob else _i32(_finite(msg.y, 0.0))
        item = self._item_from(msg, x, y)
        self._mission_reply(
            self.mission.on_item(self._peer(msg), item, time.monotonic()), link, addr
        )

    def _on_mission_request_list(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        outs = self.mission.on_request_list(self._peer(msg), int(getattr(msg, "mission_type", 0)))
        self._mission_reply(outs, link, addr)

    def _on_mission_request_int(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        outs = self.mission.on_request_item(
            self._peer(msg), int(msg.seq), int(getattr(msg, "mission_type", 0))
        )
        self._mission_reply(outs, link, addr)

    def _on_mission_clear_all(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        outs = self.mission.on_clear_all(self._peer(msg), int(getattr(msg, "mission_type", 0)))
        self._mission_reply(outs, link, addr)

    def _on_mission_set_current(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        if not self.navigator.executor.set_current(int(msg.seq)):
            self._statustext.append((Severity.WARNING, "Mission set current: no such item"))
        self._snap = self._make_snapshot()
        self._urgent.append("MISSION_CURRENT")

    # ------------------------------------------------------------------ offboard
    def _on_set_position_target_local_ned(
        self, msg: Any, link: _Link, addr: tuple[str, int]
    ) -> None:
        frame = int(msg.coordinate_frame)
        mask = int(msg.type_mask)
        pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        acc = np.array([msg.afx, msg.afy, msg.afz], dtype=np.float64)
        here = self._state.position_ned_m
        yaw_now = self._snap.yaw_rad
        if frame == M.MAV_FRAME_LOCAL_NED:
            pass
        elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = here + pos
        elif frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(yaw_now), math.sin(yaw_now)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            with np.errstate(invalid="ignore", over="ignore"):
                pos = here + rot @ pos
                vel = rot @ vel
                acc = rot @ acc
        else:
            return  # unsupported frame: ignored, as PX4 does
        self._offboard_from(pos, vel, acc, mask, msg.yaw, msg.yaw_rate)

    def _on_set_position_target_global_int(
        self, msg: Any, link: _Link, addr: tuple[str, int]
    ) -> None:
        frame = int(msg.coordinate_frame)
        mask = int(msg.type_mask)
        if frame not in (
            M.MAV_FRAME_GLOBAL_INT,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
            M.MAV_FRAME_GLOBAL,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        ):
            return
        pos = np.full(3, math.nan)
        if not all(mask & b for b in _IGNORE_POS):
            lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
            alt = float(msg.alt)
            if frame != M.MAV_FRAME_GLOBAL_INT and frame != M.MAV_FRAME_GLOBAL:
                alt += self.origin.alt_amsl_m - float(self.navigator.home_ned_m[2])
            if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
                return
            pos = np.asarray(geodetic_to_ned(self.origin, (lat, lon, alt)), dtype=np.float64)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        acc = np.array([msg.afx, msg.afy, msg.afz], dtype=np.float64)
        self._offboard_from(pos, vel, acc, mask, msg.yaw, msg.yaw_rate)

    def _on_set_attitude_target(self, msg: Any, link: _Link, addr: tuple[str, int]) -> None:
        """Attitude + collective thrust offboard, through the acceleration setpoint.

        The vehicle's controller takes trajectory setpoints (eq. 25), so an attitude target
        becomes the acceleration it commands, a = g e3 - (T / m) R_d e3 with T = thrust × the
        airframe's maximum thrust, and the target's yaw. Tilt, heading and thrust are honoured;
        body-rate targets (attitude ignored, type_mask bit 7) are not supported and ignored.
        """
        mask = int(msg.type_mask)
        if mask & 128:
            return
        q = np.asarray(msg.q, dtype=np.float64)
        n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else 0.0
        if not 0.5 < n < 2.0:
            return
        w, x, y, z = q / n
        r3 = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        frame = self.vehicle.airframe
        t_max = float(frame.rotor_thrust_max_newton) * len(frame.rotor_positions_frd_m)
        m = float(frame.mass_kg)
        g = 9.81
        thrust = float(msg.thrust) if not mask & 64 and math.isfinite(msg.thrust) else m * g / t_max
        thrust = min(max(thrust, 0.0), 1.0)
        acc = np.array([0.0, 0.0, g]) - (thrust * t_max / m) * r3
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        t = self._now()
        nan3 = np.full(3, math.nan)
        self.navigator.offboard_setpoint(Setpoint(t, nan3, nan3.copy(), acc, yaw, math.nan), t)

    def _offboard_from(
        self,
        pos: FloatArray,
        vel: FloatArray,
        acc: FloatArray,
        mask: int,
        yaw: float,
        yaw_rate: float,
    ) -> None:
        for i in range(3):
            if mask & _IGNORE_POS[i]:
                pos[i] = math.nan
            if mask & _IGNORE_VEL[i]:
                vel[i] = math.nan
            if mask & _IGNORE_ACC[i] or mask & _FORCE:
                acc[i] = math.nan
        for arr in (pos, vel, acc):
            arr[~np.isfinite(arr)] = math.nan
        # Bound absurd values a fuzzer (or a bug) may send: 10 km, 50 m/s, 50 m/s².
        pos[np.abs(pos) > 1e4] = math.nan
        vel = np.clip(vel, -50.0, 50.0)
        acc = np.clip(acc, -50.0, 50.0)
        yaw_sp = float(yaw) if not mask & _IGNORE_YAW and math.isfinite(yaw) else math.nan
        rate_sp = (
            float(yaw_rate) if not mask & _IGNORE_YAW_RATE and math.isfinite(yaw_rate) else math.nan
        )
        if math.isfinite(rate_sp):
            rate_sp = max(-6.0, min(6.0, rate_sp))
        axes_ok = all(
            math.isfinite(pos[i]) or math.isfinite(vel[i]) or math.isfinite(acc[i])
            for i in range(3)
        )
        if not axes_ok:
            return  # commands nothing on some axis: not a usable setpoint (PX4 ignores it)
        t = self._now()
        self.navigator.offboard_setpoint(Setpoint(t, pos, vel, acc, yaw_sp, rate_sp), t)

    # ================================================================== emitters
    def _build(self, name: str, codec: MavlinkCodec, snap: Snapshot | None = None) -> Any:
        snap = snap or self._snap
        fn = getattr(self, f"_emit_{name.lower()}", None)
        if fn is None:
            return None
        return fn(codec.mav, snap)

    def _time_boot_ms(self, snap: Snapshot) -> int:
        return int(snap.t_s * 1000.0) & 0xFFFFFFFF

    def _emit_heartbeat(self, c: Any, snap: Snapshot) -> Any:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if snap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        mode = snap.mode
        if mode not in (FlightMode.MANUAL,):
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode in (FlightMode.POSCTL, FlightMode.OFFBOARD) or mode.value[0] == 4:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if mode.value[0] == 4:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        status = M.MAV_STATE_ACTIVE if snap.armed else M.MAV_STATE_STANDBY
        if snap.failsafe:
            status = M.MAV_STATE_CRITICAL
        return c.heartbeat_encode(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, mode.custom_mode, status, 3
        )

    def _emit_sys_status(self, c: Any, snap: Snapshot) -> Any:
        health = SENSORS if snap.prearm_ok else SENSORS & ~M.MAV_SYS_STATUS_PREARM_CHECK
        return c.sys_status_encode(
            SENSORS,
            SENSORS,
            health,
            250,
            _u16(snap.battery_voltage_v * 1000.0),
            _i16(snap.battery_current_a * 100.0),
            round(100.0 * snap.battery_fraction),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _emit_extended_sys_state(self, c: Any, snap: Snapshot) -> Any:
        return c.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, int(snap.landed_state))

    def _emit_attitude(self, c: Any, snap: Snapshot) -> Any:
        w = snap.angular_velocity_frd_rad_s
        return c.attitude_encode(
            self._time_boot_ms(snap),
            snap.roll_rad,
            snap.pitch_rad,
            snap.yaw_rad,
            float(w[0]),
            float(w[1]),
            float(w[2]),
        )

    def _emit_attitude_quaternion(self, c: Any, snap: Snapshot) -> Any:
        q = snap.attitude_q_wxyz
        w = snap.angular_velocity_frd_rad_s
        return c.attitude_quaternion_encode(
            self._time_boot_ms(snap),
            float(q[0]),
            float(q[1]),
            float(q[2]),
            float(q[3]),
            float(w[0]),
            float(w[1]),
            float(w[2]),
            [0.0, 0.0, 0.0, 0.0],
        )

    def _emit_local_position_ned(self, c: Any, snap: Snapshot) -> Any:
        p, v = snap.position_ned_m, snap.velocity_ned_m_s
        return c.local_position_ned_encode(
            self._time_boot_ms(snap),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def _hdg_cdeg(self, snap: Snapshot) -> int:
        return round(math.degrees(snap.yaw_rad) * 100.0) % 36000

    def _emit_global_position_int(self, c: Any, snap: Snapshot) -> Any:
        lat, lon, alt = (float(x) for x in ned_to_geodetic(self.origin, snap.position_ned_m))
        rel = float(snap.home_ned_m[2]) - float(snap.position_ned_m[2])
        v = snap.velocity_ned_m_s
        return c.global_position_int_encode(
            self._time_boot_ms(snap),
            _i32(lat * 1e7),
            _i32(lon * 1e7),
            _i32(alt * 1000.0),
            _i32(rel * 1000.0),
            _i16(v[0] * 100.0),
            _i16(v[1] * 100.0),
            _i16(v[2] * 100.0),
            self._hdg_cdeg(snap) % 36000,
        )

    def _emit_gps_raw_int(self, c: Any, snap: Snapshot) -> Any:
        lat, lon, alt = (float(x) for x in ned_to_geodetic(self.origin, snap.position_ned_m))
        v = snap.velocity_ned_m_s
        ground = math.hypot(float(v[0]), float(v[1]))
        cog = (
            round(math.degrees(math.atan2(float(v[1]), float(v[0]))) * 100) % 36000
            if ground > 0.2
            else 65535
        )
        return c.gps_raw_int_encode(
            int(snap.t_s * 1e6),
            M.GPS_FIX_TYPE_3D_FIX,
            _i32(lat * 1e7),
            _i32(lon * 1e7),
            _i32(alt * 1000.0),
            80,
            120,
            _u16(ground * 100.0),
            cog,
            12,
            _i32(alt * 1000.0),
            500,
            800,
            200,
            0,
            0,
        )

    def _emit_home_position(self, c: Any, snap: Snapshot) -> Any:
        h = snap.home_ned_m
        lat, lon, alt = (float(x) for x in ned_to_geodetic(self.origin, h))
        return c.home_position_encode(
            _i32(lat * 1e7),
            _i32(lon * 1e7),
            _i32(alt * 1000.0),
            float(h[0]),
            float(h[1]),
            float(h[2]),
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(snap.t_s * 1e6),
        )

    def _emit_battery_status(self, c: Any, snap: Snapshot) -> Any:
        n = snap.battery_cells
        cells = [_u16(snap.battery_cell_v * 1000.0)] * min(n, 10) + [65535] * (10 - min(n, 10))
        t_rem = snap.battery_time_remaining_s
        return c.battery_status_encode(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            2500,
            cells,
            _i16(snap.battery_current_a * 100.0),
            _i32(snap.battery_consumed_mah),
            -1,
            round(100.0 * snap.battery_fraction),
            _i32(t_rem) if math.isfinite(t_rem) else 0,
            M.MAV_BATTERY_CHARGE_STATE_OK,
            [0, 0, 0, 0],
            0,
            0,
        )

    def _emit_altitude(self, c: Any, snap: Snapshot) -> Any:
        z = float(snap.position_ned_m[2])
        amsl = self.origin.alt_amsl_m - z
        rel = float(snap.home_ned_m[2]) - z
        return c.altitude_encode(int(snap.t_s * 1e6), amsl, amsl, -z, rel, rel, max(0.0, -z))

    def _emit_vfr_hud(self, c: Any, snap: Snapshot) -> Any:
        v = snap.velocity_ned_m_s
        ground = math.hypot(float(v[0]), float(v[1]))
        amsl = self.origin.alt_amsl_m - float(snap.position_ned_m[2])
        heading = round(math.degrees(snap.yaw_rad)) % 360
        throttle = round(100.0 * snap.thrust_fraction) if snap.armed else 0
        return c.vfr_hud_encode(ground, ground, heading, throttle, amsl, -float(v[2]))

    def _emit_mission_current(self, c: Any, snap: Snapshot) -> Any:
        state = snap.mission_state if snap.mission_total > 0 else MissionState.NO_MISSION
        mission_mode = 1 if snap.mode is FlightMode.MISSION else 2
        seq = snap.mission_seq if snap.mission_total > 0 else 0
        return c.mission_current_encode(seq, snap.mission_total, int(state), mission_mode)

    def _emit_autopilot_version(self, c: Any, snap: Snapshot) -> Any:
        return c.autopilot_version_encode(
            CAPABILITIES,
            FLIGHT_SW_VERSION,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            self.system_id,
            [0] * 18,
        )
