"""The vehicle on a serial link (``serial:///dev/X:BAUD``), through the shared links endpoint:
over a real pseudo-terminal it streams its heartbeat and answers a command, the bytes framed and
parsed by pymavlink on both sides (``links.serial_port`` + ``MavlinkCodec.decode_stream``)."""

from __future__ import annotations

import math
import os
import select
import time

from links.codec import MavlinkCodec, mavlink
from sim.autopilot import Autopilot, AutopilotConfig


def test_the_vehicle_speaks_over_a_serial_port() -> None:
    master, slave = os.openpty()
    url = f"serial://{os.ttyname(slave)}:115200"
    ap = Autopilot(AutopilotConfig(links=(url,), speed=1.0))
    ap.add_link(url)
    ap.start()
    gcs = MavlinkCodec(245, 190)
    try:
        got: list = []

        def pump(until: float) -> None:
            while time.monotonic() < until:
                r, _, _ = select.select([master], [], [], 0.05)
                if r:
                    got.extend(gcs.decode_stream(os.read(master, 4096)))

        deadline = time.monotonic() + 10.0
        while not any(m.get_type() == "HEARTBEAT" for m in got) and time.monotonic() < deadline:
            pump(time.monotonic() + 0.2)
        hb = next(m for m in got if m.get_type() == "HEARTBEAT")
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        cmd = gcs.mav.command_long_encode(
            1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION, *([math.nan] * 6),
        )  # fmt: skip
        os.write(master, gcs.encode(cmd))
        deadline = time.monotonic() + 10.0
        acks: list = []
        while not acks and time.monotonic() < deadline:
            pump(time.monotonic() + 0.2)
            acks = [
                m
                for m in got
                if m.get_type() == "COMMAND_ACK"
                and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE
            ]
        assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.stats.bad_crc == 0  # the pty split frames anywhere; none was lost
    finally:
        ap.stop()
        os.close(master)
        os.close(slave)
