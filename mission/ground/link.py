"""The ground side's link: the rx thread that owns the vehicle's telemetry, commands, the clock.

Threads and ownership: the receive thread (``mavlink-rx``) is the only writer of
:class:`Telemetry`, the waiter list's deliveries and the clock anchors, always under
``VehicleLink.lock``; it also calls ``on_state`` (the session's recorder) for every
LOCAL_POSITION_NED, with the live telemetry it owns. Every other thread reads through
:meth:`VehicleLink.telemetry` (a copy taken under the lock) or the locked views (clock, mode,
silence), never the live object. ``send`` may be called from any thread (encoding, sending and
logging what was sent happen under ``_tx_lock``).

Transport: any ``links.transport.Endpoint`` (UDP or a serial port); the endpoint decodes what
it received with the link's codec (pymavlink), so this module never frames bytes.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from links.codec import MavlinkCodec, decode_param_value, mavlink
from links.log import McapLogger
from links.transport import Endpoint
from links.vocab import enum_name
from mission.errors import FlightError
from mission.ground.dialect import Dialect, dialect_for
from mission.ground.ordering import SequenceOrder

FloatArray = NDArray[np.float64]

__all__ = ["GCS_COMPID", "GCS_SYSID", "Telemetry", "VehicleLink"]

GCS_SYSID, GCS_COMPID = 245, 190  # the ids MAVSDK uses as a ground station
#: Wall seconds of timed messages the vehicle-clock estimate picks its least delayed one from.
CLOCK_WINDOW_S = 1.0
#: Longest extrapolation of the vehicle's clock past its latest timed message [vehicle s].
EXTRAPOLATE_MAX_S = 0.25
#: Longest lead a setpoint is sampled ahead of the vehicle-clock estimate [wall s and vehicle s].
LEAD_MAX_S = 0.25
#: Sends of a COMMAND_LONG (MAVSDK: 1 + DEFAULT_RETRIES 3) and the wait for each ACK [wall s].
COMMAND_SENDS = 4
COMMAND_TIMEOUT_S = 0.5


@dataclass(slots=True)
class Telemetry:
    """The latest of what the vehicle said (written by the rx thread only, under the lock)."""

    sysid: int = 0
    autopilot: int = -1
    custom_mode: int = 0
    base_mode: int = 0
    armed: bool = False
    landed_state: int = 0
    position_ned_m: FloatArray | None = None
    velocity_ned_m_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    position_time_s: float = math.nan
    attitude_q_wxyz: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    home_lla: tuple[float, float, float] | None = None
    home_ned_m: FloatArray | None = None
    sensors_present: int = 0
    sensors_health: int = 0
    sys_status_seen: bool = False
    battery_pct: float = math.nan
    voltage_v: float = math.nan
    current_a: float = math.nan
    thrust_newton: float = math.nan
    throttle_pct: float = math.nan
    peak_throttle_pct: float = math.nan
    mission_seq: int = -1
    mission_state: int = 0
    reached: set[int] = field(default_factory=set)
    statustext: collections.deque = field(default_factory=lambda: collections.deque(maxlen=50))
    last_rx_mono: float = 0.0
    # The latest silence longer than half a second, measured at the arrival that ended it
    # (monotonic start, length s): a poll of silence_s() can miss a gap that ends between polls.
    last_gap: tuple[float, float] | None = None
    heartbeat_count: int = 0

    def copy(self) -> Telemetry:
        """A snapshot: the arrays are replaced (never mutated) on update, the containers copied."""
        out = copy.copy(self)
        out.reached = set(self.reached)
        out.statustext = collections.deque(self.statustext, maxlen=self.statustext.maxlen)
        return out


class VehicleLink:
    """MAVLink client over one UDP endpoint: receive thread, command/ack, mode changes, clock.

    Messages are decoded with the project's codec, logged (``logger``), folded into
    :class:`Telemetry`, and handed to any waiter registered with :meth:`expect` *before* the
    request that provokes them is sent (so no answer can be missed).
    """

    def __init__(
        self,
        endpoint: Endpoint,
        logger: McapLogger | None,
        *,
        clock_rate: float = 1.0,
        log_sent: bool = True,
        on_state: Callable[[Telemetry, Any], None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.codec = MavlinkCodec(GCS_SYSID, GCS_COMPID, signing_key=signing_key)
        # Decodes what we send, for /mavlink_tx (kept apart from the receive statistics).
        self._tx_decoder = MavlinkCodec(GCS_SYSID, GCS_COMPID, signing_key=signing_key)
        self._tx_lock = threading.Lock()
        self.logger = logger
        self._clock_rate = float(clock_rate)
        self.log_sent = log_sent
        self.on_state = on_state
        self.tel = Telemetry()
        self.lock = threading.RLock()
        self._target: tuple[int, int] | None = None
        self._waiters: list[tuple[frozenset[str], queue.Queue]] = []
        self._clock_anchor: tuple[float, float] | None = None  # (vehicle s, monotonic s)
        self._clock_first: tuple[float, float] | None = None
        # The timed messages of the last CLOCK_WINDOW_S, as a sliding maximum of the vehicle's
        # clock offset (see vehicle_time_s): (vehicle s - rate * mono s, vehicle s, mono s).
        self._clock_window: collections.deque[tuple[float, float, float]] = collections.deque()
        self._clock_raw: collections.deque[tuple[float, float]] = collections.deque()
        self._params: dict[str, float] = {}
        self.order = SequenceOrder()
        self._excess_down_s = math.nan
        #: Round-trip times [wall s] of commands acknowledged at their first send (Karn's rule).
        self.command_rtts_s: collections.deque[float] = collections.deque(maxlen=20)
        self._stop = threading.Event()
        self._rx = threading.Thread(target=self._rx_loop, name="mavlink-rx", daemon=True)
        self._hb = threading.Thread(target=self._hb_loop, name="gcs-heartbeat", daemon=True)
        self._t0 = time.monotonic()

    # ---- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Start receiving and sending the GCS heartbeat (1 Hz, once a vehicle is known)."""
        self._rx.start()
        self._hb.start()

    def close(self) -> None:
        """Stop the threads and close the socket."""
        self._stop.set()
        for t in (self._rx, self._hb):
            if t.is_alive():
                t.join(timeout=2)
        if not self._rx.is_alive():
            # What already arrived on the socket is logged too (nothing that reached this
            # process is lost); bounded, in case the peer keeps streaming.
            for _ in range(10_000):
                got = self.endpoint.recv(timeout_s=0.0)
                if got is None:
                    break
                mono_ns = time.monotonic_ns()
                for msg in self.endpoint.decode(self.codec, got[0]):
                    self._handle(msg, mono_ns)
        self.endpoint.close()

    # ---- shared views -------------------------------------------------------------------
    @property
    def target(self) -> tuple[int, int] | None:
        """(sysid, compid) of the vehicle's autopilot once its HEARTBEAT arrived, else None."""
        with self.lock:
            return self._target

    def telemetry(self) -> Telemetry:
        """A consistent copy of the telemetry (any thread)."""
        with self.lock:
            return self.tel.copy()

    @property
    def dialect(self) -> Dialect:
        """The autopilot family's dialect (PX4 until a HEARTBEAT says otherwise)."""
        with self.lock:
            return dialect_for(self.tel.autopilot)

    @property
    def clock_rate(self) -> float:
        """Vehicle seconds per wall second (set once measured, see ``Session``)."""
        with self.lock:
            return self._clock_rate

    @clock_rate.setter
    def clock_rate(self, value: float) -> None:
        with self.lock:
            self._clock_rate = float(value)
            self._clock_window.clear()  # its offsets were taken at the old rate
            self._clock_raw.clear()
            self._excess_down_s = math.nan

    # ---- clock --------------------------------------------------------------------------
    def vehicle_time_s(self) -> float:
        """The vehicle's clock now (s since its boot), from the timed messages of the last second.

        Each timed message says ``time_boot_ms`` and arrived some delay after it was sent; the
        least delayed of the last ``CLOCK_WINDOW_S`` gives the best estimate (the largest offset
        ``boot - rate * arrival``), so link jitter does not shake the clock the trajectory is
        played on. Extrapolated at most ``EXTRAPOLATE_MAX_S`` of vehicle time (and 1 s of wall
        time) past the latest message, at the rate the vehicle really keeps: a silent vehicle's
        clock is not known to run (a lost link freezes the trajectory instead of playing it into
        the void), and an overloaded simulator at ``--speed 20`` is not run ahead of.
        """
        with self.lock:
            anchor, rate = self._clock_anchor, self._clock_rate
            best = self._clock_window[0] if self._clock_window else None
            raw = self._clock_raw
            steady = False
            if len(raw) >= 2 and raw[-1][1] - raw[0][1] > 0.3:
                # The least delayed sample is only comparable at the rate it is judged by: a
                # vehicle not keeping its nominal speed factor (an overloaded simulator) makes
                # old samples look early. Then the latest sample alone is used, extrapolated at
                # the rate it really runs at.
                measured = (raw[-1][0] - raw[0][0]) / (raw[-1][1] - raw[0][1])
                steady = abs(measured / rate - 1.0) < 0.1
                if not steady:
                    rate = min(max(measured, 0.05 * rate), 1.5 * rate)
        if anchor is None:
            return math.nan
        boot_s, mono = anchor
        now = time.monotonic()
        # Past the latest timed message (the vehicle sends them at 50 Hz of its time) by at
        # most EXTRAPOLATE_MAX_S of vehicle time, and 1 s of wall time.
        ahead = min(min(now - mono, 1.0) * rate, EXTRAPOLATE_MAX_S)
        latest = boot_s + ahead
        if best is None or now - mono > 1.0 or not steady:
            return latest
        return max(latest, min(best[1] + (now - best[2]) * rate, boot_s + EXTRAPOLATE_MAX_S))

    def heard_vehicle_s(self) -> float:
        """The latest ``time_boot_ms`` heard from the vehicle [s] (NaN before any)."""
        with self.lock:
            anchor = self._clock_anchor
        return math.nan if anchor is None else anchor[0]

    def _clock_sample(self, boot_s: float, mono_s: float) -> None:
        """Note a timed message (rx thread, under the lock): the sliding max of the offset."""
        win = self._clock_window
        offset = boot_s - self._clock_rate * mono_s
        raw = self._clock_raw
        if win and boot_s + 5.0 < win[-1][1]:
            win.clear()  # the vehicle rebooted: its clock restarted
            raw.clear()
        raw.append((boot_s, mono_s))
        while raw[0][1] < mono_s - CLOCK_WINDOW_S:
            raw.popleft()
        while win and win[-1][0] <= offset:
            win.pop()
        win.append((offset, boot_s, mono_s))
        while win[0][2] < mono_s - CLOCK_WINDOW_S:
            win.popleft()
        # This message's delay beyond the least delayed one [wall s], averaged (about 2 s).
        excess = (win[0][0] - offset) / self._clock_rate
        old = self._excess_down_s
        self._excess_down_s = excess if not math.isfinite(old) else old + 0.01 * (excess - old)

    def one_way_lead_s(self) -> float:
        """How far ahead of the vehicle-clock estimate a setpoint is sampled [vehicle s].

        The estimate is behind the vehicle by the least downlink delay ``d_down_min``, and a
        setpoint reaches the vehicle a mean uplink delay ``E[d_up]`` after it was sampled: the
        lead is their sum. A command's round trip is ``d_up + d_down``, and how much later than
        the least delayed one each timed message arrives measures ``E[d_down] - d_down_min``;
        so the lead is ``median(round trip) - mean(excess downlink delay)`` (no symmetry
        assumed), at the rate the vehicle keeps, at most ``LEAD_MAX_S`` of vehicle time.
        """
        with self.lock:
            rtts = list(self.command_rtts_s)
            excess = self._excess_down_s
        if not rtts:
            return 0.0
        # The median round trip: one command answered late by a loaded machine is not the link.
        lead = float(np.median(rtts)) - (excess if math.isfinite(excess) else 0.0)
        # Wall seconds to vehicle seconds at the rate the vehicle keeps, not the one asked for
        # (at --speed 100 a simulator keeping 8x: the nominal rate made a 10 ms lead 1 s), and
        # at most LEAD_MAX_S of either (a loaded machine's 100 ms round trip at 10x is not a
        # 1 s link: sampled that far ahead, the vehicle flew a second ahead of its plan).
        return min(max(lead, 0.0) * self.vehicle_rate(), LEAD_MAX_S)

    def vehicle_rate(self) -> float:
        """Vehicle seconds per wall second over the last ``CLOCK_WINDOW_S`` (the rate the vehicle
        really keeps: an overloaded simulator at ``--speed 20`` may run at 8); the nominal
        ``clock_rate`` until 0.3 s of timed messages are in, within 0.05x..1.5x of it."""
        with self.lock:
            raw, rate = self._clock_raw, self._clock_rate
            if len(raw) < 2 or raw[-1][1] - raw[0][1] <= 0.3:
                return rate
            measured = (raw[-1][0] - raw[0][0]) / (raw[-1][1] - raw[0][1])
        return min(max(measured, 0.05 * rate), 1.5 * rate)

    def clock_span_s(self) -> float:
        """Wall seconds between the first and the latest timed message."""
        with self.lock:
            a, b = self._clock_first, self._clock_anchor
        return 0.0 if a is None or b is None else b[1] - a[1]

    def measured_clock_rate(self) -> float | None:
        """Vehicle seconds per wall second since the first timed message (None before 1 s)."""
        with self.lock:
            a, b = self._clock_first, self._clock_anchor
        if a is None or b is None or b[1] - a[1] < 1.0:
            return None
        return (b[0] - a[0]) / (b[1] - a[1])

    def last_gap(self) -> tuple[float, float] | None:
        """The latest silence over 0.5 s that has ended: (monotonic start, length s), or None."""
        with self.lock:
            return self.tel.last_gap

    def silence_s(self) -> float:
        """Seconds since anything arrived from the vehicle (inf before the first message)."""
        with self.lock:
            last = self.tel.last_rx_mono
        return math.inf if last == 0.0 else time.monotonic() - last

    # ---- sending ------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        """Encode, send to the vehicle, and log it on ``/mavlink_tx``."""
        # The streamer and the session both send: the sequence number, the tx decoder's parser
        # state and the order of /mavlink_tx follow one lock.
        with self._tx_lock:
            frame = self.codec.encode(msg)
            self.endpoint.send(frame)
            if self.logger is not None and self.log_sent:
                decoded = self._tx_decoder.decode(frame)
                if decoded:
                    self.logger.log_mavlink(decoded[0], direction="tx", raw=frame)

    def gcs_time_ms(self) -> int:
        """Milliseconds since this ground station started (its ``time_boot_ms``)."""
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def expect(self, *types: str) -> queue.Queue:
        """Register a waiter for messages of these types from the vehicle; see :meth:`done`."""
        q: queue.Queue = queue.Queue()
        with self.lock:
            self._waiters.append((frozenset(types), q))
        return q

    def done(self, q: queue.Queue) -> None:
        """Unregister a waiter."""
        with self.lock:
            self._waiters = [(t, w) for t, w in self._waiters if w is not q]

    def command_long(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float = COMMAND_TIMEOUT_S,
        retries: int = COMMAND_SENDS,
    ) -> int:
        """Send COMMAND_LONG (NaN for unset params) and return the ACK's MAV_RESULT.

        The MAVLink command protocol, as MAVSDK's MavlinkCommandSender does it: when no ACK
        came within ``timeout_s`` the command is sent again with ``confirmation`` incremented
        (0 first, then 1, 2, ...; the vehicle may tell a resend from a new command by it), at
        most ``retries`` sends in all; IN_PROGRESS extends the wait. Raises FlightError if the
        vehicle never answers. Only ACKs newer (by sequence) than the last are seen, so a
        late or duplicated ACK is never taken twice.
        """
        target = self.target
        assert target is not None
        p = [math.nan] * 7
        for i, v in enumerate(params):
            p[i] = float(v)
        q = self.expect("COMMAND_ACK")
        try:
            for attempt in range(retries):
                msg = self.codec.mav.command_long_encode(*target, command, attempt & 0xFF, *p)
                sent = time.monotonic()
                self.send(msg)
                deadline = sent + timeout_s
                while (left := deadline - time.monotonic()) > 0:
                    try:
                        ack = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if ack.command == command:
                        if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                            deadline = time.monotonic() + 3.0
                            continue
                        if attempt == 0:
                            with self.lock:
                                self.command_rtts_s.append(time.monotonic() - sent)
                        return int(ack.result)
        finally:
            self.done(q)
        name = enum_name("MAV_CMD", command) if command in mavlink.enums["MAV_CMD"] else command
        silence = self.silence_s()
        if silence > 1.5:
            raise FlightError(
                f"link lost: nothing from the vehicle for {silence:.1f} s (no answer to {name})"
            )
        raise FlightError(
            f"the vehicle did not acknowledge {name} after {retries} tries; check the link"
        )

    # ---- receiving ----------------------------------------------------------------------
    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            got = self.endpoint.recv(timeout_s=0.1)
            if got is None:
                continue
            data, _addr = got
            mono_ns = time.monotonic_ns()
            for msg in self.endpoint.decode(self.codec, data):
                self._handle(msg, mono_ns)

    def _handle(self, msg: Any, mono_ns: int) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.logger is not None:
            self.logger.log_mavlink(msg, received_monotonic_ns=mono_ns)
        if src[1] != 1 and not (kind == "HEARTBEAT" and self._target is None):
            return  # only the autopilot component speaks for the vehicle
        with self.lock:
            if not self.order.accept(src, kind, msg.get_seq(), mono_ns * 1e-9):
                return  # sent before one already taken (reordered) or a duplicate: logged only
            tel = self.tel
            if kind == "HEARTBEAT":
                if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or src[1] != 1:
                    return  # another ground station, a camera, ...
                if self._target is None:
                    self._target = (src[0], 1)
                    tel.sysid = src[0]
                elif src[0] != self._target[0]:
                    return
                tel.autopilot = int(msg.autopilot)
                tel.custom_mode = int(msg.custom_mode)
                tel.base_mode = int(msg.base_mode)
                tel.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                tel.heartbeat_count += 1
            elif self._target is None or src[0] != self._target[0]:
                return
            now_mono = mono_ns * 1e-9
            if tel.last_rx_mono and now_mono - tel.last_rx_mono > 0.5:
                tel.last_gap = (tel.last_rx_mono, now_mono - tel.last_rx_mono)
            tel.last_rx_mono = now_mono
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None:
                self._clock_anchor = (boot_ms * 1e-3, mono_ns * 1e-9)
                self._clock_sample(boot_ms * 1e-3, mono_ns * 1e-9)
                if self._clock_first is None:
                    self._clock_first = self._clock_anchor
            if kind == "LOCAL_POSITION_NED":
                tel.position_ned_m = np.array([msg.x, msg.y, msg.z])
                tel.velocity_ned_m_s = np.array([msg.vx, msg.vy, msg.vz])
                tel.position_time_s = msg.time_boot_ms * 1e-3
            elif kind == "ATTITUDE_QUATERNION":
                tel.attitude_q_wxyz = np.array([msg.q1, msg.q2, msg.q3, msg.q4])
            elif kind == "EXTENDED_SYS_STATE":
                if msg.landed_state != 0:
                    tel.landed_state = int(msg.landed_state)
            elif kind == "SYS_STATUS":
                tel.sys_status_seen = True
                tel.sensors_present = int(msg.onboard_control_sensors_present)
                tel.sensors_health = int(msg.onboard_control_sensors_health)
                if msg.battery_remaining >= 0:
                    tel.battery_pct = float(msg.battery_remaining)
                if msg.voltage_battery != 65535 and math.isnan(tel.voltage_v):
                    tel.voltage_v = msg.voltage_battery * 1e-3
                if msg.current_battery >= 0 and math.isnan(tel.current_a):
                    tel.current_a = msg.current_battery * 1e-2
            elif kind == "BATTERY_STATUS":
                cells = [v for v in msg.voltages if v != 65535]
                if cells:
                    tel.voltage_v = sum(cells) * 1e-3
                if msg.current_battery >= 0:
                    tel.current_a = msg.current_battery * 1e-2
                if msg.battery_remaining >= 0:
                    tel.battery_pct = float(msg.battery_remaining)
            elif kind == "HOME_POSITION":
                tel.home_lla = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
                tel.home_ned_m = np.array([msg.x, msg.y, msg.z])
            elif kind == "STATUSTEXT":
                tel.statustext.append((time.monotonic(), int(msg.severity), str(msg.text)))
            elif kind == "MISSION_CURRENT":
                tel.mission_seq = int(msg.seq)
                tel.mission_state = int(getattr(msg, "mission_state", 0) or 0)
            elif kind == "PARAM_VALUE":
                with contextlib.suppress(ValueError):  # a type we cannot decode: not kept
                    value = decode_param_value(msg.param_value, int(msg.param_type))
                    self._params[str(msg.param_id)] = float(value)
            elif kind == "MISSION_ITEM_REACHED":
                tel.reached.add(int(msg.seq))
            elif kind == "VFR_HUD":
                tel.throttle_pct = float(msg.throttle)
                if tel.armed and not tel.peak_throttle_pct >= tel.throttle_pct:
                    tel.peak_throttle_pct = tel.throttle_pct
            elif kind == "NAMED_VALUE_FLOAT" and msg.name.startswith(("thrust", "THRUST")):
                tel.thrust_newton = float(msg.value)
            waiters = [q for types, q in self._waiters if kind in types]
        for q in waiters:
            q.put(msg)
        if kind == "LOCAL_POSITION_NED" and self.on_state is not None:
            # This thread is the telemetry's only writer: the callback may read it unlocked.
            self.on_state(self.tel, msg)

    def _hb_loop(self) -> None:
        while not self._stop.wait(1.0):
            # udpout (the ground speaks first, PX4 SITL's 14580): heartbeats before any answer.
            if self.target is not None or self.endpoint.remote is not None:
                self.send(
                    self.codec.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS,
                        mavlink.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        mavlink.MAV_STATE_ACTIVE,
                    )
                )

    # ---- views --------------------------------------------------------------------------
    def mode_name(self) -> str:
        """The vehicle's mode as text, in its family's spelling (PX4 or ArduPilot Copter names)."""
        with self.lock:
            return dialect_for(self.tel.autopilot).mode_name(self.tel)

    def params_seen(self) -> dict[str, float]:
        """The PARAM_VALUEs received, by name (decoded as PX4 encodes them, bytewise)."""
        with self.lock:
            return dict(self._params)

    def recent_statustext(self, since_mono: float) -> list[str]:
        """STATUSTEXT lines received since ``since_mono`` (time.monotonic())."""
        with self.lock:
            return [t for m, _s, t in self.tel.statustext if m >= since_mono]
