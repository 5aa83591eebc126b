"""A flight session: fly a planned trajectory (offboard) or its waypoints (mission) over MAVLink.

The ground side of ``VEHICLE_PROTOCOL.md``, written against the PX4 behaviour that MAVSDK relies
on (sections 2-8), over the project's own UDP endpoint and codec (``links.transport``,
``links.codec``). One session:

1. waits for the vehicle's HEARTBEAT (compid 1) and reads its autopilot (PX4 or ArduPilot);
2. checks health: SYS_STATUS sensor/pre-arm bits, a local position, HOME_POSITION (requested with
   REQUEST_MESSAGE 242), landed on the ground;
3. **offboard**: starts streaming SET_POSITION_TARGET_LOCAL_NED (position, velocity, acceleration
   feed-forward and yaw, type_mask 0x0800) at >= 50 Hz *before* any switch, arms, takes off to
   the first waypoint's altitude (NAV_TAKEOFF), switches to OFFBOARD (PX4) or GUIDED
   (ArduPilot), moves onto the first waypoint, then plays the trajectory on the vehicle's clock
   (``time_boot_ms``; so a vehicle running faster than real time is followed exactly), holds the
   end point, lands (NAV_LAND) and waits for the auto-disarm;
   **mission**: uploads takeoff, a DO_CHANGE_SPEED, the waypoints and a land as a MAVLink mission
   (MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK, items built by
   ``mission.files.mission_items``), arms, starts AUTO.MISSION and follows MISSION_CURRENT /
   MISSION_ITEM_REACHED until the vehicle has landed and disarmed;
4. logs every received (and sent) MAVLink message and the state to MCAP (``links.log``).

Tracking error (offboard) is measured on the vehicle's clock: each LOCAL_POSITION_NED sample is
compared with the plan at that sample's own ``time_boot_ms`` minus the playback start, so link
latency does not count as error. In mission mode the vehicle flies straight lines at its cruise
speed on its own timing, so the figure is the *path deviation*: the distance to the planned
path (the trajectory's polyline), plus the closest approach to every waypoint.

Failures raise ``FlightError`` (exit 1) with one line saying what happened: no vehicle (with the
address listened on), health checks not passing, arming or mode change refused (with the
vehicle's STATUSTEXT reason), link lost mid-flight (the log is kept), the vehicle leaving the
commanded mode. Ctrl-C commands HOLD then LAND, waits for the disarm and raises
``FlightInterrupted`` (exit 130); the log is always closed.
"""

from __future__ import annotations

import collections
import contextlib
import math
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from links.codec import MavlinkCodec, mavlink
from links.geo import GeoOrigin, geodetic_to_ned, ned_to_geodetic
from links.log import McapLogger
from links.messages import FlightMode
from links.transport import UdpEndpoint
from mission.errors import FlightError, InputError
from mission.review.scene import scene_from_plan_json
from mission.types import Trajectory

FloatArray = NDArray[np.float64]

__all__ = [
    "ARDUPILOT_COPTER_MODES",
    "FlightInterrupted",
    "FlightOptions",
    "FlightPlan",
    "FlightSummary",
    "MavlinkFramer",
    "SerialEndpoint",
    "SetpointStreamer",
    "VehicleLink",
    "fly",
    "path_deviation_m",
]

#: Offboard type_mask: use position, velocity, acceleration and yaw; ignore yaw rate (bit 11).
TYPE_MASK_PVA_YAW = 0x0800
#: ArduPilot Copter custom modes (``ArduCopter/mode.h``).
ARDUPILOT_COPTER_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
_ARDU_NAMES = {v: k for k, v in ARDUPILOT_COPTER_MODES.items()}
_GCS_SYSID, _GCS_COMPID = 245, 190  # the ids MAVSDK uses as a ground station


class FlightInterrupted(FlightError):
    """The user pressed Ctrl-C; the vehicle was told to hold and land."""

    exit_code = 130


@dataclass(frozen=True, slots=True)
class FlightPlan:
    """What to fly: the trajectory (local NED of the plan) and its waypoints.

    ``origin`` anchors the plan's local frame on WGS-84 (None: the plan's frame is taken to be
    the vehicle's local NED frame). ``plan_json_bytes`` is attached to the log.
    """

    trajectory: Trajectory
    waypoints_ned_m: FloatArray
    origin: GeoOrigin | None = None
    plan_json_bytes: bytes | None = None
    name: str = "plan"
    cruise_speed_m_s: float | None = None


