"""``uavmission sim``: the built-in quadrotor as a PX4-like MAVLink 2 vehicle on UDP.

``uavmission sim [--udp 127.0.0.1:14540] [--gcs 127.0.0.1:14550] [--home LAT,LON,ALT_AMSL]
[--airframe x500] [--rate 500] [--speed 1.0] [--wind N,E,D] [--gust STD] [--log FILE.mcap]
[--signing-key FILE] [--bind HOST:PORT] [--gcs-bind HOST:PORT] [--path optimal|builtin]
[--duration S]``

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

import gc
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from mission.commands import options
from mission.errors import InputError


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
        ] = "127.0.0.1:14540",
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
            Path | None,
            typer.Option(
                "--plan",
                help="plan.json: start on the ground below its first waypoint, its "
                "origin as home (unless --home), and attach it to the --log",
            ),
        ] = None,
    ) -> None:
        """Run the built-in quadrotor as a PX4-like MAVLink vehicle on UDP until Ctrl-C."""
        from links.geo import PX4_SITL_HOME

        # The options first: a wrong one is an error line before the vehicle's heavy imports.
        origin = PX4_SITL_HOME if home is None else options.home(home)
        wind_ned = options.wind(wind) or (0.0, 0.0, 0.0)
        options.time_scale(speed)
        options.link_url(udp, "--udp")
        if gcs.lower() not in ("none", "off", ""):
            options.link_url(gcs, "--gcs")
        if not (math.isfinite(gust) and 0.0 <= gust <= 20.0):
            raise InputError(f"--gust must be within [0, 20] m/s, got {gust}")
        if path not in ("optimal", "builtin"):
            raise InputError(f"--path must be 'optimal' or 'builtin', got {path!r}")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise InputError(f"--duration must be a positive number of seconds, got {duration}")
        from links.codec import load_signing_key
        from mission.sitl import optimal_path_generator, truth_log_sink
        from sim.airframes import load_airframe
        from sim.autopilot import Autopilot, AutopilotConfig

        start = (0.0, 0.0, 0.0)
        plan_bytes = None
        if plan is not None:
            from mission.files.planjson import read_plan

            doc = read_plan(plan)
            plan_bytes = plan.read_bytes()
            first = doc.waypoints_ned_m[0]
            start = (float(first[0]), float(first[1]), 0.0)
            if doc.origin is not None and home is None:
                origin = doc.origin
        key = load_signing_key(signing_key) if signing_key is not None else None
        frame = load_airframe(airframe)
        urls = [udp] + ([] if gcs.lower() in ("none", "off", "") else [gcs])
        config = AutopilotConfig(
            links=tuple(urls),
            home=origin,
            airframe=airframe,
            rate_hz=rate,
            speed=speed,
            wind_ned_m_s=wind_ned,
            gust_std_m_s=gust,
            signing_key=key,
            seed=seed,
            start_position_ned_m=start,
        )
        generator = optimal_path_generator(frame.mass_kg) if path == "optimal" else None

        logger = None
        sink = None
        if log is not None:
            from links.log import McapLogger
            from mission.review.scene import scene_from_plan_json

            logger = McapLogger(
                log,
                "vehicle",
                plan_bytes,
                vehicle=f"uavmission sim {airframe} {rate:g} Hz speed {speed:g}",
                scene=scene_from_plan_json(plan_bytes) if plan_bytes else None,
            )

            sink = truth_log_sink(logger)

        # The io thread must get the interpreter quickly when a datagram or a stream slot is
        # due; the default 5 ms switch interval would add up to 5 ms of jitter to every period.
        sys.setswitchinterval(0.0005)
        ap = Autopilot(config, path_generator=generator, truth_sink=sink)
        # Everything imported so far lives for the whole run: keep it out of the cyclic
        # collector, whose full passes over it stalled the physics thread by ~100 ms.
        gc.collect()
        gc.freeze()
        links = [_open_with_fallback(ap, udp, bind, "127.0.0.1:14580")]
        if len(urls) > 1:
            links.append(_open_with_fallback(ap, urls[1], gcs_bind, "127.0.0.1:18570"))

        stop = threading.Event()

        def _on_signal(signum: int, frame: Any) -> None:
            stop.set()

        old_term = signal.signal(signal.SIGTERM, _on_signal)
        old_int = signal.signal(signal.SIGINT, _on_signal)
        ap.start()
        desc = ", ".join(
            "{} local {}:{} -> {}".format(
                lk.name,
                *lk.endpoint.local_address,
                "{}:{}".format(*lk.endpoint.remote) if lk.endpoint.remote else "first sender",
            )
            for lk in links
        )
        print(
            f"ready: sysid {config.system_id} {airframe} {rate:g} Hz speed {speed:g}; {desc}",
            flush=True,
        )
        t_end = None if duration is None else time.monotonic() + duration
        try:
            while not stop.wait(0.2):
                if t_end is not None and time.monotonic() >= t_end:
                    break
        except KeyboardInterrupt:
            pass
        finally:
            ap.stop()
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)
            if logger is not None:
                logger.close()
            s = ap.stats()
            rejected = sum(v["rejected"] for v in s["links"].values())
            print(
                f"stopped at sim time {s['sim_time_s']:.1f} s; {s['handled']} messages handled,"
                f" {rejected} frames rejected, {s['physics_resyncs']} physics resyncs",
                file=sys.stderr,
                flush=True,
            )
