"""Missions: storage, the MAVLink mission protocol (vehicle side) and execution (PX4 semantics).

* :class:`MissionItem` holds an item exactly as uploaded (MISSION_ITEM_INT fields), so a
  download returns it bit for bit (NaN stays NaN).
* :class:`MissionProtocol` is the vehicle side of the MAVLink mission micro-service
  (https://mavlink.io/en/services/mission.html): upload (COUNT → REQUEST_INT(seq) → ITEM_INT →
  ... → ACK), download, clear, for mission types 0 (mission), 1 (fence) and 2 (rally). It is
  pure: handlers return the messages to send (``Out*``), and :meth:`MissionProtocol.tick`
  re-requests a missing item after a retransmission timeout until nothing has been received for
  ``timeout_s`` (5 s), then the transfer is dropped and the stored mission is kept -- PX4's
  ``MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT`` (``mavlink_mission.h``), so a lossy link slows an
  upload down instead of cancelling it. The retransmission timeout adapts to the link's round
  trip (RFC 6298: SRTT + 4 RTTVAR from request-to-item times, Karn's rule), within
  ``[min_retry_s, retry_s]`` = [0.05, 0.25] s: never slower than PX4's fixed
  ``MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT`` (0.25 s), much faster on a short link (a 100-item
  upload through 20 % loss each way takes ~14 s at a fixed 0.25 s). A
  repeated COUNT restarts the upload; duplicated items are ignored; items out of sequence are
  ignored and the expected one is asked for again; the last item repeated after the upload
  completed is answered with ACCEPTED again (PX4: the GCS missed the final ACK).
* :class:`MissionExecutor` flies the stored mission with the flight tasks: takeoff, waypoints
  (hold time p1, acceptance radius p2 else NAV_ACC_RAD, yaw p4), loiter time / delay, land (then
  the commander's auto-disarm), RTL, DO_CHANGE_SPEED, DO_JUMP; it takes off by itself when
  MISSION starts armed on the ground; reports MISSION_ITEM_REACHED on real arrival.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from links.geo import GeoOrigin, geodetic_to_ned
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
from sim.pathgen import PathGenerator

FloatArray = NDArray[np.float64]

# MAV_CMD numbers used here (kept numeric so sim needs no pymavlink).
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_DELAY = 93
DO_JUMP = 177
DO_CHANGE_SPEED = 178
#: NAV commands the executor flies; other ids below 100 are refused at upload.
SUPPORTED_NAV = frozenset(
    {
        NAV_WAYPOINT,
        NAV_LOITER_UNLIM,
        NAV_LOITER_TIME,
        NAV_RETURN_TO_LAUNCH,
        NAV_LAND,
        NAV_TAKEOFF,
        NAV_DELAY,
    }
)
# MAV_FRAME
FRAME_GLOBAL = 0
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
GLOBAL_FRAMES = frozenset(
    {FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT}
)
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionState(enum.IntEnum):
    """MISSION_STATE of MISSION_CURRENT."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One item exactly as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


Peer = tuple[int, int]


@dataclass(frozen=True, slots=True)
class OutRequest:
    """Send MISSION_REQUEST_INT(seq) to ``peer``."""

    peer: Peer
    seq: int
    mission_type: int


@dataclass(frozen=True, slots=True)
class OutAck:
    """Send MISSION_ACK(result) to ``peer``."""

    peer: Peer
    result: MissionResult
    mission_type: int


@dataclass(frozen=True, slots=True)
class OutCount:
    """Send MISSION_COUNT(count) to ``peer``."""

    peer: Peer
    count: int
    mission_type: int


@dataclass(frozen=True, slots=True)
class OutItem:
    """Send MISSION_ITEM_INT(item) to ``peer``."""

    peer: Peer
    item: MissionItem


Out = OutRequest | OutAck | OutCount | OutItem


def validate_item(item: MissionItem) -> MissionResult:
    """Whether the executor can fly ``item`` (only mission_type 0 items are checked)."""
    if item.mission_type != 0:
        return MissionResult.ACCEPTED
    if item.frame in GLOBAL_FRAMES:
        if abs(item.x) > 900_000_000:
            return MissionResult.INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return MissionResult.INVALID_PARAM6_Y
        if math.isfinite(item.z) and abs(item.z) > 20_000.0:
            return MissionResult.INVALID_PARAM7
    if item.command < 100:  # NAV commands
        if item.command not in SUPPORTED_NAV:
            return MissionResult.UNSUPPORTED
        needs_position = item.command in (
            NAV_WAYPOINT,
            NAV_LOITER_UNLIM,
            NAV_LOITER_TIME,
            NAV_TAKEOFF,
            NAV_LAND,
        )
        if needs_position and item.frame not in GLOBAL_FRAMES:
            return MissionResult.UNSUPPORTED_FRAME
    return MissionResult.ACCEPTED