@dataclass(frozen=True, slots=True)
class FlightOptions:
    """How to fly. Times are wall-clock seconds unless the name says ``vehicle``.

    Attributes
    ----------
    mode : "offboard" (stream the trajectory) or "mission" (upload waypoints as a mission).
    setpoint_rate_hz : setpoint rate on the vehicle's clock (>= 50 Hz; at a vehicle clock rate
        k the stream runs at k times that in wall time, capped at 400 Hz).
    clock_rate : how fast the vehicle's clock runs relative to the wall clock (the built-in
        vehicle's ``--speed``); None = measure it from ``time_boot_ms`` while the health checks
        run (a SITL may run faster than real time). Used between two timed messages and for
        the wall-clock setpoint rate.
    connect_timeout_s : how long to wait for the first HEARTBEAT.
    link_timeout_s : silence from the vehicle that counts as a lost link (MAVSDK: 3 s).
    health_timeout_s : how long the health checks may take.
    acceptance_radius_m : the offboard approach to the first waypoint, and the mission's
        NAV_WAYPOINT acceptance radius (param2).
    final_hold_s : vehicle seconds to hold the last setpoint before landing.
    mission_speed_m_s : DO_CHANGE_SPEED of the mission; None = the plan's cruise speed (the
        speed its time allocation used), else its peak speed.
    log_sent : also log what the ground sends (``/mavlink_tx/*``).
    status : show the live status line (rich) on stderr.
    live_port : serve the log's channels live to the Foxglove app (WebSocket on 127.0.0.1;
        0 = any free port); None = off.
    signing_key : MAVLink 2 signing key (32 bytes): sign everything sent, accept only frames
        signed with it (``links.codec``); None = unsigned.
    """

    mode: Literal["offboard", "mission"] = "offboard"
    setpoint_rate_hz: float = 50.0
    clock_rate: float | None = None
    connect_timeout_s: float = 15.0
    link_timeout_s: float = 3.0
    health_timeout_s: float = 20.0
    acceptance_radius_m: float = 0.3
    final_hold_s: float = 1.0
    mission_speed_m_s: float | None = None
    log_sent: bool = True
    status: bool = True
    live_port: int | None = None
    signing_key: bytes | None = field(default=None, repr=False)

    def validate(self) -> None:
        """Raise InputError on values that cannot work."""
        if self.mode not in ("offboard", "mission"):
            raise InputError(f"unknown flight mode {self.mode!r}: use offboard or mission")
        if not (self.setpoint_rate_hz >= 50.0 and math.isfinite(self.setpoint_rate_hz)):
            raise InputError("the setpoint rate must be at least 50 Hz")
        if self.clock_rate is not None and not (0.1 <= self.clock_rate <= 100.0):
            raise InputError("the vehicle clock rate (--speed) must be within 0.1..100")
        for name in ("connect_timeout_s", "link_timeout_s", "health_timeout_s"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be > 0")


@dataclass(frozen=True, slots=True)
class FlightSummary:
    """The end-of-flight figures (also printed by the CLI)."""

    mode: str
    autopilot: str
    outcome: str
    flight_time_s: float
    rms_tracking_error_m: float
    max_tracking_error_m: float
    max_path_deviation_m: float
    waypoint_miss_m: tuple[float, ...]
    tracking_samples: int
    peak_thrust_newton: float
    peak_thrust_source: str
    energy_j: float
    setpoints_sent: int
    setpoint_rate_hz: float
    setpoint_period_p99_error_ms: float
    log_path: str
    statustext: tuple[str, ...] = ()
    peak_throttle_pct: float = math.nan
    mission_items_reached: tuple[int, int] | None = None

    def lines(self) -> list[str]:
        """Human-readable summary, one figure per line."""
        if self.tracking_samples == 0 and self.flight_time_s == 0.0:
            return [f"outcome: {self.outcome}", f"log: {self.log_path}"]
        if self.mode == "offboard":
            err = (
                f"tracking error (vs plan, vehicle clock): RMS {self.rms_tracking_error_m:.3f} m, "
                f"max {self.max_tracking_error_m:.3f} m over {self.tracking_samples} samples"
            )
        else:
            err = (
                f"path deviation (vs the planned trajectory's path): RMS "
                f"{self.rms_tracking_error_m:.3f} m, max {self.max_tracking_error_m:.3f} m over "
                f"{self.tracking_samples} samples; vs the straight waypoint legs: max "
                f"{self.max_path_deviation_m:.3f} m"
            )
        out = [
            f"outcome: {self.outcome} ({self.mode}, {self.autopilot})",
            err,
            "closest approach to each waypoint: "
            + ", ".join(f"{m:.2f}" for m in self.waypoint_miss_m)
            + " m",
            f"flight time: {self.flight_time_s:.1f} s (armed, vehicle clock)",
            f"peak thrust: {self.peak_thrust_newton:.2f} N ({self.peak_thrust_source})"
            + (
                f"; peak throttle {self.peak_throttle_pct:.0f} % (VFR_HUD)"
                if math.isfinite(self.peak_throttle_pct)
                else ""
            ),
            "energy: "
            + (f"{self.energy_j:.0f} J (battery V*I)" if math.isfinite(self.energy_j) else "n/a"),
        ]
        if self.mission_items_reached is not None:
            got, total = self.mission_items_reached
            out.append(f"mission items reached (MISSION_ITEM_REACHED): {got} of {total}")
        if self.setpoints_sent:
            out.append(
                f"setpoints: {self.setpoints_sent} at {self.setpoint_rate_hz:.1f} Hz (wall), "
                f"p99 period error {self.setpoint_period_p99_error_ms:.2f} ms"
            )
        out.append(f"log: {self.log_path}")
        return out


# ---------------------------------------------------------------------------------------------
# Telemetry and the link
# ---------------------------------------------------------------------------------------------


@dataclass(slots=True)
class Telemetry:
    """The latest of what the vehicle said (mutable; guarded by VehicleLink's lock)."""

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
    heartbeat_count: int = 0


class VehicleLink:
    """MAVLink client over one UDP endpoint: receive thread, command/ack, mode changes, clock.

    Messages are decoded with the project's codec, logged (``logger``), folded into
    :class:`Telemetry`, and handed to any waiter registered with :meth:`expect` *before* the
    request that provokes them is sent (so no answer can be missed).
    """

    def __init__(
        self,
        endpoint: UdpEndpoint,
        logger: McapLogger | None,
        *,
        clock_rate: float = 1.0,
        log_sent: bool = True,
        on_state: Callable[[VehicleLink, Any], None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.codec = MavlinkCodec(_GCS_SYSID, _GCS_COMPID, signing_key=signing_key)
        # Decodes what we send, for /mavlink_tx (kept apart from the receive statistics).
        self._tx_decoder = MavlinkCodec(_GCS_SYSID, _GCS_COMPID, signing_key=signing_key)
        self.logger = logger
        self.clock_rate = float(clock_rate)
        self.log_sent = log_sent
        self.on_state = on_state
        self.tel = Telemetry()
        self.lock = threading.RLock()
        self.target: tuple[int, int] | None = None
        self._waiters: list[tuple[frozenset[str], queue.Queue]] = []
        self._clock_anchor: tuple[float, float] | None = None  # (vehicle s, monotonic s)
        self._clock_first: tuple[float, float] | None = None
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
        self.endpoint.close()

    # ---- clock --------------------------------------------------------------------------
    def vehicle_time_s(self) -> float:
        """The vehicle's clock now (s since its boot), extrapolated from the last timed message."""
        with self.lock:
            anchor = self._clock_anchor
        if anchor is None:
            return math.nan
        boot_s, mono = anchor
        # Extrapolate at most 1 s of wall time: a silent vehicle's clock is not known to run
        # (so a lost link freezes the trajectory instead of playing it into the void).
        return boot_s + min(time.monotonic() - mono, 1.0) * self.clock_rate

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

    def silence_s(self) -> float:
        """Seconds since anything arrived from the vehicle (inf before the first message)."""
        with self.lock:
            last = self.tel.last_rx_mono
        return math.inf if last == 0.0 else time.monotonic() - last

    # ---- sending ------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        """Encode, send to the vehicle, and log it on ``/mavlink_tx``."""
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
        timeout_s: float = 0.5,
        retries: int = 4,
    ) -> int:
        """Send COMMAND_LONG (NaN for unset params) and return the ACK's MAV_RESULT.

        Retries byte-identically (confirmation 0) as MAVSDK does; raises FlightError if the
        vehicle never answers.
        """
        assert self.target is not None
        p = [math.nan] * 7
        for i, v in enumerate(params):
            p[i] = float(v)
        msg = self.codec.mav.command_long_encode(*self.target, command, 0, *p)
        q = self.expect("COMMAND_ACK")
        try:
            for _ in range(retries):
                self.send(msg)
                deadline = time.monotonic() + timeout_s
                while (left := deadline - time.monotonic()) > 0:
                    try:
                        ack = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if ack.command == command:
                        if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                            deadline = time.monotonic() + 3.0
                            continue
                        return int(ack.result)
        finally:
            self.done(q)
        name = (
            mavlink.enums["MAV_CMD"][command].name
            if command in mavlink.enums["MAV_CMD"]
            else command
        )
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
            for msg in self.codec.decode(data):
                self._handle(msg, mono_ns)

    def _handle(self, msg: Any, mono_ns: int) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.logger is not None:
            self.logger.log_mavlink(msg, received_monotonic_ns=mono_ns)
        if src[1] != 1 and not (kind == "HEARTBEAT" and self.target is None):
            return  # only the autopilot component speaks for the vehicle
        with self.lock:
            tel = self.tel
            if kind == "HEARTBEAT":
                if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or src[1] != 1:
                    return  # another ground station, a camera, ...
                if self.target is None:
                    self.target = (src[0], 1)
                    tel.sysid = src[0]
                elif src[0] != self.target[0]:
                    return
                tel.autopilot = int(msg.autopilot)
                tel.custom_mode = int(msg.custom_mode)
                tel.base_mode = int(msg.base_mode)
                tel.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                tel.heartbeat_count += 1
            elif self.target is None or src[0] != self.target[0]:
                return
            tel.last_rx_mono = mono_ns * 1e-9
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None:
                self._clock_anchor = (boot_ms * 1e-3, mono_ns * 1e-9)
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
            self.on_state(self, msg)

    def _hb_loop(self) -> None:
        while not self._stop.wait(1.0):
            # udpout (the ground speaks first, PX4 SITL's 14580): heartbeats before any answer.
            if self.target is not None or getattr(self.endpoint, "remote", None) is not None:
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
        """The vehicle's mode as text (PX4 names, or ArduPilot Copter names)."""
        with self.lock:
            tel = self.tel
            if tel.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                return _ARDU_NAMES.get(tel.custom_mode, f"MODE{tel.custom_mode}")
            if not tel.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return "UNKNOWN"
            return FlightMode.from_custom_mode(tel.custom_mode).name

    def recent_statustext(self, since_mono: float) -> list[str]:
        """STATUSTEXT lines received since ``since_mono`` (time.monotonic())."""
        with self.lock:
            return [t for m, _s, t in self.tel.statustext if m >= since_mono]


# ---------------------------------------------------------------------------------------------
# Serial radios
# ---------------------------------------------------------------------------------------------

_BAUDS = {
    9600: "B9600", 19200: "B19200", 38400: "B38400", 57600: "B57600", 115200: "B115200",
    230400: "B230400", 460800: "B460800", 500000: "B500000", 921600: "B921600",
    1000000: "B1000000", 1500000: "B1500000", 2000000: "B2000000",
}  # fmt: skip


class MavlinkFramer:
    """Cuts a MAVLink byte stream (a serial link) into whole frames for the codec.

    A datagram carries whole frames; a serial read does not. Frames are delimited from the
    header (v2: 0xFD, len, incompat flags: 12 + len bytes, + 13 when signed; v1: 0xFE, len:
    8 + len); garbage before a start marker is dropped. The codec checks each frame's CRC, so a
    marker that was really payload costs one rejected frame, after which the search resumes
    one byte later.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """Add bytes; return the complete frames now available (in order)."""
        buf = self._buf
        buf += data
        out = []
        while True:
            i = next((k for k, b in enumerate(buf) if b in (0xFD, 0xFE)), -1)
            if i < 0:
                buf.clear()
                break
            if i:
                del buf[:i]
            if len(buf) < 3:
                break
            if buf[0] == 0xFD:
                size = 12 + buf[1] + (13 if buf[2] & 0x01 else 0)
            else:
                size = 8 + buf[1]
            if len(buf) < size:
                break
            out.append(bytes(buf[:size]))
            del buf[:size]
        return out


class SerialEndpoint:
    """A serial port (a telemetry radio, a USB link) with the UdpEndpoint interface ``fly`` uses.

    Raw 8N1 through the standard library (``termios``), no pyserial needed. Received bytes are
    re-framed with :class:`MavlinkFramer`, so ``recv`` returns whole frames like a datagram.
    """

    def __init__(self, device: str, baud: int = 57600) -> None:
        import os
        import termios

        if baud not in _BAUDS or not hasattr(termios, _BAUDS[baud]):
            raise InputError(f"unsupported baud rate {baud}; use one of {sorted(_BAUDS)}")
        try:
            fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as err:
            raise FlightError(f"cannot open serial device {device}: {err.strerror}") from None
        try:
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, _BAUDS[baud])
            attrs[0] = 0  # iflag: no translation, no flow control
            attrs[1] = 0  # oflag: raw
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
            attrs[3] = 0  # lflag: no echo, no canonical mode, no signals
            attrs[4] = attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as err:
            os.close(fd)
            raise FlightError(f"{device} is not a serial port: {err}") from None
        self._fd = fd
        self.device = device
        self.baud = baud
        self._framer = MavlinkFramer()
        self._ready: collections.deque[bytes] = collections.deque()
        self._wlock = threading.Lock()
        self.description = f"serial {device} at {baud} baud"
        self.local_address = (device, baud)
        self.remote = None

    def send(self, data: bytes) -> int:
        """Write one frame (blocking until the kernel took it all)."""
        import os

        view = memoryview(data)
        with self._wlock:
            while view:
                try:
                    n = os.write(self._fd, view)
                except BlockingIOError:
                    time.sleep(0.001)  # the device's output buffer is full
                    continue
                except OSError:
                    return 0
                view = view[n:]
        return 1

    def recv(self, timeout_s: float = 0.0) -> tuple[bytes, tuple[str, int]] | None:
        """One whole MAVLink frame, or None after ``timeout_s``."""
        import os
        import select

        deadline = time.monotonic() + timeout_s
        while not self._ready:
            left = deadline - time.monotonic()
            try:
                ready, _, _ = select.select([self._fd], [], [], max(0.0, left))
            except (OSError, ValueError):
                return None
            if ready:
                try:
                    data = os.read(self._fd, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:
                    return None
                self._ready.extend(self._framer.feed(data))
            elif left <= 0:
                return None
        return self._ready.popleft(), self.local_address

    def close(self) -> None:
        """Close the device (idempotent)."""
        import os

        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = -1


# ---------------------------------------------------------------------------------------------
# Setpoint streaming on the trajectory's clock
# ---------------------------------------------------------------------------------------------


class SetpointStreamer:
    """Sends a setpoint at a fixed rate from its own thread, on absolute deadlines (no drift).

    ``sample()`` returns the message to send (or None to skip); it is called at each tick. The
    period statistics of the actual send instants are kept for the summary and the benchmark.
    Deadlines are absolute (``t0 + k T``), so a late tick is followed by a short one and the
    mean rate stays exact; the period error left is the OS scheduler's wake-up latency (tens of
    microseconds on an idle machine, up to a time slice when every core is busy).
    """

    def __init__(self, rate_hz: float, send: Callable[[Any], None], sample: Callable[[], Any]):
        self.period_s = 1.0 / float(rate_hz)
        self._send = send
        self.sample = sample
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="setpoints", daemon=True)
        self.send_times: list[float] = []
        self.errors: list[BaseException] = []

    def start(self) -> None:
        """Start streaming."""
        self._thread.start()

    def stop(self) -> None:
        """Stop streaming (returns once the thread has ended)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)

    @property
    def running(self) -> bool:
        """True while the thread streams."""
        return self._thread.is_alive() and not self._stop.is_set()

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            wait = next_t - time.monotonic()
            if wait > 0.0 and self._stop.wait(wait):
                break
            t_send = time.monotonic()
            try:
                msg = self.sample()
                if msg is not None:
                    self._send(msg)
                    self.send_times.append(t_send)
            except Exception as err:  # a broken sample must not die silently
                self.errors.append(err)
                return
            next_t += self.period_s
            if time.monotonic() - next_t > max(10 * self.period_s, 0.25):
                next_t = time.monotonic()  # the process was suspended: do not burst

    def stats(self) -> tuple[int, float, float]:
        """(count, mean rate in Hz, p99 of |period - nominal| in ms) of the sends so far."""
        t = np.asarray(self.send_times)
        if t.size < 3:
            return int(t.size), math.nan, math.nan
        d = np.diff(t)
        err = np.abs(d - self.period_s) * 1e3
        return int(t.size), float((t.size - 1) / (t[-1] - t[0])), float(np.percentile(err, 99))


