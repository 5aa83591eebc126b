"""The planner's cost: F of eq. (1) predicted for the waypoints that are actually flown.

What is flown
-------------
The pipeline flies ``mission.traj.generate`` through the plan's *waypoints* (not through every
grid cell), with the generator's own time allocation (``mission.traj.timing``): each segment of
length d gets ``t(d)`` seconds (trapezoidal rest-to-rest profile, 2 sqrt(d/a) below
``v^2/a`` = 2 m, d/v + v/a above, at least ``min_segment_time_s``). F = integral of |thrust| dt
over the whole trajectory, with ``thrust = m (a - g e3) + c_d v`` (``costs.CostConfig``).

Thrust stays close to m g, so F is close to ``m g sum_i t(d_i)``: time, not the geometry,
dominates, and t(d) is concave with an overhead of ``v/a`` = 1 s per segment. That is why a
straight 1.5 m run costs 44.35 N s as three 0.5 m segments and 26.06 N s as one: **a path's F
depends on how many waypoints describe it**, and a cost charged per grid move cannot predict it.

The model
---------
``f(w_i, w_j)`` is the F of the generator's trajectory for the single segment w_i -> w_j flown
rest to rest, measured once on the generator over a table of lengths d (0.02..60 m) and
slopes s = dD/d (-1..1) and interpolated (bilinear in (d, s) on ``f / (m g t(d))``, which is
smooth where t(d) has its kink). The prediction for a waypoint sequence is

    F_pred(w_0 .. w_k) = sum_i f(w_i, w_i+1)                                   (eq. 1)

which is additive over segments, so exact search over waypoint sequences is a shortest-path
problem whose edges are straight segments (``mission.plan.anyangle``). Between segments the real
trajectory does not stop; that makes the flown F about 1 % lower than the sum (the sideways
acceleration needed at a waypoint passed at speed is smaller than a stop and a restart). The
bench (``bench/planner.py``) measures the prediction error on the final, verified trajectories
of held-out maps; the table itself comes from single segments only, none from a benchmark map.

Admissible bound: ``f(a, b) >= lower_bound(a, b) = m g t_cruise(|b - a|) - c_d dD`` with
``t_cruise(d) = d / v`` (no overhead), since every flown second costs at least the hover thrust
and drag work over a climb is c_d |dD|; the DQN's shaping uses it. ``f`` itself obeys the
triangle inequality on the table (tested), which makes ``f(v, goal)`` a consistent A* heuristic.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from mission.plan.costs import CostConfig, trajectory_cost
from mission.types import Waypoints

FloatArray = NDArray[np.float64]
DATA_DIR = Path(__file__).resolve().parents[1] / "data"
SEGMENT_FILE = DATA_DIR / "segment_costs.json"
#: Segment lengths (m) of the measured table: dense below the 2 m kink of t(d).
LENGTHS_M = (
    0.02, 0.1, 0.25, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.25, 2.5, 3.0, 3.5,
    4.0, 5.0, 6.0, 8.0, 10.0, 13.0, 16.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0,
)  # fmt: skip
#: Slopes s = dD / d of the table (NED: +1 straight down, -1 straight up).
SLOPES = (-1.0, -0.9, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 0.9, 1.0)


@dataclass(frozen=True, slots=True)
class SegmentCosts:
    """f(w_i, w_j) of eq. (1) for straight segments, measured on the generator (module doc).

    Attributes
    ----------
    lengths_m, slopes : table axes.
    ratio : (len(lengths), len(slopes)) measured f / (m g t(d)).
    mass_kg, gravity_m_s2, speed_m_s, accel_m_s2, min_segment_time_s, h_s : the generator's
        settings the table was measured with (t(d) is recomputed from them).
    drag_kg_s : linear drag c_d of the thrust.
    source : fingerprint of the generator and cost settings.
    """

    lengths_m: FloatArray
    slopes: FloatArray
    ratio: FloatArray
    mass_kg: float
    gravity_m_s2: float
    speed_m_s: float
    accel_m_s2: float
    min_segment_time_s: float
    h_s: float
    drag_kg_s: float
    source: str

    @property
    def params(self) -> tuple[Any, ...]:
        """The arrays and numbers the compiled kernels take (``segment_cost_kernel``)."""
        return (
            self.lengths_m,
            self.slopes,
            self.ratio,
            self.mass_kg * self.gravity_m_s2,
            self.speed_m_s,
            self.accel_m_s2,
            self.min_segment_time_s,
            self.h_s,
        )

    def segment(self, a_ned_m: FloatArray, b_ned_m: FloatArray) -> FloatArray:
        """f for segments a -> b; a, b (..., 3) (or (3,)), result (...,) in N s."""
        a = np.asarray(a_ned_m, dtype=np.float64)
        b = np.asarray(b_ned_m, dtype=np.float64)
        a2, b2 = np.broadcast_arrays(a, b)
        flat_a = np.ascontiguousarray(a2.reshape(-1, 3))
        flat_b = np.ascontiguousarray(b2.reshape(-1, 3))
        out = np.empty(len(flat_a))
        for i in range(len(flat_a)):
            out[i] = segment_cost_kernel(flat_a[i], flat_b[i], *self.params)
        return out.reshape(a2.shape[:-1])

    def path(self, points_ned_m: FloatArray) -> float:
        """F_pred of a waypoint sequence (k, 3): the sum of its segments' f (eq. 1)."""
        p = np.asarray(points_ned_m, dtype=np.float64)
        if len(p) < 2:
            return 0.0
        return float(self.segment(p[:-1], p[1:]).sum())

    def lower_bound(self, a_ned_m: FloatArray, b_ned_m: FloatArray) -> FloatArray:
        """A bound below f of any path a -> b (module doc), N s."""
        d = np.asarray(b_ned_m, dtype=np.float64) - np.asarray(a_ned_m, dtype=np.float64)
        length = np.linalg.norm(d, axis=-1)
        mg = self.mass_kg * self.gravity_m_s2
        return np.asarray(mg * length / self.speed_m_s - self.drag_kg_s * d[..., 2])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        doc = {k: v for k, v in asdict(self).items() if not isinstance(v, np.ndarray)}
        doc["lengths_m"] = self.lengths_m.tolist()
        doc["slopes"] = self.slopes.tolist()
        doc["ratio"] = self.ratio.tolist()
        return doc

    @staticmethod
    def from_dict(doc: dict[str, Any]) -> SegmentCosts:
        """Inverse of ``to_dict``."""
        arrays = {k: np.asarray(doc[k], dtype=np.float64) for k in ("lengths_m", "slopes", "ratio")}
        if arrays["ratio"].shape != (len(arrays["lengths_m"]), len(arrays["slopes"])):
            raise ValueError("segment cost table has inconsistent axes")
        names = set(SegmentCosts.__dataclass_fields__) - set(arrays)
        rest = {k: doc[k] for k in names}
        return SegmentCosts(**arrays, **rest)


