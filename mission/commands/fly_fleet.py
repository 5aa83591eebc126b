"""``uavmission fly`` with several plans or several vehicles: a fleet flight.

``uavmission fly A.json B.json C.json --udp`` starts one built-in vehicle per plan (PX4 SITL
instances 0..N-1, system ids 1..N, all in one child ``uavmission sim --count N`` process on
private loopback ports, each on the ground below its own plan's first waypoint) and flies all
plans at once.

``uavmission fly A.json B.json --udp 127.0.0.1:14540 127.0.0.1:14541`` flies the i-th plan on
the i-th address (e.g. a ``uavmission sim --count 2`` fleet or two PX4 SITL instances); one plan
with several addresses flies that plan on every vehicle, no plan the built-in indoor scenario.

Each flight writes its own complete MCAP log, ``<log stem>-v<k>.mcap`` (k = 1..N in the order
given; the built-in vehicles' ground truth beside them as ``<log stem>-vehicle-<k>.mcap``), so every
log tool reads each one as a single flight; ``uavmission replay --summary`` takes them all at
once. The command exits 0 only if every flight completed (else 1; 130 after Ctrl-C, which holds
and lands the whole fleet).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

from mission.errors import FlightError, InputError

__all__ = ["fleet_log_path", "fly_fleet_command"]


def fleet_log_path(base: Path, k: int) -> Path:
    """The log of the fleet's k-th flight (1-based) for the ``--log`` ``base``."""
    return base.with_name(f"{base.stem}-v{k}{base.suffix}")


