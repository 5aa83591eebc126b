"""Offboard setpoints: SET_POSITION_TARGET_* and SET_ATTITUDE_TARGET decoded into typed setpoints.

The decoders are pure: a message plus what they need of the vehicle (where it is, its heading,
home, the airframe) gives a :class:`links.messages.Setpoint` in local NED, or None when PX4 would
ignore the message (unsupported frame, no usable axis, a bad quaternion). ``type_mask`` bits
follow the MAVLink definition (POSITION_TARGET_TYPEMASK / ATTITUDE_TARGET_TYPEMASK): a set bit
means "ignore this field", and an ignored field becomes NaN (not commanded). Absurd values a
fuzzer (or a bug) may send are bounded: 10 km, 50 m/s, 50 m/s², 6 rad/s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from links.codec import mavlink
from links.geo import GeoOrigin, geodetic_to_ned
from links.messages import Setpoint
from links.vocab import MavFrame
from sim.context import Context
from sim.flight_core import FlightCore
from sim.runner import PhysicsRunner

FloatArray = NDArray[np.float64]
M = mavlink

# POSITION_TARGET_TYPEMASK bits, per axis.
IGNORE_POS = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE,
    M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    M.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
IGNORE_VEL = (
    M.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)
IGNORE_ACC = (
    M.POSITION_TARGET_TYPEMASK_AX_IGNORE,
    M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
    M.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
)
FORCE_SETPOINT = M.POSITION_TARGET_TYPEMASK_FORCE_SET
IGNORE_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
IGNORE_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# ATTITUDE_TARGET_TYPEMASK bits.
IGNORE_THRUST = M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
IGNORE_ATTITUDE = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

LOCAL_FRAMES = frozenset(
    {MavFrame.LOCAL_NED, MavFrame.LOCAL_OFFSET_NED, MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED}
)
GLOBAL_TARGET_FRAMES = frozenset(
    {
        MavFrame.GLOBAL_INT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
        MavFrame.GLOBAL_TERRAIN_ALT_INT,
        MavFrame.GLOBAL,
        MavFrame.GLOBAL_RELATIVE_ALT,
    }
)
G_M_S2 = 9.81


def masked_setpoint(
    pos: FloatArray,
    vel: FloatArray,
    acc: FloatArray,
    mask: int,
    yaw: float,
    yaw_rate: float,
    t_s: float,
) -> Setpoint | None:
    """Apply ``type_mask`` and the bounds; None if some axis is left with nothing commanded.

    ``pos``, ``vel``, ``acc`` are local NED and modified in place.
    """
    for i in range(3):
        if mask & IGNORE_POS[i]:
            pos[i] = math.nan
        if mask & IGNORE_VEL[i]:
            vel[i] = math.nan
        if mask & IGNORE_ACC[i] or mask & FORCE_SETPOINT:
            acc[i] = math.nan
    for arr in (pos, vel, acc):
        arr[~np.isfinite(arr)] = math.nan
    pos[np.abs(pos) > 1e4] = math.nan
    vel = np.clip(vel, -50.0, 50.0)
    acc = np.clip(acc, -50.0, 50.0)
    yaw_sp = float(yaw) if not mask & IGNORE_YAW and math.isfinite(yaw) else math.nan
    rate_sp = (
        float(yaw_rate) if not mask & IGNORE_YAW_RATE and math.isfinite(yaw_rate) else math.nan
    )
    if math.isfinite(rate_sp):
        rate_sp = max(-6.0, min(6.0, rate_sp))
    axes_ok = all(
        math.isfinite(pos[i]) or math.isfinite(vel[i]) or math.isfinite(acc[i]) for i in range(3)
    )
    if not axes_ok:
        return None  # commands nothing on some axis: not a usable setpoint (PX4 ignores it)
    return Setpoint(t_s, pos, vel, acc, yaw_sp, rate_sp)


def local_ned_setpoint(
    msg: Any, here_ned_m: FloatArray, yaw_rad: float, t_s: float
) -> Setpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED in its frame (local, local offset, body) -> local NED."""
    frame = int(msg.coordinate_frame)
    pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
    vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
    acc = np.array([msg.afx, msg.afy, msg.afz], dtype=np.float64)
    if frame not in LOCAL_FRAMES:
        return None  # unsupported frame: ignored, as PX4 does
    if frame == MavFrame.LOCAL_OFFSET_NED:
        pos = here_ned_m + pos
    elif frame in (MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED):
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        with np.errstate(invalid="ignore", over="ignore"):
            pos = here_ned_m + rot @ pos
            vel = rot @ vel
            acc = rot @ acc
    return masked_setpoint(pos, vel, acc, int(msg.type_mask), msg.yaw, msg.yaw_rate, t_s)