@numba.njit(cache=True)
def allocated_time_kernel(d: float, v: float, a: float, t_min: float, h: float) -> float:
    """t(d) of ``mission.traj.timing`` rounded to the step h as the generator does."""
    if d >= v * v / a:
        t = d / v + v / a
    else:
        t = 2.0 * np.sqrt(max(d, 0.0) / a)
    t = max(t, t_min)
    return max(np.rint(t / h), 1.0) * h


@numba.njit(cache=True)
def segment_cost_kernel(
    pa: FloatArray,
    pb: FloatArray,
    lengths: FloatArray,
    slopes: FloatArray,
    ratio: FloatArray,
    mg: float,
    v: float,
    acc: float,
    t_min: float,
    h: float,
) -> float:
    """f(pa, pb) in N s (bilinear interpolation of the measured ratio; see the module doc)."""
    dn = pb[0] - pa[0]
    de = pb[1] - pa[1]
    dd = pb[2] - pa[2]
    d = np.sqrt(dn * dn + de * de + dd * dd)
    s = dd / d if d > 1e-12 else 0.0
    nl = lengths.shape[0]
    ns = slopes.shape[0]
    dc = min(max(d, lengths[0]), lengths[nl - 1])
    i = np.searchsorted(lengths, dc) - 1
    i = min(max(i, 0), nl - 2)
    j = np.searchsorted(slopes, s) - 1
    j = min(max(j, 0), ns - 2)
    u = (dc - lengths[i]) / (lengths[i + 1] - lengths[i])
    w = (s - slopes[j]) / (slopes[j + 1] - slopes[j])
    w = min(max(w, 0.0), 1.0)
    r = (
        (1 - u) * (1 - w) * ratio[i, j]
        + u * (1 - w) * ratio[i + 1, j]
        + (1 - u) * w * ratio[i, j + 1]
        + u * w * ratio[i + 1, j + 1]
    )
    return r * mg * allocated_time_kernel(d, v, acc, t_min, h)


