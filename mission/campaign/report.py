"""``campaign report``: percentiles per condition, and PNG plots (CDFs, success vs wind)."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: (column, label, scale, percentiles) of the per-condition table.
METRICS = (
    ("tracking_rms_m", "tracking RMS [mm]", 1e3, (50, 95)),
    ("tracking_max_m", "tracking max [mm]", 1e3, (50, 95, 99)),
    ("min_clearance_m", "clearance [m]", 1.0, (1, 5, 50)),
    ("peak_thrust_n", "peak thrust [N]", 1.0, (50, 95)),
    ("energy_n2_s", "energy ∫f² [N² s]", 1.0, (50,)),
    ("flight_time_s", "flight time [s]", 1.0, (50,)),
)


@dataclass(frozen=True, slots=True)
class ConditionStats:
    """Summary of one condition's rows."""

    condition_id: int
    label: str
    n: int
    successes: int
    percentiles: dict[str, dict[int, float]]
    failure_reasons: dict[str, int]

    @property
    def success_rate(self) -> float:
        """Fraction of successful missions."""
        return self.successes / self.n if self.n else math.nan


def _col(table: Any, name: str) -> np.ndarray:
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


def _floats(table: Any, name: str) -> np.ndarray:
    vals = table.column(name).to_pylist()
    return np.array([math.nan if v is None else float(v) for v in vals])


def condition_stats(table: Any) -> list[ConditionStats]:
    """Per-condition counts, success, percentiles of ``METRICS`` (NaN rows left out)."""
    cid = _col(table, "condition_id")
    labels = table.column("condition").to_pylist()
    success = np.asarray(table.column("success").to_pylist(), dtype=bool)
    reasons = table.column("failure_reason").to_pylist()
    metrics = {m[0]: _floats(table, m[0]) for m in METRICS}
    out = []
    for c in sorted(set(cid.tolist())):
        sel = cid == c
        pct: dict[str, dict[int, float]] = {}
        for name, _, _, ps in METRICS:
            v = metrics[name][sel]
            v = v[np.isfinite(v)]
            pct[name] = {p: float(np.percentile(v, p)) if v.size else math.nan for p in ps}
        fails: dict[str, int] = {}
        for r, ok in zip(np.asarray(reasons, dtype=object)[sel], success[sel], strict=True):
            if not ok:
                key = _reason_kind(r)
                fails[key] = fails.get(key, 0) + 1
        first = int(np.flatnonzero(sel)[0])
        out.append(
            ConditionStats(int(c), labels[first], int(sel.sum()), int(success[sel].sum()), pct,
                           fails)
        )
    return out


def _reason_kind(reason: str | None) -> str:
    if not reason:
        return "unknown"
    head = reason.split(":")[0].split(" ")[0]
    return head


def print_report(table: Any, manifest: dict[str, Any]) -> list[ConditionStats]:
    """Print the per-condition table with rich; returns the stats."""
    from rich.console import Console
    from rich.table import Table

    stats = condition_stats(table)
    common, short = _short_labels([s.label for s in stats])
    console = Console(width=None if sys.stdout.isatty() else 200)
    done = table.num_rows
    console.print(
        f"campaign [bold]{manifest.get('name')}[/bold]: {done} of {manifest.get('n_missions')} "
        f"missions ({'complete' if manifest.get('complete') else 'incomplete'}), "
        f"seed {manifest.get('seed')}"
    )
    if common:
        console.print(f"common to every condition: {common}")
    t = Table(title="per condition (percentiles p<N>)")
    t.add_column("condition")
    t.add_column("n", justify="right")
    t.add_column("success", justify="right")
    for _, label, _, ps in METRICS:
        t.add_column(f"{label}\n" + " / ".join(f"p{p}" for p in ps), justify="right")
    t.add_column("failures")
    for s in stats:
        cells = []
        for name, _, scale, ps in METRICS:
            cells.append(" / ".join(_fmt(s.percentiles[name][p] * scale) for p in ps))
        fails = ", ".join(f"{k} {v}" for k, v in sorted(s.failure_reasons.items()))
        t.add_row(short[s.label], str(s.n), f"{100 * s.success_rate:.1f}%", *cells, fails or "-")
    console.print(t)
    return stats


