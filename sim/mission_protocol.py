"""The MAVLink mission micro-service, vehicle side: upload, download, clear (pure, no I/O).

:class:`MissionProtocol` (https://mavlink.io/en/services/mission.html): upload (COUNT ->
REQUEST_INT(seq) -> ITEM_INT -> ... -> ACK), download, clear, for mission types 0 (mission),
1 (fence) and 2 (rally). Items are stored as ``links.vocab.WireMissionItem`` exactly as uploaded,
so a download returns them bit for bit (NaN stays NaN). Handlers return the messages to send
(``Out*``; ``sim.mission_service`` puts them on the wire), and :meth:`MissionProtocol.tick`
re-requests a missing item after a retransmission timeout until nothing has been received for
``timeout_s`` (5 s), then the transfer is dropped and the stored mission is kept -- PX4's
``MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT`` (``mavlink_mission.h``), so a lossy link slows an
upload down instead of cancelling it. The retransmission timeout adapts to the link's round trip
(RFC 6298: SRTT + 4 RTTVAR from request-to-item times, Karn's rule), within
``[min_retry_s, retry_s]`` = [0.05, 0.25] s: never slower than PX4's fixed
``MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT`` (0.25 s), much faster on a short link. A repeated COUNT
restarts the upload; duplicated items are ignored; items out of sequence are ignored and the
expected one is asked for again; the last item repeated after the upload completed is answered
with ACCEPTED again (PX4: the GCS missed the final ACK). :func:`validate_item`
refuses at upload what the executor (``sim.mission_exec``) cannot fly, as PX4 does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from links.vocab import (
    GLOBAL_FRAMES,
    MavCmd,
    MavFrame,
    MavMissionResult,
    MavMissionType,
    WireMissionItem,
)

#: NAV commands the executor flies; other ids below 100 are refused at upload.
SUPPORTED_NAV = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TIME,
        MavCmd.NAV_RETURN_TO_LAUNCH,
        MavCmd.NAV_LAND,
        MavCmd.NAV_TAKEOFF,
        MavCmd.NAV_DELAY,
    }
)
#: Frames PX4 flies mission positions in (``mavlink_mission.cpp``): the global ones without the
#: terrain frames, which it refuses (MAV_MISSION_UNSUPPORTED_FRAME).
MISSION_FRAMES = GLOBAL_FRAMES - {MavFrame.GLOBAL_TERRAIN_ALT, MavFrame.GLOBAL_TERRAIN_ALT_INT}
#: Mission types the vehicle stores (MAV_MISSION_TYPE_ALL clears them all).
STORED_TYPES = (MavMissionType.MISSION, MavMissionType.FENCE, MavMissionType.RALLY)
#: NAV commands whose x/y/z are a position.
POSITION_NAV = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TIME,
        MavCmd.NAV_TAKEOFF,
        MavCmd.NAV_LAND,
    }
)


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
    result: MavMissionResult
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
    item: WireMissionItem


Out = OutRequest | OutAck | OutCount | OutItem


def validate_item(item: WireMissionItem) -> MavMissionResult:
    """Whether the executor can fly ``item`` (only mission_type 0 items are checked)."""
    if item.mission_type != MavMissionType.MISSION:
        return MavMissionResult.ACCEPTED
    if item.frame in MISSION_FRAMES:
        if abs(item.x) > 900_000_000:
            return MavMissionResult.INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return MavMissionResult.INVALID_PARAM6_Y
        if math.isfinite(item.z) and abs(item.z) > 20_000.0:
            return MavMissionResult.INVALID_PARAM7
    if item.command < 100:  # NAV commands
        if item.command not in SUPPORTED_NAV:
            return MavMissionResult.UNSUPPORTED
        if item.command in POSITION_NAV and item.frame not in MISSION_FRAMES:
            return MavMissionResult.UNSUPPORTED_FRAME
    return MavMissionResult.ACCEPTED


@dataclass(slots=True)
class _Upload:
    peer: Peer
    mission_type: int
    count: int
    items: list[WireMissionItem] = field(default_factory=list)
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
        on_mission_changed: Callable[[int, list[WireMissionItem]], None] | None = None,
        *,
        max_items: int = 1000,
        retry_s: float = 0.25,
        min_retry_s: float = 0.05,
        timeout_s: float = 5.0,
    ) -> None:
        self.stored: dict[int, list[WireMissionItem]] = {t: [] for t in STORED_TYPES}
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

    def _commit(self, mission_type: int, items: list[WireMissionItem]) -> None:
        self.stored[mission_type] = items
        if self._on_changed is not None:
            self._on_changed(mission_type, items)

    # ------------------------------------------------------------------ upload
    def on_count(self, peer: Peer, count: int, mission_type: int, now_s: float) -> list[Out]:
        """MISSION_COUNT: start (or restart) an upload; 0 clears."""
        if mission_type not in self.stored:
            return [OutAck(peer, MavMissionResult.UNSUPPORTED, mission_type)]
        if count == 0:
            self.upload = None
            self._last_done = None
            self._commit(mission_type, [])
            return [OutAck(peer, MavMissionResult.ACCEPTED, mission_type)]
        if count > self.max_items:
            return [OutAck(peer, MavMissionResult.NO_SPACE, mission_type)]
        self.upload = _Upload(
            peer, mission_type, count, last_activity_s=now_s, last_received_s=now_s
        )
        self._last_done = None
        return [OutRequest(peer, 0, mission_type)]

    def on_item(self, peer: Peer, item: WireMissionItem, now_s: float) -> list[Out]:
        """MISSION_ITEM_INT (or a converted MISSION_ITEM) during an upload."""
        up = self.upload
        if up is None and self._last_done == (peer, item.mission_type, item.seq):
            # PX4 (handle_mission_item_both, IDLE): the GCS repeats the last item because the
            # final ACK was lost; acknowledge again instead of leaving it to time out.
            self.ignored_items += 1
            return [OutAck(peer, MavMissionResult.ACCEPTED, item.mission_type)]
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
        if result is not MavMissionResult.ACCEPTED:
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
        return [OutAck(peer, MavMissionResult.ACCEPTED, up.mission_type)]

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
            return [OutAck(up.peer, MavMissionResult.OPERATION_CANCELLED, up.mission_type)]
        if now_s - up.last_activity_s < self.retransmit_s:
            return []
        up.retries += 1
        up.last_activity_s = now_s
        return [OutRequest(up.peer, len(up.items), up.mission_type)]

    # ------------------------------------------------------------------ download, clear
    def on_request_list(self, peer: Peer, mission_type: int) -> list[Out]:
        """MISSION_REQUEST_LIST → MISSION_COUNT."""
        if mission_type not in self.stored:
            return [OutAck(peer, MavMissionResult.UNSUPPORTED, mission_type)]
        return [OutCount(peer, len(self.stored[mission_type]), mission_type)]

    def on_request_item(self, peer: Peer, seq: int, mission_type: int) -> list[Out]:
        """MISSION_REQUEST_INT (or MISSION_REQUEST) → the stored item."""
        items = self.stored.get(mission_type)
        if items is None:
            return [OutAck(peer, MavMissionResult.UNSUPPORTED, mission_type)]
        if not 0 <= seq < len(items):
            return [OutAck(peer, MavMissionResult.INVALID_SEQUENCE, mission_type)]
        return [OutItem(peer, items[seq])]

    def on_clear_all(self, peer: Peer, mission_type: int) -> list[Out]:
        """MISSION_CLEAR_ALL (type 255 clears all)."""
        types = list(self.stored) if mission_type == MavMissionType.ALL else [mission_type]
        if any(t not in self.stored for t in types):
            return [OutAck(peer, MavMissionResult.UNSUPPORTED, mission_type)]
        self.upload = None
        self._last_done = None
        for t in types:
            self._commit(t, [])
        return [OutAck(peer, MavMissionResult.ACCEPTED, mission_type)]
