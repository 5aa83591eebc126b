"""Mission glue: MAVLink mission messages in, ``MissionProtocol`` outputs out on the wire.

The protocol itself is pure (``sim.mission_protocol``); this room decodes the inbound messages
(MISSION_COUNT, MISSION_ITEM_INT and the deprecated float MISSION_ITEM through
``links.vocab.WireMissionItem``, MISSION_REQUEST_LIST, MISSION_REQUEST(_INT), MISSION_CLEAR_ALL,
MISSION_SET_CURRENT) and turns each ``Out`` into its wire message: replies go to the sender on its
link, retries of the protocol's timer to every link.
"""

from __future__ import annotations

import time
from typing import Any

from links.vocab import MavMissionType, WireMissionItem
from sim.commander import Severity
from sim.context import Context
from sim.flight_core import FlightCore
from sim.mailbox import Mailbox
from sim.mission_protocol import MissionProtocol, Out, OutAck, OutCount, OutItem, OutRequest
from sim.runner import PhysicsRunner


def out_message(mav: Any, out: Out) -> Any:
    """The wire message of one protocol output, built with pymavlink's factory ``mav``."""
    sysid, compid = out.peer
    if isinstance(out, OutRequest):
        return mav.mission_request_int_encode(sysid, compid, out.seq, out.mission_type)
    if isinstance(out, OutAck):
        return mav.mission_ack_encode(sysid, compid, int(out.result), out.mission_type)
    if isinstance(out, OutCount):
        return mav.mission_count_encode(sysid, compid, out.count, out.mission_type)
    if isinstance(out, OutItem):
        return out.item.encode(mav, sysid, compid)
    raise TypeError(f"not a mission protocol output: {out!r}")


def _mission_type(msg: Any) -> int:
    return int(getattr(msg, "mission_type", 0))


class MissionService:
    """The vehicle side of the mission micro-service, on its links.

    ``urgent`` receives "MISSION_CURRENT" when the mission or its current item changes.
    """

    def __init__(self, core: FlightCore, runner: PhysicsRunner, urgent: Mailbox[str]) -> None:
        self.core = core
        self.runner = runner
        self.urgent = urgent
        self.protocol = MissionProtocol(self._committed)

    def _committed(self, mission_type: int, items: list[WireMissionItem]) -> None:
        self.core.load_items(mission_type, items)
        if mission_type == MavMissionType.MISSION:
            self.runner.refresh()
            self.urgent.append("MISSION_CURRENT")

    @staticmethod
    def _reply(outs: list[Out], ctx: Context) -> None:
        for o in outs:
            ctx.reply(out_message(ctx.mav, o))

    def tick(self, now_wall_s: float) -> list[Out]:
        """The protocol's retry timer; outputs go to every link (the caller sends them)."""
        outs = self.protocol.tick(now_wall_s)
        if any(isinstance(o, OutAck) for o in outs):
            self.core.statustext.append((Severity.WARNING, "Mission upload timed out"))
        return outs

    # ------------------------------------------------------------------ handlers
    def on_count(self, msg: Any, ctx: Context) -> None:
        """MISSION_COUNT: an upload starts (or restarts)."""
        outs = self.protocol.on_count(
            ctx.peer, int(msg.count), _mission_type(msg), time.monotonic()
        )
        self._reply(outs, ctx)

    def on_item(self, msg: Any, ctx: Context) -> None:
        """MISSION_ITEM_INT, or the float MISSION_ITEM (degrees in x/y for global frames)."""
        item = WireMissionItem.from_message(msg)
        self._reply(self.protocol.on_item(ctx.peer, item, time.monotonic()), ctx)

    def on_request_list(self, msg: Any, ctx: Context) -> None:
        """MISSION_REQUEST_LIST: a download starts."""
        self._reply(self.protocol.on_request_list(ctx.peer, _mission_type(msg)), ctx)

    def on_request_item(self, msg: Any, ctx: Context) -> None:
        """MISSION_REQUEST_INT (or the float MISSION_REQUEST): one item of a download."""
        outs = self.protocol.on_request_item(ctx.peer, int(msg.seq), _mission_type(msg))
        self._reply(outs, ctx)

    def on_clear_all(self, msg: Any, ctx: Context) -> None:
        """MISSION_CLEAR_ALL."""
        self._reply(self.protocol.on_clear_all(ctx.peer, _mission_type(msg)), ctx)

    def on_set_current(self, msg: Any, ctx: Context) -> None:
        """MISSION_SET_CURRENT: the executor jumps to ``seq``."""
        if not self.core.navigator.executor.set_current(int(msg.seq)):
            self.core.statustext.append((Severity.WARNING, "Mission set current: no such item"))
        self.runner.refresh()
        self.urgent.append("MISSION_CURRENT")
