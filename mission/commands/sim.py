"""``uavmission sim``: the built-in quadrotor as a PX4-like MAVLink 2 vehicle on UDP.

``uavmission sim [--udp 127.0.0.1:14540] [--gcs 127.0.0.1:14550] [--home LAT,LON,ALT_AMSL]
[--airframe x500] [--rate 500] [--speed 1.0] [--wind N,E,D] [--gust STD] [--log FILE.mcap]
[--signing-key FILE] [--bind HOST:PORT] [--gcs-bind HOST:PORT] [--path optimal|builtin]
[--duration S] [--count N [--scheduler fleet|vehicle] [--processes P] | --instance I]``

``--count N`` starts N vehicles in this process with PX4's multi-instance conventions
(:class:`mission.sitl.Px4Instance`, ``docs/fleets.md``): instance i has system id 1+i, its API link
sends to 14540+i from local port 14580+i, its GCS link to the shared 14550 from 18570+i, and it
stands 3 m north of instance i-1 (its home there). ``--udp``/``--bind``/``--gcs-bind`` then give
instance 0's addresses (instance i adds i). ``--instance I`` is one vehicle as PX4's instance I
(``uavmission fly`` starts each vehicle of a built-in fleet so). The vehicles of a ``--count``
process share one physics thread and one io thread (:mod:`sim.fleet`; ``--scheduler vehicle``:
two threads per vehicle), and ``--processes P`` splits them over P such processes.

PX4 SITL conventions: the vehicle sends its stream to 14540 (API clients such as MAVSDK,
``uavmission fly``) and 14550 (a ground station such as QGroundControl), one bound socket per
link that answers whoever talks to it; default home is PX4's SITL home (Zurich). It runs until
Ctrl-C / SIGTERM (or ``--duration``) and exits 0. Once both threads run it prints one line
starting with ``ready`` on stdout.

This is the composition root that joins ``sim`` with the planner: the auto modes fly between
mission items along the project's optimal trajectories (``mission.traj.generate``), injected into
``sim`` through its narrow ``PathGenerator`` interface by :mod:`mission.sitl` (``--path builtin``
uses sim's own jerk-limited straight-line profile instead).
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import typer

from mission.commands import options
from mission.errors import InputError

#: The API link's default destination (PX4 SITL instance 0).
DEFAULT_UDP = "127.0.0.1:14540"


def _open_with_fallback(autopilot: Any, url: str, bind: str | None, default_bind: str) -> Any:
    """Bind the PX4 SITL port when asked, or try it and fall back to an ephemeral port."""
    from links.errors import AddressError

    if bind is not None:
        return autopilot.add_link(url, bind=bind)
    try:
        return autopilot.add_link(url, bind=default_bind)
    except AddressError:
        return autopilot.add_link(url, bind="127.0.0.1:0")


def register(app: typer.Typer) -> None:
    """Add ``sim`` to the root app."""

    @app.command("sim")
    def sim_command(
        udp: Annotated[
            str,
            typer.Option(
                "--udp",
                help="API link: where the vehicle sends (PX4 SITL: 127.0.0.1:14540); "
                "also udpin://HOST:PORT / udpout://HOST:PORT",
            ),
        ] = DEFAULT_UDP,
        gcs: Annotated[
            str,
            typer.Option(
                "--gcs", help="ground-station link (QGroundControl: 127.0.0.1:14550); 'none' = off"
            ),
        ] = "127.0.0.1:14550",
        home: Annotated[
            str | None,
            typer.Option(
                "--home",
                help="home LAT,LON,ALT_AMSL in degrees and metres (default: PX4 SITL "
                "home 47.397742,8.545594,488)",
            ),
        ] = None,
        airframe: Annotated[
            str, typer.Option("--airframe", help="x500, lee2010, hummingbird or an airframe .toml")
        ] = "x500",
        rate: Annotated[float, typer.Option("--rate", help="physics rate in Hz")] = 500.0,
        speed: Annotated[
            float, typer.Option("--speed", help="sim time per wall time (1 = real time)")
        ] = 1.0,
        wind: Annotated[
            str | None, typer.Option("--wind", help="constant wind N,E,D in m/s, e.g. 3,0,0")
        ] = None,
        gust: Annotated[
            float, typer.Option("--gust", help="gust standard deviation in m/s (with --wind)")
        ] = 0.0,
        log: Annotated[
            Path | None,
            typer.Option("--log", help="write the vehicle's ground truth to this MCAP file"),
        ] = None,
        signing_key: Annotated[
            Path | None,
            typer.Option(
                "--signing-key",
                help="MAVLink 2 signing key file (32 bytes, 64 hex chars, or a "
                "passphrase); unsigned or wrongly signed messages are then rejected",
            ),
        ] = None,
        bind: Annotated[
            str | None,
            typer.Option(
                "--bind",
                help="local HOST:PORT of the API link (default: PX4's 127.0.0.1:14580 "
                "if free, else an ephemeral port)",
            ),
        ] = None,
        gcs_bind: Annotated[
            str | None,
            typer.Option(
                "--gcs-bind",
                help="local HOST:PORT of the ground-station link (default: "
                "127.0.0.1:18570 if free, else ephemeral)",
            ),
        ] = None,
        path: Annotated[
            str,
            typer.Option(
                "--path",
                help="trajectories between mission items: optimal (mission.traj) or "
                "builtin (sim's jerk-limited straight lines)",
            ),
        ] = "optimal",
        duration: Annotated[
            float | None, typer.Option("--duration", help="stop after this many wall-clock seconds")
        ] = None,
        seed: Annotated[int, typer.Option("--seed", help="seed of the gusts")] = 0,
        plan: Annotated[
            list[Path] | None,
            typer.Option(
                "--plan",
                help="plan.json: start on the ground below its first waypoint, its "
                "origin as home (unless --home), and attach it to the --log; with --count "
                "N, give it N times (vehicle i gets the i-th)",
            ),
        ] = None,
        count: Annotated[
            int | None,
            typer.Option(
                "--count",
                help="start N vehicles, PX4 SITL instances 0..N-1: sysid 1+i, API link to "
                "14540+i (bound 14580+i), GCS link to 14550 (bound 18570+i), 3 m apart",
            ),
        ] = None,
        instance: Annotated[
            int | None,
            typer.Option(
                "--instance",
                help="be PX4 SITL instance I (px4 -i I): sysid 1+I and that instance's ports "
                "and spawn point; --udp/--bind/--gcs-bind still override the ports",
            ),
        ] = None,
        scheduler: Annotated[
            str,
            typer.Option(
                "--scheduler",
                help="with --count: 'fleet' = one physics and one io thread for all vehicles "
                "(sim.fleet); 'vehicle' = each vehicle its own two threads",
            ),
        ] = "fleet",
        processes: Annotated[
            int | None,
            typer.Option(
                "--processes",
                help="with --count: split the fleet over P processes, each running its share "
                "of the vehicles on its own two threads (default: one per 5 vehicles, at most "
                "one per core)",
            ),
        ] = None,
        fleet_part: Annotated[
            str | None,
            typer.Option("--fleet-part", hidden=True, help="internal: run share J of P (J/P)"),
        ] = None,
    ) -> None:
        """Run the built-in quadrotor as a PX4-like MAVLink vehicle on UDP until Ctrl-C."""
        from links.geo import PX4_SITL_HOME

        # The options first: a wrong one is an error line before the vehicle's heavy imports.
        origin = PX4_SITL_HOME if home is None else options.home(home)
        wind_ned = options.wind(wind) or (0.0, 0.0, 0.0)
        options.time_scale(speed)
        options.link_url(udp, "--udp")
        gcs_off = gcs.lower() in ("none", "off", "")
        if not gcs_off:
            options.link_url(gcs, "--gcs")
        if not (math.isfinite(gust) and 0.0 <= gust <= 20.0):
            raise InputError(f"--gust must be within [0, 20] m/s, got {gust}")
        if path not in ("optimal", "builtin"):
            raise InputError(f"--path must be 'optimal' or 'builtin', got {path!r}")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise InputError(f"--duration must be a positive number of seconds, got {duration}")
        if scheduler not in ("fleet", "vehicle"):
            raise InputError(f"--scheduler must be 'fleet' or 'vehicle', got {scheduler!r}")
        specs = _vehicle_specs(
            count, instance, origin, udp, gcs, bind, gcs_bind, log, list(plan or [])
        )
        if processes is None:
            processes = _auto_processes(count) if fleet_part is None else 1
        part = _fleet_part(fleet_part, processes, len(specs), count is not None)
        children: list[Any] = []
        if part is not None:
            # One share of a fleet split over processes: the same specs, this share's slice.
            lo, hi = _share(len(specs), part[1], part[0])
            specs = specs[lo:hi]
        elif processes > 1:
            lo, hi = _share(len(specs), processes, 0)
            children = _start_parts(
                processes,
                udp=udp,
                gcs=gcs,
                home=home,
                airframe=airframe,
                rate=rate,
                speed=speed,
                wind=wind,
                gust=gust,
                log=log,
                signing_key=signing_key,
                bind=bind,
                gcs_bind=gcs_bind,
                path=path,
                seed=seed,
                plans=list(plan or []),
                count=count,
                scheduler=scheduler,
            )
            specs = specs[lo:hi]
        from links.codec import load_signing_key
        from mission.sitl import optimal_path_generator, truth_log_sink
        from sim.airframes import load_airframe
        from sim.autopilot import Autopilot

        starts: list[tuple[float, float, float]] = []
        plan_docs: list[bytes | None] = []
        for i, spec in enumerate(specs):
            starts.append((0.0, 0.0, 0.0))
            plan_docs.append(None)
            if spec.plan is not None:
                from mission.files.planstream import read_plan_header

                # Where to start and the home: the header is enough (not the whole series).
                doc = read_plan_header(spec.plan)
                plan_docs[i] = spec.plan.read_bytes()
                first = doc.waypoints_ned_m[0]
                starts[i] = (float(first[0]), float(first[1]), 0.0)
                if doc.origin is not None and home is None:
                    specs[i] = spec._replace(home=doc.origin)
        key = load_signing_key(signing_key) if signing_key is not None else None
        frame = load_airframe(airframe)
        generator = optimal_path_generator(frame.mass_kg) if path == "optimal" else None

        # The io thread must get the interpreter quickly when a datagram or a stream slot is
        # due; the default 5 ms switch interval would add up to 5 ms of jitter to every period.
        sys.setswitchinterval(0.0005)
        vehicles: list[tuple[Any, Any, list[Any]]] = []
        for spec, start, plan_bytes in zip(specs, starts, plan_docs, strict=True):
            logger = None
            sink = None
            if spec.log is not None:
                from links.log import McapLogger
                from mission.review.scene import scene_from_plan_json

                logger = McapLogger(
                    spec.log,
                    "vehicle",
                    plan_bytes,
                    vehicle=f"uavmission sim {airframe} {rate:g} Hz speed {speed:g}"
                    f" sysid {spec.system_id}",
                    scene=scene_from_plan_json(plan_bytes) if plan_bytes else None,
                )
                sink = truth_log_sink(logger)
            config = spec.config(
                airframe=airframe,
                rate_hz=rate,
                speed=speed,
                wind_ned_m_s=wind_ned,
                gust_std_m_s=gust,
                signing_key=key,
                # Each vehicle its own gusts: the same seed would blow the fleet in lockstep.
                seed=seed + spec.instance,
                start_position_ned_m=start,
            )
            ap = Autopilot(config, path_generator=generator, truth_sink=sink)
            links = [_open_with_fallback(ap, spec.urls[0], spec.bind, spec.default_bind)]
            if len(spec.urls) > 1:
                links.append(
                    _open_with_fallback(ap, spec.urls[1], spec.gcs_bind, spec.default_gcs_bind)
                )
            vehicles.append((ap, logger, links))
        # Everything imported so far lives for the whole run: keep it out of the cyclic
        # collector, whose full passes over it stalled the physics thread by ~100 ms.
        gc.collect()
        gc.freeze()

        # A stop request is a flag the loop below polls. The handler takes no lock: an
        # Event.set() from a handler that interrupted Event.wait() inside its own critical
        # section would wait forever for the condition's (non-reentrant) lock.
        stop_requests: list[int] = []

        def _on_signal(signum: int, frame: Any) -> None:
            if not stop_requests:  # one stop may come as a burst of signals: keep the first
                stop_requests.append(signum)

        old_term = signal.signal(signal.SIGTERM, _on_signal)
        old_int = signal.signal(signal.SIGINT, _on_signal)
        started: list[float] = []
        fleet = None
        failed: str | None = None
        try:
            if count is not None and scheduler == "fleet":
                from sim.fleet import FleetScheduler

                fleet = FleetScheduler([ap for ap, _logger, _links in vehicles])
                started = [time.monotonic()] * len(vehicles)  # each clock starts in fleet.start()
                fleet.start()
            else:
                for ap, _logger, _links in vehicles:
                    ap.start()
                    started.append(time.monotonic())
            for ap, _logger, links in vehicles:
                desc = ", ".join(
                    "{} local {}:{} -> {}".format(
                        lk.name,
                        *lk.endpoint.local_address,
                        "{}:{}".format(*lk.endpoint.remote)
                        if lk.endpoint.remote
                        else "first sender",
                    )
                    for lk in links
                )
                print(
                    f"{'ready' if count is None or count == 1 else 'vehicle'}: sysid "
                    f"{ap.system_id} {airframe} {rate:g} Hz speed {speed:g}; {desc}",
                    flush=True,
                )
            failed = _wait_parts(children, stop_requests) if children else None
            if part is not None:
                print(f"ready: {len(vehicles)} vehicles (share {part[0]} of {part[1]})", flush=True)
            elif count is not None and count > 1 and failed is None:
                print(f"ready: {count} vehicles (sysid 1..{count})", flush=True)
            t_end = None if duration is None else time.monotonic() + duration
            parent = os.getppid()
            while failed is None and not stop_requests:
                time.sleep(0.05)
                if t_end is not None and time.monotonic() >= t_end:
                    break
                if part is not None and os.getppid() != parent:
                    break  # the process that started this share is gone: so is the fleet
                codes = [c.poll() for c in children]
                if any(code not in (None, 0) for code in codes):
                    failed = "a share of the fleet failed (see above); the fleet is stopped"
                elif 0 in codes:
                    break  # a share was stopped (a terminal's Ctrl-C reaches the whole group)
        except KeyboardInterrupt:
            pass
        finally:
            try:
                walls = _shut_down(children, fleet, vehicles, started)
                for (ap, _logger, _links), wall in zip(vehicles, walls, strict=True):
                    s = ap.stats()
                    rejected = sum(v["rejected"] for v in s["links"].values())
                    # Sim time over the wall time it ran: < --speed when the physics fell behind.
                    achieved = s["sim_time_s"] / wall if wall > 0 else math.nan
                    print(
                        f"{'' if count is None or count == 1 else f'sysid {ap.system_id}: '}"
                        f"stopped at sim time {s['sim_time_s']:.1f} s after {wall:.3f} s wall "
                        f"(achieved speed {achieved:.4f}); {s['handled']} messages handled, "
                        f"{rejected} frames rejected, {s['physics_resyncs']} physics resyncs",
                        file=sys.stderr,
                        flush=True,
                    )
            finally:
                # Only now: a SIGTERM of the same stop may still be on its way (_shut_down).
                signal.signal(signal.SIGTERM, old_term)
                signal.signal(signal.SIGINT, old_int)
        if failed is not None:
            raise InputError(failed)


class _Spec(NamedTuple):
    """One vehicle of the run: its PX4 instance number, identity, links and log."""

    instance: int
    system_id: int
    home: Any
    urls: tuple[str, ...]
    bind: str | None
    gcs_bind: str | None
    default_bind: str
    default_gcs_bind: str
    log: Path | None
    plan: Path | None

    def config(self, **kw: Any) -> Any:
        from sim.autopilot import AutopilotConfig

        return AutopilotConfig(links=self.urls, home=self.home, system_id=self.system_id, **kw)


def _vehicle_specs(
    count: int | None,
    instance: int | None,
    origin: Any,
    udp: str,
    gcs: str,
    bind: str | None,
    gcs_bind: str | None,
    log: Path | None,
    plans: list[Path],
) -> list[_Spec]:
    """The vehicles to start: one (the default PX4 instance 0, or ``--instance I``) or
    ``--count N`` PX4 instances 0..N-1 (:class:`mission.sitl.Px4Instance`)."""
    from mission.sitl import MAX_INSTANCES, Px4Instance

    gcs_off = gcs.lower() in ("none", "off", "")
    if count is not None and instance is not None:
        raise InputError("use --count N (instances 0..N-1) or --instance I, not both")
    if count is None:
        if len(plans) > 1:
            raise InputError(f"{len(plans)} --plan files for one vehicle: add --count {len(plans)}")
        inst = Px4Instance(0 if instance is None else _instance(instance))
        if instance is not None:
            if udp == DEFAULT_UDP:
                udp = f"127.0.0.1:{inst.api_remote_port}"
            origin = inst.home(origin)
        urls = (udp,) + (() if gcs_off else (gcs,))
        return [
            _Spec(
                inst.index,
                inst.system_id,
                origin,
                urls,
                bind,
                gcs_bind,
                f"127.0.0.1:{inst.api_local_port}",
                f"127.0.0.1:{inst.gcs_local_port}",
                log,
                plans[0] if plans else None,
            )
        ]
    if not 1 <= count <= MAX_INSTANCES:
        raise InputError(f"--count must be within 1..{MAX_INSTANCES}, got {count}")
    # Under --count the addresses are instance 0's; instance i adds i to each port (PX4's
    # scheme, moved to another block of ports when 14540.. is taken by another fleet).
    api = _base(udp, "--udp", 14540)
    api_bind = _base(bind, "--bind", 14580, ephemeral=True)
    gcs_local = _base(gcs_bind, "--gcs-bind", 18570, ephemeral=True)
    if plans and len(plans) != count:
        raise InputError(
            f"--count {count} with {len(plans)} --plan: give one --plan per vehicle, or none"
        )
    if log is not None and log.suffix != ".mcap":
        raise InputError(f"--log must end in .mcap, got {log}")
    specs = []
    for i in range(count):
        inst = Px4Instance(i)
        if api[2] == 14540:
            # PX4's own block: instances above 9 share 14549 (px4-rc.mavlink).
            links: tuple[str, ...] = (f"{api[0]}{api[1]}:{inst.api_remote_port}",)
        else:
            links = (f"{api[0]}{api[1]}:{api[2] + i}",)
        if not gcs_off:
            links += (gcs,)
        specs.append(
            _Spec(
                i,
                inst.system_id,
                inst.home(origin),
                links,
                None if bind is None else f"{api_bind[1]}:{_plus(api_bind[2], i)}",
                None if gcs_bind is None else f"{gcs_local[1]}:{_plus(gcs_local[2], i)}",
                f"127.0.0.1:{api_bind[2] + i}",
                f"127.0.0.1:{gcs_local[2] + i}",
                None if log is None else log.with_name(f"{log.stem}-{inst.system_id}{log.suffix}"),
                plans[i] if plans else None,
            )
        )
    return specs


def _plus(port: int, i: int) -> int:
    return 0 if port == 0 else port + i


def _base(
    text: str | None, option: str, default_port: int, *, ephemeral: bool = False
) -> tuple[str, str, int]:
    """(scheme prefix, host, port) of instance 0's address under ``--count`` (a bind port 0:
    every instance an ephemeral port)."""
    if text is None:
        return "", "127.0.0.1", default_port
    from links.errors import AddressError
    from links.url import parse_url

    try:
        u = parse_url(text, bare="udpin" if ephemeral else "udpout")
    except AddressError as err:
        raise InputError(f"{option}: {err}") from None
    if u.is_serial or (u.port == 0 and not ephemeral):
        raise InputError(f"{option} {text!r}: with --count give instance 0's HOST:PORT")
    prefix = f"{u.mode}://" if "://" in text else ""
    return prefix, u.host, u.port


def _instance(value: int) -> int:
    from mission.sitl import MAX_INSTANCES

    if not 0 <= value < MAX_INSTANCES:
        raise InputError(f"--instance must be within 0..{MAX_INSTANCES - 1}, got {value}")
    return value


def _fleet_part(text: str | None, processes: int, n: int, fleet: bool) -> tuple[int, int] | None:
    """Checks ``--processes``; (J, P) of ``--fleet-part J/P``, or None."""
    if processes != 1 and not fleet:
        raise InputError("--processes splits a fleet: use it with --count N")
    if not 1 <= processes <= max(1, n):
        raise InputError(f"--processes must be within 1..{n} (the fleet's size), got {processes}")
    if text is None:
        return None
    try:
        j, p = (int(v) for v in text.split("/"))
    except ValueError:
        raise InputError(f"--fleet-part must be J/P, got {text!r}") from None
    if not (fleet and 1 <= j < p <= n):
        raise InputError(f"--fleet-part {text!r}: needs --count N and 1 <= J < P <= N")
    return j, p


#: Vehicles per process when ``--processes`` is not given. Measured (docs/fleets.md): one
#: process kept 5 vehicles at real time on a loaded 2-core machine, while at 10 a single
#: process, whose two threads hold one GIL, got only about one core's share (0.42 cores at load
#: 10, against 0.6 for two processes) and fell behind.
VEHICLES_PER_PROCESS = 5


def _auto_processes(count: int | None) -> int:
    """The default ``--processes``: one per ``VEHICLES_PER_PROCESS`` vehicles, at most one per
    core (1 without ``--count``)."""
    if count is None or count < 1:
        return 1
    return max(1, min(os.cpu_count() or 1, -(-count // VEHICLES_PER_PROCESS), count))


def _share(n: int, parts: int, j: int) -> tuple[int, int]:
    """Vehicles [lo, hi) of share ``j`` of ``parts`` (contiguous, sizes differing by <= 1)."""
    return j * n // parts, (j + 1) * n // parts


def _start_parts(processes: int, **o: Any) -> list[Any]:
    """Start shares 1..P-1 of the fleet as child ``uavmission sim`` processes (share 0 runs
    here). Each rebuilds the same vehicle list from the same options and keeps its slice, so
    every vehicle keeps its PX4 instance number, ports, spawn point and seed. They run until
    this process stops them (``--duration`` is this process's), or until it is gone."""
    args = ["sim", "--udp", o["udp"], "--gcs", o["gcs"], "--airframe", o["airframe"]]
    args += ["--rate", repr(o["rate"]), "--speed", repr(o["speed"]), "--gust", repr(o["gust"])]
    args += ["--path", o["path"], "--seed", str(o["seed"]), "--count", str(o["count"])]
    args += ["--scheduler", o["scheduler"]]
    for flag, key in (
        ("--home", "home"),
        ("--wind", "wind"),
        ("--bind", "bind"),
        ("--gcs-bind", "gcs_bind"),
        ("--log", "log"),
        ("--signing-key", "signing_key"),
    ):
        if o[key] is not None:
            args += [flag, str(o[key])]
    for p in o["plans"]:
        args += ["--plan", str(p)]
    cmd = [sys.executable, "-m", "mission", *args]
    return [
        subprocess.Popen(
            [*cmd, "--fleet-part", f"{j}/{processes}"], stdout=subprocess.PIPE, text=True
        )
        for j in range(1, processes)
    ]


def _wait_parts(children: list[Any], stop_requests: list[int]) -> str | None:
    """Forward each child's ``vehicle:`` lines until its ``ready`` line; None when all are
    ready, else why not (a child exited, or a stop came first)."""
    for child in children:
        while True:
            line = child.stdout.readline()
            if not line:
                return f"a share of the fleet exited before it was ready (code {child.wait()})"
            if line.startswith("ready"):
                break
            print(line.rstrip("\n"), flush=True)
            if stop_requests:
                return None
    return None


def _stop_parts(children: list[Any]) -> None:
    """Stop the child shares (SIGTERM, as Ctrl-C would) and wait for their stop lines."""
    for child in children:
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
    for child in children:
        try:
            child.wait(timeout=30)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def _shut_down(
    children: list[Any],
    fleet: Any,
    vehicles: list[tuple[Any, Any, list[Any]]],
    started: list[float],
) -> list[float]:
    """Stop the fleet's shares and the vehicles, then close every log; returns each vehicle's
    wall time from its start to its stop.

    Each step runs whatever failed before it (the first error is raised at the end): a log
    that is not closed has no summary or footer, and the official reader refuses it. The
    caller keeps the stop signals caught until this has returned and the stop lines are out,
    because one stop can come as several SIGTERMs. ``uavmission fly`` makes the kernel send
    its vehicle SIGTERM when it dies (PR_SET_PDEATHSIG), and Linux sends that signal at every
    reparenting: when a multi-threaded ground station is SIGKILLed, its threads exit one
    after the other, each in turn the vehicle's parent, so 2 to 4 SIGTERMs arrive over a few
    milliseconds (more under load). With the default handler back (it was restored right
    after the vehicles stopped, 0.5 ms after the first SIGTERM), a late one killed the
    vehicle in the middle of closing its log (a fresh-clone CI run of
    test_sigkill_of_the_ground_mid_flight_leaves_a_recoverable_log).
    """
    walls = [math.nan] * len(vehicles)
    with contextlib.ExitStack() as stack:
        # Unwound last in, first out: the shares, the vehicles, then the logs.
        for _ap, logger, _links in vehicles:
            if logger is not None:
                stack.callback(logger.close)
        if fleet is not None:
            stack.callback(_stop_fleet, fleet, started, walls)
        else:
            for i in reversed(range(len(vehicles))):
                stack.callback(_stop_vehicle, vehicles[i][0], started, i, walls)
        stack.callback(_stop_parts, children)
    return walls


def _stop_vehicle(ap: Any, started: list[float], i: int, walls: list[float]) -> None:
    ap.stop()
    if i < len(started):
        walls[i] = time.monotonic() - started[i]


def _stop_fleet(fleet: Any, started: list[float], walls: list[float]) -> None:
    fleet.stop()
    walls[: len(started)] = [time.monotonic() - t0 for t0 in started]
    print(
        f"fleet: one physics and one io thread for {len(walls)} vehicles; "
        f"{fleet.physics_wakeups} physics wake-ups, longest pass "
        f"{1e3 * fleet.longest_physics_pass_s:.1f} ms, longest oversleep "
        f"{1e3 * fleet.longest_oversleep_s:.1f} ms; {fleet.errors} scheduler errors",
        file=sys.stderr,
        flush=True,
    )
