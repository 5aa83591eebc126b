"""``uavmission fly``: fly a plan against a MAVLink vehicle, the built-in one by default.

``uavmission fly [PLAN.json] --udp [ADDR] [--mode offboard|mission] [--log FILE.mcap]
[--speed K] [--timeout S]``

* Without PLAN the built-in default scenario (the indoor room of paper Fig. 3) is planned first
  with the ``plan`` pipeline, and the resulting plan.json is written beside the log.
* ``--udp`` alone starts the built-in vehicle (``uavmission sim``) as a child process on
  loopback: the ground binds an ephemeral UDP port first and the vehicle is told to send there,
  so there is no port race and nothing else on the machine is disturbed. ``--speed K`` runs that
  vehicle K times faster than real time (the setpoints follow its clock).
* ``--udp ADDR`` flies an existing vehicle: ``127.0.0.1:14540`` / ``udpin://HOST:PORT`` (listen
  there, PX4 SITL convention: the vehicle speaks first) or ``udpout://HOST:PORT`` (send first).
* ``--serial DEV --baud N`` (or ``--serial serial:///dev/ttyUSB0:57600``) is the same session over
  a serial radio (pyserial, framed by pymavlink).

The log defaults to ``runs/flight-<UTC timestamp>.mcap``; the built-in vehicle writes its own
ground-truth log beside it (``...-vehicle.mcap``) when it supports ``--log``.

Several plans or several addresses make a fleet flight (``mission.commands.fly_fleet``:
``fly A.json B.json --udp`` on built-in vehicles, ``fly A.json B.json --udp ADDR1 ADDR2``).
"""

from __future__ import annotations

import datetime as _dt
import math
import signal
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from links.url import looks_like_url
from mission.commands import options
from mission.errors import FlightError, InputError

__all__ = ["default_plan", "register"]


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr, flush=True)


def default_plan(out_path: Path) -> tuple[Path, str]:
    """Plan the built-in default scenario into ``out_path``; returns (path, how it was made).

    This is ``uavmission plan --scenario indoor`` through the plan pipeline's reusable
    functions: the shipped DQN plans verified waypoints on the indoor map
    (``mission.plan.mapplan.plan_map_waypoints``, which falls back to exact search if the DQN
    fails), ``mission.offline.plandoc.build_plan_document`` generates the optimal trajectory, and
    the map goes into plan.json (so the log shows the room). The thrust is planned for the mass
    of the built-in vehicle's default airframe (x500), the vehicle this default plan flies.
    """
    from mission.files.planjson import write_plan
    from mission.offline.plandoc import build_plan_document
    from mission.plan import mapplan
    from mission.traj import TrajConfig
    from sim.airframes import load_airframe

    config = TrajConfig(mass_kg=load_airframe("x500").mass_kg)
    spec = mapplan.resolve_map(None, "indoor", None)
    assert spec is not None
    map_plan = mapplan.plan_map_waypoints(spec, None, None, "dqn", None, config)
    for line in map_plan.messages:
        _note(line)
    doc, results = build_plan_document(
        map_plan.waypoints,
        config,
        baselines=False,
        map_doc=map_plan.map_doc,
        planner_doc=map_plan.planner_doc,
    )
    mapplan.reverify(spec, results[0].trajectory)
    used = map_plan.planner_doc.get("used", "dqn")
    return write_plan(out_path, doc), f"the plan pipeline (planner {used} on the indoor map)"


def _load_plan(path: Path) -> Any:
    """The plan to fly: a version 3 file streamed (its header read, its trajectory served
    block by block during the flight: ``mission.ground.plansource``, the attachment read when
    the log opens), an older one read whole (the decoded document dropped for a float32
    flight copy)."""
    from mission.files.planjson import read_plan
    from mission.files.planstream import open_plan_stream
    from mission.ground import FlightPlan
    from mission.ground.plansource import StreamedTrajectory
    from mission.ground.types import flight_trajectory
    from mission.review.scene import scene_from_plan_parts

    stream = open_plan_stream(path)
    if stream is not None:
        head = stream.header
        traj = StreamedTrajectory(stream)
        return FlightPlan(
            trajectory=traj,
            waypoints_ned_m=head.waypoints_ned_m,
            origin=head.origin,
            plan_json_path=path,
            name=path.stem,
            cruise_speed_m_s=_positive(head.generator.get("speed_m_s")),
            scene=scene_from_plan_parts(head.waypoints_ned_m, traj.path_ned_m(), head.map),
        )
    doc = read_plan(path, baselines=False)
    return FlightPlan(
        trajectory=flight_trajectory(doc.trajectory),  # the decoded document is dropped here
        waypoints_ned_m=doc.waypoints_ned_m,
        origin=doc.origin,
        plan_json_bytes=path.read_bytes(),
        name=path.stem,
        cruise_speed_m_s=_positive(doc.generator.get("speed_m_s")),
    )


