"""Move costs f(w_i, w_j) of eq. (1), measured on trajectories from the project's generator.

What a cost is
--------------
This per-move table is the *previous* planner's cost, kept as the baseline of
``bench/planner.py`` (and for ``astar.astar``); the planners now use ``mission.plan.flown``.
Each 0.5 m grid move is charged as if flown on its own, rest to rest, so it does **not**
predict the F of the pruned waypoints that are actually flown: the generator allocates time
per segment, and a straight 1.5 m run costs 44.35 N s as three segments and 26.06 N s as one.
The paper's f(w_i, w_j) is the average thrust of a segment; we charge the segment's thrust
*impulse* ``f = integral of |thrust| dt`` (N s), the average thrust times the segment duration.
``segment_costs`` and ``trajectory_cost`` (F of a generated trajectory) are what every
measurement of F in the project uses.

The thrust is what the rotors must produce along the generated trajectory, including linear rotor
drag: ``T = m (a - g e3) + c_d v`` (NED, eq. 4 with a drag term). Without drag, a climb and the
same descent are time reversals of each other and have identical thrust profiles; the drag term
is what makes climbing cost more than descending (drag adds to gravity going up and helps going
down). Turns cost more than straight flight because the generator must accelerate sideways.

How it is cached
----------------
The cost of a grid move depends on the move and on the move before it (turns), so the table is
``C[p, a]`` for the 26 moves ``a`` and the 27 predecessors ``p`` (26 moves + "none" at the start):

* ``S[a]``: the cost of a straight chain of 8 moves ``a`` (9 waypoints, rest to rest) divided
  by 8 (cruise cost of one move; whole chains because the generator's speed oscillates from
  segment to segment, so a single segment's cost depends on its phase);
* ``T[p, a]``: the cost of a chain of 4 moves ``p`` then 4 moves ``a``, minus ``4 S[p] + 4 S[a]``
  (the mean of the two straight 8-move chains, so chain-end effects cancel), clipped at 0
  (extra cost of turning from ``p`` into ``a``); ``T[none, a] = 0`` because every
  plan starts and ends at rest, whatever its first move;
* ``C[p, a] = S[a] + T[p, a]``.

That is 26 + 26 * 25 generator calls (about a second) for one resolution; the table is stored in
``mission/data/move_costs.json`` with the generator settings it was measured with, and rebuilt
(``build_move_costs``) when those change. Planning then only adds table entries.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.maps.grid import MOVES, N_MOVES
from mission.types import Trajectory, Waypoints

FloatArray = NDArray[np.float64]

#: Predecessor index meaning "no previous move" (the first move of a plan).
NO_MOVE = N_MOVES
DATA_DIR = Path(__file__).resolve().parents[1] / "data"
COST_FILE = DATA_DIR / "move_costs.json"


@dataclass(frozen=True, slots=True)
class CostConfig:
    """How thrust is charged on a generated trajectory."""

    drag_coefficient_kg_s: float = 0.25
    """linear rotor drag c_d (N per m/s); 0.2-0.4 kg/s is typical of 1-2 kg multirotors"""


@dataclass(frozen=True, slots=True)
class MoveCosts:
    """The per-move cost table for one grid resolution.

    Attributes
    ----------
    table : (27, 26) cost C[p, a] in N s of move ``a`` after move ``p`` (row 26: first move).
    straight : (26,) S[a], the cruise cost of each move.
    resolution_m : grid resolution the table was measured at.
    source : a description of the generator and its settings.
    """

    table: FloatArray
    straight: FloatArray
    resolution_m: float
    source: str

    @property
    def min_cost_per_cell(self) -> float:
        """Lower bound of cost per cell of path length (for the A* heuristic)."""
        lengths = np.linalg.norm(MOVES, axis=1)
        return float(np.min(self.table / lengths[None, :]))

    def path_cost(self, moves: list[int] | NDArray[np.int64]) -> float:
        """F of a grid path given as its sequence of move indices."""
        total = 0.0
        prev = NO_MOVE
        for a in moves:
            total += float(self.table[prev, int(a)])
            prev = int(a)
        return total

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "resolution_m": self.resolution_m,
            "source": self.source,
            "moves": MOVES.tolist(),
            "straight": self.straight.tolist(),
            "table": self.table.tolist(),
        }

    @staticmethod
    def from_dict(doc: dict[str, Any]) -> MoveCosts:
        """Inverse of ``to_dict``."""
        if doc.get("moves") != MOVES.tolist():
            raise ValueError("cost table was built for another move set")
        table = np.asarray(doc["table"], dtype=np.float64)
        if table.shape != (N_MOVES + 1, N_MOVES):
            raise ValueError(f"cost table has shape {table.shape}, expected (27, 26)")
        return MoveCosts(
            table=table,
            straight=np.asarray(doc["straight"], dtype=np.float64),
            resolution_m=float(doc["resolution_m"]),
            source=str(doc["source"]),
        )


def thrust_with_drag_newton(traj: Trajectory, cfg: CostConfig) -> FloatArray:
    """Rotor thrust magnitude (K,) along a generated trajectory, with linear drag (module doc)."""
    e3 = np.array([0.0, 0.0, 1.0])
    force = traj.mass_kg * (traj.acceleration_ned_m_s2 - traj.gravity_m_s2 * e3)
    force = force + cfg.drag_coefficient_kg_s * traj.velocity_ned_m_s
    return np.asarray(np.linalg.norm(force, axis=1), dtype=np.float64)


def segment_costs(traj: Trajectory, cfg: CostConfig | None = None) -> tuple[FloatArray, FloatArray]:
    """Thrust impulse (N s) and average thrust (N) of each segment between waypoints.

    Segments are delimited by ``traj.waypoint_indices`` (the sample index at which each waypoint
    is due); the integral is the trapezoidal rule at the generator's step h.
    """
    cfg = cfg or CostConfig()
    thrust = thrust_with_drag_newton(traj, cfg)
    idx = np.asarray(traj.waypoint_indices, dtype=np.int64)
    if idx.size == 0 or idx[0] != 0:
        idx = np.concatenate([[0], idx])
    impulse = []
    mean = []
    for i0, i1 in itertools.pairwise(idx):
        if i1 <= i0:
            impulse.append(0.0)
            mean.append(float(thrust[i0]))
            continue
        t = traj.t_s[i0 : i1 + 1]
        y = thrust[i0 : i1 + 1]
        j = float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))
        impulse.append(j)
        mean.append(j / float(t[-1] - t[0]))
    return np.asarray(impulse), np.asarray(mean)


def trajectory_cost(traj: Trajectory, cfg: CostConfig | None = None) -> float:
    """F of eq. (1) for a generated trajectory: the sum of its segment costs (N s)."""
    impulse, _ = segment_costs(traj, cfg)
    return float(impulse.sum())


def _generate(points_ned_m: FloatArray, traj_config: Any) -> Trajectory:
    from mission.traj import generate  # the trajectory room; imported late (it is heavy)

    return generate(Waypoints(position_ned_m=points_ned_m), traj_config).trajectory


def _default_traj_config() -> Any:
    from mission.traj import TrajConfig

    return TrajConfig()


def _config_fingerprint(traj_config: Any, cfg: CostConfig) -> str:
    try:
        tc = asdict(traj_config)
    except TypeError:
        tc = repr(traj_config)
    return json.dumps({"traj": tc, "cost": asdict(cfg)}, sort_keys=True, default=str)


def build_move_costs(
    resolution_m: float, traj_config: Any = None, cfg: CostConfig | None = None
) -> MoveCosts:
    """Measure the cost table with the trajectory generator (see the module docstring)."""
    cfg = cfg or CostConfig()
    traj_config = traj_config if traj_config is not None else _default_traj_config()
    origin = np.zeros(3)

    def chain_cost(steps: list[NDArray[np.int64]]) -> float:
        pts = np.vstack([origin, np.cumsum(np.asarray(steps) * resolution_m, axis=0)])
        impulse, _ = segment_costs(_generate(pts, traj_config), cfg)
        return float(impulse.sum())

    # Whole-chain totals, not single segments: the generator's speed oscillates from segment to
    # segment along a chain (waypoints are hit at fixed times), so one segment's impulse depends
    # on its phase; the chain total (rest to rest) does not.
    chain8 = np.array([chain_cost([MOVES[a]] * 8) for a in range(N_MOVES)])
    straight = chain8 / 8.0
    table = np.tile(straight, (N_MOVES + 1, 1))
    for p in range(N_MOVES):
        for a in range(N_MOVES):
            if a == p:
                continue
            total = chain_cost([MOVES[p]] * 4 + [MOVES[a]] * 4)
            extra = total - 0.5 * (chain8[p] + chain8[a])
            table[p, a] = straight[a] + max(0.0, extra)
    return MoveCosts(
        table=table,
        straight=straight,
        resolution_m=resolution_m,
        source=_config_fingerprint(traj_config, cfg),
    )


_CACHE: dict[float, MoveCosts] = {}


def load_move_costs(resolution_m: float = 0.5) -> MoveCosts:
    """The cost table for a resolution: from memory, the shipped file, or measured now."""
    key = round(float(resolution_m), 6)
    if key in _CACHE:
        return _CACHE[key]
    if COST_FILE.exists():
        doc = json.loads(COST_FILE.read_text(encoding="utf-8"))
        current = _config_fingerprint(_default_traj_config(), CostConfig())
        for entry in doc.get("tables", []):
            # A table measured with other generator settings is stale: measure it again.
            if abs(float(entry["resolution_m"]) - key) < 1e-9 and entry.get("source") == current:
                _CACHE[key] = MoveCosts.from_dict(entry)
                return _CACHE[key]
    _CACHE[key] = build_move_costs(key)
    return _CACHE[key]


def save_move_costs(tables: list[MoveCosts], path: Path = COST_FILE) -> None:
    """Write cost tables (one per resolution) to the shipped cache file."""
    doc = {"format": "uavmission.move_costs", "version": 1, "tables": [t.to_dict() for t in tables]}
    path.write_text(json.dumps(doc) + "\n", encoding="utf-8")
