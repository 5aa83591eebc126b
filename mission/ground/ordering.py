"""Which received messages are stale: reordered or duplicated on the way (MAVLink packet sequence).

A UDP/IP link (or a router, or the impairment relay) may deliver a vehicle's messages out of
order or twice. HEARTBEAT has no timestamp, so a late one is indistinguishable by content from
a new one: a TAKEOFF heartbeat sent just before the mode change to OFFBOARD (the vehicle also
sends one at once on a mode change) arrived after the OFFBOARD one and made the ground believe
the vehicle had left OFFBOARD (issue 12: 3 flights in 4 failed at 5 % loss + 30 ± 20 ms).

Every MAVLink frame carries its sender's 8-bit sequence number (``msg.get_seq()``), incremented
per frame on that link. :class:`SequenceOrder` unwraps it into an ever-increasing count (the
vehicle sends many frames a second, so consecutive arrivals are far less than 128 apart; after a
silence of ``resync_s`` the next frame is taken as new), and a message is *stale* when its count
is not above the newest already accepted of the same type from the same sender. A stale message
is still logged (the log keeps everything that arrived) but updates no telemetry and answers no
waiter. MAVSDK and QGC do not do this (they read the latest HEARTBEAT as it comes); PX4 doesn't
either on the vehicle side. We do, because both a serial radio (which never reorders) and an IP
link must give the same answer.
"""

from __future__ import annotations

__all__ = ["SequenceOrder"]


class SequenceOrder:
    """Unwrapped MAVLink sequence numbers per sender, and the newest accepted count per type."""

    def __init__(self, resync_s: float = 0.5) -> None:
        self.resync_s = float(resync_s)
        self._latest: dict[tuple[int, int], tuple[int, float]] = {}  # src -> (count, mono s)
        self._newest: dict[tuple[int, int, str], int] = {}  # (src, type) -> count
        #: How many messages were judged stale (reordered late or duplicated).
        self.stale = 0

    def unwrap(self, src: tuple[int, int], seq: int, mono_s: float) -> int:
        """The message's position in its sender's stream (monotonic across wraps of 256)."""
        seq &= 0xFF
        got = self._latest.get(src)
        if got is None:
            self._latest[src] = (seq, mono_s)
            return seq
        latest, last_mono = got
        d = (seq - latest) % 256
        if mono_s - last_mono > self.resync_s:
            # After a silence the sender may have sent any number of frames: this one is new.
            count = latest + (d or 256)
        elif d < 128:
            count = latest + d  # ahead (d == 0: the newest frame again, a duplicate)
        else:
            # Behind the newest: a late frame. The newest count stays.
            self._latest[src] = (latest, mono_s)
            return latest - (256 - d)
        self._latest[src] = (count, mono_s)
        return count

    def accept(self, src: tuple[int, int], kind: str, seq: int, mono_s: float) -> bool:
        """True if this message is newer than every accepted one of its type from ``src``."""
        count = self.unwrap(src, seq, mono_s)
        key = (src[0], src[1], kind)
        newest = self._newest.get(key)
        if newest is not None and count <= newest:
            self.stale += 1
            return False
        self._newest[key] = count
        return True
