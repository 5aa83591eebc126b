"""Helpers of the vehicle tests: an in-process vehicle on loopback UDP and a pymavlink GCS.

The ground side is pymavlink's own ``mavutil`` connection (not ``links.codec``), so the vehicle
is checked by an independent MAVLink implementation. Every wait has a deadline.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"  # mavutil picks the MAVLink 2 dialect at connection time

from pymavlink import mavutil

from links.messages import FlightMode
from sim.autopilot import Autopilot, AutopilotConfig

M = mavutil.mavlink
HOLD_MODE = FlightMode.HOLD


class Gcs:
    """A pymavlink ground station bound on an ephemeral loopback port (udpin)."""

    def __init__(self, sysid: int = 245, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=sysid, source_component=compid, dialect="common"
        )
        self.port = int(self.conn.port.getsockname()[1])
        self.sysid, self.compid = sysid, compid
        self.seen: list[Any] = []

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def recv(self, timeout: float = 0.05) -> Any:
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        if msg is not None and msg.get_type() != "BAD_DATA":
            self.seen.append(msg)
            if len(self.seen) > 20000:
                del self.seen[:10000]
            return msg
        return None

    def wait(
        self,
        mtype: str | tuple[str, ...],
        timeout: float = 5.0,
        cond: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The next message of a type (and condition) within ``timeout`` wall seconds."""
        types = (mtype,) if isinstance(mtype, str) else mtype
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.recv(min(0.1, max(0.001, end - time.monotonic())))
            if msg is not None and msg.get_type() in types and (cond is None or cond(msg)):
                return msg
        raise AssertionError(f"no {types} within {timeout} s")

    def collect(self, seconds: float) -> list[Any]:
        """Everything received during ``seconds`` of wall time."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.recv(0.02)
            if msg is not None:
                out.append(msg)
        return out

    def command(
        self, command: int, *params: float, timeout: float = 3.0, target: tuple[int, int] = (1, 1)
    ) -> Any:
        """COMMAND_LONG; returns its COMMAND_ACK (asserting it comes from compid 1)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.mav.command_long_send(target[0], target[1], command, 0, *p)
        ack = self.wait("COMMAND_ACK", timeout, lambda m: m.command == command)
        assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == 1
        assert (ack.target_system, ack.target_component) == (self.sysid, self.compid)
        return ack

    def set_mode(self, main: int, sub: int = 0, armed: bool = False) -> int:
        return int(
            self.command(
                M.MAV_CMD_DO_SET_MODE,
                1 | (128 if armed else 0),
                main,
                sub,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
            ).result
        )

    def close(self) -> None:
        self.conn.close()


class VehicleRig:
    """A running vehicle plus one pymavlink GCS talking to it."""

    def __init__(self, speed: float, **cfg: Any) -> None:
        self.gcs = Gcs()
        self.ap = Autopilot(
            AutopilotConfig(links=(f"127.0.0.1:{self.gcs.port}",), speed=speed, **cfg)
        )
        self.link = self.ap.add_link(f"127.0.0.1:{self.gcs.port}", bind="127.0.0.1:0")
        self.ap.start()
        self.gcs.wait("HEARTBEAT", 10.0)

    def sim_wait(self, pred: Callable[[], bool], sim_seconds: float, what: str) -> None:
        """Wait until ``pred()`` (reading telemetry meanwhile) within a sim-time budget."""
        t0 = self.ap.stats()["sim_time_s"]
        wall_end = time.monotonic() + 60.0 + sim_seconds * 2.0 / self.ap.config.speed
        while True:
            if pred():
                return
            now = self.ap.stats()["sim_time_s"]
            if now - t0 > sim_seconds or time.monotonic() > wall_end:
                raise AssertionError(f"{what}: not within {sim_seconds} s of sim time")
            self.gcs.recv(0.02)

    def last(self, mtype: str) -> Any:
        for msg in reversed(self.gcs.seen):
            if msg.get_type() == mtype:
                return msg
        return self.gcs.wait(mtype, 5.0)

    def close(self) -> None:
        self.ap.stop()
        self.gcs.close()
