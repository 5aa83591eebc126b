"""A serial port (a telemetry radio, a USB link) as a MAVLink endpoint, through pyserial.

It has the interface of ``links.transport.Endpoint``: ``recv`` returns whatever bytes the port
delivered (frames merged and split anywhere, as a UART does) and ``decode`` hands them to the
link's codec as a *stream* (``MavlinkCodec.decode_stream``: pymavlink's parser, CRC-checked,
re-synchronising one byte after a false start marker), so no frame is cut by hand here.

API (stable)::

    ep = SerialEndpoint("/dev/ttyUSB0", 57600)   # or open_endpoint("serial:///dev/ttyUSB0:57600")
    ep.send(frame); got = ep.recv(timeout_s=0.1); msgs = ep.decode(codec, got[0]); ep.close()
"""

from __future__ import annotations

import contextlib
import select
import threading
from typing import TYPE_CHECKING, Any

import serial

from links.errors import AddressError, LinkError

if TYPE_CHECKING:
    from links.codec import MavlinkCodec

__all__ = ["SerialEndpoint", "SerialPortError"]


class SerialPortError(LinkError):
    """The serial device cannot be opened (missing, busy, not a serial port, no permission)."""

_READ_SIZE = 4096
_WRITE_TIMEOUT_S = 0.5


class SerialEndpoint:
    """One serial port, raw 8N1, no flow control (what telemetry radios and USB links use).

    Thread safety: ``send`` may be called from any thread; ``recv`` from one thread at a time.

    Raises
    ------
    SerialPortError
        If the device cannot be opened or is not a serial port (exit 1).
    AddressError
        If the baud rate is not supported (exit 2).
    """

    def __init__(self, device: str, baud: int = 57600) -> None:
        try:
            # timeout=0: reads never block (recv waits in select, on its own timeout). A write
            # that cannot drain in _WRITE_TIMEOUT_S (nobody reads a pty, a wedged driver) is
            # dropped and counted, as a full UDP buffer drops a datagram: a sender never stalls.
            self._port = serial.Serial(device, baud, timeout=0, write_timeout=_WRITE_TIMEOUT_S)
        except ValueError as err:
            raise AddressError(f"unsupported baud rate {baud} for {device}: {err}") from None
        except serial.SerialException as err:
            raise SerialPortError(
                f"cannot open serial device {device}: {err}; check the device and its permissions"
            ) from None
        # Bytes queued before this end opened are stale (a pty or a driver may hold seconds of
        # them): they would be read as one burst and skew the peer's measured clock rate.
        with contextlib.suppress(serial.SerialException, OSError):
            self._port.reset_input_buffer()
        self.device = device
        self.baud = baud
        self._wlock = threading.Lock()
        self.description = f"serial {device} at {baud} baud"
        self.sent = 0
        self.send_errors = 0
        self.received = 0

    @property
    def local_address(self) -> tuple[str, int]:
        """``(device, baud)``: what identifies this end (there is no network address)."""
        return (self.device, self.baud)

    @property
    def remote(self) -> None:
        """A serial link has no addressed remote: whatever is on the wire hears everything."""
        return None

    def peers(self) -> list[tuple[str, int]]:
        """The one peer there is: the other end of the wire."""
        return [self.local_address]

    def fileno(self) -> int:
        """The port's file descriptor (for ``select``)."""
        return int(self._port.fileno())

    def send(self, data: bytes) -> int:
        """Write one frame (waiting at most 0.5 s for the driver to take it); 1, or 0 if not."""
        try:
            with self._wlock:
                self._port.write(data)
        except (serial.SerialException, OSError):
            self.send_errors += 1
            return 0
        self.sent += 1
        return 1

    def send_to(self, data: bytes, addr: tuple[str, int]) -> bool:
        """The same as :meth:`send` (a wire has one other end)."""
        return self.send(data) == 1

    def recv(self, timeout_s: float = 0.0) -> tuple[bytes, tuple[str, int]] | None:
        """The bytes that arrived (any length, frames cut anywhere), or None after ``timeout_s``."""
        try:
            if timeout_s > 0.0:
                ready, _, _ = select.select([self._port.fileno()], [], [], timeout_s)
                if not ready:
                    return None
            data = self._port.read(_READ_SIZE)
        except (serial.SerialException, OSError, ValueError, TypeError):
            return None  # closed, or the device went away
        if not data:
            return None
        self.received += 1
        return bytes(data), self.local_address

    def decode(self, codec: MavlinkCodec, data: bytes) -> list[Any]:
        """The messages completed by these bytes (a partial frame waits for the next call)."""
        return codec.decode_stream(data)

    def close(self) -> None:
        """Close the port (idempotent)."""
        with contextlib.suppress(serial.SerialException, OSError):
            self._port.close()

    def __enter__(self) -> SerialEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
