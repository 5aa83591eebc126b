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

from sim.params import ParamTable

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


@dataclass(frozen=True, slots=True)
class PathLimits:
    """The kinematic limits of an auto-mode path (PX4 mc_pos_control / FlightTaskAuto).

    Horizontal speed ≤ ``xy_speed_m_s`` (the cruise speed, itself ≤ MPC_XY_VEL_MAX), climb ≤
    MPC_Z_VEL_MAX_UP, descent ≤ MPC_Z_VEL_MAX_DN, horizontal acceleration ≤ MPC_ACC_HOR,
    upward / downward acceleration ≤ MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX, |jerk| ≤ MPC_JERK_AUTO.
    """

    xy_speed_m_s: float
    z_up_m_s: float
    z_down_m_s: float
    xy_accel_m_s2: float
    z_accel_up_m_s2: float
    z_accel_down_m_s2: float
    jerk_m_s3: float = math.inf

    @classmethod
    def from_params(cls, params: ParamTable, speed_m_s: float | None = None) -> PathLimits:
        """The limits the parameters set, at ``speed_m_s`` (default MPC_XY_CRUISE) horizontally."""
        p = params.real
        cruise = p("MPC_XY_CRUISE") if speed_m_s is None else speed_m_s
        return cls(
            min(cruise, p("MPC_XY_VEL_MAX")),
            p("MPC_Z_VEL_MAX_UP"),
            p("MPC_Z_VEL_MAX_DN"),
            p("MPC_ACC_HOR"),
            p("MPC_ACC_UP_MAX"),
            p("MPC_ACC_DOWN_MAX"),
            p("MPC_JERK_AUTO"),
        )


def _divided(t: FloatArray, y: FloatArray, order: int) -> FloatArray:
    """``order`` ! × the divided differences of ``y`` over ``t``: a weighted mean of the
    ``order``-th derivative over each window (mean value theorem), so bounded by its maximum."""
    d = y
    for k in range(1, order + 1):
        d = (d[1:] - d[:-1]) / (t[k:] - t[:-k])[:, None] * k
    return d


def path_excess(path: SampledPath, limits: PathLimits) -> float:
    """The time stretch ``k ≥ 1`` that brings ``path`` within ``limits`` at every sample.

    Each limit is checked on the path's own velocity/acceleration arrays and on the divided
    differences of its positions (what the samples imply): speed scales as 1/k, acceleration
    as 1/k², jerk as 1/k³ when time is stretched by k.
    """
    t = path.t_s
    if t.shape[0] < 2:
        return 1.0
    p = path.position_ned_m
    vels = [path.velocity_ned_m_s, _divided(t, p, 1)]
    accs = [path.acceleration_ned_m_s2]
    if t.shape[0] >= 3:
        accs.append(_divided(t, p, 2))
    jerks = [_divided(t, path.acceleration_ned_m_s2, 1)]
    if t.shape[0] >= 4:
        jerks.append(_divided(t, p, 3))
    k = 1.0
    for v in vels:
        k = max(
            k,
            float(np.max(np.hypot(v[:, 0], v[:, 1]))) / limits.xy_speed_m_s,
            float(np.max(-v[:, 2])) / limits.z_up_m_s,
            float(np.max(v[:, 2])) / limits.z_down_m_s,
        )
    for a in accs:
        ra = max(
            float(np.max(np.hypot(a[:, 0], a[:, 1]))) / limits.xy_accel_m_s2,
            float(np.max(-a[:, 2])) / limits.z_accel_up_m_s2,
            float(np.max(a[:, 2])) / limits.z_accel_down_m_s2,
        )
        k = max(k, math.sqrt(max(ra, 0.0)))
    for j in jerks:
        rj = float(np.max(np.linalg.norm(j, axis=1))) / limits.jerk_m_s3
        k = max(k, rj ** (1.0 / 3.0))
    return k


def limit_path(path: SampledPath, limits: PathLimits) -> SampledPath:
    """``path`` slowed uniformly in time until it is within ``limits`` at every sample.

    A uniform time stretch keeps the geometry and the rest-to-rest ends; it is what keeps an
    injected generator (the optimal trajectory, whose peaks exceed its mean speed) inside the
    parameters' bounds, as PX4's trajectory generator is inside them by construction.
    """
    k = path_excess(path, limits)
    if not math.isfinite(k):
        raise ValueError("path has no finite time scaling within the limits")
    if k <= 1.0:
        return path
    k *= 1.0 + 1e-9  # strictly inside despite rounding
    return SampledPath(
        path.t_s * k,
        path.position_ned_m,
        path.velocity_ned_m_s / k,
        path.acceleration_ned_m_s2 / (k * k),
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


def _segment_profile(
    length_m: float, v_max: float, a_max: float, j_max: float = math.inf
) -> tuple[float, float, float]:
    """(V, T_ramp, T_total) of a rest-to-rest profile over ``length_m``.

    The ramps are smoothstep velocity curves v = V (3τ² − 2τ³): peak acceleration 1.5 V / T_ramp
    and peak jerk 6 V / T_ramp², so T_ramp = max(1.5 V / a_max, √(6 V / j_max)).
    """

    def ramp(v: float) -> float:
        return max(1.5 * v / a_max, math.sqrt(6.0 * v / j_max) if math.isfinite(j_max) else 0.0)

    v = v_max
    t_ramp = ramp(v)
    if v * t_ramp > length_m:  # too short to reach V: the two ramps meet
        v = math.sqrt(length_m * a_max / 1.5)
        if math.isfinite(j_max):
            v = min(v, (length_m / math.sqrt(6.0 / j_max)) ** (2.0 / 3.0))
        t_ramp = ramp(v)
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
    limits: PathLimits | None = None,
) -> SampledPath:
    """The default :class:`PathGenerator`: straight segments, each rest-to-rest.

    With ``limits`` each segment's speed, acceleration and jerk along it are the largest whose
    horizontal and vertical components stay within them (climb and descent, upward and
    downward acceleration separately, as PX4 limits them); ``cruise_speed_m_s`` caps the
    horizontal speed further. Without, the old form: ``accel_max_m_s2`` along the segment and
    ``vertical_speed_max_m_s`` both ways.
    """
    del start_velocity_ned_m_s  # paths start from near-rest (see PathGenerator)
    if limits is None:
        limits = PathLimits(
            cruise_speed_m_s,
            vertical_speed_max_m_s,
            vertical_speed_max_m_s,
            accel_max_m_s2,
            math.inf,
            math.inf,
        )
        along_accel_only = True
    else:
        along_accel_only = False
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
        uh, uz = float(np.hypot(u[0], u[1])), abs(float(u[2]))
        v_lim = cruise_speed_m_s
        if uh > 1e-9:
            v_lim = min(v_lim, limits.xy_speed_m_s / uh)
        if uz > 1e-9:
            v_lim = min(v_lim, (limits.z_up_m_s if u[2] < 0 else limits.z_down_m_s) / uz)
        if along_accel_only:
            a_lim = limits.xy_accel_m_s2
        else:
            # A rest-to-rest segment accelerates both ways along itself.
            a_lim = math.inf
            if uh > 1e-9:
                a_lim = limits.xy_accel_m_s2 / uh
            if uz > 1e-9:
                a_lim = min(a_lim, min(limits.z_accel_up_m_s2, limits.z_accel_down_m_s2) / uz)
        v, tr, total = _segment_profile(length, v_lim, a_lim, limits.jerk_m_s3)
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
