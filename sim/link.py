"""One vehicle link: a transport endpoint plus its MAVLink codec, behind a narrow interface.

This is the only room of ``sim`` that knows which transport carries the frames: the shared
``links.transport.Endpoint`` (UDP, or a serial port through pyserial, opened from a connection URL
by ``links.transport.open_endpoint``) with a ``links.codec.MavlinkCodec``. The rest of the vehicle
uses four verbs: :meth:`VehicleLink.send` (to one peer, or to every current peer),
:meth:`VehicleLink.receive` (one datagram, decoded), :meth:`VehicleLink.fileno` (for ``select``)
and :meth:`VehicleLink.close`, plus ``mav`` (pymavlink's message factory) to build messages.
A serial endpoint frames a byte stream (``Endpoint.decode``), so the vehicle answers on a serial
port just as on UDP.
"""

from __future__ import annotations

from typing import Any

from links.codec import MavlinkCodec
from links.transport import Endpoint, open_endpoint

Address = tuple[str, int]


class VehicleLink:
    """One bound endpoint of the vehicle that answers whoever talks to it.

    Thread safety: :meth:`send` from any thread (the endpoint serialises), :meth:`receive` from
    the io thread only.
    """

    def __init__(self, name: str, endpoint: Endpoint, codec: MavlinkCodec) -> None:
        self.name = name
        self.endpoint = endpoint
        self.codec = codec

    @classmethod
    def open(
        cls,
        url: str,
        *,
        system_id: int,
        signing_key: bytes | None = None,
        bind: str | None = None,
    ) -> VehicleLink:
        """Open the endpoint ``url`` names (``links.url`` grammar; a bare HOST:PORT is udpout),
        as component 1."""
        endpoint = open_endpoint(url, bind=bind)
        return cls(url, endpoint, MavlinkCodec(system_id, 1, signing_key=signing_key))

    @property
    def mav(self) -> Any:
        """pymavlink's ``MAVLink`` object of this link (``mav.heartbeat_encode(...)`` etc.)."""
        return self.codec.mav

    def send(self, msg: Any, addr: Address | None = None) -> None:
        """Encode and send ``msg`` to ``addr``, or to every current peer when None.

        Raises what the encoder raises for a malformed message (the caller counts it).
        """
        frame = self.codec.encode(msg)
        if addr is None:
            self.endpoint.send(frame)
        else:
            self.endpoint.send_to(frame, addr)

    def receive(self) -> tuple[list[Any], Address] | None:
        """The messages of one waiting datagram and its sender, or None if nothing waits."""
        got = self.endpoint.recv(0.0)
        if got is None:
            return None
        return self.endpoint.decode(self.codec, got[0]), got[1]

    def decode(self, data: bytes) -> list[Any]:
        """The messages of one datagram or stream chunk (bad frames counted in the codec)."""
        return self.endpoint.decode(self.codec, data)

    def fileno(self) -> int:
        """The transport's descriptor, for ``select``."""
        return self.endpoint.fileno()

    def close(self) -> None:
        """Close the transport (idempotent)."""
        self.endpoint.close()

    def stats(self) -> dict[str, Any]:
        """Codec counters plus datagrams sent, send errors and the local address."""
        return {
            **self.codec.stats.as_dict(),
            "sent": self.endpoint.sent,
            "send_errors": self.endpoint.send_errors,
            "local": "{}:{}".format(*self.endpoint.local_address),
        }