def global_int_setpoint(
    msg: Any, origin: GeoOrigin, home_amsl_m: float, t_s: float
) -> Setpoint | None:
    """SET_POSITION_TARGET_GLOBAL_INT (AMSL, or relative to ``home_amsl_m``) -> local NED."""
    frame = int(msg.coordinate_frame)
    mask = int(msg.type_mask)
    if frame not in GLOBAL_TARGET_FRAMES:
        return None
    pos = np.full(3, math.nan)
    if not all(mask & b for b in IGNORE_POS):
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        alt = float(msg.alt)
        if frame not in (MavFrame.GLOBAL_INT, MavFrame.GLOBAL):
            alt += home_amsl_m
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            return None
        pos = np.asarray(geodetic_to_ned(origin, (lat, lon, alt)), dtype=np.float64)
    vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
    acc = np.array([msg.afx, msg.afy, msg.afz], dtype=np.float64)
    return masked_setpoint(pos, vel, acc, mask, msg.yaw, msg.yaw_rate, t_s)


def attitude_target_setpoint(msg: Any, airframe: Any, t_s: float) -> Setpoint | None:
    """Attitude + collective thrust, as the acceleration setpoint it commands.

    The vehicle's controller takes trajectory setpoints (eq. 25), so an attitude target becomes
    the acceleration it commands, a = g e3 - (T / m) R_d e3 with T = thrust × the airframe's
    maximum thrust, and the target's yaw. Tilt, heading and thrust are honoured; body-rate
    targets (attitude ignored) are not supported and ignored.
    """
    mask = int(msg.type_mask)
    if mask & IGNORE_ATTITUDE:
        return None
    q = np.asarray(msg.q, dtype=np.float64)
    n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else 0.0
    if not 0.5 < n < 2.0:
        return None
    w, x, y, z = q / n
    r3 = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    t_max = float(airframe.rotor_thrust_max_newton) * len(airframe.rotor_positions_frd_m)
    m = float(airframe.mass_kg)
    hover = m * G_M_S2 / t_max
    thrust = float(msg.thrust) if not mask & IGNORE_THRUST and math.isfinite(msg.thrust) else hover
    thrust = min(max(thrust, 0.0), 1.0)
    acc = np.array([0.0, 0.0, G_M_S2]) - (thrust * t_max / m) * r3
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    nan3 = np.full(3, math.nan)
    return Setpoint(t_s, nan3, nan3.copy(), acc, yaw, math.nan)


class OffboardHandlers:
    """The three offboard messages, decoded and handed to the navigator."""

    def __init__(self, core: FlightCore, runner: PhysicsRunner) -> None:
        self.core = core
        self.runner = runner

    def _use(self, sp: Setpoint | None, ctx: Context) -> None:
        if sp is not None:
            self.core.navigator.offboard_setpoint(sp, ctx.now_s)

    def on_local_ned(self, msg: Any, ctx: Context) -> None:
        """SET_POSITION_TARGET_LOCAL_NED."""
        here = self.runner.state.position_ned_m
        self._use(local_ned_setpoint(msg, here, self.runner.snap.yaw_rad, ctx.now_s), ctx)

    def on_global_int(self, msg: Any, ctx: Context) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT."""
        core = self.core
        home_amsl = core.origin.alt_amsl_m - float(core.navigator.home_ned_m[2])
        self._use(global_int_setpoint(msg, core.origin, home_amsl, ctx.now_s), ctx)

    def on_attitude_target(self, msg: Any, ctx: Context) -> None:
        """SET_ATTITUDE_TARGET."""
        airframe = self.runner.vehicle.airframe
        self._use(attitude_target_setpoint(msg, airframe, ctx.now_s), ctx)
