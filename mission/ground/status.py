"""The live status line (rich, on stderr): one line of what the flight is doing now.

Refreshed by the session's wait loops (its own thread); it reads only copies (a telemetry
snapshot and the recorder's view), never state another thread is writing.
"""

from __future__ import annotations

import math
import sys
import time

from mission.ground.link import Telemetry
from mission.ground.recorder import RecorderView

__all__ = ["StatusLine", "status_text"]


def status_text(
    view: RecorderView, tel: Telemetry, mode_name: str, t_vehicle_s: float, mission_mode: bool
) -> str:
    """``[vehicle time t+playback] phase mode armed position err thrust battery item``."""
    p = tel.position_ned_m
    pos = "-" if p is None else f"N {p[0]:6.2f} E {p[1]:6.2f} D {p[2]:6.2f}"
    batt = f"{tel.battery_pct:.0f}%" if math.isfinite(tel.battery_pct) else "-"
    if math.isfinite(tel.thrust_newton):
        thrust = f"thrust {tel.thrust_newton:.1f} N "
    elif math.isfinite(tel.throttle_pct):
        thrust = f"throttle {tel.throttle_pct:.0f}% "
    else:
        thrust = ""
    armed = "ARMED" if tel.armed else "disarmed"
    seq = tel.mission_seq
    t = t_vehicle_s if math.isfinite(t_vehicle_s) else 0.0
    tt = "" if view.t0_vehicle_s is None else f" t+{t - view.t0_vehicle_s:5.1f}s"
    err = f"{view.last_error_m:.2f} m" if math.isfinite(view.last_error_m) else "-"
    ms = f" item {seq}" if mission_mode and seq >= 0 else ""
    return (
        f"[{t:7.1f}s{tt}] {view.phase:<10} {mode_name:<8} {armed:<8} {pos}  "
        f"err {err}  {thrust}batt {batt}{ms}"
    )


class StatusLine:
    """The live status line (rich, on stderr), refreshed by the main thread's wait loops."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._live = None
        self._last_plain = 0.0
        if enabled:
            from rich.console import Console
            from rich.live import Live

            console = Console(stderr=True)
            if console.is_terminal:
                self._live = Live("", console=console, refresh_per_second=8, transient=False)
                self._live.start()
            self._console = console

    def show(self, text: str, force: bool = False) -> None:
        """Show ``text`` (live, or as a plain line at most every 2 s unless ``force``)."""
        if not self.enabled:
            return
        if self._live is not None:
            self._live.update(text)
        elif force or time.monotonic() - self._last_plain >= 2.0:
            self._last_plain = time.monotonic()
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        """Stop the live display."""
        if self._live is not None:
            self._live.stop()
            self._live = None