def _fingerprint(traj_config: Any, cfg: CostConfig) -> str:
    try:
        tc = asdict(traj_config)
    except TypeError:
        tc = repr(traj_config)
    return json.dumps({"traj": tc, "cost": asdict(cfg)}, sort_keys=True, default=str)


def measure_segment_costs(traj_config: Any = None, cfg: CostConfig | None = None) -> SegmentCosts:
    """Measure the table on the generator: one rest-to-rest segment per (length, slope)."""
    from mission.traj import TrajConfig, generate

    tc = traj_config if traj_config is not None else TrajConfig()
    cfg = cfg or CostConfig()
    lengths = np.asarray(LENGTHS_M, dtype=np.float64)
    slopes = np.asarray(SLOPES, dtype=np.float64)
    ratio = np.empty((len(lengths), len(slopes)))
    mg = tc.mass_kg * tc.gravity_m_s2
    for i, d in enumerate(lengths):
        for j, s in enumerate(slopes):
            # Direction: horizontal part along N (the cost does not depend on heading).
            step = d * np.array([np.sqrt(max(0.0, 1.0 - s * s)), 0.0, s])
            traj = generate(Waypoints(np.vstack([np.zeros(3), step])), tc).trajectory
            t = allocated_time_kernel(
                float(d), tc.speed_m_s, tc.accel_m_s2, tc.min_segment_time_s, tc.h_s
            )
            ratio[i, j] = trajectory_cost(traj, cfg) / (mg * t)
    return SegmentCosts(
        lengths_m=lengths,
        slopes=slopes,
        ratio=ratio,
        mass_kg=float(tc.mass_kg),
        gravity_m_s2=float(tc.gravity_m_s2),
        speed_m_s=float(tc.speed_m_s),
        accel_m_s2=float(tc.accel_m_s2),
        min_segment_time_s=float(tc.min_segment_time_s),
        h_s=float(tc.h_s),
        drag_kg_s=float(cfg.drag_coefficient_kg_s),
        source=_fingerprint(tc, cfg),
    )


_CACHE: dict[str, SegmentCosts] = {}


def load_segment_costs(traj_config: Any = None) -> SegmentCosts:
    """The table for the generator's settings: memory, the shipped file, or measured now (~1 s).

    The shipped file is used only when its fingerprint equals the current settings', so a change
    of the generator's defaults (another objective, other weights) re-measures the table.
    """
    from mission.traj import TrajConfig

    tc = traj_config if traj_config is not None else TrajConfig()
    key = _fingerprint(tc, CostConfig())
    if key in _CACHE:
        return _CACHE[key]
    if SEGMENT_FILE.exists():
        doc = json.loads(SEGMENT_FILE.read_text(encoding="utf-8"))
        if doc.get("source") == key:
            _CACHE[key] = SegmentCosts.from_dict(doc)
            return _CACHE[key]
    _CACHE[key] = measure_segment_costs(tc)
    return _CACHE[key]


def save_segment_costs(costs: SegmentCosts, path: Path = SEGMENT_FILE) -> None:
    """Write the shipped table (``python -m mission.plan.flown`` re-measures and writes it)."""
    doc = {"format": "uavmission.segment_costs", "version": 1, **costs.to_dict()}
    path.write_text(json.dumps(doc) + "\n", encoding="utf-8")


if __name__ == "__main__":
    save_segment_costs(measure_segment_costs())
    print(f"wrote {SEGMENT_FILE}")