@dataclass(slots=True)
class _Upload:
    peer: Peer
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_activity_s: float = 0.0  # last request sent (the retry timer)
    retries: int = 0
    last_received_s: float = 0.0  # last item received (the protocol timeout)


class MissionProtocol:
    """Vehicle side of the mission micro-service, for mission types 0, 1 and 2.

    Parameters
    ----------
    on_mission_changed
        Called with (mission_type, items) after an upload or a clear was committed.
    max_items
        Capacity per type; a larger COUNT is answered NO_SPACE.
    retry_s, min_retry_s, timeout_s
        Re-request a missing item after the adaptive retransmission timeout (within
        ``[min_retry_s, retry_s]``, ``retry_s`` until a round trip was measured; wall clock)
        until nothing was received from the client for ``timeout_s``, then drop the transfer
        (PX4: a fixed 0.25 s and 5 s).
    """

    def __init__(
        self,
        on_mission_changed: Callable[[int, list[MissionItem]], None] | None = None,
        *,
        max_items: int = 1000,
        retry_s: float = 0.25,
        min_retry_s: float = 0.05,
        timeout_s: float = 5.0,
    ) -> None:
        self.stored: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self._on_changed = on_mission_changed
        self.max_items = max_items
        self.retry_s = retry_s
        self.min_retry_s = min_retry_s
        self.timeout_s = timeout_s
        #: Smoothed round trip and its variation (RFC 6298), None until measured.
        self.srtt_s: float | None = None
        self.rttvar_s = 0.0
        self.upload: _Upload | None = None
        #: (peer, mission_type, last seq) of the last completed upload: its final ACK may be lost
        self._last_done: tuple[Peer, int, int] | None = None
        #: Counts: transfers completed, dropped (client vanished), items ignored.
        self.completed = 0
        self.dropped = 0
        self.ignored_items = 0

    def _commit(self, mission_type: int, items: list[MissionItem]) -> None:
        self.stored[mission_type] = items
        if self._on_changed is not None:
            self._on_changed(mission_type, items)

    # ------------------------------------------------------------------ upload
    def on_count(self, peer: Peer, count: int, mission_type: int, now_s: float) -> list[Out]:
        """MISSION_COUNT: start (or restart) an upload; 0 clears."""
        if mission_type not in self.stored:
            return [OutAck(peer, MissionResult.UNSUPPORTED, mission_type)]
        if count == 0:
            self.upload = None
            self._last_done = None
            self._commit(mission_type, [])
            return [OutAck(peer, MissionResult.ACCEPTED, mission_type)]
        if count > self.max_items:
            return [OutAck(peer, MissionResult.NO_SPACE, mission_type)]
        self.upload = _Upload(
            peer, mission_type, count, last_activity_s=now_s, last_received_s=now_s
        )
        self._last_done = None
        return [OutRequest(peer, 0, mission_type)]

    def on_item(self, peer: Peer, item: MissionItem, now_s: float) -> list[Out]:
        """MISSION_ITEM_INT (or a converted MISSION_ITEM) during an upload."""
        up = self.upload
        if up is None and self._last_done == (peer, item.mission_type, item.seq):
            # PX4 (handle_mission_item_both, IDLE): the GCS repeats the last item because the
            # final ACK was lost; acknowledge again instead of leaving it to time out.
            self.ignored_items += 1
            return [OutAck(peer, MissionResult.ACCEPTED, item.mission_type)]
        if up is None or up.peer != peer or up.mission_type != item.mission_type:
            self.ignored_items += 1
            return []
        up.last_received_s = now_s
        expected = len(up.items)
        if item.seq != expected:
            self.ignored_items += 1
            if item.seq > expected:  # out of sequence: ask again for the one we need
                up.last_activity_s = now_s
                return [OutRequest(peer, expected, up.mission_type)]
            return []  # a duplicate of an item already stored
        result = validate_item(item)
        if result is not MissionResult.ACCEPTED:
            self.upload = None
            return [OutAck(peer, result, up.mission_type)]
        if up.retries == 0:  # Karn: a re-requested item says nothing about the round trip
            self._rtt_sample(now_s - up.last_activity_s)
        up.items.append(item)
        up.last_activity_s = now_s
        up.retries = 0
        if len(up.items) < up.count:
            return [OutRequest(peer, len(up.items), up.mission_type)]
        self.upload = None
        self.completed += 1
        self._last_done = (peer, up.mission_type, up.count - 1)
        self._commit(up.mission_type, up.items)
        return [OutAck(peer, MissionResult.ACCEPTED, up.mission_type)]

    def _rtt_sample(self, rtt_s: float) -> None:
        rtt_s = max(0.0, rtt_s)
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = rtt_s, rtt_s / 2.0
        else:
            self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - rtt_s)
            self.srtt_s = 0.875 * self.srtt_s + 0.125 * rtt_s

    @property
    def retransmit_s(self) -> float:
        """The current re-request timeout (RFC 6298 RTO clamped to [min_retry_s, retry_s])."""
        if self.srtt_s is None:
            return self.retry_s
        rto = self.srtt_s + 4.0 * self.rttvar_s
        return min(self.retry_s, max(self.min_retry_s, rto))

    def tick(self, now_s: float) -> list[Out]:
        """Re-request the missing item on timeout; give up after ``timeout_s`` of silence."""
        up = self.upload
        if up is None:
            return []
        if now_s - up.last_received_s > self.timeout_s:
            self.upload = None
            self.dropped += 1
            return [OutAck(up.peer, MissionResult.OPERATION_CANCELLED, up.mission_type)]
        if now_s - up.last_activity_s < self.retransmit_s:
            return []
        up.retries += 1
        up.last_activity_s = now_s
        return [OutRequest(up.peer, len(up.items), up.mission_type)]

    # ------------------------------------------------------------------ download, clear
    def on_request_list(self, peer: Peer, mission_type: int) -> list[Out]:
        """MISSION_REQUEST_LIST → MISSION_COUNT."""
        if mission_type not in self.stored:
            return [OutAck(peer, MissionResult.UNSUPPORTED, mission_type)]
        return [OutCount(peer, len(self.stored[mission_type]), mission_type)]

    def on_request_item(self, peer: Peer, seq: int, mission_type: int) -> list[Out]:
        """MISSION_REQUEST_INT (or MISSION_REQUEST) → the stored item."""
        items = self.stored.get(mission_type)
        if items is None:
            return [OutAck(peer, MissionResult.UNSUPPORTED, mission_type)]
        if not 0 <= seq < len(items):
            return [OutAck(peer, MissionResult.INVALID_SEQUENCE, mission_type)]
        return [OutItem(peer, items[seq])]

    def on_clear_all(self, peer: Peer, mission_type: int) -> list[Out]:
        """MISSION_CLEAR_ALL (type 255 clears all)."""
        types = list(self.stored) if mission_type == 255 else [mission_type]
        if any(t not in self.stored for t in types):
            return [OutAck(peer, MissionResult.UNSUPPORTED, mission_type)]
        self.upload = None
        self._last_done = None
        for t in types:
            self._commit(t, [])
        return [OutAck(peer, MissionResult.ACCEPTED, mission_type)]


