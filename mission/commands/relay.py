"""``uavmission relay``: a seeded impairment relay between two UDP peers (``links.impair``).

Put it between ``fly`` and any vehicle, e.g. the built-in one::

    uavmission relay --listen 127.0.0.1:14560 --to 127.0.0.1:14540 --loss 0.05 \\
        --delay 30ms --jitter 20ms --seed 1
    uavmission sim --udp 127.0.0.1:14560 --gcs none   # the vehicle talks to the relay
    uavmission fly plan.json --udp udpin://127.0.0.1:14540

Each impairment takes one value for both directions or ``TO/FROM`` (``to``: from the first
peer at ``--listen`` towards ``--to``; ``from``: the answers). Counters per direction are printed
on exit (Ctrl-C, SIGTERM or ``--duration``).
"""

from __future__ import annotations

import signal
import time
from typing import Annotated, Any

import typer

from mission.errors import InputError

__all__ = ["parse_pair", "register"]


def parse_pair(text: str, what: str, parse: Any) -> tuple[Any, Any]:
    """``"V"`` or ``"V_TO/V_FROM"`` -> (to, from) via ``parse`` (ValueError -> InputError)."""
    parts = text.split("/")
    if len(parts) not in (1, 2) or not all(p.strip() for p in parts):
        raise InputError(f"{what} takes VALUE or TO/FROM (e.g. 0.05 or 0.05/0.2), got {text!r}")
    try:
        vals = [parse(p) for p in parts]
    except ValueError as err:
        raise InputError(f"{what}: {err}") from None
    return (vals[0], vals[-1])


def _probability(what: str) -> Any:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise ValueError(f"must be a probability within 0..1, got {text!r}") from None
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"must be a probability within 0..1, got {text!r}")
        return v

    return parse


def register(app: typer.Typer) -> None:
    """Add ``relay`` to the root app."""

    @app.command("relay")
    def relay(
        to: Annotated[str, typer.Option("--to", help="HOST:PORT of the other peer (required).")],
        listen: Annotated[
            str, typer.Option("--listen", help="HOST:PORT to bind; the first peer talks here.")
        ] = "127.0.0.1:14560",
        loss: Annotated[str, typer.Option("--loss", help="Drop probability, V or TO/FROM.")] = "0",
        delay: Annotated[
            str, typer.Option("--delay", help="Fixed delay (30ms, 0.1s), V or TO/FROM.")
        ] = "0",
        jitter: Annotated[
            str,
            typer.Option("--jitter", help="Uniform ± jitter on the delay, V or TO/FROM."),
        ] = "0",
        duplicate: Annotated[
            str, typer.Option("--duplicate", help="Probability of a second copy, V or TO/FROM.")
        ] = "0",
        reorder: Annotated[
            str,
            typer.Option("--reorder", help="Probability of a swap with the next, V or TO/FROM."),
        ] = "0",
        blackout: Annotated[
            list[str] | None,
            typer.Option("--blackout", help="START+DURATION on the relay clock, e.g. 10+3 (rep.)."),
        ] = None,
        seed: Annotated[int, typer.Option("--seed", help="Seed of every decision.")] = 0,
        duration: Annotated[
            float | None, typer.Option("--duration", help="Stop after this many seconds.")
        ] = None,
    ) -> None:
        """Relay UDP between two peers with seeded loss, delay, jitter, duplicates, blackouts."""
        from links.impair import Impairment, ImpairmentRelay, parse_blackout, parse_duration

        losses = parse_pair(loss, "--loss", _probability("--loss"))
        delays = parse_pair(delay, "--delay", lambda t: parse_duration(t, "the delay"))
        jitters = parse_pair(jitter, "--jitter", lambda t: parse_duration(t, "the jitter"))
        dups = parse_pair(duplicate, "--duplicate", _probability("--duplicate"))
        reorders = parse_pair(reorder, "--reorder", _probability("--reorder"))
        try:
            windows = tuple(parse_blackout(b) for b in blackout or ())
        except ValueError as err:
            raise InputError(str(err)) from None
        if duration is not None and not duration > 0:
            raise InputError(f"--duration must be > 0 seconds, got {duration}")
        impair = {
            d: Impairment(
                loss=losses[i],
                delay_s=delays[i],
                jitter_s=jitters[i],
                duplicate=dups[i],
                reorder=reorders[i],
                blackouts=windows,
            )
            for i, d in enumerate(("to", "from"))
        }
        r = ImpairmentRelay(listen, to, impair, seed=seed)

        def _term(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, _term)
        host, port = r.listen_address
        typer.echo(f"relay {host}:{port} <-> {to} (seed {seed}); Ctrl-C to stop", err=True)
        r.start()
        try:
            end = None if duration is None else time.monotonic() + duration
            while end is None or time.monotonic() < end:
                time.sleep(0.1 if end is None else max(0.0, min(0.1, end - time.monotonic())))
        except KeyboardInterrupt:
            pass
        finally:
            r.stop()
            signal.signal(signal.SIGTERM, previous)
        for d, name in (("to", f"to {to}"), ("from", f"from {to}")):
            c = r.counters(d)  # type: ignore[arg-type]
            typer.echo(
                f"{name}: received {c.received} forwarded {c.forwarded} dropped {c.dropped}"
                f" (blackout {c.dropped_blackout}) duplicated {c.duplicated} delayed {c.delayed}"
                f" reordered {c.reordered} send errors {c.send_errors}"
            )