def _short_labels(labels: list[str]) -> tuple[str, dict[str, str]]:
    """(tokens every label shares, label -> only the tokens that vary between conditions)."""
    tokens = [lab.split(" ") for lab in labels]
    shared = set.intersection(*(set(t) for t in tokens)) if tokens else set()
    common = " ".join(t for t in tokens[0] if t in shared) if tokens else ""
    short = {lab: " ".join(t for t in tok if t not in shared) or lab
             for lab, tok in zip(labels, tokens, strict=True)}
    return common, short


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "-"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def _group_labels(table: Any) -> list[str]:
    return [str(x) for x in table.column("condition").to_pylist()]


def write_plots(table: Any, out_dir: str | Path) -> list[Path]:
    """CDFs of tracking error and clearance per condition; success rate vs wind speed (PNGs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels = np.array(_group_labels(table), dtype=object)
    groups = list(dict.fromkeys(labels.tolist()))
    common, short = _short_labels(groups)
    suffix = f"\n{common}" if common else ""
    colours = plt.get_cmap("tab10" if len(groups) <= 10 else "tab20")
    written: list[Path] = []
    for col, title, scale, unit, fname in (
        ("tracking_rms_m", "Tracking error (RMS per mission)", 1e3, "mm", "cdf_tracking_rms.png"),
        ("tracking_max_m", "Tracking error (max per mission)", 1e3, "mm", "cdf_tracking_max.png"),
        ("min_clearance_m", "Minimum clearance of the flown path", 1.0, "m", "cdf_clearance.png"),
    ):
        vals = _floats(table, col)
        fig, ax = plt.subplots(figsize=(8, 4.8))
        for k, g in enumerate(groups):
            v = np.sort(vals[(labels == g) & np.isfinite(vals)]) * scale
            if v.size == 0:
                continue
            ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", color=colours(k % 20),
                    ls=("-", "--", ":")[(k // 20) % 3], label=f"{short[g]} (n={v.size})")
        if col == "min_clearance_m":
            ax.axvline(0.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel(f"{col} [{unit}]")
        ax.set_ylabel("fraction of missions ≤ x")
        ax.set_title(title + suffix, fontsize=10)
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        path = out / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    # Success rate against wind speed, one line per (everything else) with Wilson 95 % bands.
    wind = _floats(table, "wind_speed_m_s")
    success = np.asarray(table.column("success").to_pylist(), dtype=bool)
    rest = np.array(
        [_without_wind(g) for g in labels.tolist()], dtype=object
    )
    fig, ax = plt.subplots(figsize=(8, 4.8))
    lines = list(dict.fromkeys(rest.tolist()))
    rest_common, rest_short = _short_labels(lines)
    colours = plt.get_cmap("tab10" if len(lines) <= 10 else "tab20")
    span = float(np.nanmax(wind) - np.nanmin(wind)) or 1.0
    for k, g in enumerate(lines):
        sel = rest == g
        ws = np.unique(wind[sel])
        rates, lo, hi = [], [], []
        for w in ws:
            s = success[sel & (wind == w)]
            p, a, b = _wilson(int(s.sum()), int(s.size))
            rates.append(p)
            lo.append(p - a)
            hi.append(b - p)
        # A small sideways offset per line keeps equal rates (often 100 %) apart.
        dx = (k - (len(lines) - 1) / 2) * 0.012 * span
        ax.errorbar(ws + dx, np.array(rates) * 100, yerr=np.array([lo, hi]) * 100, marker="o",
                    capsize=3, color=colours(k % 20), label=rest_short[g])
    ax.set_xlabel("mean wind speed [m/s]")
    ax.set_ylabel("success [%] (95 % Wilson interval)")
    ax.set_ylim(-2, 102)
    ax.set_title("Success rate vs wind" + (f"\n{rest_common}" if rest_common else ""),
                 fontsize=10)
    ax.grid(True, alpha=0.4)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "success_vs_wind.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written


def _without_wind(label: str) -> str:
    return " ".join(p for p in label.split(" ") if not p.startswith("wind=")) or "all"


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float, float]:
    """(k / n, Wilson score interval low, high)."""
    if n == 0:
        return math.nan, math.nan, math.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return p, max(0.0, c - h), min(1.0, c + h)
