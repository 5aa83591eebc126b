"""A campaign's results directory: Parquet part-files, a row journal and a manifest.

Layout of ``OUT/``::

    manifest.json          format, campaign name, fingerprint, mission count, columns, complete
    campaign.toml          copy of the campaign file the rows came from
    part-000000.parquet    one file per flushed batch (row group = batch), written atomically
    journal.jsonl          rows finished since the last part-file, one JSON line each

Every finished mission is appended to the journal at once (one ``write`` each, so it survives the
process being killed; a torn last line is ignored), and every ``batch_rows`` rows or
``batch_seconds`` the journal becomes a new part-file (``.tmp`` then an atomic rename) and starts
empty. Opening a directory again compacts any journal rows that are not yet in a part-file, so
an interrupted campaign resumes with every written row kept and runs only missing indices.
Rows are deduplicated by ``index`` on reading (a crash between the rename and the journal reset
leaves a row in both).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from pathlib import Path
from typing import Any

from mission.campaign.config import Campaign, CampaignError

FORMAT = "uavmission.campaign"
VERSION = 1

#: Column -> Arrow type name; the row dicts of ``mission.campaign.runner`` have exactly these keys.
COLUMNS: dict[str, str] = {
    "index": "int64",
    "condition_id": "int64",
    "condition": "string",
    "repetition": "int64",
    "campaign_seed": "int64",
    "mode": "string",
    "map": "string",
    "map_kind": "string",
    "map_seed": "int64",
    "map_size": "int64",
    "map_density": "float64",
    "planner": "string",
    "planner_used": "string",
    "fallback_reason": "string",
    "objective": "string",
    "speed_m_s": "float64",
    "airframe": "string",
    "rate_hz": "float64",
    "wind_speed_m_s": "float64",
    "wind_direction_deg": "float64",
    "wind_n_m_s": "float64",
    "wind_e_m_s": "float64",
    "gust_std_m_s": "float64",
    "gust_time_constant_s": "float64",
    "position_noise_std_m": "float64",
    "velocity_noise_std_m_s": "float64",
    "vehicle_seed": "int64",
    "noise_seed": "int64",
    "start_n_m": "float64",
    "start_e_m": "float64",
    "start_d_m": "float64",
    "goal_n_m": "float64",
    "goal_e_m": "float64",
    "goal_d_m": "float64",
    "n_waypoints": "int64",
    "success": "bool",
    "failure_reason": "string",
    "failsafe_events": "int64",
    "failsafe_kinds": "string",
    "min_clearance_m": "float64",
    "min_obstacle_distance_m": "float64",
    "min_wall_distance_m": "float64",
    "nearest_geometry": "string",
    "tracking_rms_m": "float64",
    "tracking_max_m": "float64",
    "final_error_m": "float64",
    "peak_thrust_n": "float64",
    "planned_peak_thrust_n": "float64",
    "energy_n2_s": "float64",
    "impulse_n_s": "float64",
    "flight_time_s": "float64",
    "plan_time_s": "float64",
    "generate_time_s": "float64",
    "simulate_time_s": "float64",
    "mission_time_s": "float64",
    "mission_cpu_s": "float64",
    "worker": "string",
    "node_id": "string",
}


def schema() -> Any:
    """The Arrow schema of a campaign's rows."""
    import pyarrow as pa

    return pa.schema([(name, pa.type_for_alias(typ)) for name, typ in COLUMNS.items()])


def rows_to_table(rows: list[dict[str, Any]]) -> Any:
    """Rows (dicts with exactly ``COLUMNS``) -> an Arrow table of the campaign schema."""
    import pyarrow as pa

    return pa.Table.from_pylist(rows, schema=schema())


