"""The stream scheduler: which message is due on which link, with which snapshot.

Each link has its own interval per stream (PX4 SITL's onboard-link defaults, changed by
SET_MESSAGE_INTERVAL on that link). Slots are on the vehicle clock: a stream at 30 Hz sends the
snapshot of each 1/30 s slot, even when the io thread reaches the slot late (PX4 streams publish
each estimate; a late slot is sent late rather than dropped, at most 8 per pass, then the phase
restarts). Heartbeats are also kept at least one per wall second, so a slow vehicle clock
(``--speed`` < 1, or a loaded machine) never looks like a lost link.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from links.codec import mavlink
from sim.emitters import build
from sim.link import VehicleLink
from sim.snapshot import Snapshot

#: Default stream rates in Hz per message (PX4 SITL's onboard-link magnitudes); 0 = off.
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 2.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 20.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 30.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 1.0,
    "ALTITUDE": 10.0,
    "VFR_HUD": 4.0,
    "MISSION_CURRENT": 1.0,
}
#: Messages REQUEST_MESSAGE can produce besides the streams.
ON_REQUEST = ("AUTOPILOT_VERSION", "HOME_POSITION", "MISSION_CURRENT")
MSG_IDS: dict[str, int] = {
    name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    for name in (*DEFAULT_RATES_HZ, *ON_REQUEST)
    if hasattr(mavlink, f"MAVLINK_MSG_ID_{name}")
}
MSG_NAMES: dict[int, str] = {v: k for k, v in MSG_IDS.items()}

Send = Callable[[VehicleLink, Any], None]


def _default_interval_s(name: str) -> float:
    hz = DEFAULT_RATES_HZ[name]
    return 1.0 / hz if hz > 0 else math.inf


@dataclass(slots=True)
class LinkStreams:
    """The stream state of one link: interval, next slot and last sample sent, per message."""

    interval_s: dict[str, float] = field(default_factory=dict)
    next_due_s: dict[str, float] = field(default_factory=dict)
    last_sent_t_s: dict[str, float] = field(default_factory=dict)
    last_heartbeat_wall_s: float = -1e9


class StreamScheduler:
    """Per-link stream intervals and the pass that sends every due slot."""

    def __init__(self) -> None:
        self._links: dict[VehicleLink, LinkStreams] = {}

    def add(self, link: VehicleLink) -> None:
        """Start ``link`` with the default rates, every stream due at once."""
        st = LinkStreams()
        for name in DEFAULT_RATES_HZ:
            st.interval_s[name] = _default_interval_s(name)
            st.next_due_s[name] = 0.0
        self._links[link] = st

    def interval_s(self, link: VehicleLink, name: str) -> float:
        """The current interval of stream ``name`` on ``link`` (inf = off)."""
        return self._links[link].interval_s.get(name, math.inf)

    def set_interval(self, link: VehicleLink, name: str, interval_us: float, now_s: float) -> None:
        """SET_MESSAGE_INTERVAL semantics: 0 = default rate, < 0 = off, else at most 1 kHz."""
        if interval_us == 0:
            interval = _default_interval_s(name)
        elif interval_us < 0:
            interval = math.inf
        else:
            interval = max(interval_us * 1e-6, 0.001)
        st = self._links[link]
        st.interval_s[name] = interval
        st.next_due_s[name] = now_s

    def any_due(self, names: Sequence[str], t_s: float) -> bool:
        """Whether a slot of one of the streams ``names`` is due by vehicle time ``t_s`` on
        some link (what :meth:`run` would send now)."""
        for st in list(self._links.values()):
            for name in names:
                if math.isfinite(st.interval_s.get(name, math.inf)) and st.next_due_s.get(
                    name, 0.0
                ) <= t_s + 1e-9:
                    return True
        return False

    def heartbeat_sent(self, link: VehicleLink, now_wall_s: float) -> None:
        """Note a heartbeat sent outside the schedule (a mode change): the wall timer restarts."""
        st = self._links.get(link)
        if st is not None:
            st.last_heartbeat_wall_s = now_wall_s

    def run(self, snap: Snapshot, ring: Sequence[Snapshot], now_wall_s: float, send: Send) -> None:
        """Send every slot due by ``snap.t_s`` on every link, each with its own snapshot.

        ``ring`` holds recent snapshots, oldest first; a slot takes the first one at or after
        its time (else ``snap``).
        """
        t = snap.t_s
        for link, st in list(self._links.items()):
            mav = link.mav
            for name, interval in st.interval_s.items():
                if not math.isfinite(interval):
                    continue
                due = st.next_due_s.get(name, 0.0)
                if name == "HEARTBEAT":
                    # Heartbeats: 1 Hz of vehicle time, and never more than 1 s of wall time
                    # apart (a slow vehicle clock must not look like a lost link). One sent for
                    # the wall's second keeps the vehicle-time slot: it used to take the next
                    # slot, so a stall of the clock (a speed factor waiting for the ground's
                    # setpoints) left a gap of two slots in vehicle time once it ran again.
                    slot_due = t + 1e-9 >= due
                    if slot_due or now_wall_s - st.last_heartbeat_wall_s >= 1.0:
                        if slot_due:
                            st.next_due_s[name] = (
                                due + interval if t - due < 5 * interval else t + interval
                            )
                        send(link, build(name, mav, snap))
                        st.last_heartbeat_wall_s = now_wall_s
                    continue
                sent = 0
                while due <= t + 1e-9 and sent < 8:
                    sample = next((x for x in ring if x.t_s + 1e-9 >= due), snap)
                    if st.last_sent_t_s.get(name) != sample.t_s:
                        st.last_sent_t_s[name] = sample.t_s
                        msg = build(name, mav, sample)
                        if msg is not None:
                            send(link, msg)
                    due += interval
                    sent += 1
                if t - due > 8 * interval:
                    due = t + interval
                st.next_due_s[name] = due