# ====================================================================== execution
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
        self.items: list[MissionItem] = []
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

    def load(self, items: list[MissionItem]) -> None:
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
    def item_position_ned(self, item: MissionItem, ctx: NavContext) -> FloatArray:
        """NED position of a global item; 0/0 lat/lon or NaN alt mean "here"."""
        here = ctx.position_ned_m
        if item.frame not in GLOBAL_FRAMES or (item.x == 0 and item.y == 0):
            ned = here.copy()
        else:
            home = self._home()
            home_alt_amsl = self.origin.alt_amsl_m - float(home[2])
            alt = item.z + home_alt_amsl if item.frame in RELATIVE_FRAMES else item.z
            if not math.isfinite(alt):
                alt = self.origin.alt_amsl_m - float(here[2])
            ned = geodetic_to_ned(self.origin, (item.x * 1e-7, item.y * 1e-7, alt))
        if item.frame in GLOBAL_FRAMES and not math.isfinite(item.z):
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
                    and item.command not in (NAV_TAKEOFF,)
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
            if it.command < 100 and it.frame in GLOBAL_FRAMES and it.command != NAV_LAND:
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
            if it.param1 > 0 or nxt >= len(self.items) or self.items[nxt].command != NAV_WAYPOINT:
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
    def _leg_yaw(item: MissionItem, start: FloatArray, end: FloatArray, yaw_now: float) -> float:
        if item.command == NAV_WAYPOINT and math.isfinite(item.param4):
            return math.radians(item.param4)
        d = end[:2] - start[:2]
        if float(np.hypot(d[0], d[1])) > 2.0:
            return math.atan2(float(d[1]), float(d[0]))
        return yaw_now

    def _start_item(self, item: MissionItem, ctx: NavContext) -> bool:
        """Create the task of ``item``; False if it completed at once (DO_* items)."""
        self._task_seq = self.current_seq
        self._hold_until_s = None
        cmd = item.command
        if cmd == NAV_WAYPOINT:
            self._fly_to(self._chain_from(self.current_seq), ctx)
        elif cmd in (NAV_LOITER_TIME, NAV_LOITER_UNLIM):
            self._fly_to([self.current_seq], ctx)
        elif cmd == NAV_TAKEOFF:
            target = self.item_position_ned(item, ctx)
            home = self._home()
            height = max(float(home[2]) - float(target[2]), 0.5)
            climb_to = ctx.position_ned_m.copy()
            climb_to[2] = float(home[2]) - height
            if ctx.landed or climb_to[2] < ctx.position_ned_m[2] - 0.3:
                self._task = TakeoffTask(ctx, climb_to, ctx.yaw_rad)
            else:
                self._task = HoldTask(ctx.position_ned_m, ctx.yaw_rad)
        elif cmd == NAV_LAND:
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
        elif cmd == NAV_DELAY:
            self._task = HoldTask(HoldTask.stopping_point(ctx), ctx.yaw_rad)
            self._hold_until_s = ctx.t_s + max(
                0.0, item.param1 if math.isfinite(item.param1) else 0.0
            )
        elif cmd == NAV_RETURN_TO_LAUNCH:
            self._rtl = True
            self._advance(ctx)
            return False
        elif cmd == DO_CHANGE_SPEED:
            speed = item.param2
            if math.isfinite(speed) and speed > 0:
                self.speed_override_m_s = float(speed)
            elif math.isfinite(speed) and speed < 0:
                self.speed_override_m_s = None
            self._advance(ctx, reached=False)
            return False
        elif cmd == DO_JUMP:
            target, repeat = int(item.param1), int(item.param2) if math.isfinite(item.param2) else 0
            done = self._jump_counts.get(self.current_seq, 0)
            if 0 <= target < len(self.items) and (repeat < 0 or done < repeat):
                self._jump_counts[self.current_seq] = done + 1
                self.current_seq = target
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

    def _within(self, item: MissionItem, ctx: NavContext) -> bool:
        target = self.item_position_ned(item, ctx)
        p = ctx.params
        radius = (
            item.param2
            if (item.command == NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0)
            else p.real("NAV_ACC_RAD")
        )
        d = target - ctx.position_ned_m
        return float(np.hypot(d[0], d[1])) <= radius and abs(float(d[2])) <= p.real(
            "NAV_MC_ALT_RAD"
        )

    def _check_item(self, item: MissionItem, ctx: NavContext) -> bool:
        """Whether the current item finished in this update (then it has been advanced)."""
        task = self._task
        cmd = item.command
        if task is None:
            return False
        task.update(ctx)
        if cmd == NAV_TAKEOFF:
            if task.done or isinstance(task, HoldTask):
                self._advance(ctx)
                return True
            return False
        if cmd == NAV_LAND:
            if isinstance(task, PathTask) and task.done:
                self._task = LandTask(task.end_ned_m, ctx.yaw_rad)
                return False
            if isinstance(task, LandTask) and task.done:
                self._advance(ctx)
                return True
            return False
        if cmd == NAV_DELAY:
            if self._hold_until_s is not None and ctx.t_s >= self._hold_until_s:
                self._advance(ctx)
                return True
            return False
        if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM):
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
            if cmd == NAV_LOITER_UNLIM:
                self._task = HoldTask(self.item_position_ned(item, ctx), ctx.yaw_rad)
                return False
            last_of_chain = not self._chain or self.current_seq == self._chain[-1]
            if hold > 0.0 or (last_of_chain and cmd != NAV_WAYPOINT):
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