class ResultStore:
    """Writer of one results directory (one writer at a time: an exclusive lock is held)."""

    def __init__(
        self,
        out_dir: Path,
        campaign: Campaign,
        batch_rows: int = 200,
        batch_seconds: float = 5.0,
    ) -> None:
        self.dir = Path(out_dir)
        self.campaign = campaign
        self.batch_rows = batch_rows
        self.batch_seconds = batch_seconds
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.dir / ".lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            raise CampaignError(
                f"{self.dir} is in use by another `uavmission campaign run`; wait or pick --out"
            ) from None
        self._check_manifest()
        self.done: set[int] = set()
        self._pending: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        self._next_part = 0
        self._recover()
        self._journal = open(self.dir / "journal.jsonl", "a", encoding="utf-8")

    # ---- opening ----
    def _check_manifest(self) -> None:
        path = self.dir / "manifest.json"
        fp = self.campaign.fingerprint()
        if path.exists():
            try:
                man = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                raise CampaignError(
                    f"{path} is unreadable; remove the directory or pick --out"
                ) from None
            if man.get("format") != FORMAT:
                raise CampaignError(f"{self.dir} is not a campaign results directory; pick --out")
            if man.get("fingerprint") != fp:
                raise CampaignError(
                    f"{self.dir} holds results of a different campaign ({man.get('name')!r}, "
                    "other settings); resume with the same file or pick another --out"
                )
            return
        self._write_manifest(complete=False)

    def _write_manifest(self, complete: bool) -> None:
        c = self.campaign
        man = {
            "format": FORMAT,
            "version": VERSION,
            "name": c.name,
            "fingerprint": c.fingerprint(),
            "seed": c.seed,
            "n_conditions": len(c.conditions),
            "repetitions": c.repetitions,
            "n_missions": c.n_missions,
            "columns": COLUMNS,
            "complete": complete,
        }
        tmp = self.dir / "manifest.json.tmp"
        tmp.write_text(json.dumps(man, indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, self.dir / "manifest.json")
        if c.source and Path(c.source).is_file() and not (self.dir / "campaign.toml").exists():
            (self.dir / "campaign.toml").write_text(
                Path(c.source).read_text(encoding="utf-8"), encoding="utf-8"
            )

    def _recover(self) -> None:
        import pyarrow.parquet as pq

        for tmp in self.dir.glob("*.tmp"):
            tmp.unlink()  # a part-file whose rename never happened: its rows are in the journal
        parts = sorted(self.dir.glob("part-*.parquet"))
        for p in parts:
            idx = pq.read_table(p, columns=["index"]).column("index").to_pylist()
            self.done.update(int(i) for i in idx)
        if parts:
            self._next_part = int(parts[-1].stem.split("-")[1]) + 1
        orphans = [r for r in read_journal(self.dir) if r["index"] not in self.done]
        if orphans:
            self._pending = orphans
            self.done.update(r["index"] for r in orphans)
            self._write_part()
        with contextlib.suppress(FileNotFoundError):
            os.truncate(self.dir / "journal.jsonl", 0)

    # ---- writing ----
    def add(self, row: dict[str, Any]) -> None:
        """Record one finished mission (journal now, part-file when the batch is full)."""
        if row["index"] in self.done:
            return
        self._journal.write(json.dumps(row, allow_nan=True) + "\n")
        self._journal.flush()  # one write(2) per row: survives SIGKILL of this process
        self.done.add(int(row["index"]))
        self._pending.append(row)
        if (
            len(self._pending) >= self.batch_rows
            or time.monotonic() - self._last_flush >= self.batch_seconds
        ):
            self.flush()

    def flush(self) -> None:
        """Turn the pending rows into a part-file and empty the journal."""
        if self._pending:
            self._write_part()
            self._journal.truncate(0)
            self._journal.seek(0)
        self._last_flush = time.monotonic()

    def _write_part(self) -> None:
        import pyarrow.parquet as pq

        rows = sorted(self._pending, key=lambda r: r["index"])
        name = self.dir / f"part-{self._next_part:06d}.parquet"
        tmp = name.with_suffix(".parquet.tmp")
        pq.write_table(rows_to_table(rows), tmp, row_group_size=len(rows))
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, name)
        self._next_part += 1
        self._pending = []

    def close(self, complete: bool = False) -> None:
        """Flush, mark the manifest complete if every mission is in, release the lock."""
        self.flush()
        self._journal.close()
        self._write_manifest(complete=complete)
        self._lock.close()


def read_journal(out_dir: Path) -> list[dict[str, Any]]:
    """Rows of ``journal.jsonl`` (a torn last line from a killed writer is skipped)."""
    path = Path(out_dir) / "journal.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and set(row) == set(COLUMNS):
            rows.append(row)
    return rows


def load_results(out_dir: str | Path) -> Any:
    """All rows of a results directory (part-files + journal) as one Arrow table, by index."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    d = Path(out_dir)
    if not (d / "manifest.json").is_file():
        raise CampaignError(f"{d} is not a campaign results directory (no manifest.json)")
    tables = [pq.read_table(p, schema=schema()) for p in sorted(d.glob("part-*.parquet"))]
    journal = read_journal(d)
    if journal:
        tables.append(rows_to_table(journal))
    if not tables:
        return rows_to_table([])
    table = pa.concat_tables(tables)
    table = table.take(pc.sort_indices(table, [("index", "ascending")]))
    idx = table.column("index").to_numpy()
    if len(idx) > 1:
        import numpy as np

        keep = np.concatenate([[True], idx[1:] != idx[:-1]])
        table = table.filter(pa.array(keep))
    return table


def read_manifest(out_dir: str | Path) -> dict[str, Any]:
    """The manifest of a results directory."""
    p = Path(out_dir) / "manifest.json"
    try:
        return dict(json.loads(p.read_text(encoding="utf-8")))
    except (OSError, json.JSONDecodeError):
        raise CampaignError(f"{Path(out_dir)} is not a campaign results directory") from None
