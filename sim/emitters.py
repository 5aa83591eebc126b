"""Stream emitters: each MAVLink message the vehicle sends, as a pure function of a Snapshot.

``EMITTERS[name](mav, snap)`` builds message ``name`` from :class:`sim.snapshot.Snapshot` with
pymavlink's factory ``mav`` (a link's ``codec.mav``); nothing here reads the vehicle, a clock or
a socket, so the same snapshot always gives the same message. Integer fields saturate (NaN -> 0):
an emitter never raises on a strange state. Field meanings follow PX4's streams
(``src/modules/mavlink/streams/*.hpp``) and ``shared/VEHICLE_PROTOCOL.md``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from typing import Any

from links.codec import mavlink
from links.geo import GeoOrigin, ned_to_geodetic
from links.messages import FlightMode
from links.vocab import MavAutopilot
from sim.mission_exec import MissionState
from sim.snapshot import Snapshot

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
    | M.MAV_PROTOCOL_CAPABILITY_FTP  # sim.ftp_service: read-only, @PARAM/param.pck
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

#: PX4's AUTO main mode (4): takeoff, hold, mission, RTL, land, ready.
AUTO_MODES = frozenset(
    {
        FlightMode.READY,
        FlightMode.TAKEOFF,
        FlightMode.HOLD,
        FlightMode.MISSION,
        FlightMode.RTL,
        FlightMode.LAND,
    }
)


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


def _time_boot_ms(snap: Snapshot) -> int:
    return int(snap.t_s * 1000.0) & 0xFFFFFFFF


def heartbeat(mav: Any, snap: Snapshot) -> Any:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if snap.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    mode = snap.mode
    auto = mode in AUTO_MODES
    if mode is not FlightMode.MANUAL:
        base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in (FlightMode.POSCTL, FlightMode.OFFBOARD) or auto:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if auto:
        base |= M.MAV_MODE_FLAG_AUTO_ENABLED
    status = M.MAV_STATE_ACTIVE if snap.armed else M.MAV_STATE_STANDBY
    if snap.failsafe:
        status = M.MAV_STATE_CRITICAL
    return mav.heartbeat_encode(
        M.MAV_TYPE_QUADROTOR, int(MavAutopilot.PX4), base, mode.custom_mode, status, 3
    )


def sys_status(mav: Any, snap: Snapshot) -> Any:
    health = SENSORS if snap.prearm_ok else SENSORS & ~M.MAV_SYS_STATUS_PREARM_CHECK
    return mav.sys_status_encode(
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


def extended_sys_state(mav: Any, snap: Snapshot) -> Any:
    return mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, int(snap.landed_state))


def attitude(mav: Any, snap: Snapshot) -> Any:
    w = snap.angular_velocity_frd_rad_s
    return mav.attitude_encode(
        _time_boot_ms(snap),
        snap.roll_rad,
        snap.pitch_rad,
        snap.yaw_rad,
        float(w[0]),
        float(w[1]),
        float(w[2]),
    )


def attitude_quaternion(mav: Any, snap: Snapshot) -> Any:
    q = snap.attitude_q_wxyz
    w = snap.angular_velocity_frd_rad_s
    return mav.attitude_quaternion_encode(
        _time_boot_ms(snap),
        float(q[0]),
        float(q[1]),
        float(q[2]),
        float(q[3]),
        float(w[0]),
        float(w[1]),
        float(w[2]),
        [0.0, 0.0, 0.0, 0.0],
    )


def local_position_ned(mav: Any, snap: Snapshot) -> Any:
    p, v = snap.position_ned_m, snap.velocity_ned_m_s
    return mav.local_position_ned_encode(
        _time_boot_ms(snap),
        float(p[0]),
        float(p[1]),
        float(p[2]),
        float(v[0]),
        float(v[1]),
        float(v[2]),
    )


def _hdg_cdeg(snap: Snapshot) -> int:
    return round(math.degrees(snap.yaw_rad) * 100.0) % 36000


#: The streams that carry a geodetic position (``_lla``; HOME_POSITION converts its own).
GEODETIC_STREAMS = ("GLOBAL_POSITION_INT", "GPS_RAW_INT")
#: Conversions kept (each distinct point once); a fleet of 10 prefetches 10 at a time.
GEODETIC_CACHE_SIZE = 512
_geo_cache: dict[tuple[GeoOrigin, float, float, float], tuple[float, float, float]] = {}
_geo_lock = threading.Lock()


def _remember(key: tuple[GeoOrigin, float, float, float], lla: tuple[float, float, float]) -> None:
    with _geo_lock:
        if len(_geo_cache) >= GEODETIC_CACHE_SIZE:
            del _geo_cache[next(iter(_geo_cache))]  # the oldest: dicts keep insertion order
        _geo_cache[key] = lla


def _geodetic(origin: GeoOrigin, n: float, e: float, d: float) -> tuple[float, float, float]:
    # pymap3d takes ~0.2 ms a point, and one snapshot's position is converted for every link
    # and for both GLOBAL_POSITION_INT and GPS_RAW_INT: each distinct point once.
    key = (origin, n, e, d)
    hit = _geo_cache.get(key)
    if hit is None:
        lat, lon, alt = (float(x) for x in ned_to_geodetic(origin, (n, e, d)))
        hit = (lat, lon, alt)
        _remember(key, hit)
    return hit


def prefetch_geodetic(snaps: Sequence[Snapshot]) -> int:
    """Convert the positions of several snapshots in one pymap3d call per origin (cached for
    GLOBAL_POSITION_INT / GPS_RAW_INT); returns how many points were converted.

    pymap3d's cost is per call, not per point (~0.21 ms for one, ~0.24 ms for ten), so a fleet
    whose vehicles are all due for a position stream at once converts them together
    (``sim.fleet``). Its array path gives bit for bit the values of its scalar path (tested),
    so a message is the same whether its point was prefetched or not.
    """
    todo: dict[GeoOrigin, list[tuple[float, float, float]]] = {}
    for snap in snaps:
        p = snap.position_ned_m
        pt = (float(p[0]), float(p[1]), float(p[2]))
        if (snap.origin, *pt) not in _geo_cache:
            pts = todo.setdefault(snap.origin, [])
            if pt not in pts:
                pts.append(pt)
    done = 0
    for origin, pts in todo.items():
        lla = ned_to_geodetic(origin, pts).tolist()
        for pt, (lat, lon, alt) in zip(pts, lla, strict=True):
            _remember((origin, *pt), (lat, lon, alt))
        done += len(pts)
    return done


def _lla(snap: Snapshot) -> tuple[float, float, float]:
    p = snap.position_ned_m
    return _geodetic(snap.origin, float(p[0]), float(p[1]), float(p[2]))


def global_position_int(mav: Any, snap: Snapshot) -> Any:
    lat, lon, alt = _lla(snap)
    rel = float(snap.home_ned_m[2]) - float(snap.position_ned_m[2])
    v = snap.velocity_ned_m_s
    return mav.global_position_int_encode(
        _time_boot_ms(snap),
        _i32(lat * 1e7),
        _i32(lon * 1e7),
        _i32(alt * 1000.0),
        _i32(rel * 1000.0),
        _i16(v[0] * 100.0),
        _i16(v[1] * 100.0),
        _i16(v[2] * 100.0),
        _hdg_cdeg(snap) % 36000,
    )


def gps_raw_int(mav: Any, snap: Snapshot) -> Any:
    lat, lon, alt = _lla(snap)
    v = snap.velocity_ned_m_s
    ground = math.hypot(float(v[0]), float(v[1]))
    cog = (
        round(math.degrees(math.atan2(float(v[1]), float(v[0]))) * 100) % 36000
        if ground > 0.2
        else 65535
    )
    return mav.gps_raw_int_encode(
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


def home_position(mav: Any, snap: Snapshot) -> Any:
    h = snap.home_ned_m
    lat, lon, alt = (float(x) for x in ned_to_geodetic(snap.origin, h))
    return mav.home_position_encode(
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


#: MAV_BATTERY_CHARGE_STATE of each PX4 battery warning level (PX4's BATTERY_STATUS stream).
CHARGE_STATE = (
    M.MAV_BATTERY_CHARGE_STATE_OK,
    M.MAV_BATTERY_CHARGE_STATE_LOW,
    M.MAV_BATTERY_CHARGE_STATE_CRITICAL,
    M.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
)


def battery_status(mav: Any, snap: Snapshot) -> Any:
    n = snap.battery_cells
    cells = [_u16(snap.battery_cell_v * 1000.0)] * min(n, 10) + [65535] * (10 - min(n, 10))
    t_rem = snap.battery_time_remaining_s
    return mav.battery_status_encode(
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
        CHARGE_STATE[snap.battery_warning],
        [0, 0, 0, 0],
        0,
        0,
    )


def altitude(mav: Any, snap: Snapshot) -> Any:
    z = float(snap.position_ned_m[2])
    amsl = snap.origin.alt_amsl_m - z
    rel = float(snap.home_ned_m[2]) - z
    return mav.altitude_encode(int(snap.t_s * 1e6), amsl, amsl, -z, rel, rel, max(0.0, -z))


def vfr_hud(mav: Any, snap: Snapshot) -> Any:
    v = snap.velocity_ned_m_s
    ground = math.hypot(float(v[0]), float(v[1]))
    amsl = snap.origin.alt_amsl_m - float(snap.position_ned_m[2])
    heading = round(math.degrees(snap.yaw_rad)) % 360
    throttle = round(100.0 * snap.thrust_fraction) if snap.armed else 0
    return mav.vfr_hud_encode(ground, ground, heading, throttle, amsl, -float(v[2]))


def mission_current(mav: Any, snap: Snapshot) -> Any:
    state = snap.mission_state if snap.mission_total > 0 else MissionState.NO_MISSION
    mission_mode = 1 if snap.mode is FlightMode.MISSION else 2
    seq = snap.mission_seq if snap.mission_total > 0 else 0
    return mav.mission_current_encode(seq, snap.mission_total, int(state), mission_mode)


def autopilot_version(mav: Any, snap: Snapshot) -> Any:
    return mav.autopilot_version_encode(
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
        snap.system_id,
        [0] * 18,
    )


Emitter = Callable[[Any, Snapshot], Any]

#: Message name -> its emitter (the streams of ``sim.streams`` and the on-request messages).
EMITTERS: dict[str, Emitter] = {
    "HEARTBEAT": heartbeat,
    "SYS_STATUS": sys_status,
    "EXTENDED_SYS_STATE": extended_sys_state,
    "ATTITUDE": attitude,
    "ATTITUDE_QUATERNION": attitude_quaternion,
    "LOCAL_POSITION_NED": local_position_ned,
    "GLOBAL_POSITION_INT": global_position_int,
    "GPS_RAW_INT": gps_raw_int,
    "HOME_POSITION": home_position,
    "BATTERY_STATUS": battery_status,
    "ALTITUDE": altitude,
    "VFR_HUD": vfr_hud,
    "MISSION_CURRENT": mission_current,
    "AUTOPILOT_VERSION": autopilot_version,
}


def build(name: str, mav: Any, snap: Snapshot) -> Any:
    """Message ``name`` for ``snap``, or None if the vehicle has no emitter for it."""
    fn = EMITTERS.get(name)
    return None if fn is None else fn(mav, snap)
