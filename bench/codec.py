"""Benchmark of MAVLink decoding: ``links.codec.MavlinkCodec`` against pymavlink's bare parser.

Run: ``.venv/bin/python bench/codec.py`` (a few seconds; ``--smoke`` for CI, figures moot).
``--root DIR`` imports ``links`` from another checkout (e.g. ``--root /work/main``) so the same
run can be repeated on the code before a change.

Rows (CPU time, best of ``--repeats``):

1. **datagrams** -- ``MavlinkCodec.decode`` of one datagram per frame (what both ends do on
   UDP). Baseline: pymavlink's ``MAVLink.parse_buffer`` on the same datagrams (no resync on a
   bad frame, no counting), measured in the same run.
2. **stream** -- ``MavlinkCodec.decode_stream`` of the same frames as one byte stream cut into
   64-byte chunks (a serial port). Same baseline.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        fn()
        best = min(best, time.process_time() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny run for CI (figures moot)")
    ap.add_argument("--frames", type=int, default=3000, help="frames per pass")
    ap.add_argument("--repeats", type=int, default=10, help="passes; the best counts")
    ap.add_argument("--root", type=Path, default=REPO, help="checkout whose links/ to import")
    args = ap.parse_args()
    # Run as a script, bench/ is sys.path[0]; the chosen checkout goes first.
    here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]
    sys.path.insert(0, str(args.root.resolve()))
    from pymavlink.dialects.v20 import common as mavlink
    from rich.console import Console
    from rich.table import Table

    from links.codec import MavlinkCodec

    n = 60 if args.smoke else args.frames
    repeats = 1 if args.smoke else args.repeats
    tx = MavlinkCodec(1, 1)
    m = tx.mav
    frames = [
        tx.encode(
            m.local_position_ned_encode(i, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
            if i % 3
            else m.heartbeat_encode(2, 12, 129, 393216, 4)
        )
        for i in range(n)
    ]
    stream = b"".join(frames)
    chunks = [stream[k : k + 64] for k in range(0, len(stream), 64)]

    rx = MavlinkCodec(245, 190)
    t_dgram = _best(lambda: [rx.decode(f) for f in frames], repeats)
    has_stream = hasattr(rx, "decode_stream")
    t_stream = _best(lambda: [rx.decode_stream(c) for c in chunks], repeats) if has_stream else None

    def bare() -> None:
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        for f in frames:
            p.parse_buffer(f)

    def bare_stream() -> None:
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        for c in chunks:
            p.parse_buffer(c)

    t_bare = _best(bare, repeats)
    t_bare_stream = _best(bare_stream, repeats)
    got = sum(len(rx.decode(f)) for f in frames)
    assert got == n, f"decoded {got} of {n} frames"

    con = Console(width=110)
    con.print(f"links from {args.root.resolve()}; {n} frames, best of {repeats}")
    t = Table("decoder", "us per frame (CPU)", "ratio vs pymavlink parse_buffer")
    t.add_row(
        "MavlinkCodec.decode (datagrams)", f"{t_dgram / n * 1e6:.2f}", f"{t_dgram / t_bare:.2f}x"
    )
    t.add_row("baseline: pymavlink parse_buffer (datagrams)", f"{t_bare / n * 1e6:.2f}", "1.00x")
    if t_stream is not None:
        t.add_row(
            "MavlinkCodec.decode_stream (64-byte chunks)",
            f"{t_stream / n * 1e6:.2f}",
            f"{t_stream / t_bare_stream:.2f}x",
        )
        t.add_row(
            "baseline: pymavlink parse_buffer (64-byte chunks)",
            f"{t_bare_stream / n * 1e6:.2f}",
            "1.00x",
        )
    else:
        t.add_row("MavlinkCodec.decode_stream", "not in this checkout", "")
    con.print(t)


if __name__ == "__main__":
    main()
