"""Mission execution with PX4 semantics, on the navigator's clock.

:class:`MissionExecutor` flies the stored mission (``links.vocab.WireMissionItem`` items, as the
protocol of ``sim.mission_protocol`` stored them) with the flight tasks: takeoff, waypoints
(hold time p1, acceptance radius p2 else NAV_ACC_RAD, yaw p4), loiter time / delay, land (then
the commander's auto-disarm), RTL, DO_CHANGE_SPEED, DO_JUMP; it takes off by itself when
MISSION starts armed on the ground; reports MISSION_ITEM_REACHED on real arrival.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from links.codec import mavlink
from links.geo import GeoOrigin, geodetic_to_ned
from links.vocab import RELATIVE_ALT_FRAMES, MavCmd, WireMissionItem
from sim.flight_tasks import (
    FlightTask,
    HoldTask,
    IdleTask,
    LandTask,
    NavContext,
    PathTask,
    TakeoffTask,
    make_path,
)
from sim.mission_protocol import MISSION_FRAMES
from sim.pathgen import PathGenerator

FloatArray = NDArray[np.float64]


class MissionState(enum.IntEnum):
    """MISSION_STATE of MISSION_CURRENT (pymavlink's numbers)."""

    UNKNOWN = mavlink.MISSION_STATE_UNKNOWN
    NO_MISSION = mavlink.MISSION_STATE_NO_MISSION
    NOT_STARTED = mavlink.MISSION_STATE_NOT_STARTED
    ACTIVE = mavlink.MISSION_STATE_ACTIVE
    PAUSED = mavlink.MISSION_STATE_PAUSED
    COMPLETE = mavlink.MISSION_STATE_COMPLETE


@dataclass(frozen=True, slots=True)
class MissionEvents:
    """What one executor update produced."""

    reached: tuple[int, ...] = ()
    current_changed: bool = False
    request_rtl: bool = False


class MissionExecutor:
    """Flies the stored mission (mission_type 0) on the navigator's clock.

    Parameters
    ----------
    origin
        WGS-84 origin of the local NED frame.
    home_ned_m
        Callable giving the current home position in the local frame (set at arming).
    path_generator
        Injected smooth-path generator (None: the built-in straight-line profile).
    """

    def __init__(
        self,
        origin: GeoOrigin,
        home_ned_m: Callable[[], FloatArray],
        path_generator: PathGenerator | None = None,
    ) -> None:
        self.origin = origin
        self._home = home_ned_m
        self.path_generator = path_generator
        self.items: list[WireMissionItem] = []
        self.current_seq = 0
        self.state = MissionState.NO_MISSION
        self.speed_override_m_s: float | None = None
        self._task: FlightTask | None = None
        self._task_seq: int | None = None
        self._chain: list[int] = []
        self._hold_until_s: float | None = None
        self._jump_counts: dict[int, int] = {}
        self._reached: list[int] = []
        self._current_changed = False
        self._rtl = False

    # ------------------------------------------------------------------ mission management
    @property
    def valid(self) -> bool:
        """A non-empty mission is stored (uploads are validated item by item)."""
        return bool(self.items)

    def load(self, items: list[WireMissionItem]) -> None:
        """Replace the mission (after an upload or a clear)."""
        self.items = list(items)
        flagged = [i for i, it in enumerate(self.items) if it.current]
        self.current_seq = flagged[0] if flagged else 0
        self.state = MissionState.NOT_STARTED if self.items else MissionState.NO_MISSION
        self._reset_task()
        self._jump_counts.clear()
        self.speed_override_m_s = None
        self._current_changed = True

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: jump to ``seq``; False if out of range."""
        if not 0 <= seq < len(self.items):
            return False
        self.current_seq = seq
        if self.state is MissionState.COMPLETE:
            self.state = MissionState.PAUSED
        self._reset_task()
        self._current_changed = True
        return True

    def pause(self) -> None:
        """Left MISSION mode: the next entry resumes the current item."""
        if self.state is MissionState.ACTIVE:
            self.state = MissionState.PAUSED
        self._reset_task()

    def _reset_task(self) -> None:
        self._task = None
        self._task_seq = None
        self._chain = []
        self._hold_until_s = None

    def on_enter(self) -> None:
        """MISSION mode was entered: restart a finished mission, else resume."""
        if self.state is MissionState.COMPLETE and self.items:
            self.current_seq = 0
            self._jump_counts.clear()
            self._current_changed = True
        self._reset_task()

    # ------------------------------------------------------------------ geometry
    def item_position_ned(self, item: WireMissionItem, ctx: NavContext) -> FloatArray:
        """NED position of a global item; 0/0 lat/lon or NaN alt mean "here"."""
        here = ctx.position_ned_m
        if item.frame not in MISSION_FRAMES or (item.x == 0 and item.y == 0):
            ned = here.copy()
        else:
            home = self._home()
            home_alt_amsl = self.origin.alt_amsl_m - float(home[2])
            alt = item.z + home_alt_amsl if item.frame in RELATIVE_ALT_FRAMES else item.z
            if not math.isfinite(alt):
                alt = self.origin.alt_amsl_m - float(here[2])
            ned = geodetic_to_ned(self.origin, (item.x * 1e-7, item.y * 1e-7, alt))
        if item.frame in MISSION_FRAMES and not math.isfinite(item.z):
            ned[2] = here[2]
        return np.asarray(ned, dtype=np.float64)

    def cruise_speed_m_s(self, ctx: NavContext) -> float:
        if self.speed_override_m_s is not None:
            return self.speed_override_m_s
        return ctx.params.real("MPC_XY_CRUISE")

    # ------------------------------------------------------------------ stepping
    def update(self, ctx: NavContext) -> tuple[FlightTask, MissionEvents]:
        """Advance the mission; returns the task to fly now and the progress events."""
        task = self._update(ctx)
        ev = MissionEvents(tuple(self._reached), self._current_changed, self._rtl)
        self._reached.clear()
        self._current_changed = False
        self._rtl = False
        return task, ev

    def _advance(self, ctx: NavContext, reached: bool = True) -> None:
        if reached:
            self._reached.append(self.current_seq)
        self.current_seq += 1
        self._current_changed = True
        self._task = None
        self._task_seq = None
        self._hold_until_s = None
        if self.current_seq >= len(self.items):
            self.current_seq = len(self.items) - 1
            self.state = MissionState.COMPLETE
            self._task = HoldTask(ctx.position_ned_m, ctx.yaw_rad) if not ctx.landed else IdleTask()

    def _update(self, ctx: NavContext) -> FlightTask:
        if not self.items:
            return HoldTask(ctx.position_ned_m, ctx.yaw_rad) if not ctx.landed else IdleTask()
        if self.state is MissionState.COMPLETE:
            if self._task is None or (ctx.landed and not isinstance(self._task, IdleTask)):
                self._task = IdleTask() if ctx.landed else HoldTask(ctx.position_ned_m, ctx.yaw_rad)
            return self._task
        if not ctx.armed:
            return IdleTask()
        if self.state in (MissionState.NOT_STARTED, MissionState.PAUSED):
            self.state = MissionState.ACTIVE
            self._current_changed = True
        # Guard against zero-time loops of DO items (e.g. DO_JUMP to itself).
        for _ in range(len(self.items) + 2):
            if self.state is MissionState.COMPLETE:
                return self._task or HoldTask(ctx.position_ned_m, ctx.yaw_rad)
            item = self.items[self.current_seq]
            if self._task is None or self._task_seq != self.current_seq:
                # Armed on the ground with a non-takeoff item: PX4 takes off by itself first.
                if (
                    ctx.landed
                    and item.command not in (MavCmd.NAV_TAKEOFF,)
                    and not isinstance(self._task, TakeoffTask)
                ):
                    self._task = self._auto_takeoff(ctx)
                    self._task_seq = None
                    if self._task is not None:
                        self._task.update(ctx)
                        return self._task
                if isinstance(self._task, TakeoffTask) and self._task_seq is None:
                    if not self._task.done:
                        return self._task
                started = self._start_item(item, ctx)
                if not started:
                    continue  # an immediate (DO_*) item: go on within this update
            finished = self._check_item(item, ctx)
            if finished:
                continue
            return self._task if self._task is not None else IdleTask()
        return self._task if self._task is not None else IdleTask()

    def _auto_takeoff(self, ctx: NavContext) -> FlightTask | None:
        """Climb vertically to max(MIS_TAKEOFF_ALT, first NAV item's altitude)."""
        home = self._home()
        target_height = ctx.params.real("MIS_TAKEOFF_ALT")
        for it in self.items[self.current_seq :]:
            if it.command < 100 and it.frame in MISSION_FRAMES and it.command != MavCmd.NAV_LAND:
                target_height = max(
                    target_height, float(home[2]) - float(self.item_position_ned(it, ctx)[2])
                )
                break
        target = ctx.position_ned_m.copy()
        target[2] = float(home[2]) - target_height
        return TakeoffTask(ctx, target, ctx.yaw_rad)

    def _chain_from(self, seq: int) -> list[int]:
        """Consecutive NAV_WAYPOINT items flown through without stopping, from ``seq``."""
        chain = [seq]
        while True:
            it = self.items[chain[-1]]
            nxt = chain[-1] + 1
            if (
                it.param1 > 0
                or nxt >= len(self.items)
                or self.items[nxt].command != MavCmd.NAV_WAYPOINT
            ):
                return chain
            chain.append(nxt)

    def _fly_to(self, seqs: list[int], ctx: NavContext) -> None:
        pts = [ctx.position_ned_m.copy()] + [
            self.item_position_ned(self.items[s], ctx) for s in seqs
        ]
        target = pts[1]
        yaw = self._leg_yaw(self.items[seqs[0]], ctx.position_ned_m, target, ctx.yaw_rad)
        path = make_path(self.path_generator, np.vstack(pts), self.cruise_speed_m_s(ctx), ctx)
        self._task = PathTask(path, ctx.t_s, yaw)
        self._chain = list(seqs)

    @staticmethod
    def _leg_yaw(
        item: WireMissionItem, start: FloatArray, end: FloatArray, yaw_now: float
    ) -> float:
        if item.command == MavCmd.NAV_WAYPOINT and math.isfinite(item.param4):
            return math.radians(item.param4)
        d = end[:2] - start[:2]
        if float(np.hypot(d[0], d[1])) > 2.0:
            return math.atan2(float(d[1]), float(d[0]))
        return yaw_now

    def _start_item(self, item: WireMissionItem, ctx: NavContext) -> bool:
        """Create the task of ``item``; False if it completed at once (DO_* items)."""
        self._task_seq = self.current_seq
        self._hold_until_s = None
        cmd = item.command
        if cmd == MavCmd.NAV_WAYPOINT:
            self._fly_to(self._chain_from(self.current_seq), ctx)
        elif cmd in (MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LOITER_UNLIM):
            self._fly_to([self.current_seq], ctx)
        elif cmd == MavCmd.NAV_TAKEOFF:
            target = self.item_position_ned(item, ctx)
            home = self._home()
            height = max(float(home[2]) - float(target[2]), 0.5)
            climb_to = ctx.position_ned_m.copy()
            climb_to[2] = float(home[2]) - height
            if ctx.landed or climb_to[2] < ctx.position_ned_m[2] - 0.3:
                self._task = TakeoffTask(ctx, climb_to, ctx.yaw_rad)
            else:
                self._task = HoldTask(ctx.position_ned_m, ctx.yaw_rad)
        elif cmd == MavCmd.NAV_LAND:
            target = self.item_position_ned(item, ctx)
            target[2] = ctx.position_ned_m[2]
            if float(np.hypot(*(target[:2] - ctx.position_ned_m[:2]))) > 1.0:
                path = make_path(
                    self.path_generator,
                    np.vstack([ctx.position_ned_m, target]),
                    self.cruise_speed_m_s(ctx),
                    ctx,
                )
                self._task = PathTask(path, ctx.t_s, ctx.yaw_rad)
            else:
                self._task = LandTask(target, ctx.yaw_rad)
        elif cmd == MavCmd.NAV_DELAY:
            self._task = HoldTask(HoldTask.stopping_point(ctx), ctx.yaw_rad)
            self._hold_until_s = ctx.t_s + max(
                0.0, item.param1 if math.isfinite(item.param1) else 0.0
            )
        elif cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            self._rtl = True
            self._advance(ctx)
            return False
        elif cmd == MavCmd.DO_CHANGE_SPEED:
            speed = item.param2
            if math.isfinite(speed) and speed > 0:
                self.speed_override_m_s = float(speed)
            elif math.isfinite(speed) and speed < 0:
                self.speed_override_m_s = None
            self._advance(ctx, reached=False)
            return False
        elif cmd == MavCmd.DO_JUMP:
            jump_to = int(item.param1)
            repeat = int(item.param2) if math.isfinite(item.param2) else 0
            done = self._jump_counts.get(self.current_seq, 0)
            if 0 <= jump_to < len(self.items) and (repeat < 0 or done < repeat):
                self._jump_counts[self.current_seq] = done + 1
                self.current_seq = jump_to
                self._current_changed = True
                self._task = None
                self._task_seq = None
            else:
                self._advance(ctx, reached=False)
            return False
        else:
            # Camera, gimbal and other DO_* items have no effect on a simulated vehicle.
            self._advance(ctx, reached=False)
            return False
        return True

    def _within(self, item: WireMissionItem, ctx: NavContext) -> bool:
        target = self.item_position_ned(item, ctx)
        p = ctx.params
        radius = (
            item.param2
            if (
                item.command == MavCmd.NAV_WAYPOINT
                and math.isfinite(item.param2)
                and item.param2 > 0
            )
            else p.real("NAV_ACC_RAD")
        )
        d = target - ctx.position_ned_m
        return float(np.hypot(d[0], d[1])) <= radius and abs(float(d[2])) <= p.real(
            "NAV_MC_ALT_RAD"
        )

    def _check_item(self, item: WireMissionItem, ctx: NavContext) -> bool:
        """Whether the current item finished in this update (then it has been advanced)."""
        task = self._task
        cmd = item.command
        if task is None:
            return False
        task.update(ctx)
        if cmd == MavCmd.NAV_TAKEOFF:
            if task.done or isinstance(task, HoldTask):
                self._advance(ctx)
                return True
            return False
        if cmd == MavCmd.NAV_LAND:
            if isinstance(task, PathTask) and task.done:
                self._task = LandTask(task.end_ned_m, ctx.yaw_rad)
                return False
            if isinstance(task, LandTask) and task.done:
                self._advance(ctx)
                return True
            return False
        if cmd == MavCmd.NAV_DELAY:
            if self._hold_until_s is not None and ctx.t_s >= self._hold_until_s:
                self._advance(ctx)
                return True
            return False
        if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LOITER_UNLIM):
            if self._hold_until_s is not None:
                if ctx.t_s >= self._hold_until_s:
                    self._advance(ctx)
                    return True
                return False
            if not self._within(item, ctx):
                if isinstance(task, PathTask) and task.done:
                    # Missed (or not yet at) the point when the path ended: fly to it again.
                    remaining = (
                        self._chain[self._chain.index(self.current_seq) :]
                        if self.current_seq in self._chain
                        else [self.current_seq]
                    )
                    if (
                        float(
                            np.linalg.norm(self.item_position_ned(item, ctx) - ctx.position_ned_m)
                        )
                        > 0.2
                    ):
                        self._fly_to(remaining, ctx)
                return False
            hold = item.param1 if math.isfinite(item.param1) else 0.0
            if cmd == MavCmd.NAV_LOITER_UNLIM:
                self._task = HoldTask(self.item_position_ned(item, ctx), ctx.yaw_rad)
                return False
            last_of_chain = not self._chain or self.current_seq == self._chain[-1]
            if hold > 0.0 or (last_of_chain and cmd != MavCmd.NAV_WAYPOINT):
                self._task = HoldTask(
                    self.item_position_ned(item, ctx), getattr(task, "yaw_rad", ctx.yaw_rad)
                )
                self._hold_until_s = ctx.t_s + max(hold, 0.0)
                return False
            if last_of_chain:
                self._advance(ctx)
                return True
            # Fly-through waypoint inside a chain: report it and keep flying the same path,
            # now heading for the next waypoint (PX4 MIS_YAWMODE 0: front to waypoint).
            self._reached.append(self.current_seq)
            self.current_seq += 1
            self._current_changed = True
            self._task_seq = self.current_seq
            if isinstance(task, PathTask):
                nxt = self.items[self.current_seq]
                task.yaw_rad = self._leg_yaw(
                    nxt, ctx.position_ned_m, self.item_position_ned(nxt, ctx), task.yaw_rad
                )
            return True
        self._advance(ctx, reached=False)
        return True