def fly_fleet_command(
    plans: list[Path],
    addrs: list[str],
    *,
    udp: bool,
    serial: str | None,
    mode: str,
    log: Path | None,
    speed: float,
    timeout: float,
    rate: float,
    quiet: bool,
    summary_json: Path | None,
    signing_key: Path | None,
    live: int | None,
) -> None:
    """Validate the fleet's options, start the vehicles if built-in, fly, print each result."""
    from links.codec import load_signing_key
    from links.transport import open_endpoint
    from links.url import parse_url
    from mission.commands import fly as fly_cmd
    from mission.commands import options
    from mission.ground import FlightOptions
    from mission.ground.fleet import FleetFlight, bind_port_block, fly_fleet
    from mission.sitl import MAX_INSTANCES, Px4Instance

    if mode not in ("offboard", "mission"):
        raise InputError(f"--mode must be offboard or mission, got {mode!r}")
    options.time_scale(speed)
    if serial is not None:
        raise InputError("a fleet flies over UDP only: drop --serial, or fly one plan with it")
    if not udp:
        raise InputError("a fleet needs --udp: alone (built-in vehicles) or --udp ADDR1 ADDR2 ...")
    if live is not None:
        raise InputError("--live serves one flight; fly the vehicles one at a time to use it")
    if not (timeout > 0 and math.isfinite(timeout)):
        raise InputError(f"--timeout must be > 0 s, got {timeout}")
    if addrs and len(plans) > 1 and len(plans) != len(addrs):
        raise InputError(
            f"{len(plans)} plans and {len(addrs)} vehicle addresses: give one address per plan "
            "(the i-th plan flies on the i-th address), or none for built-in vehicles"
        )
    n = max(len(plans), len(addrs))
    if n > MAX_INSTANCES:
        raise InputError(f"at most {MAX_INSTANCES} vehicles in one fleet, got {n}")
    urls = []
    for a in addrs:
        parsed = parse_url(a, bare="udpin")
        if parsed.is_serial:
            raise InputError(f"{a} is a serial port: a fleet flies over UDP only")
        urls.append(str(parsed))
    if len(set(urls)) != len(urls):
        raise InputError("the same vehicle address is given twice; give each vehicle once")
    for p in plans:
        if not p.is_file():
            raise InputError(f"plan file {p} does not exist; make one with uavmission plan")
    stem = f"flight-{fly_cmd._timestamp()}"
    base = log if log is not None else Path("runs") / f"{stem}.mcap"
    if base.suffix != ".mcap":
        raise InputError(f"--log must end in .mcap, got {base}")
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(
            f"cannot create the log directory {base.parent}: {err.strerror}; choose another --log"
        ) from None
    if not plans:
        made, how = fly_cmd.default_plan(base.with_name(f"{base.stem}-plan.json"))
        fly_cmd._note(f"planned the default indoor scenario with {how}: {made}")
        plans = [made]
    plan_paths = plans if len(plans) == n else plans * n
    flight_plans = [fly_cmd._load_plan(p) for p in plan_paths]
    builtin = not addrs
    opts = FlightOptions(
        mode=mode,  # type: ignore[arg-type]
        setpoint_rate_hz=rate,
        clock_rate=speed if builtin else None,
        connect_timeout_s=timeout,
        status=False,
        signing_key=None if signing_key is None else load_signing_key(signing_key),
    )
    opts.validate()

    vehicle: Any = None
    flights: list[FleetFlight] = []
    truth_logs: list[Path] = []
    try:
        if builtin:
            endpoints = bind_port_block(n)
            base_port = endpoints[0].local_address[1]
            # One process with N autopilots: on this 2-core machine it kept real time for more
            # vehicles than N processes did (bench/fleet.py, docs/fleets.md).
            extra: list[str] = ["--count", str(n)]
            for p in plan_paths:
                extra += ["--plan", str(p)]
            try:
                vehicle = fly_cmd.BuiltinVehicle(
                    base_port,
                    speed,
                    plan_paths[0],
                    base.parent,
                    base.stem,
                    signing_key,
                    start_at_plan=False,
                    extra_args=tuple(extra),
                )
            except OSError as err:
                for ep in endpoints:
                    ep.close()
                raise FlightError(f"cannot start the built-in vehicles: {err}") from None
            truth = vehicle.log_path
            truth_logs = [
                truth.with_name(f"{truth.stem}-{k}{truth.suffix}") for k in range(1, n + 1)
            ]
            fly_cmd._note(
                f"started {n} built-in vehicles in one process (pid {vehicle.proc.pid}, "
                f"speed {speed:g}, sysid 1..{n})"
            )
        for k in range(1, n + 1):
            log_k = fleet_log_path(base, k)
            if builtin:
                inst = Px4Instance(k - 1)
                url = f"udpin://127.0.0.1:{base_port + k - 1}"
                flights.append(
                    FleetFlight(
                        url,
                        flight_plans[k - 1],
                        log_k,
                        f"v{k}",
                        endpoint=endpoints[k - 1],
                        vehicle_description=(
                            f"built-in uavmission sim instance {inst.index} (sysid "
                            f"{inst.system_id}, child pid {vehicle.proc.pid}, speed {speed:g})"
                        ),
                        watchdog=vehicle.check_alive,
                        # N vehicles import, compile and start in one child on a busy machine.
                        startup_allowance_s=60.0 + 5.0 * n,
                    )
                )
            else:
                url = urls[k - 1]
                flights.append(
                    FleetFlight(
                        url,
                        flight_plans[k - 1],
                        log_k,
                        f"v{k}",
                        endpoint=open_endpoint(url),
                        vehicle_description=url,
                    )
                )
            fly_cmd._note(f"v{k}: flying {plan_paths[k - 1]} ({mode}) via {url}; log {log_k}")

        def phase(flight: FleetFlight, name: str) -> None:
            if not quiet:
                print(f"{flight.name}: {name}", file=sys.stderr, flush=True)

        results = fly_fleet(flights, opts, on_phase=phase)
    finally:
        if vehicle is not None:
            vehicle.stop()
    for res in results:
        print(f"== {res.flight.name} ({res.flight.vehicle_description})", flush=True)
        if res.summary is not None:
            fly_cmd._print_summary(res.summary)
        if res.error is not None and (res.summary is None or len(res.summary.lines()) <= 2):
            # Nothing flown (the summary is two lines): the error says what happened.
            print(f"outcome: {res.error}", flush=True)
    for res, truth_log in zip(results, truth_logs, strict=False):
        line = fly_cmd._ground_truth_line(truth_log)
        if line:
            print(f"{res.flight.name} {line}", flush=True)
    if summary_json is not None:
        _write_json(summary_json, results)
    done = sum(r.ok for r in results)
    print(f"fleet: {done} of {len(results)} flights completed", flush=True)
    failed = [r for r in results if not r.ok]
    if failed:
        what = "; ".join(f"{r.flight.name}: {r.error}" for r in failed)
        failure = FlightError(f"{len(failed)} of {len(results)} flights did not complete: {what}")
        failure.exit_code = max(r.exit_code for r in failed)
        raise failure


def _write_json(path: Path, results: list[Any]) -> None:
    docs = []
    for r in results:
        summary = None
        if r.summary is not None:
            summary = {
                k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                for k, v in dataclasses.asdict(r.summary).items()
            }
        docs.append(
            {
                "name": r.flight.name,
                "url": r.flight.url,
                "log": str(r.flight.log_path),
                "error": r.error,
                "summary": summary,
            }
        )
    try:
        path.write_text(json.dumps({"flights": docs}, indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        print(f"note: cannot write {path}: {err.strerror}", file=sys.stderr)
