"""What a message handler is given: where the message came from, and where replies go.

Handlers run on the io thread with the vehicle lock held, so they never send themselves: they
queue replies on the :class:`Context` (to the sender, or to every link), and the dispatcher
encodes and sends them after releasing the lock (a long reply such as PARAM_REQUEST_LIST never
holds up the physics). Nothing about "the current link" is kept anywhere else.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from sim.link import Address, VehicleLink

Outgoing = tuple[VehicleLink, Any, Address | None]


@dataclass(slots=True)
class Context:
    """One inbound message's origin and its queued replies.

    ``now_s`` is the vehicle clock when the message is handled; ``peer`` the sender's
    (system id, component id).
    """

    link: VehicleLink
    addr: Address
    peer: tuple[int, int]
    now_s: float
    links: Sequence[VehicleLink]
    outbox: list[Outgoing] = field(default_factory=list)

    @property
    def mav(self) -> Any:
        """The message factory of the link the message came on."""
        return self.link.mav

    def reply(self, msg: Any) -> None:
        """Send ``msg`` back to the sender, on the link it came on."""
        self.outbox.append((self.link, msg, self.addr))

    def broadcast(self, build: Callable[[Any], Any]) -> None:
        """Send ``build(link.mav)`` to every peer of every link (None = nothing on that link)."""
        for link in self.links:
            msg = build(link.mav)
            if msg is not None:
                self.outbox.append((link, msg, None))

    def echo(self, build: Callable[[Any], Any]) -> None:
        """``build(mav)`` to the sender on its link and to every peer of the other links."""
        for link in self.links:
            msg = build(link.mav)
            if msg is not None:
                self.outbox.append((link, msg, self.addr if link is self.link else None))


Handler = Callable[[Any, Context], None]