def _positive(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) and x > 0 else None


def _timestamp() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the parent dies (Linux prctl)."""
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class BuiltinVehicle:
    """The built-in vehicle (``uavmission sim``) as a child process sending to ``port``."""

    def __init__(
        self,
        port: int,
        speed: float,
        plan_path: Path,
        log_dir: Path,
        stem: str,
        signing_key_file: Path | None = None,
        start_at_plan: bool = True,
        extra_args: tuple[str, ...] = (),
    ):
        self.port = port
        cmd = [
            sys.executable,
            "-m",
            "mission",
            "sim",
            "--udp",
            f"127.0.0.1:{port}",
            "--speed",
            f"{speed:g}",
        ]
        self.log_path = log_dir / f"{stem}-vehicle.mcap"
        cmd += _sim_options(self.log_path)
        if start_at_plan:
            # On the ground below the plan's first waypoint, the plan's origin as home.
            cmd += ["--plan", str(plan_path)]
        if signing_key_file is not None:
            cmd += ["--signing-key", str(signing_key_file)]
        cmd += list(extra_args)
        self.output_path = log_dir / f"{stem}-vehicle.txt"
        self._out = open(self.output_path, "w")  # closed in stop()
        self.cmd = cmd
        # Its own session: the terminal's Ctrl-C reaches only the ground, which then lands the
        # vehicle before stopping it. If the ground dies (even by SIGKILL) the kernel sends the
        # vehicle SIGTERM (PR_SET_PDEATHSIG), so no orphan keeps flying.
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=self._out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )

    def check_alive(self) -> None:
        code = self.proc.poll()
        if code is not None:
            tail = self.output_path.read_text(errors="replace").strip().splitlines()[-3:]
            raise FlightError(
                f"the built-in vehicle exited with code {code}: {' | '.join(tail) or 'no output'}"
            )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=3)
        self._out.close()


def _sim_options(vehicle_log: Path) -> list[str]:
    """The built-in vehicle's options for a private loopback flight: no ground-station link
    (nothing goes to QGroundControl's 14550), an ephemeral local port (no clash with another
    vehicle on 14580), and its ground-truth log beside the flight log."""
    return ["--gcs", "none", "--bind", "127.0.0.1:0", "--log", str(vehicle_log)]


def register(app: typer.Typer) -> None:
    """Add ``fly`` to the root app."""

    @app.command("fly")
    def fly_command(
        targets: Annotated[
            list[str] | None,
            typer.Argument(
                help="[PLAN.json] [ADDR]: the plan (default: plan the built-in indoor scenario) "
                "and, after --udp, the vehicle's address (127.0.0.1:14540, udpin://HOST:PORT, "
                "udpout://HOST:PORT; default: start the built-in vehicle on loopback); several "
                "plans and/or addresses fly a fleet, the i-th plan on the i-th vehicle",
                metavar="[PLAN.json] [ADDR]",
                show_default=False,
            ),
        ] = None,
        udp: Annotated[
            bool,
            typer.Option(
                "--udp",
                help="fly over UDP: alone, against the built-in vehicle started on loopback; "
                "with ADDR, against an existing vehicle",
            ),
        ] = False,
        serial: Annotated[
            str | None, typer.Option("--serial", help="serial device of a radio, e.g. /dev/ttyUSB0")
        ] = None,
        baud: Annotated[int, typer.Option("--baud", help="serial baud rate")] = 57600,
        mode: Annotated[
            str, typer.Option("--mode", help="offboard (stream the trajectory) or mission")
        ] = "offboard",
        log: Annotated[
            Path | None, typer.Option("--log", help="MCAP log; default runs/flight-<time>.mcap")
        ] = None,
        speed: Annotated[
            float,
            typer.Option(
                "--speed", help="built-in vehicle: run K times faster than real time (0.1..100)"
            ),
        ] = 1.0,
        timeout: Annotated[
            float, typer.Option("--timeout", help="seconds to wait for the vehicle's heartbeat")
        ] = 15.0,
        rate: Annotated[
            float, typer.Option("--rate", help="setpoint rate on the vehicle's clock, Hz (>= 50)")
        ] = 50.0,
        quiet: Annotated[bool, typer.Option("--quiet", help="no live status line")] = False,
        summary_json: Annotated[
            Path | None,
            typer.Option("--summary-json", help="also write the end summary as JSON to this file"),
        ] = None,
        signing_key: Annotated[
            Path | None,
            typer.Option(
                "--signing-key",
                help="MAVLink 2 signing key file (32 bytes, 64 hex chars or a passphrase); "
                "the built-in vehicle gets the same key",
            ),
        ] = None,
        live: Annotated[
            int | None,
            typer.Option(
                "--live",
                help="serve the flight live to the Foxglove app on ws://127.0.0.1:PORT "
                "(0 = any free port)",
            ),
        ] = None,
    ) -> None:
        """Fly a plan over MAVLink (offboard setpoints or a mission), logging to MCAP."""
        from links.codec import load_signing_key
        from links.transport import UdpEndpoint, open_endpoint
        from links.url import parse_url
        from mission.ground import FlightOptions, fly

        if mode not in ("offboard", "mission"):
            raise InputError(f"--mode must be offboard or mission, got {mode!r}")
        options.time_scale(speed)
        if live is not None and not 0 <= live <= 65535:
            raise InputError(f"--live must be a port within 0..65535, got {live}")
        if not (timeout > 0 and math.isfinite(timeout)):
            raise InputError(f"--timeout must be > 0 s, got {timeout}")
        plans, addrs = _split_targets(targets or [])
        if len(plans) > 1 or len(addrs) > 1:
            from mission.commands.fly_fleet import fly_fleet_command

            fly_fleet_command(
                plans,
                addrs,
                udp=udp,
                serial=serial,
                mode=mode,
                log=log,
                speed=speed,
                timeout=timeout,
                rate=rate,
                quiet=quiet,
                summary_json=summary_json,
                signing_key=signing_key,
                live=live,
            )
            return
        plan = plans[0] if plans else None
        addr = addrs[0] if addrs else None
        if addr is not None and not udp:
            raise InputError(f"the address {addr} needs --udp in front of it: --udp {addr}")
        if serial is not None and udp:
            raise InputError("use either --udp or --serial, not both")
        if serial is None and not udp:
            raise InputError(
                "say how to reach the vehicle: --udp (built-in vehicle), --udp ADDR or --serial DEV"
            )
        stem = f"flight-{_timestamp()}"
        log_path = log if log is not None else Path("runs") / f"{stem}.mcap"
        if log_path.suffix != ".mcap":
            raise InputError(f"--log must end in .mcap, got {log_path}")
        if log is not None:
            stem = log_path.stem
        try:
            log_path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(
                f"cannot create the log directory {log_path.parent}: {err.strerror}; "
                "choose another --log"
            ) from None
        if plan is None:
            made, how = default_plan(log_path.with_name(f"{stem}-plan.json"))
            _note(f"planned the default indoor scenario with {how}: {made}")
            plan = made
        elif not plan.is_file():
            raise InputError(f"plan file {plan} does not exist; make one with uavmission plan")
        flight_plan = _load_plan(plan)
        builtin = udp and addr is None
        opts = FlightOptions(
            mode=mode,  # type: ignore[arg-type]
            setpoint_rate_hz=rate,
            clock_rate=speed if builtin else None,
            connect_timeout_s=timeout,
            status=not quiet,
            live_port=live,
            signing_key=None if signing_key is None else load_signing_key(signing_key),
        )
        opts.validate()
        if serial is not None:
            _fly_serial(serial, baud, flight_plan, log_path, opts, summary_json)
            return
        vehicle = None
        if builtin:
            endpoint = UdpEndpoint.open("udpin://127.0.0.1:0")
            port = endpoint.local_address[1]
            url = f"udpin://127.0.0.1:{port}"
            try:
                vehicle = BuiltinVehicle(port, speed, plan, log_path.parent, stem, signing_key)
            except OSError as err:
                endpoint.close()
                raise FlightError(f"cannot start the built-in vehicle: {err}") from None
            desc = f"built-in uavmission sim (child pid {vehicle.proc.pid}, speed {speed:g})"
            _note(f"started the built-in vehicle (pid {vehicle.proc.pid}, speed {speed:g})")
        else:
            assert addr is not None
            parsed = parse_url(addr, bare="udpin")
            if parsed.is_serial:
                raise InputError(f"{addr} is a serial port: fly over it with --serial DEVICE")
            url = str(parsed)
            endpoint = open_endpoint(url)
            desc = url
        _note(f"flying {plan} ({mode}) via {url}; log {log_path}")
        try:
            summary = fly(
                url,
                flight_plan,
                log_path,
                opts,
                endpoint=endpoint,
                vehicle_description=desc,
                on_summary=lambda s: _print_summary(s, summary_json),
                watchdog=vehicle.check_alive if vehicle is not None else None,
                startup_allowance_s=60.0 if vehicle is not None else 0.0,
            )
        except FlightError:
            if vehicle is not None:
                vehicle.check_alive()
            raise
        finally:
            if vehicle is not None:
                vehicle.stop()
        if vehicle is not None:
            truth = _ground_truth_line(vehicle.log_path)
            if truth:
                print(truth, flush=True)
        del summary


def _split_targets(targets: list[str]) -> tuple[list[Path], list[str]]:
    """The positional words: plan files and vehicle addresses, in any order (several of either
    make a fleet flight, ``mission.commands.fly_fleet``: the i-th plan flies on the i-th
    address)."""
    plans: list[Path] = []
    addrs: list[str] = []
    for word in targets:
        if looks_like_url(word):
            addrs.append(word)
        else:
            plans.append(Path(word))
    return plans, addrs


def _ground_truth_line(path: Path) -> str | None:
    """Peak thrust and rotor energy from the built-in vehicle's own log (what the ground cannot
    measure), read back through ``links.logread``; None if the log is not there."""
    import json

    import numpy as np

    from links.errors import LogFormatError
    from links.logread import open_log

    try:
        t, f = [], []
        for m in open_log(path).iter_messages(topics=["/uav/state"]):
            st = json.loads(m.data)
            if st["armed"] and st["thrust_newton"] is not None:
                t.append(st["t_s"])
                f.append(st["thrust_newton"])
    except (OSError, ValueError, KeyError, LogFormatError):
        return None
    if len(f) < 2:
        return None
    ta, fa = np.asarray(t), np.asarray(f)
    impulse = float(np.sum(0.5 * (fa[1:] + fa[:-1]) * np.diff(ta)))
    return (
        f"vehicle ground truth ({path.name}): peak thrust {fa.max():.2f} N, "
        f"thrust impulse {impulse:.1f} N s over {ta[-1] - ta[0]:.1f} s armed"
    )


def _print_summary(summary: Any, json_path: Path | None = None) -> None:
    lines = summary.lines()
    if len(lines) == 2 and summary.outcome.startswith("failed"):
        lines = lines[1:]  # nothing flown: the error line says the rest
    print("\n".join(lines), flush=True)
    if json_path is not None:
        import dataclasses
        import json

        doc = {
            k: (v if not isinstance(v, float) or math.isfinite(v) else None)
            for k, v in dataclasses.asdict(summary).items()
        }
        try:
            json_path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        except OSError as err:
            _note(f"cannot write {json_path}: {err.strerror}")


def _fly_serial(
    dev: str, baud: int, plan: Any, log_path: Path, opts: Any, summary_json: Path | None = None
) -> None:
    """The same session over a serial port (a telemetry radio or a USB link)."""
    from links.transport import open_endpoint
    from links.url import parse_url
    from mission.ground import fly

    url = parse_url(dev if dev.startswith("serial://") else f"serial://{dev}:{baud}")
    if not url.is_serial:
        raise InputError(f"--serial {dev}: expected a device such as /dev/ttyUSB0")
    dev, baud = url.device, url.baud
    endpoint = open_endpoint(str(url))
    _note(f"flying over serial {dev} at {baud} baud; log {log_path}")
    fly(
        f"serial:{dev}",
        plan,
        log_path,
        opts,
        endpoint=endpoint,
        vehicle_description=f"serial {dev} {baud} baud",
        on_summary=lambda s: _print_summary(s, summary_json),
    )
