"""Flight tasks: the primitives the auto modes are built from (PX4 ``flight_mode_manager``).

A task turns the vehicle's estimate into one :class:`links.messages.Setpoint` per call, or
``None`` for "motors off / idle on the ground". The navigator and the mission executor compose
them: fly a smooth path, hold a point, descend and land, stay idle. Tasks read their settings
from the live parameter table at each call.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from links.messages import Setpoint
from sim.commander import LandedState
from sim.params import ParamTable
from sim.pathgen import PathGenerator, PathLimits, SampledPath, limit_path, straight_line_path

FloatArray = NDArray[np.float64]
_NAN3 = np.full(3, math.nan)


@dataclass(frozen=True, slots=True)
class NavContext:
    """The vehicle as the tasks see it (estimate = truth in this simulator)."""

    t_s: float
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    yaw_rad: float
    landed: bool
    armed: bool
    params: ParamTable
    ground_z_m: float = 0.0

    @property
    def height_above_ground_m(self) -> float:
        """Height above the flat ground plane (NED z of the ground minus z)."""
        return self.ground_z_m - float(self.position_ned_m[2])


class FlightTask(ABC):
    """Base class: ``update`` returns a setpoint (or None = idle), ``done`` when finished."""

    landed_state: LandedState | None = None  # None: derive from the landed flag

    @abstractmethod
    def update(self, ctx: NavContext) -> Setpoint | None:
        """The setpoint for this navigator tick (None: rotors idle)."""

    @property
    def done(self) -> bool:
        return False


class IdleTask(FlightTask):
    """On the ground: motors off (or idling); never lifts off."""

    def update(self, ctx: NavContext) -> Setpoint | None:
        return None


class HoldTask(FlightTask):
    """Hold a point (position setpoint with zero feed-forward) and a yaw."""

    def __init__(self, point_ned_m: FloatArray, yaw_rad: float) -> None:
        self.point_ned_m = np.asarray(point_ned_m, dtype=np.float64).copy()
        self.yaw_rad = yaw_rad

    @staticmethod
    def stopping_point(ctx: NavContext) -> FloatArray:
        """Where the vehicle comes to rest braking at MPC_ACC_HOR from its current velocity."""
        v = ctx.velocity_ned_m_s
        a = max(ctx.params.real("MPC_ACC_HOR"), 0.5)
        return ctx.position_ned_m + v * np.linalg.norm(v) / (2.0 * a)

    def update(self, ctx: NavContext) -> Setpoint | None:
        return Setpoint(ctx.t_s, self.point_ned_m.copy(), np.zeros(3), np.zeros(3), self.yaw_rad)


class PathTask(FlightTask):
    """Follow a sampled path from its start time, then hold its last point."""

    def __init__(
        self,
        path: SampledPath,
        t0_s: float,
        yaw_rad: float,
        landed_state: LandedState | None = None,
    ) -> None:
        self.path = path
        self.t0_s = t0_s
        self.yaw_rad = yaw_rad
        self.landed_state = landed_state
        self._elapsed_s = 0.0

    @property
    def end_ned_m(self) -> FloatArray:
        return self.path.position_ned_m[-1]

    def update(self, ctx: NavContext) -> Setpoint | None:
        self._elapsed_s = ctx.t_s - self.t0_s
        p, v, a = self.path.at(self._elapsed_s)
        return Setpoint(ctx.t_s, p, v, a, self.yaw_rad)

    @property
    def done(self) -> bool:
        return self._elapsed_s >= self.path.duration_s


def make_path(
    generator: PathGenerator | None,
    waypoints_ned_m: FloatArray,
    speed_m_s: float,
    ctx: NavContext,
) -> SampledPath:
    """A path from the injected generator, falling back to the built-in straight-line one,
    within the limits the parameters set (:class:`sim.pathgen.PathLimits`, horizontal speed
    ``speed_m_s`` capped at MPC_XY_VEL_MAX) at every sample: an injected path that exceeds them
    is slowed uniformly in time (:func:`sim.pathgen.limit_path`).

    Vertical-only legs (takeoff climbs) always use the built-in profile.
    """
    w = np.asarray(waypoints_ned_m, dtype=np.float64).reshape(-1, 3)
    limits = PathLimits.from_params(ctx.params, speed_m_s)
    horizontal = (
        float(np.max(np.linalg.norm(np.diff(w[:, :2], axis=0), axis=1))) if len(w) > 1 else 0.0
    )
    if generator is not None and horizontal > 1.0:
        try:
            path = generator(w, limits.xy_speed_m_s, ctx.velocity_ned_m_s.copy())
            if np.linalg.norm(path.position_ned_m[-1] - w[-1]) < 0.05:
                return limit_path(path, limits)
        except (ValueError, ArithmeticError):
            pass
    try:
        return straight_line_path(w, limits.xy_speed_m_s, ctx.velocity_ned_m_s, limits=limits)
    except ValueError:
        # Unflyable request (absurd target or speed): hold where we are instead.
        here = ctx.position_ned_m.reshape(1, 3).copy()
        return SampledPath(np.zeros(1), here, np.zeros((1, 3)), np.zeros((1, 3)))


class LandTask(FlightTask):
    """Descend at the PX4 landing speed schedule over a fixed point until touchdown.

    Above MPC_LAND_ALT1 it descends at MPC_Z_VEL_MAX_DN, below MPC_LAND_ALT2 at MPC_LAND_SPEED,
    linearly in between (PX4 ``FlightTaskAuto`` landing). After touchdown it idles (None).
    """

    landed_state: LandedState | None = LandedState.LANDING

    def __init__(self, point_ned_m: FloatArray, yaw_rad: float) -> None:
        self.point_ned_m = np.asarray(point_ned_m, dtype=np.float64).copy()
        self.yaw_rad = yaw_rad
        self.touched_down = False
        self._low_since_s: float | None = None

    def descent_speed_m_s(self, ctx: NavContext) -> float:
        p = ctx.params
        h = ctx.height_above_ground_m
        alt1, alt2 = p.real("MPC_LAND_ALT1"), p.real("MPC_LAND_ALT2")
        fast, slow = p.real("MPC_Z_VEL_MAX_DN"), p.real("MPC_LAND_SPEED")
        if h >= alt1:
            return fast
        if h <= alt2 or alt1 <= alt2:
            return slow
        return slow + (fast - slow) * (h - alt2) / (alt1 - alt2)

    def update(self, ctx: NavContext) -> Setpoint | None:
        if self.touched_down:
            return None
        # Touchdown: the ground contact says so, or nearly on the ground and not moving down.
        low = ctx.height_above_ground_m < 0.15 and abs(float(ctx.velocity_ned_m_s[2])) < 0.25
        if low:
            self._low_since_s = self._low_since_s if self._low_since_s is not None else ctx.t_s
        else:
            self._low_since_s = None
        if ctx.landed or (self._low_since_s is not None and ctx.t_s - self._low_since_s > 0.5):
            self.touched_down = True
            self.landed_state = LandedState.ON_GROUND
            return None
        vz = self.descent_speed_m_s(ctx)
        pos = np.array([self.point_ned_m[0], self.point_ned_m[1], math.nan])
        return Setpoint(ctx.t_s, pos, np.array([0.0, 0.0, vz]), np.zeros(3), self.yaw_rad)

    @property
    def done(self) -> bool:
        return self.touched_down


class TakeoffTask(FlightTask):
    """Climb vertically to an altitude at MPC_TKO_SPEED, then hold there (``done``)."""

    landed_state: LandedState | None = LandedState.TAKEOFF

    def __init__(self, ctx: NavContext, target_ned_m: FloatArray, yaw_rad: float) -> None:
        start = ctx.position_ned_m.copy()
        target = np.asarray(target_ned_m, dtype=np.float64).copy()
        self.target_ned_m = target
        self.yaw_rad = yaw_rad
        speed = ctx.params.real("MPC_TKO_SPEED")
        waypoints = np.vstack([start, target])
        try:
            path = straight_line_path(
                waypoints,
                speed,
                None,
                accel_max_m_s2=ctx.params.real("MPC_ACC_UP_MAX") * 0.5,
                vertical_speed_max_m_s=speed,
            )
        except ValueError:
            self.target_ned_m = start
            path = SampledPath(np.zeros(1), start.reshape(1, 3), np.zeros((1, 3)), np.zeros((1, 3)))
        self._path = PathTask(path, ctx.t_s, yaw_rad, LandedState.TAKEOFF)
        self._done = False

    def update(self, ctx: NavContext) -> Setpoint | None:
        sp = self._path.update(ctx)
        err = np.abs(ctx.position_ned_m - self.target_ned_m)
        if self._path.done and err[2] < 0.3 and np.hypot(err[0], err[1]) < 1.0:
            self._done = True
            self.landed_state = None
        return sp

    @property
    def done(self) -> bool:
        return self._done