def period_error_stats(send_times: Iterable[float], period_s: float) -> dict[str, float]:
    """p50/p99/max of |actual period - nominal| in ms, and the mean rate (for the benchmark)."""
    t = np.asarray(list(send_times), dtype=np.float64)
    d = np.diff(t)
    err = np.abs(d - period_s) * 1e3
    return {
        "count": float(t.size),
        "rate_hz": float((t.size - 1) / (t[-1] - t[0])),
        "p50_ms": float(np.percentile(err, 50)),
        "p99_ms": float(np.percentile(err, 99)),
        "max_ms": float(err.max()),
    }


# ---------------------------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------------------------


def path_deviation_m(points_ned_m: FloatArray, path_ned_m: FloatArray) -> FloatArray:
    """Distance from each point (K, 3) to the polyline ``path_ned_m`` (M, 3), exactly."""
    p = np.atleast_2d(np.asarray(points_ned_m, dtype=np.float64))
    a = np.asarray(path_ned_m, dtype=np.float64)
    if a.shape[0] == 1:
        return np.linalg.norm(p - a[0], axis=1)
    seg0, seg1 = a[:-1], a[1:]
    d = seg1 - seg0
    dd = np.einsum("ij,ij->i", d, d)
    dd = np.where(dd > 0, dd, 1.0)
    out = np.empty(p.shape[0])
    for k in range(0, p.shape[0], 256):  # (block, segments) at a time: bounded memory
        q = p[k : k + 256, None, :]
        s = np.clip(np.einsum("bij,ij->bi", q - seg0, d) / dd, 0.0, 1.0)
        nearest = seg0 + s[..., None] * d
        out[k : k + 256] = np.min(np.linalg.norm(q - nearest, axis=2), axis=1)
    return out


