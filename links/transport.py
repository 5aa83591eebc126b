"""The endpoint of a MAVLink link: one bound UDP socket, or a serial port; opened from a URL.

Both ends use it: the vehicle (``sim.autopilot``) and the ground side (``mission.ground``). MAVLink
over UDP needs ONE socket that both sends and receives, because a peer learns where to answer
from the source address of what it receives (MAVSDK does exactly that).

URLs (MAVSDK v2+ spelling, ``cpp/src/mavsdk/core/cli_arg.cpp``)::

    udpin://HOST:PORT    bind HOST:PORT; send nothing until a peer talks; answer every peer
    udpout://HOST:PORT   bind an ephemeral port (or ``bind=``); send to HOST:PORT from the start,
                         and also answer any other peer that talks to this socket
    HOST:PORT            the same as udpout:// (the vehicle's ``--udp`` / ``--gcs`` form)
    serial:///dev/ttyUSB0:57600   a serial port (``links.serial_port``, pyserial)

The one URL parser is ``links.url.parse_url``; :func:`open_endpoint` opens any of them.

API (stable)::

    ep = UdpEndpoint.open("udpin://127.0.0.1:14540")   # ground side, PX4 SITL convention
    got = ep.recv(timeout_s=1.0)                        # (bytes, (host, port)) or None
    ep.send(frame)                                      # to every current peer; returns count
    ep.send_to(frame, addr); ep.peers(); ep.local_address; ep.close()  (or use ``with``)
    msgs = ep.decode(codec, got[0])                     # pymavlink messages (links.codec)
    ep = open_endpoint("serial:///dev/ttyUSB0:57600")  # the same interface over a serial port

Learned peers are forgotten after ``peer_timeout_s`` (10 s, as MAVSDK does) without traffic from
them; the fixed remote of ``udpout`` is never forgotten. Sends never block: a full socket buffer
drops the datagram and counts it (``send_errors``), as UDP would anyway.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

from links.errors import AddressError
from links.url import DEFAULT_BAUD, LinkUrl, parse_url

if TYPE_CHECKING:
    from links.codec import MavlinkCodec

__all__ = ["Address", "Endpoint", "UdpEndpoint", "UdpUrl", "open_endpoint", "parse_url"]

Address = tuple[str, int]
_MAX_DATAGRAM = 65535


#: The parsed URL type (kept under its first name; the one parser lives in ``links.url``).
UdpUrl = LinkUrl


@runtime_checkable
class Endpoint(Protocol):
    """What both ends of a link need of a transport: UDP (:class:`UdpEndpoint`) or a serial
    port (``links.serial_port.SerialEndpoint``). Open one with :func:`open_endpoint`.

    ``recv`` returns raw bytes (a datagram, or a chunk of a byte stream); ``decode`` turns
    them into pymavlink messages with the link's codec in the way the transport needs (one
    datagram at a time, or a stream cut anywhere), so callers never frame bytes themselves.
    """

    description: str
    sent: int
    send_errors: int
    received: int

    @property
    def local_address(self) -> Address: ...

    @property
    def remote(self) -> Address | None: ...

    def peers(self) -> list[Address]: ...

    def fileno(self) -> int: ...

    def send(self, data: bytes) -> int: ...

    def send_to(self, data: bytes, addr: Address) -> bool: ...

    def recv(self, timeout_s: float = 0.0) -> tuple[bytes, Address] | None: ...

    def decode(self, codec: MavlinkCodec, data: bytes) -> list[Any]: ...

    def close(self) -> None: ...


def open_endpoint(
    url: str,
    *,
    bind: str | None = None,
    bare: Literal["udpin", "udpout"] = "udpout",
    default_baud: int = DEFAULT_BAUD,
    peer_timeout_s: float = 10.0,
) -> Endpoint:
    """Open the endpoint any connection URL names: UDP (udpin/udpout/udp/HOST:PORT) or serial.

    Raises
    ------
    AddressError
        Malformed URL, an address that cannot be bound, or a serial port that cannot be opened.
    """
    parsed = parse_url(url, bare=bare, default_baud=default_baud)
    if parsed.is_serial:
        from links.serial_port import SerialEndpoint

        return SerialEndpoint(parsed.device, parsed.baud)
    return UdpEndpoint.open(str(parsed), bind=bind, peer_timeout_s=peer_timeout_s)


class UdpEndpoint:
    """One bound, non-blocking UDP socket with a fixed remote (optional) and learned peers.

    Thread safety: ``send*`` may be called from any thread; ``recv`` from one thread at a time.
    """

    def __init__(
        self,
        sock: socket.socket,
        remote: Address | None = None,
        *,
        peer_timeout_s: float = 10.0,
    ) -> None:
        self._sock = sock
        self._remote = remote
        self._peer_timeout_s = peer_timeout_s
        self._peers: dict[Address, float] = {}
        self._lock = threading.Lock()
        self._closed = False
        host, port = sock.getsockname()[:2]
        self._local: Address = (str(host), int(port))
        where = remote if remote is not None else self._local
        #: Where this endpoint talks, for messages ("HOST:PORT": the remote, else the bound one).
        self.description = f"{where[0]}:{where[1]}"
        #: Datagrams sent, datagrams that could not be sent, datagrams received.
        self.sent = 0
        self.send_errors = 0
        self.received = 0

    # ------------------------------------------------------------------ construction
    @classmethod
    def open(
        cls, url: str, *, bind: str | None = None, peer_timeout_s: float = 10.0
    ) -> UdpEndpoint:
        """Open the endpoint a URL describes (see the module docstring).

        ``bind`` ("HOST:PORT") chooses the local address of a ``udpout`` endpoint; by default it
        is an ephemeral port on the loopback interface if the remote is loopback, else on all
        interfaces.

        Raises
        ------
        AddressError
            Malformed URL, or the address cannot be bound (in use, not local).
        """
        parsed = parse_url(url)
        if parsed.is_serial:
            raise AddressError(f"{url!r} is a serial port, not UDP: open it with open_endpoint")
        if parsed.mode == "udpin":
            local = parsed.address
            remote: Address | None = None
        else:
            remote = parsed.address
            if bind is not None:
                b = parse_url(f"udpin://{bind}")
                local = b.address
            else:
                loop = parsed.host.startswith("127.") or parsed.host == "localhost"
                local = ("127.0.0.1" if loop else "0.0.0.0", 0)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(local)
        except OSError as err:
            sock.close()
            raise AddressError(
                f"cannot bind UDP {local[0]}:{local[1]}: {err.strerror}; choose another port"
            ) from None
        except (TypeError, ValueError) as err:
            sock.close()
            raise AddressError(f"bad address {url!r}: {err}") from None
        sock.setblocking(False)
        if remote is not None:
            try:
                remote = (socket.gethostbyname(remote[0]), remote[1])
            except OSError:
                sock.close()
                raise AddressError(f"cannot resolve host {remote[0]!r} in {url!r}") from None
        return cls(sock, remote, peer_timeout_s=peer_timeout_s)

    # ------------------------------------------------------------------ properties
    @property
    def local_address(self) -> Address:
        """The bound ``(host, port)`` (the ephemeral port is filled in)."""
        return self._local

    @property
    def remote(self) -> Address | None:
        """The fixed remote of a ``udpout`` endpoint, else None."""
        return self._remote

    def peers(self) -> list[Address]:
        """Where :meth:`send` goes now: the fixed remote plus peers heard from recently."""
        now = time.monotonic()
        with self._lock:
            stale = [a for a, t in self._peers.items() if now - t > self._peer_timeout_s]
            for a in stale:
                del self._peers[a]
            out = [] if self._remote is None else [self._remote]
            out.extend(a for a in self._peers if a != self._remote)
        return out

    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``)."""
        return self._sock.fileno()

    # ------------------------------------------------------------------ I/O
    def send(self, data: bytes) -> int:
        """Send one datagram to every current peer; returns how many peers it went to."""
        n = 0
        for addr in self.peers():
            if self.send_to(data, addr):
                n += 1
        return n

    def send_to(self, data: bytes, addr: Address) -> bool:
        """Send one datagram to ``addr``; False (and counted) if the OS refused it."""
        try:
            self._sock.sendto(data, addr)
        except OSError:
            self.send_errors += 1
            return False
        self.sent += 1
        return True

    def recv(self, timeout_s: float = 0.0) -> tuple[bytes, Address] | None:
        """Wait up to ``timeout_s`` for one datagram; learns its sender as a peer.

        Returns ``(data, (host, port))`` or None on timeout (or when closed).
        """
        if self._closed:
            return None
        got = self._recv_nowait()
        if got is not None or timeout_s <= 0.0:
            return got
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout_s)
        except (OSError, ValueError):
            return None
        if not ready:
            return None
        return self._recv_nowait()

    def decode(self, codec: MavlinkCodec, data: bytes) -> list[Any]:
        """The messages in one received datagram (whole frames, each parsed on its own)."""
        return codec.decode(data)

    def _recv_nowait(self) -> tuple[bytes, Address] | None:
        try:
            data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            # ICMP port-unreachable from an earlier send, or the socket was closed.
            return None
        peer: Address = (str(addr[0]), int(addr[1]))
        with self._lock:
            self._peers[peer] = time.monotonic()
        self.received += 1
        return data, peer

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._closed = True
        with contextlib.suppress(OSError):
            self._sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
