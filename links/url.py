"""The one parser of MAVLink connection URLs (MAVSDK v2 spelling), for both ends of a link.

Grammar (MAVSDK ``cpp/src/mavsdk/core/cli_arg.cpp``, v2+)::

    udpin://HOST:PORT             bind HOST:PORT and answer whoever talks (a ground station)
    udpout://HOST:PORT            send to HOST:PORT from the start (a vehicle, or a ground
                                  station that must speak first)
    udp://HOST:PORT               legacy MAVSDK: the same as udpout://HOST:PORT
    udp://:PORT                   legacy MAVSDK: the same as udpin://0.0.0.0:PORT
    serial:///dev/ttyUSB0:57600   a serial port at a baud rate (MAVSDK requires the rate; here
                                  it may be left out and the caller's default applies)
    HOST:PORT                     a bare address: the caller says which mode it means
                                  (the vehicle's ``--udp`` is udpout, ``fly``'s positional is udpin)

:func:`parse_destination` reads an address to *send to* (re-streaming a log), accepting also
pymavlink's ``udp:HOST:PORT`` / ``udpout:HOST:PORT`` spelling. Every error is an
:class:`~links.errors.AddressError` whose message says what to write instead.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from links.errors import AddressError

__all__ = [
    "DEFAULT_BAUD",
    "LinkUrl",
    "looks_like_url",
    "parse_destination",
    "parse_url",
]

Scheme = Literal["udpin", "udpout", "serial"]
#: A telemetry radio's usual rate (SiK radios, MAVSDK's historical default).
DEFAULT_BAUD = 57600
_HINT = "use udpin://HOST:PORT, udpout://HOST:PORT, HOST:PORT or serial:///dev/DEVICE:BAUD"
#: A word that reads as a vehicle address rather than a file name (the CLI's positionals).
_ADDRESS_WORD = re.compile(r"^(udpin://|udpout://|udp://)?[\w.\-]+:\w+$")


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed connection URL.

    ``mode`` is "udpin" (bind here), "udpout" (send there) or "serial" (``device`` at ``baud``;
    ``host``/``port`` are then the device and the rate, for display).
    """

    mode: Scheme
    host: str
    port: int
    device: str = ""
    baud: int = 0

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` as the socket module takes it."""
        return (self.host, self.port)

    @property
    def is_serial(self) -> bool:
        """True for a serial port."""
        return self.mode == "serial"

    def __str__(self) -> str:
        if self.mode == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.mode}://{self.host}:{self.port}"


def _host_port(text: str, url: str) -> tuple[str, int]:
    host, sep, port_text = text.rpartition(":")
    if not sep or not port_text.isdigit():
        raise AddressError(f"bad address {url!r}: expected HOST:PORT, e.g. 127.0.0.1:14540")
    port = int(port_text)
    if not 0 <= port <= 65535:
        raise AddressError(f"bad port in {url!r}: must be within 0..65535")
    return host, port


def _serial(rest: str, url: str, default_baud: int) -> LinkUrl:
    device, sep, baud_text = rest.rpartition(":")
    if not sep:
        device, baud_text = rest, ""
    if not device:
        raise AddressError(
            f"bad serial URL {url!r}: expected serial:///dev/DEVICE:BAUD, "
            "e.g. serial:///dev/ttyUSB0:57600"
        )
    if baud_text and not baud_text.isdigit():
        raise AddressError(f"bad baud rate in {url!r}: expected a number, e.g. :57600")
    baud = int(baud_text) if baud_text else default_baud
    if baud <= 0:
        raise AddressError(f"bad baud rate in {url!r}: must be positive")
    return LinkUrl("serial", device, baud, device, baud)


def parse_url(
    url: str,
    *,
    bare: Literal["udpin", "udpout"] = "udpout",
    default_baud: int = DEFAULT_BAUD,
) -> LinkUrl:
    """Parse a connection URL (see the module docstring); ``bare`` is the mode of HOST:PORT.

    Raises
    ------
    AddressError
        For any other scheme, a missing or non-numeric port, a port outside 0..65535, a
        destination with port 0, a host missing where one is needed, or a bad serial URL.
    """
    text = url.strip()
    mode: Scheme = bare
    if "://" in text:
        scheme, _, rest = text.partition("://")
        scheme = scheme.lower()
        if scheme == "serial":
            return _serial(rest, url, default_baud)
        if scheme == "udp":
            # MAVSDK before v2: udp://:PORT listened, udp://IP:PORT sent there.
            host, port = _host_port(rest, url)
            mode = "udpin" if host in ("", "0.0.0.0") else "udpout"
            return _checked(LinkUrl(mode, host or "0.0.0.0", port), url)
        if scheme not in ("udpin", "udpout"):
            raise AddressError(f"unsupported connection URL {url!r}: {_HINT}")
        mode = "udpin" if scheme == "udpin" else "udpout"
        text = rest
    host, port = _host_port(text, url)
    if not host:
        raise AddressError(f"bad address {url!r}: expected HOST:PORT, e.g. 127.0.0.1:14540")
    return _checked(LinkUrl(mode, host, port), url)


def _checked(u: LinkUrl, url: str) -> LinkUrl:
    if u.mode == "udpout" and u.port == 0:
        raise AddressError(f"bad address {url!r}: a destination needs a non-zero port")
    return u


def parse_destination(address: str) -> tuple[str, int]:
    """An address to send to: ``HOST:PORT``, ``udp://``/``udpout://HOST:PORT`` (MAVSDK) or
    ``udp:``/``udpout:HOST:PORT`` (pymavlink); an empty host is 127.0.0.1.

    Raises
    ------
    AddressError
        If it is not a UDP destination with a port within 1..65535.
    """
    a = address.strip()
    for prefix in ("udpout://", "udp://", "udpout:", "udp:"):
        if a.startswith(prefix):
            a = a[len(prefix) :]
            break
    host, sep, port_s = a.rpartition(":")
    if not sep or not port_s.isdigit() or not (0 < int(port_s) < 65536) or "://" in host:
        raise AddressError(
            f"bad UDP address {address!r}: use HOST:PORT, e.g. 127.0.0.1:14550 "
            "(QGroundControl listens there)"
        )
    return host or "127.0.0.1", int(port_s)


def looks_like_url(word: str) -> bool:
    """True if a command-line word names a vehicle (a URL or HOST:PORT), not a file."""
    if "://" in word:
        return True
    return bool(_ADDRESS_WORD.match(word)) and not word.endswith(".json")
