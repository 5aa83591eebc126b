"""Ground-station protocol clients on pymavlink, written the way MAVProxy and QGC drive a vehicle
(shared by tests/links and bench/links_impaired.py; independent of ``links.codec``).

* :func:`upload_mission` -- QGC's PlanManager upload: MISSION_COUNT (re-sent while the vehicle
  does not request item 0), then every MISSION_REQUEST(_INT) answered with its item; when
  nothing comes for ``retry_s`` the last item is sent again (a lost final MISSION_ACK: PX4
  answers a repeated last item with ACCEPTED again).
* :func:`download_mission` -- MAVProxy's ``wp list``: MISSION_REQUEST_LIST (re-sent until
  MISSION_COUNT), then a window of 5 outstanding MISSION_REQUEST_INT for the first missing
  items, each re-requested when unanswered for ``retry_s`` (MAVProxy ``missing_wps_to_request``:
  5 at a time, 2 s), then MISSION_ACK.
* :func:`download_params` -- MAVProxy's ``param fetch``: PARAM_REQUEST_LIST, then once no
  PARAM_VALUE arrived for ``quiet_s`` (MAVProxy: 1 s), PARAM_REQUEST_READ by index for up to 10
  missing indices at a time (``fetch_check``), until every index 0..param_count-1 is known.

Each returns what it got plus counters (requests sent, retries) and raises AssertionError with
what is missing on its deadline.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

M = mavutil.mavlink


class Gcs:
    """A pymavlink GCS bound on an ephemeral loopback port (udpin): it answers whoever talks."""

    def __init__(self, sysid: int = 245, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=sysid, source_component=compid, dialect="common"
        )
        self.port = int(self.conn.port.getsockname()[1])

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def recv(self, types: list[str], timeout: float) -> Any:
        msg = self.conn.recv_match(type=types, blocking=True, timeout=timeout)
        return msg

    def wait_heartbeat(self, timeout: float = 15.0) -> Any:
        msg = self.recv(["HEARTBEAT"], timeout)
        assert msg is not None, "no HEARTBEAT from the vehicle"
        return msg

    def close(self) -> None:
        self.conn.close()


@dataclass
class Transfer:
    """What a protocol client did: messages sent first time and again, wall time."""

    sent: int = 0
    retries: int = 0  # sent again by this client
    rerequests: int = 0  # requests for an item the vehicle had asked for already (upload)
    received: int = 0  # protocol messages received
    seconds: float = 0.0
    result: Any = None
    items: list[Any] = field(default_factory=list)


def item_int(seq: int, lat_e7: int, lon_e7: int, alt_m: float, command: int = 16) -> Any:
    """A MISSION_ITEM_INT (global relative-altitude frame) for the vehicle (1, 1)."""
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1,
        0.0, 2.0, 0.0, float("nan"), lat_e7, lon_e7, alt_m, 0,
    )  # fmt: skip


def upload_mission(gcs: Gcs, items: list[Any], deadline_s: float, retry_s: float = 0.5) -> Transfer:
    """Upload ``items`` (MISSION_ITEM_INT messages, seq 0..n-1); returns the final ACK's result.

    The vehicle drives the transfer (its re-requests recover lost items and lost requests);
    after ``retry_s`` of silence this client re-sends MISSION_COUNT (no request yet) or the last
    item (the vehicle's final ACK was lost, or the link is very bad).
    """
    t0 = time.monotonic()
    out = Transfer()
    n = len(items)
    gcs.mav.mission_count_send(1, 1, n, 0)
    out.sent += 1
    last_item: int | None = None
    asked: set[int] = set()
    last_activity = time.monotonic()
    while time.monotonic() - t0 < deadline_s:
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 0.02)
        now = time.monotonic()
        if msg is None:
            if now - last_activity > retry_s:
                last_activity = now
                out.retries += 1
                if last_item is None:  # QGC: the vehicle did not answer MISSION_COUNT
                    gcs.mav.mission_count_send(1, 1, n, 0)
                else:
                    gcs.mav.send(items[last_item])
            continue
        if msg.get_type() == "MISSION_ACK":
            if last_item == n - 1 or msg.type != M.MAV_MISSION_ACCEPTED:
                out.result = msg.type
                break
            continue  # a stale ACK (e.g. of a previous transfer)
        if not 0 <= msg.seq < n:
            continue
        last_activity = now
        out.received += 1
        out.rerequests += msg.seq in asked
        asked.add(int(msg.seq))
        gcs.mav.send(items[msg.seq])
        out.sent += 1
        last_item = max(msg.seq, last_item if last_item is not None else -1)
    out.seconds = time.monotonic() - t0
    assert out.result is not None, f"upload: no final MISSION_ACK within {deadline_s} s"
    return out


def download_mission(gcs: Gcs, deadline_s: float, retry_s: float = 0.25) -> Transfer:
    """Download the mission (type 0); ``items`` are the MISSION_ITEM_INT messages in seq order."""
    t0 = time.monotonic()
    out = Transfer()
    count: int | None = None
    got: dict[int, Any] = {}
    requested: dict[int, float] = {}
    gcs.mav.mission_request_list_send(1, 1, 0)
    out.sent += 1
    last_list = time.monotonic()
    while time.monotonic() - t0 < deadline_s:
        msg = gcs.recv(["MISSION_COUNT", "MISSION_ITEM_INT"], 0.02)
        now = time.monotonic()
        if msg is not None and msg.get_type() == "MISSION_COUNT" and count is None:
            count = int(msg.count)
        elif msg is not None and msg.get_type() == "MISSION_ITEM_INT" and count is not None:
            if 0 <= msg.seq < count:
                got.setdefault(int(msg.seq), msg)
        if count is None:
            if now - last_list > retry_s:
                gcs.mav.mission_request_list_send(1, 1, 0)
                out.retries += 1
                last_list = now
            continue
        if len(got) == count:
            break
        missing = [s for s in range(count) if s not in got][:5]
        for seq in missing:
            if seq in requested and now - requested[seq] < retry_s:
                continue
            out.retries += seq in requested
            out.sent += seq not in requested
            requested[seq] = now
            gcs.mav.mission_request_int_send(1, 1, seq, 0)
    out.seconds = time.monotonic() - t0
    assert count is not None, "download: no MISSION_COUNT"
    assert len(got) == count, f"download: {count - len(got)} of {count} items missing"
    gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, 0)
    out.items = [got[s] for s in range(count)]
    out.result = count
    return out


def download_params(
    gcs: Gcs, deadline_s: float, quiet_s: float = 1.0, batch: int = 10
) -> tuple[dict[int, Any], Transfer]:
    """Every parameter by index (PARAM_VALUE messages); MAVProxy's re-request of missing ones."""
    t0 = time.monotonic()
    out = Transfer()
    got: dict[int, Any] = {}
    count = 0
    gcs.mav.param_request_list_send(1, 1)
    out.sent += 1
    last_value = time.monotonic()
    while time.monotonic() - t0 < deadline_s:
        msg = gcs.recv(["PARAM_VALUE"], 0.02)
        now = time.monotonic()
        if msg is not None:
            count = int(msg.param_count)
            if 0 <= msg.param_index < count:
                got.setdefault(int(msg.param_index), msg)
            last_value = now
            if count and len(got) == count:
                break
            continue
        if now - last_value < quiet_s:
            continue
        last_value = now  # the next batch after another quiet period
        if not got:
            gcs.mav.param_request_list_send(1, 1)
            out.retries += 1
            continue
        missing = [i for i in range(count) if i not in got][:batch]
        for idx in missing:
            gcs.mav.param_request_read_send(1, 1, b"", idx)
            out.retries += 1
    out.seconds = time.monotonic() - t0
    assert count and len(got) == count, f"params: {count - len(got)} of {count} missing"
    out.result = count
    return got, out
