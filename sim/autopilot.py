"""The vehicle's MAVLink endpoint: a PX4-like quadrotor on UDP (``uavmission sim``), wired.

This module only connects the rooms (PX4: a ``*_main`` that wires modules; each room below has
one responsibility and its own tests):

* ``sim.runner`` — the **physics** thread: steps :class:`sim.vehicle.Vehicle` at ``rate_hz``,
  paced to wall clock × ``speed``, ticks the flight core at ``nav_rate_hz`` and publishes a
  :class:`sim.snapshot.Snapshot`; it never touches a socket.
* ``sim.flight_core`` — commander (modes, failsafes, geofence action), navigator (setpoints and
  their extrapolation between ticks), battery, fence.
* the **io** thread (here): waits on the links (``sim.link``), decodes datagrams, dispatches each
  message to its handler with a :class:`sim.context.Context` (``sim.commands``,
  ``sim.param_service``, ``sim.mission_service``, ``sim.offboard``), sends the queued replies
  after releasing the lock, runs the mission protocol's retry timer, forwards the flight core's
  events and runs the stream scheduler (``sim.streams``) over the pure emitters
  (``sim.emitters``).

Both threads hold one lock only for short, bounded work (a handler, a physics step). Everything
dropped or failed is counted in :meth:`Autopilot.stats`.

Protocol behaviour follows ``shared/VEHICLE_PROTOCOL.md`` (what MAVSDK expects), checked against
PX4: identity 1/1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4 custom modes, heartbeat at 1 Hz and
on every mode or arming change, exactly one COMMAND_ACK per command message, ACK at acceptance,
unknown commands UNSUPPORTED, bytewise INT32 parameters, the INT mission protocol, offboard
setpoints per type_mask.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from links.geo import PX4_SITL_HOME, GeoOrigin
from sim.commander import Commander, EventKind
from sim.commands import CommandHandlers
from sim.context import Context, Handler, Outgoing
from sim.counters import Counters
from sim.emitters import build
from sim.errors import SimError
from sim.flight_core import FlightCore
from sim.ftp_service import FtpService
from sim.link import Address, VehicleLink
from sim.mailbox import Mailbox
from sim.mission_exec import MissionState
from sim.mission_protocol import MissionProtocol
from sim.mission_service import MissionService, out_message
from sim.navigator import Navigator
from sim.offboard import OffboardHandlers
from sim.param_service import ParamService
from sim.params import ParamTable
from sim.pathgen import PathGenerator
from sim.runner import PhysicsRunner, VehicleFactory, default_vehicle_factory
from sim.snapshot import Snapshot, TruthSample
from sim.streams import StreamScheduler

__all__ = ["Autopilot", "AutopilotConfig", "Snapshot", "TruthSample"]

#: Counters always present in ``stats()`` (others appear when first counted).
COUNTERS = (
    "handled",
    "handler_errors",
    "other_target",
    "commands",
    "acks",
    "physics_late_steps",
    "physics_resyncs",
    "physics_errors",
    "nav_errors",
    "io_errors",
    "truth_sink_errors",
)


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """Everything ``uavmission sim`` can set.

    ``links`` are connection URLs (``links.transport``): by default the PX4 SITL pair, the API
    link to 14540 and the ground-station link to 14550; each is one bound socket that answers
    whoever talks to it.
    """

    links: tuple[str, ...] = ("127.0.0.1:14540", "127.0.0.1:14550")
    home: GeoOrigin = PX4_SITL_HOME
    airframe: str = "x500"
    rate_hz: float = 500.0
    speed: float = 1.0
    nav_rate_hz: float = 100.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    signing_key: bytes | None = None
    system_id: int = 1
    seed: int = 0
    truth_rate_hz: float = 50.0
    #: Where the vehicle stands at start (local NED, on the ground plane z = 0) and its heading.
    start_position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and 0.01 <= self.speed <= 100.0):
            raise SimError(f"--speed must be within [0.01, 100], got {self.speed}")
        if not (math.isfinite(self.rate_hz) and 50.0 <= self.rate_hz <= 5000.0):
            raise SimError(f"--rate must be within [50, 5000] Hz, got {self.rate_hz}")
        if not self.links:
            raise SimError("at least one link (--udp or --gcs) is needed")
        if not all(math.isfinite(v) and abs(v) < 1e5 for v in self.start_position_ned_m):
            raise SimError("the start position must be finite NED metres within 100 km")


class Autopilot:
    """The simulated PX4 vehicle with its MAVLink links.

    Parameters
    ----------
    config
        Links, home, airframe, rates, speed, wind, signing.
    path_generator
        Smooth-path generator injected by the composition root (None: built-in profile).
    truth_sink
        Called on the io thread with each :class:`TruthSample` (``--log``). A sink that raises is
        counted (``truth_sink_errors``, the last error in ``truth_sink_last_error``) and called
        again with the next sample: a full disk that frees up is logged again.
    vehicle_factory
        Builds the physics model at ``(position_ned_m, yaw_rad)``; default ``sim.vehicle.Vehicle``
        with the gains of the parameter table.
    """

    def __init__(
        self,
        config: AutopilotConfig | None = None,
        *,
        path_generator: PathGenerator | None = None,
        truth_sink: Callable[[TruthSample], None] | None = None,
        vehicle_factory: VehicleFactory | None = None,
    ) -> None:
        self.config = cfg = config or AutopilotConfig()
        self.params = ParamTable()
        self.params.set("MAV_SYS_ID", cfg.system_id)
        self.system_id = cfg.system_id
        self.origin = cfg.home
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._truth_sink = truth_sink
        self.truth_sink_last_error = ""
        self.counters = Counters(COUNTERS)
        self._last_error = ""
        start = tuple(float(v) for v in cfg.start_position_ned_m)
        self.core = FlightCore(
            self.params, self.origin, cfg.system_id, np.array(start), path_generator
        )
        factory = vehicle_factory or default_vehicle_factory(
            self.params,
            airframe=cfg.airframe,
            rate_hz=cfg.rate_hz,
            wind_ned_m_s=cfg.wind_ned_m_s,
            gust_std_m_s=cfg.gust_std_m_s,
            seed=cfg.seed,
        )
        self.runner = PhysicsRunner(
            self.core,
            factory,
            start_ned_m=(start[0], start[1], start[2]),
            start_yaw_rad=float(cfg.start_yaw_rad),
            rate_hz=cfg.rate_hz,
            nav_rate_hz=cfg.nav_rate_hz,
            truth_rate_hz=cfg.truth_rate_hz,
            speed=cfg.speed,
            lock=self._lock,
            counters=self.counters,
            record_truth=truth_sink is not None,
        )
        self.streams = StreamScheduler()
        self._links: list[VehicleLink] = []
        #: Messages to send to every link at once (heartbeat on a mode change, new home, ...).
        self._urgent: Mailbox[str] = Mailbox(64)
        self.commands = CommandHandlers(
            self.core, self.runner, self.streams, self._urgent, self.counters
        )
        self.missions = MissionService(self.core, self.runner, self._urgent)
        param_service = ParamService(self.core)
        self.ftp = FtpService(self.params)
        offboard = OffboardHandlers(self.core, self.runner)
        self._last_mode = self.core.commander.mode
        self._last_armed = False
        self._last_mission_seq = -1
        self._last_mission_state = MissionState.NO_MISSION
        ms = self.missions
        self._handlers: dict[str, Handler] = {
            "HEARTBEAT": self._on_heartbeat,
            "PING": self._on_ping,
            "COMMAND_LONG": self.commands.on_command_long,
            "COMMAND_INT": self.commands.on_command_int,
            "SET_MODE": self.commands.on_set_mode,
            "FILE_TRANSFER_PROTOCOL": self.ftp.on_message,
            "PARAM_REQUEST_LIST": param_service.on_request_list,
            "PARAM_REQUEST_READ": param_service.on_request_read,
            "PARAM_SET": param_service.on_set,
            "MISSION_COUNT": ms.on_count,
            "MISSION_ITEM_INT": ms.on_item,
            "MISSION_ITEM": ms.on_item,
            "MISSION_REQUEST_LIST": ms.on_request_list,
            "MISSION_REQUEST_INT": ms.on_request_item,
            "MISSION_REQUEST": ms.on_request_item,
            "MISSION_CLEAR_ALL": ms.on_clear_all,
            "MISSION_SET_CURRENT": ms.on_set_current,
            "SET_POSITION_TARGET_LOCAL_NED": offboard.on_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": offboard.on_global_int,
            "SET_ATTITUDE_TARGET": offboard.on_attitude_target,
        }

    # ================================================================== views
    @property
    def commander(self) -> Commander:
        """The commander (arming, modes, failsafes)."""
        return self.core.commander

    @property
    def navigator(self) -> Navigator:
        """The navigator (home, mode tasks, offboard setpoint, mission executor)."""
        return self.core.navigator

    @property
    def mission(self) -> MissionProtocol:
        """The mission protocol (stored missions, the upload in progress)."""
        return self.missions.protocol

    @property
    def vehicle(self) -> Any:
        """The physics model now (rebuilt after new gains or a physics failure)."""
        return self.runner.vehicle

    @property
    def state(self) -> Any:
        """The vehicle's state at the last navigator tick."""
        return self.runner.state

    @property
    def dt_s(self) -> float:
        """The physics step [s]."""
        return self.runner.dt_s

    @property
    def links(self) -> list[VehicleLink]:
        """The open links, in the order they were added."""
        return list(self._links)

    @property
    def last_handler_error(self) -> str:
        """The last counted error of the io side and of the physics side (for diagnostics)."""
        return " | ".join(e for e in (self._last_error, self.runner.last_error) if e)

    def step_physics(self) -> None:
        """One physics step (for tests and tools that drive the clock themselves)."""
        self.runner.step()

    # ================================================================== lifecycle
    def add_link(self, url: str, *, bind: str | None = None) -> VehicleLink:
        """Open one more link (before :meth:`start`, or at any time)."""
        cfg = self.config
        link = VehicleLink.open(
            url, system_id=self.system_id, signing_key=cfg.signing_key, bind=bind
        )
        with self._lock:
            self.streams.add(link)
            self._links.append(link)
        return link

    def start(self, *, threads: bool = True) -> None:
        """Open the configured links (if not yet) and start the physics and io threads.

        ``threads=False`` starts the clock but no thread: a scheduler that runs several
        vehicles on shared threads (``sim.fleet``) then calls ``runner.advance`` and
        :meth:`io_pass`; :meth:`stop` is the same.
        """
        if not self._links:
            for url in self.config.links:
                self.add_link(url)
        self._stop.clear()
        self.runner.restart_clock()
        if not threads:
            return
        for target, name in ((self._physics_loop, "physics"), (self._io_loop, "mavlink-io")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Stop the threads and close the sockets (idempotent)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads.clear()
        self._drain_truth()
        for link in self._links:
            link.close()

    def __enter__(self) -> Autopilot:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> dict[str, Any]:
        """Counters (handled messages, errors, physics timing), drops and per-link codec stats."""
        out: dict[str, Any] = self.counters.as_dict()
        core = self.core
        out["sim_time_s"] = self.runner.sim_t_s
        out["physics_steps"] = self.runner.steps
        out["geofence_breaches"] = core.commander.geofence_breaches
        out["mission_uploads"] = self.mission.completed
        out["mission_uploads_dropped"] = self.mission.dropped
        out["truth_sink_last_error"] = self.truth_sink_last_error
        #: Entries a full queue between the threads pushed out unsent.
        out["dropped"] = {
            "statustext": core.statustext.dropped,
            "mission_item_reached": core.reached.dropped,
            "commander_events": core.commander.events.dropped,
            "urgent": self._urgent.dropped,
            "truth_samples": self.runner.truth.dropped,
        }
        out["links"] = {link.name: link.stats() for link in self._links}
        return out

    # ================================================================== physics thread
    def _physics_loop(self) -> None:
        self.runner.loop(self._stop)

    # ================================================================== io thread
    def _io_loop(self) -> None:
        while not self._stop.is_set():
            links = self._links
            try:
                ready, _, _ = select.select(links, [], [], 0.002)
            except (OSError, ValueError):
                ready = []
            self.io_pass(ready)

    def io_pass(self, ready: list[VehicleLink], *, housekeeping: bool = True) -> None:
        """One io pass: the waiting datagrams of the ``ready`` links, then :meth:`housekeeping`
        (unless False); never raises (errors are counted)."""
        for link in ready:
            for _ in range(256):  # bounded burst per link per pass
                got = link.receive()
                if got is None:
                    break
                msgs, addr = got
                for msg in msgs:
                    self.handle_message(msg, link, addr)
        if not housekeeping:
            return
        try:
            self.housekeeping()
        except Exception as err:  # counted: heartbeats must not stop because one part failed
            self.counters.inc("io_errors")
            self._last_error = f"io: {type(err).__name__}: {err}"

    def housekeeping(self) -> None:
        """One io pass besides the inbound messages: timers, events, urgent messages, streams."""
        now_wall = time.monotonic()
        core = self.core
        with self._lock:
            outs = self.missions.tick(now_wall)
            events = core.commander.events.drain()
            snap = self.runner.snap
        for o in outs:
            self._broadcast(partial(out_message, out=o))
        with self._lock:
            for ev in events:
                if ev.kind is EventKind.STATUSTEXT:
                    core.statustext.append((int(ev.severity), ev.text))
                else:
                    self._urgent.append("HEARTBEAT")
            if snap.mode is not self._last_mode or snap.armed != self._last_armed:
                self._last_mode, self._last_armed = snap.mode, snap.armed
                self._urgent.append("HEARTBEAT")
            if (
                snap.mission_seq != self._last_mission_seq
                or snap.mission_state is not self._last_mission_state
            ):
                self._last_mission_seq = snap.mission_seq
                self._last_mission_state = snap.mission_state
                self._urgent.append("MISSION_CURRENT")
            reached = core.reached.drain()
            urgent = self._urgent.drain()
            texts = core.statustext.drain()
        for seq in reached:
            self._broadcast(partial(_item_reached, seq=seq))
        for name in urgent:
            self._broadcast(partial(_named, name=name, snap=self.runner.snap))
        for sev, text in texts:
            self._broadcast(partial(_statustext, severity=sev, text=text))
        self.streams.run(snap, self.runner.recent(), now_wall, self._send)
        self._drain_truth()

    def _drain_truth(self) -> None:
        sink = self._truth_sink
        with self._lock:
            samples = self.runner.truth.drain()
        if sink is None:
            return
        for sample in samples:
            try:
                sink(sample)
            except Exception as err:  # the log must never stop the vehicle: count, go on
                self.counters.inc("truth_sink_errors")
                self.truth_sink_last_error = f"{type(err).__name__}: {err}"

    # ------------------------------------------------------------------ sending
    def _send(self, link: VehicleLink, msg: Any, addr: Address | None = None) -> None:
        try:
            link.send(msg, addr)
        except Exception as err:  # a message pymavlink cannot pack: counted, never fatal
            self.counters.inc("handler_errors")
            self._last_error = f"encode {msg.get_type()}: {type(err).__name__}: {err}"
            return
        if addr is None and msg.get_type() == "HEARTBEAT":
            self.streams.heartbeat_sent(link, time.monotonic())

    def _broadcast(self, build_msg: Callable[[Any], Any]) -> None:
        for link in self._links:
            msg = build_msg(link.mav)
            if msg is not None:
                self._send(link, msg)

    # ------------------------------------------------------------------ inbound
    def handle_datagram(self, data: bytes, link: VehicleLink, addr: Address) -> None:
        """Decode one datagram and handle each message in it; never raises."""
        for msg in link.decode(data):
            self.handle_message(msg, link, addr)

    def handle_message(self, msg: Any, link: VehicleLink, addr: Address) -> None:
        """Dispatch one decoded message to its handler; never raises (errors are counted)."""
        outbox: list[Outgoing] = []
        try:
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                return
            peer = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
            if peer[0] == 0:
                return  # sysid 0 is not a valid sender (MAVSDK ignores it too)
            ts = getattr(msg, "target_system", None)
            tc = getattr(msg, "target_component", None)
            if (ts is not None and ts not in (0, self.system_id)) or (
                tc is not None and tc not in (0, 1)
            ):
                self.counters.inc("other_target")
                return
            with self._lock:
                ctx = Context(link, addr, peer, self.runner.sim_t_s, self._links, outbox)
                handler(msg, ctx)
            self.counters.inc("handled")
        except Exception as err:  # a malformed message must never take the vehicle down
            self.counters.inc("handler_errors")
            self._last_error = f"{msg.get_type()}: {type(err).__name__}: {err}"
        finally:
            # Sent after the lock is released, so a long reply never holds up the physics.
            for lk, out, to in outbox:
                self._send(lk, out, to)

    # ------------------------------------------------------------------ link-level handlers
    def _on_heartbeat(self, msg: Any, ctx: Context) -> None:
        # Other GCS heartbeats are ignored; no failsafe on GCS loss while disarmed (PX4 NAV_DLL).
        return

    def _on_ping(self, msg: Any, ctx: Context) -> None:
        if msg.target_system == 0:
            sysid, compid = ctx.peer
            ctx.reply(ctx.mav.ping_encode(msg.time_usec, msg.seq, sysid, compid))


def _item_reached(mav: Any, seq: int) -> Any:
    return mav.mission_item_reached_encode(seq)


def _named(mav: Any, name: str, snap: Snapshot) -> Any:
    return build(name, mav, snap)


def _statustext(mav: Any, severity: int, text: str) -> Any:
    return mav.statustext_encode(severity, text.encode("ascii", "replace")[:50], 0, 0)