def _yaw_of(traj: Trajectory) -> FloatArray | None:
    return traj.yaw_rad if traj.yaw_rad.size == traj.t_s.size else None


# ---------------------------------------------------------------------------------------------
# The session
# ---------------------------------------------------------------------------------------------


class _Status:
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
        if not self.enabled:
            return
        if self._live is not None:
            self._live.update(text)
        elif force or time.monotonic() - self._last_plain >= 2.0:
            self._last_plain = time.monotonic()
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None


class _Session:
    def __init__(
        self, link: VehicleLink, plan: FlightPlan, opts: FlightOptions, logger: McapLogger
    ) -> None:
        self.link = link
        self.plan = plan
        self.opts = opts
        self.logger = logger
        self.status = _Status(opts.status)
        self.on_phase: Callable[[str], None] | None = None
        self._phase = "connecting"
        self.traj = plan.trajectory
        self.path_local = plan.trajectory.position_ned_m
        self.waypoints_local = plan.waypoints_ned_m
        self.t0_vehicle_s: float | None = None  # playback start on the vehicle's clock
        self.track_err: list[float] = []
        self.flight_positions: list[FloatArray] = []
        self.armed_positions: list[FloatArray] = []
        self.armed_since_s: float | None = None
        self.armed_time_s = 0.0
        self.energy_j = 0.0
        self._energy_last_s: float | None = None
        self.peak_thrust_measured = math.nan
        self.streamer: SetpointStreamer | None = None
        self.current_setpoint: tuple[FloatArray, FloatArray, FloatArray, float] | None = None
        self.last_error_m = math.nan
        self.watchdog: Callable[[], None] | None = None
        #: Number of uploaded mission items (mission mode).
        self.mission_items: int | None = None
        #: Mission seqs [first waypoint, land) during which the path deviation is measured.
        self.mission_range: tuple[int, int] | None = None
        self.startup_allowance_s = 0.0
        link.on_state = self._on_state

    @property
    def phase(self) -> str:
        """What the session is doing: connecting, health, arming, takeoff, approach,
        trajectory, hold, upload, mission, landing."""
        return self._phase

    @phase.setter
    def phase(self, value: str) -> None:
        self._phase = value
        if self.on_phase is not None:
            self.on_phase(value)
        # Without a terminal the status is a plain line every 2 s, and one at each phase.
        self.status.show(self._status_text(), force=True)

    # ---- telemetry callback (rx thread) -------------------------------------------------
    def _on_state(self, link: VehicleLink, msg: Any) -> None:
        tel = link.tel
        t_s = msg.time_boot_ms * 1e-3
        p = np.array([msg.x, msg.y, msg.z])
        err: float | None = None
        sp_pos = None
        if self.t0_vehicle_s is not None and self.opts.mode == "offboard":
            tt = t_s - self.t0_vehicle_s
            if 0.0 <= tt <= self.traj.duration_s:
                ref, _v, _a, _y = self.traj.at(tt)
                err = float(np.linalg.norm(p - ref))
                self.track_err.append(err)
                sp_pos = ref
        in_mission = (
            self.phase == "mission"
            and self.mission_range is not None
            and self.mission_range[0] <= tel.mission_seq < self.mission_range[1]
        )
        if (self.phase in ("trajectory", "hold") or in_mission) and tel.armed:
            self.flight_positions.append(p)
            if self.opts.mode == "mission":
                err = float(path_deviation_m(p[None, :], self.path_local)[0])
        if tel.armed and self.phase in ("trajectory", "hold", "mission", "landing"):
            self.armed_positions.append(p)
        if err is not None:
            self.last_error_m = err
        # Armed time and battery energy, on the vehicle's clock.
        if tel.armed:
            if self.armed_since_s is None:
                self.armed_since_s = t_s
            if self._energy_last_s is not None and math.isfinite(tel.voltage_v * tel.current_a):
                self.energy_j += tel.voltage_v * tel.current_a * max(0.0, t_s - self._energy_last_s)
            self._energy_last_s = t_s
        elif self.armed_since_s is not None:
            self.armed_time_s += t_s - self.armed_since_s
            self.armed_since_s = None
            self._energy_last_s = None
        if math.isfinite(tel.thrust_newton):
            self.peak_thrust_measured = (
                tel.thrust_newton
                if math.isnan(self.peak_thrust_measured)
                else max(self.peak_thrust_measured, tel.thrust_newton)
            )
        if self.current_setpoint is not None and sp_pos is None:
            sp_pos = self.current_setpoint[0]
        self.logger.log_state(
            int(msg.time_boot_ms) * 1_000_000,
            position_ned_m=p,
            velocity_ned_m_s=(msg.vx, msg.vy, msg.vz),
            attitude_q_wxyz=tel.attitude_q_wxyz,
            mode=link.mode_name(),
            armed=tel.armed,
            thrust_newton=tel.thrust_newton if math.isfinite(tel.thrust_newton) else None,
            battery_remaining_pct=tel.battery_pct if math.isfinite(tel.battery_pct) else None,
            setpoint_position_ned_m=sp_pos,
            tracking_error_m=err,
        )

    # ---- waiting ------------------------------------------------------------------------
    def _status_text(self) -> str:
        link = self.link
        with link.lock:
            tel = link.tel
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
        t = link.vehicle_time_s()
        if not math.isfinite(t):
            t = 0.0
        tt = (
            ""
            if self.t0_vehicle_s is None or not math.isfinite(t)
            else f" t+{t - self.t0_vehicle_s:5.1f}s"
        )
        err = f"{self.last_error_m:.2f} m" if math.isfinite(self.last_error_m) else "-"
        ms = f" item {seq}" if self.opts.mode == "mission" and seq >= 0 else ""
        return (
            f"[{t:7.1f}s{tt}] {self.phase:<10} {link.mode_name():<8} {armed:<8} {pos}  "
            f"err {err}  {thrust}batt {batt}{ms}"
        )

    def check_link(self) -> None:
        if self.watchdog is not None:
            self.watchdog()
        s = self.link.silence_s()
        if s > self.opts.link_timeout_s and math.isfinite(s):
            raise FlightError(
                f"link lost: nothing from the vehicle for {s:.1f} s during {self.phase}; "
                f"the vehicle's failsafe takes over; log kept at {self.logger.path}"
            )
        if self.streamer is not None and self.streamer.errors:
            raise FlightError(f"setpoint stream failed: {self.streamer.errors[0]!r}")

    def wait_until(
        self,
        cond: Callable[[], bool],
        timeout_vehicle_s: float,
        what: str,
        *,
        check: Callable[[], None] | None = None,
    ) -> None:
        """Wait (refreshing the status) until ``cond()``, for at most ``timeout`` vehicle s."""
        deadline = time.monotonic() + timeout_vehicle_s / self.link.clock_rate
        while not cond():
            self.check_link()
            if check is not None:
                check()
            if time.monotonic() > deadline:
                raise FlightError(f"timed out after {timeout_vehicle_s:.0f} s waiting for {what}")
            self.status.show(self._status_text())
            time.sleep(0.02)
        self.status.show(self._status_text())

    # ---- connection and health ----------------------------------------------------------
    def connect(self) -> None:
        link = self.link
        deadline = time.monotonic() + self.opts.connect_timeout_s + self.startup_allowance_s
        rejected_since: float | None = None
        while link.target is None or link.tel.heartbeat_count == 0:
            if self.watchdog is not None:
                self.watchdog()
            st = link.codec.stats
            if rejected_since is None and (st.bad_signature or st.unsigned_rejected):
                rejected_since = time.monotonic()
            # A vehicle is talking but every frame fails the signature check: say so after 3 s.
            signing_mismatch = rejected_since is not None and time.monotonic() - rejected_since > 3
            if time.monotonic() > deadline or signing_mismatch:
                host, port = link.endpoint.local_address
                remote = link.endpoint.remote
                where = f"{host}:{port}" if remote is None else f"{remote[0]}:{remote[1]}"
                where = getattr(link.endpoint, "description", None) or where
                st = link.codec.stats
                if st.bad_signature or st.unsigned_rejected:
                    raise FlightError(
                        f"no vehicle: frames arrived on {where} but {st.bad_signature} had a "
                        f"wrong signature and {st.unsigned_rejected} none; use the vehicle's "
                        "--signing-key"
                    )
                raise FlightError(
                    f"no vehicle: no HEARTBEAT on {where} within "
                    f"{self.opts.connect_timeout_s:.0f} s; start one "
                    "(uavmission sim --udp 127.0.0.1:14540) or check the address"
                )
            time.sleep(0.02)
        self.phase = "health"
        self.logger.log_text(None, f"vehicle {link.target[0]} connected ({self.autopilot_name})")

    @property
    def autopilot_name(self) -> str:
        ap = self.link.tel.autopilot
        return {12: "PX4", 3: "ArduPilot"}.get(ap, f"autopilot {ap}")

    @property
    def ardupilot(self) -> bool:
        return self.link.tel.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    def check_health(self) -> None:
        link = self.link
        need = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS
        )
        last_req = -10.0

        def missing() -> list[str]:
            tel = link.tel
            out = []
            if tel.position_ned_m is None:
                out.append("no LOCAL_POSITION_NED")
            if tel.home_lla is None:
                out.append("no HOME_POSITION")
            if not tel.sys_status_seen:
                out.append("no SYS_STATUS")
            else:
                bad = need & tel.sensors_present & ~tel.sensors_health
                if bad:
                    out.append(f"unhealthy sensors 0x{bad:x}")
                pre = mavlink.MAV_SYS_STATUS_PREARM_CHECK
                if tel.sensors_present & pre and not tel.sensors_health & pre:
                    out.append("pre-arm checks failing")
            if tel.landed_state not in (0, mavlink.MAV_LANDED_STATE_ON_GROUND):
                out.append("vehicle is not on the ground")
            if tel.armed:
                out.append("vehicle is already armed")
            return out

        deadline = time.monotonic() + self.opts.health_timeout_s
        while m := missing():
            self.check_link()
            if time.monotonic() - last_req > 2.0 and link.tel.home_lla is None:
                last_req = time.monotonic()
                # Fire and forget: the answer is the HOME_POSITION message itself.
                link.send(
                    link.codec.mav.command_long_encode(
                        *link.target,
                        mavlink.MAV_CMD_REQUEST_MESSAGE,
                        0,
                        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                        *([math.nan] * 6),
                    )
                )
            if time.monotonic() > deadline:
                texts = link.recent_statustext(0.0)[-3:]
                raise FlightError(
                    "vehicle not ready after "
                    f"{self.opts.health_timeout_s:.0f} s: {', '.join(m)}"
                    + (f" (vehicle says: {' | '.join(texts)})" if texts else "")
                )
            self.status.show(self._status_text())
            time.sleep(0.05)

    def settle_clock_rate(self) -> None:
        """With ``clock_rate=None``: measure the vehicle's clock rate over >= 1.5 s."""
        if self.opts.clock_rate is not None:
            return
        self.wait_until(
            lambda: self.link.clock_span_s() >= 1.5,
            30.0,
            "the vehicle's clock (time_boot_ms)",
        )
        rate = self.link.measured_clock_rate()
        assert rate is not None
        # Round to 1 %: the estimate only bridges the gaps between timed messages.
        self.link.clock_rate = max(0.1, round(rate, 2))
        self.logger.log_text(None, f"vehicle clock runs at {self.link.clock_rate:g}x wall time")

    # ---- frames -------------------------------------------------------------------------
    def align_frames(self) -> None:
        """Express the plan in the vehicle's local NED frame.

        With a plan origin and the vehicle's home, the plan goes through WGS-84 (pymap3d) into
        the vehicle's frame; without a plan origin the plan's frame is the vehicle's frame.
        """
        if self.plan.origin is None:
            return
        tel = self.link.tel
        assert tel.home_lla is not None and tel.home_ned_m is not None
        vehicle_origin = self._vehicle_origin()
        lla = ned_to_geodetic(self.plan.origin, self.plan.trajectory.position_ned_m)
        shift = geodetic_to_ned(vehicle_origin, lla[:1])[0] - self.plan.trajectory.position_ned_m[0]
        # A pure translation (the two tangent planes are parallel to < 1e-6 rad over a room or a
        # field): shift every trajectory quantity that is a position.
        t = self.plan.trajectory
        self.traj = replace(t, position_ned_m=t.position_ned_m + shift)
        self.path_local = self.traj.position_ned_m
        self.waypoints_local = self.plan.waypoints_ned_m + shift

    def _vehicle_origin(self) -> GeoOrigin:
        tel = self.link.tel
        assert tel.home_lla is not None and tel.home_ned_m is not None
        home = GeoOrigin(*tel.home_lla)
        # The local origin is home shifted back by home's own local position.
        o = ned_to_geodetic(home, -np.asarray(tel.home_ned_m))
        return GeoOrigin(float(o[0]), float(o[1]), float(o[2]))

    # ---- mode helpers -------------------------------------------------------------------
    def set_mode(self, name: str) -> None:
        link = self.link
        since = time.monotonic()
        if self.ardupilot:
            ap_name = {"OFFBOARD": "GUIDED", "HOLD": "LOITER", "MISSION": "AUTO"}.get(name, name)
            custom = ARDUPILOT_COPTER_MODES[ap_name]
            res = link.command_long(
                mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom)
            )

            def reached() -> bool:
                return link.tel.custom_mode == custom

            shown = ap_name
        else:
            mode = FlightMode[name]
            main, sub = mode.value
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mavlink.MAV_MODE_FLAG_SAFETY_ARMED if link.tel.armed else 0
            )
            res = link.command_long(mavlink.MAV_CMD_DO_SET_MODE, (base, main, sub))

            def reached() -> bool:
                return FlightMode.from_custom_mode(link.tel.custom_mode) == mode

            shown = name
        if res != mavlink.MAV_RESULT_ACCEPTED:
            raise FlightError(
                f"the vehicle refused mode {shown} ({_result_name(res)})" + self._reason(since)
            )
        self.wait_until(reached, 5.0, f"the vehicle to report mode {shown}")
        self.logger.log_text(None, f"mode {shown}")

    def _reason(self, since: float) -> str:
        time.sleep(0.1)  # the STATUSTEXT often follows the ACK
        texts = self.link.recent_statustext(since - 0.5)
        return f": {' | '.join(texts)}" if texts else ""

    def arm(self) -> None:
        since = time.monotonic()
        res = self.link.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))
        if res != mavlink.MAV_RESULT_ACCEPTED:
            reason = self._reason(since)
            raise FlightError(
                f"arming refused by the vehicle ({_result_name(res)})"
                + (reason or ": no reason given (no STATUSTEXT)")
            )
        self.wait_until(lambda: self.link.tel.armed, 5.0, "the vehicle to report armed")
        self.logger.log_text(None, "armed")

    def takeoff(self, height_m: float) -> None:
        """NAV_TAKEOFF to ``height_m`` above home; wait until the altitude is reached."""
        link = self.link
        tel = link.tel
        assert tel.home_lla is not None and tel.home_ned_m is not None
        home_d = float(tel.home_ned_m[2])
        since = time.monotonic()
        if self.ardupilot:
            res = link.command_long(
                mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, 0, 0, height_m)
            )
        else:
            # PX4: a finite param7 is the AMSL altitude to climb to.
            amsl = tel.home_lla[2] + height_m
            res = link.command_long(
                mavlink.MAV_CMD_NAV_TAKEOFF,
                (math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, amsl),
            )
        if res != mavlink.MAV_RESULT_ACCEPTED:
            raise FlightError(f"takeoff refused ({_result_name(res)})" + self._reason(since))
        target_d = home_d - height_m
        self.phase = "takeoff"
        self.wait_until(
            lambda: (
                tel.position_ned_m is not None
                and abs(float(tel.position_ned_m[2]) - target_d) < 0.25
                and abs(float(tel.velocity_ned_m_s[2])) < 0.3
            ),
            max(30.0, 4.0 * height_m + 20.0),
            f"takeoff to {height_m:.2f} m",
            check=self._check_armed,
        )
        self.logger.log_text(None, f"takeoff reached {height_m:.2f} m")

    def _check_armed(self) -> None:
        if not self.link.tel.armed:
            raise FlightError(
                "the vehicle disarmed during the flight" + self._reason(time.monotonic() - 5)
            )

    def _check_mode(self, expected: str) -> Callable[[], None]:
        def check() -> None:
            self._check_armed()
            now = self.link.mode_name()
            ok = {"OFFBOARD": ("OFFBOARD", "GUIDED"), "MISSION": ("MISSION", "AUTO")}[expected]
            if now not in ok:
                raise FlightError(
                    f"the vehicle left {expected} (now {now}) during {self.phase}"
                    + self._reason(time.monotonic() - 3)
                )

        return check

    def land_and_wait(self, timeout_vehicle_s: float = 90.0) -> None:
        link = self.link
        self.phase = "landing"
        if self.ardupilot:
            self.set_mode("LAND")
        else:
            since = time.monotonic()
            res = link.command_long(mavlink.MAV_CMD_NAV_LAND, ())
            if res != mavlink.MAV_RESULT_ACCEPTED:
                raise FlightError(f"landing refused ({_result_name(res)})" + self._reason(since))
        self.logger.log_text(None, "landing")
        self.wait_until(lambda: not link.tel.armed, timeout_vehicle_s, "landing and disarm")
        self.logger.log_text(None, "landed and disarmed")

    # ---- offboard -----------------------------------------------------------------------
    def _setpoint_msg(self) -> Any:
        sp = self.current_setpoint
        t_s = self.link.vehicle_time_s()
        if self.t0_vehicle_s is not None and math.isfinite(t_s):
            p, v, a, yaw = self.traj.at(t_s - self.t0_vehicle_s)
            if t_s - self.t0_vehicle_s > self.traj.duration_s:
                v = a = np.zeros(3)
            sp = (p, v, a, yaw)
            self.current_setpoint = sp
        if sp is None:
            return None
        p, v, a, yaw = sp
        return self.link.codec.mav.set_position_target_local_ned_encode(
            self.link.gcs_time_ms(),
            *self.link.target,
            mavlink.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_PVA_YAW,
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
            float(a[0]),
            float(a[1]),
            float(a[2]),
            float(yaw),
            0.0,
        )

    def fly_offboard(self) -> None:
        link = self.link
        tel = link.tel
        traj = self.traj
        p0 = traj.position_ned_m[0]
        yaw0 = float(traj.yaw_rad[0]) if traj.yaw_rad.size else 0.0
        zero = np.zeros(3)
        home_d = float(tel.home_ned_m[2]) if tel.home_ned_m is not None else 0.0
        height = home_d - float(p0[2])
        if height < 0.3:
            raise InputError(
                f"the plan starts {height:.2f} m above home; the first waypoint must be at least "
                "0.3 m above the ground"
            )
        # Stream first (PX4 needs fresh setpoints before OFFBOARD), then arm and take off.
        rate = min(400.0, self.opts.setpoint_rate_hz * self.link.clock_rate)
        self.current_setpoint = (np.array(p0, dtype=float), zero, zero, yaw0)
        self.streamer = SetpointStreamer(rate, link.send, self._setpoint_msg)
        self.streamer.start()
        self.phase = "arming"
        if self.ardupilot:
            self.set_mode("OFFBOARD")  # GUIDED: ArduCopter takes off only in GUIDED
        self.arm()
        self.takeoff(height)
        # The setpoint is the first waypoint; OFFBOARD takes the vehicle there.
        self.phase = "approach"
        self.set_mode("OFFBOARD")
        radius = self.opts.acceptance_radius_m
        self.wait_until(
            lambda: (
                np.linalg.norm(tel.position_ned_m - p0) < radius
                and np.linalg.norm(tel.velocity_ned_m_s) < 0.2
            ),
            30.0 + 3.0 * float(np.linalg.norm(tel.position_ned_m - p0)),
            "the vehicle to reach the first waypoint",
            check=self._check_mode("OFFBOARD"),
        )
        # Play the trajectory on the vehicle's clock.
        self.phase = "trajectory"
        start = link.vehicle_time_s()
        self.t0_vehicle_s = start
        self.logger.log_text(None, f"trajectory start ({traj.duration_s:.1f} s)")
        end_s = start + traj.duration_s
        self.wait_until(
            lambda: link.vehicle_time_s() >= end_s,
            traj.duration_s + 30.0,
            "the end of the trajectory",
            check=self._check_mode("OFFBOARD"),
        )
        self.phase = "hold"
        hold_end = end_s + self.opts.final_hold_s
        self.wait_until(
            lambda: link.vehicle_time_s() >= hold_end,
            self.opts.final_hold_s + 30.0,
            "the final hold",
            check=self._check_mode("OFFBOARD"),
        )
        self.logger.log_text(None, "trajectory done")
        self.land_and_wait()
        self.streamer.stop()

    # ---- mission ------------------------------------------------------------------------
    def build_mission_items(self) -> list[Any]:
        from mission.files.mission_items import (
            MavCmd,
            MavFrame,
            MissionItem,
            mission_from_path,
            upload_items,
        )

        tel = self.link.tel
        assert tel.home_lla is not None and tel.home_ned_m is not None
        origin = self._vehicle_origin()
        home_d = float(tel.home_ned_m[2])
        wps = np.asarray(self.waypoints_local, dtype=np.float64)
        lla = ned_to_geodetic(origin, wps)
        rows = [
            (float(la), float(lo), float(home_d - d))
            for (la, lo, _a), d in zip(lla, wps[:, 2], strict=True)
        ]
        if min(r[2] for r in rows) < 0.3:
            raise InputError("every waypoint must be at least 0.3 m above home to fly a mission")
        m = mission_from_path(*tel.home_lla, rows, end="land", firmware_type=tel.autopilot)
        items = list(m.items)
        speed = self.opts.mission_speed_m_s or self.plan.cruise_speed_m_s
        if speed is None:
            vmax = float(np.max(np.linalg.norm(self.traj.velocity_ned_m_s, axis=1)))
            speed = max(0.5, vmax)
        radius = self.opts.acceptance_radius_m
        items = [
            replace(it, param2=radius) if it.command == MavCmd.NAV_WAYPOINT else it for it in items
        ]
        # Fly at the plan's speed, not the autopilot's cruise (PX4 5 m/s): right after takeoff,
        # then the first waypoint itself (a multicopter's NAV_TAKEOFF climbs vertically where
        # it stands, which need not be above the plan's first waypoint).
        first = MissionItem(
            MavCmd.NAV_WAYPOINT, items[0].frame, 0.0, radius, 0.0, math.nan, *rows[0]
        )
        speed_item = MissionItem(
            MavCmd.DO_CHANGE_SPEED,
            MavFrame.MISSION,
            1.0,
            float(speed),
            -1.0,
            0.0,
            0.0,
            0.0,
            math.nan,
        )
        items[1:1] = [speed_item, first]
        m = replace(m, items=tuple(items))
        out = list(upload_items(m, "ardupilot" if self.ardupilot else "px4"))
        offset = len(out) - len(items)  # ArduPilot's home row
        # Measure from the first waypoint reached (its successor current) until the land item
        # becomes current: the legs of the plan, not the climb or the way to its start.
        self.mission_range = (offset + 3, offset + len(items) - 1)
        return out

    def upload_mission(self, items: Sequence[Any]) -> None:
        link = self.link
        mav = link.codec.mav
        q = link.expect("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        try:
            sent_count_at = -1.0
            tries = 0
            last_activity = time.monotonic()
            started = False
            sent: set[int] = set()
            while True:
                self.check_link()
                if not started and time.monotonic() - sent_count_at > 1.0:
                    tries += 1
                    if tries > 5:
                        raise FlightError("mission upload: the vehicle never requested item 0")
                    link.send(mav.mission_count_encode(*link.target, len(items), 0))
                    sent_count_at = time.monotonic()
                try:
                    msg = q.get(timeout=0.1)
                except queue.Empty:
                    if started and time.monotonic() - last_activity > 5.0:
                        raise FlightError("mission upload stalled: no request for 5 s") from None
                    continue
                last_activity = time.monotonic()
                kind = msg.get_type()
                if kind == "MISSION_ACK":
                    if msg.mission_type != 0:
                        continue
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                        if len(sent) < len(items):
                            # MAVSDK's PROTOCOL_ERROR: accepted before it had every item.
                            raise FlightError(
                                f"the vehicle accepted the mission after {len(sent)} of "
                                f"{len(items)} items (protocol error)"
                            )
                        break
                    name = mavlink.enums["MAV_MISSION_RESULT"][msg.type].name
                    raise FlightError(f"mission upload refused by the vehicle: {name}")
                if kind == "MISSION_REQUEST":
                    # MAVSDK's rule: the INT protocol only.
                    raise FlightError(
                        "the vehicle asked for MISSION_REQUEST (float items); only the INT "
                        "protocol (MISSION_REQUEST_INT) is supported"
                    )
                seq = int(msg.seq)
                if not 0 <= seq < len(items):
                    continue
                started = True
                sent.add(seq)
                it = items[seq]
                x, y, z = it.int_fields()
                link.send(
                    mav.mission_item_int_encode(
                        *link.target,
                        seq,
                        int(it.frame),
                        int(it.command),
                        int(seq == 0),
                        int(it.autocontinue),
                        float(it.param1),
                        float(it.param2),
                        float(it.param3),
                        float(it.param4),
                        x,
                        y,
                        float(z),
                        0,
                    )
                )
        finally:
            link.done(q)
        self.logger.log_text(None, f"mission uploaded ({len(items)} items)")

    def fly_mission(self) -> None:
        link = self.link
        tel = link.tel
        items = self.build_mission_items()
        self.mission_items = sum(1 for it in items if it.flies_to_position)
        self.phase = "upload"
        self.upload_mission(items)
        self.phase = "arming"
        if self.ardupilot:
            self.set_mode("OFFBOARD")  # GUIDED: arm there, then AUTO + MISSION_START
        self.arm()
        self.phase = "mission"
        self.set_mode("MISSION")
        if self.ardupilot:
            # ArduCopter waits on the ground in AUTO until MISSION_START (or throttle).
            since = time.monotonic()
            res = link.command_long(mavlink.MAV_CMD_MISSION_START, (0, 0))
            if res != mavlink.MAV_RESULT_ACCEPTED:
                raise FlightError(
                    f"mission start refused ({_result_name(res)})" + self._reason(since)
                )
        n = len(items)
        self.t0_vehicle_s = link.vehicle_time_s()
        # Done when the vehicle has landed (NAV_LAND) and disarmed; it must stay in MISSION.
        total = self.traj.duration_s * 4.0 + 120.0
        self.wait_until(
            lambda: not tel.armed,
            total,
            f"the mission ({n} items) to finish",
            check=self._mission_check,
        )
        self.logger.log_text(None, "mission finished, landed and disarmed")

    def _mission_check(self) -> None:
        if not self.link.tel.armed:
            return
        now = self.link.mode_name()
        if now not in ("MISSION", "AUTO", "LAND"):
            raise FlightError(
                f"the vehicle left MISSION (now {now})" + self._reason(time.monotonic() - 3)
            )

    # ---- Ctrl-C -------------------------------------------------------------------------
    def abort_hold_and_land(self) -> str:
        """After Ctrl-C: HOLD, then LAND and wait for the disarm (a second Ctrl-C skips it)."""
        link = self.link
        self.logger.log_text(None, "interrupted by the user: hold and land", "warning")
        if self.streamer is not None:
            self.streamer.stop()
        if link.target is None or not link.tel.armed:
            return "interrupted before takeoff"
        try:
            with contextlib.suppress(FlightError):
                self.set_mode("HOLD")
            self.land_and_wait(timeout_vehicle_s=60.0)
            return "interrupted: held, landed and disarmed"
        except KeyboardInterrupt:
            return "interrupted twice: landing commanded, not waited for"
        except FlightError as err:
            return f"interrupted; landing failed: {err}"

    # ---- summary ------------------------------------------------------------------------
    def summary(self, outcome: str) -> FlightSummary:
        tel = self.link.tel
        if self.armed_since_s is not None and math.isfinite(tel.position_time_s):
            flight_time = self.armed_time_s + tel.position_time_s - self.armed_since_s
        else:
            flight_time = self.armed_time_s
        pts = np.asarray(self.flight_positions).reshape(-1, 3)
        # Offboard: against the trajectory (it was commanded); mission: against the straight
        # waypoint legs (what a mission flies).
        dev_path = path_deviation_m(pts, self.path_local) if pts.size else np.zeros(0)
        dev_legs = path_deviation_m(pts, self.waypoints_local) if pts.size else np.zeros(0)
        errs = np.asarray(self.track_err) if self.opts.mode == "offboard" else dev_path
        around = np.asarray(self.armed_positions).reshape(-1, 3)
        if around.size:
            miss = tuple(
                float(np.min(np.linalg.norm(around - w, axis=1))) for w in self.waypoints_local
            )
        else:
            miss = ()
        if math.isfinite(self.peak_thrust_measured):
            thrust, source = self.peak_thrust_measured, "reported by the vehicle"
        else:
            thrust = float(np.max(self.plan.trajectory.thrust_newton))
            source = "planned; the vehicle reports no thrust"
        n, rate, p99 = (
            self.streamer.stats() if self.streamer is not None else (0, math.nan, math.nan)
        )
        return FlightSummary(
            mode=self.opts.mode,
            autopilot=self.autopilot_name,
            outcome=outcome,
            flight_time_s=float(flight_time),
            rms_tracking_error_m=float(np.sqrt(np.mean(errs**2))) if errs.size else math.nan,
            max_tracking_error_m=float(np.max(errs)) if errs.size else math.nan,
            max_path_deviation_m=float(np.max(dev_legs)) if dev_legs.size else math.nan,
            waypoint_miss_m=miss,
            tracking_samples=int(errs.size),
            peak_thrust_newton=float(thrust),
            peak_thrust_source=source,
            energy_j=float(self.energy_j) if self.energy_j > 0 else math.nan,
            setpoints_sent=n,
            setpoint_rate_hz=rate,
            setpoint_period_p99_error_ms=p99,
            log_path=str(self.logger.path),
            statustext=tuple(t for _m, _s, t in tel.statustext),
            peak_throttle_pct=tel.peak_throttle_pct,
            mission_items_reached=None
            if self.mission_items is None
            else (len(tel.reached), self.mission_items),
        )


def _result_name(res: int) -> str:
    e = mavlink.enums["MAV_RESULT"]
    return e[res].name if res in e else str(res)


def fly(
    url: str,
    plan: FlightPlan,
    log_path: str | Path,
    options: FlightOptions | None = None,
    *,
    endpoint: UdpEndpoint | None = None,
    vehicle_description: str = "",
    on_summary: Callable[[FlightSummary], None] | None = None,
    watchdog: Callable[[], None] | None = None,
    startup_allowance_s: float = 0.0,
    on_phase: Callable[[str], None] | None = None,
) -> FlightSummary:
    """Fly ``plan`` against the vehicle at ``url`` (MAVSDK-style URL), logging to ``log_path``.

    ``endpoint`` may be an already bound endpoint (the CLI binds first, then starts the
    built-in vehicle pointing at it). ``watchdog`` is called in every wait loop and may raise
    (the CLI uses it to notice a child vehicle that died); ``startup_allowance_s`` extends the
    wait for the first HEARTBEAT (a child process needs time to import and compile). Returns
    the summary of a completed flight; raises ``FlightError`` (or ``FlightInterrupted``)
    otherwise, after calling ``on_summary`` with what was measured up to the failure. The log
    is closed in every case. ``on_phase`` is called with each new phase name.
    """
    opts = options or FlightOptions()
    opts.validate()
    traj = plan.trajectory
    if traj.t_s.size < 2:
        raise InputError("the plan's trajectory has fewer than 2 samples; re-run uavmission plan")
    ep = endpoint if endpoint is not None else UdpEndpoint.open(url)
    logger = McapLogger(
        log_path,
        "ground",
        plan.plan_json_bytes,
        vehicle=vehicle_description or url,
        metadata={"mode": opts.mode, "url": url},
        live_port=opts.live_port,
        scene=scene_from_plan_json(plan.plan_json_bytes) if plan.plan_json_bytes else None,
    )
    if logger.live_url is not None:
        print(
            f"note: Foxglove live view at {logger.live_url} (Open connection > Foxglove WebSocket)",
            file=sys.stderr,
            flush=True,
        )
    link = VehicleLink(
        ep,
        logger,
        clock_rate=opts.clock_rate or 1.0,
        log_sent=opts.log_sent,
        signing_key=opts.signing_key,
    )
    session = _Session(link, plan, opts, logger)
    session.watchdog = watchdog
    session.on_phase = on_phase
    session.startup_allowance_s = startup_allowance_s
    link.start()
    outcome = "completed"
    try:
        try:
            session.connect()
            session.check_health()
            session.settle_clock_rate()
            session.align_frames()
            if opts.mode == "offboard":
                session.fly_offboard()
            else:
                session.fly_mission()
        except KeyboardInterrupt:
            outcome = session.abort_hold_and_land()
            summary = session.summary(outcome)
            if on_summary is not None:
                on_summary(summary)
            raise FlightInterrupted(f"{outcome}; log at {logger.path}") from None
        except FlightError as err:
            logger.log_text(None, f"flight failed: {err}", "error")
            if session.streamer is not None:
                session.streamer.stop()
            summary = session.summary(f"failed: {err}")
            if on_summary is not None:
                on_summary(summary)
            raise
        summary = session.summary(outcome)
        if on_summary is not None:
            on_summary(summary)
        return summary
    finally:
        if session.streamer is not None:
            session.streamer.stop()
        session.status.close()
        link.close()
        logger.close()
