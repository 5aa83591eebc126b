"""The live view of a log: foxglove-sdk's Foxglove WebSocket server on loopback.

``links.log.McapLogger(live_port=)`` serves every channel of its log while it writes them, on
127.0.0.1 only, with the vehicle's clock broadcast as the server time (capability ``time``), so
the Foxglove app's timeline follows the flight (Open connection > Foxglove WebSocket).
"""

from __future__ import annotations

from typing import Any

from links.errors import LogFormatError

__all__ = ["LiveView"]


class LiveView:
    """foxglove-sdk's WebSocket server for the channels of one ``foxglove.Context``.

    ``port`` 0 takes an ephemeral port (see :attr:`url`). A port that cannot be bound raises
    ``LogFormatError`` with the one line to show.
    """

    def __init__(self, context: Any, name: str, port: int) -> None:
        import foxglove

        try:
            self._server = foxglove.start_server(
                name=name,
                host="127.0.0.1",
                port=int(port),
                context=context,
                capabilities=[foxglove.Capability.Time],
            )
        except RuntimeError as err:  # FoxgloveError ("Failed to bind port ...") is one
            raise LogFormatError(
                f"cannot serve the live view on 127.0.0.1:{port}: {err}; "
                "choose another port (0 = any free one)"
            ) from None

    @property
    def url(self) -> str:
        """``ws://127.0.0.1:PORT``."""
        return f"ws://127.0.0.1:{self._server.port}"

    def broadcast_time(self, t_ns: int) -> None:
        """Tell the clients the current (vehicle) time."""
        self._server.broadcast_time(t_ns)

    def stop(self) -> None:
        """Close every client connection and the listening socket."""
        self._server.stop()
