"""Smooth point-to-point paths for the auto modes, behind a narrow injectable interface.

The navigator asks a :class:`PathGenerator` for a path through a few waypoints and then samples
it on the vehicle's clock. ``sim`` must not depend on ``mission`` (the layers are
mission > sim > links), so the planner's trajectory generator is *injected* by the composition
root (``mission/commands/sim.py``) as a callable with this signature; ``sim`` ships its own
default, :func:`straight_line_path`: straight segments, each flown rest-to-rest with a
jerk-bounded velocity profile (smoothstep ramps, cruise in between), which is what PX4's
auto modes do at a stopping waypoint.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
#: Largest |coordinate| a path may have (100 km): beyond it a request is refused, not flown.
MAX_COORD_M = 1e5


@dataclass(frozen=True, slots=True)
class SampledPath:
    """A path sampled in time: ``t_s`` (K,) from 0, and (K, 3) NED arrays."""

    t_s: FloatArray
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    acceleration_ned_m_s2: FloatArray

    def __post_init__(self) -> None:
        k = self.t_s.shape[0]
        if k < 1 or any(
            a.shape != (k, 3)
            for a in (self.position_ned_m, self.velocity_ned_m_s, self.acceleration_ned_m_s2)
        ):
            raise ValueError("SampledPath arrays must be (K,) and (K, 3) with K >= 1")
        if not (np.all(np.isfinite(self.position_ned_m)) and np.all(np.diff(self.t_s) > 0)):
            raise ValueError("SampledPath must be finite with increasing times")

    @property
    def duration_s(self) -> float:
        """Time of the last sample."""
        return float(self.t_s[-1])

    def at(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration at ``t_s`` (linear interpolation; held at the end)."""
        t = self.t_s
        if t_s >= t[-1]:
            return self.position_ned_m[-1].copy(), np.zeros(3), np.zeros(3)
        if t_s <= t[0]:
            return (
                self.position_ned_m[0].copy(),
                self.velocity_ned_m_s[0].copy(),
                self.acceleration_ned_m_s2[0].copy(),
            )
        i = int(np.searchsorted(t, t_s, side="right")) - 1
        w = (t_s - t[i]) / (t[i + 1] - t[i])

        def lerp(a: FloatArray) -> FloatArray:
            return a[i] + w * (a[i + 1] - a[i])

        return (
            lerp(self.position_ned_m),
            lerp(self.velocity_ned_m_s),
            lerp(self.acceleration_ned_m_s2),
        )


class PathGenerator(Protocol):
    """Makes a path through ``waypoints_ned_m`` (N ≥ 2, the first = where the vehicle is).

    ``cruise_speed_m_s`` is the speed to keep between waypoints; ``start_velocity_ned_m_s`` the
    vehicle's velocity now (a generator may ignore it: the navigator only starts paths from
    near-rest). Raise ``ValueError`` for input it cannot handle; the navigator then falls back
    to :func:`straight_line_path`.
    """

    def __call__(
        self,
        waypoints_ned_m: FloatArray,
        cruise_speed_m_s: float,
        start_velocity_ned_m_s: FloatArray,
    ) -> SampledPath: ...


def _segment_profile(length_m: float, v_max: float, a_max: float) -> tuple[float, float, float]:
    """(V, T_ramp, T_total) of a rest-to-rest profile over ``length_m``.

    The ramps are smoothstep velocity curves v = V (3τ² − 2τ³) with peak acceleration
    1.5 V / T_ramp = a_max, so the jerk is bounded (6 V / T_ramp²).
    """
    v = v_max
    t_ramp = 1.5 * v / a_max
    if v * t_ramp > length_m:  # too short to reach V: triangular-like profile
        v = math.sqrt(length_m * a_max / 1.5)
        t_ramp = 1.5 * v / a_max
    t_cruise = (length_m - v * t_ramp) / v if v > 0 else 0.0
    return v, t_ramp, 2.0 * t_ramp + max(0.0, t_cruise)


def _distance_along(
    t: FloatArray, v: float, tr: float, total: float, length: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Distance, speed and acceleration along a segment at times ``t``."""
    s = np.empty_like(t)
    ds = np.empty_like(t)
    dds = np.empty_like(t)
    up = t < tr
    tau = t[up] / tr
    s[up] = v * tr * (tau**3 - 0.5 * tau**4)
    ds[up] = v * (3 * tau**2 - 2 * tau**3)
    dds[up] = v / tr * (6 * tau - 6 * tau**2)
    down = t > total - tr
    tau = (total - t[down]) / tr
    s[down] = length - v * tr * (tau**3 - 0.5 * tau**4)
    ds[down] = v * (3 * tau**2 - 2 * tau**3)
    dds[down] = -v / tr * (6 * tau - 6 * tau**2)
    mid = ~(up | down)
    s[mid] = 0.5 * v * tr + v * (t[mid] - tr)
    ds[mid] = v
    dds[mid] = 0.0
    return s, ds, dds


def straight_line_path(
    waypoints_ned_m: FloatArray,
    cruise_speed_m_s: float,
    start_velocity_ned_m_s: FloatArray | None = None,
    *,
    accel_max_m_s2: float = 2.5,
    vertical_speed_max_m_s: float = 1.5,
    dt_s: float = 0.02,
) -> SampledPath:
    """The default :class:`PathGenerator`: straight segments, each rest-to-rest.

    Each segment's speed is ``cruise_speed_m_s`` scaled down so that its vertical component
    stays within ``vertical_speed_max_m_s`` (PX4 limits climb and descent separately).
    """
    del start_velocity_ned_m_s  # paths start from near-rest (see PathGenerator)
    w = np.asarray(waypoints_ned_m, dtype=np.float64).reshape(-1, 3)
    if w.shape[0] < 2 or not np.all(np.isfinite(w)):
        raise ValueError("need at least two finite waypoints")
    if float(np.max(np.abs(w))) > MAX_COORD_M:
        raise ValueError(f"waypoints farther than {MAX_COORD_M:g} m from the origin")
    if not (math.isfinite(cruise_speed_m_s) and cruise_speed_m_s >= 0.1):
        raise ValueError("cruise speed must be at least 0.1 m/s")
    ts, ps, vs, accs = [np.zeros(1)], [w[:1]], [np.zeros((1, 3))], [np.zeros((1, 3))]
    t0 = 0.0
    for a, b in itertools.pairwise(w):
        d = b - a
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            continue
        u = d / length
        v_lim = cruise_speed_m_s
        if abs(u[2]) > 1e-9:
            v_lim = min(v_lim, vertical_speed_max_m_s / abs(u[2]))
        v, tr, total = _segment_profile(length, v_lim, accel_max_m_s2)
        n = max(2, math.ceil(total / dt_s))
        t = np.linspace(0.0, total, n + 1)[1:]
        s, ds, dds = _distance_along(t, v, tr, total, length)
        ts.append(t0 + t)
        ps.append(a + s[:, None] * u)
        vs.append(ds[:, None] * u)
        accs.append(dds[:, None] * u)
        t0 += total
    if len(ts) == 1:  # all waypoints coincide: a one-sample path
        return SampledPath(np.zeros(1), w[:1].copy(), np.zeros((1, 3)), np.zeros((1, 3)))
    return SampledPath(
        np.concatenate(ts), np.concatenate(ps), np.concatenate(vs), np.concatenate(accs)
    )
