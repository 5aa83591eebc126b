"""Time allocation: waypoint arrival times from segment lengths (used when times are absent).

Each segment is flown rest-to-rest in the allocation model with a trapezoidal speed profile
(accelerate at ``a_max``, cruise at ``v_max``, decelerate), which gives the classical time::

    t(d) = d / v_max + v_max / a_max        if d >= v_max^2 / a_max   (reaches cruise)
    t(d) = 2 sqrt(d / a_max)                otherwise                 (triangular profile)

and at least ``min_segment_time_s`` so that repeated waypoints and zero-length segments get a
finite, positive time instead of a zero-length segment (which would demand infinite snap).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def segment_time_s(
    length_m: FloatArray, speed_m_s: float, accel_m_s2: float, min_segment_time_s: float
) -> FloatArray:
    """Trapezoidal-profile time of each segment length (see module docstring)."""
    d = np.asarray(length_m, dtype=np.float64)
    v, a = float(speed_m_s), float(accel_m_s2)
    if np.isinf(a):
        t = d / v
    else:
        d_cruise = v * v / a
        t = np.where(d >= d_cruise, d / v + v / a, 2.0 * np.sqrt(np.maximum(d, 0.0) / a))
    return np.maximum(t, float(min_segment_time_s))


def allocate_times(
    positions_ned_m: FloatArray,
    speed_m_s: float,
    accel_m_s2: float,
    min_segment_time_s: float,
    start_position_ned_m: FloatArray | None = None,
) -> FloatArray:
    """Arrival time of each waypoint, the first at ``t = 0`` when the vehicle starts on it.

    Parameters
    ----------
    positions_ned_m : (k, 3) waypoints.
    speed_m_s, accel_m_s2 : allocation limits (``accel`` may be ``inf``: constant speed).
    min_segment_time_s : lower bound of every segment time.
    start_position_ned_m : where the vehicle is at ``t = 0``; ``None`` means on waypoint 1.
        When it differs from waypoint 1 (by more than 1 mm) the first waypoint gets the
        allocated time of the leg from the start to it.

    Returns
    -------
    (k,) non-decreasing times, strictly increasing after the first.
    """
    p = np.asarray(positions_ned_m, dtype=np.float64)
    lengths = np.linalg.norm(np.diff(p, axis=0), axis=1)
    seg = segment_time_s(lengths, speed_m_s, accel_m_s2, min_segment_time_s)
    t0 = 0.0
    if start_position_ned_m is not None:
        lead = float(np.linalg.norm(p[0] - np.asarray(start_position_ned_m, dtype=np.float64)))
        if lead > 1e-3:
            lead_t = segment_time_s(np.array([lead]), speed_m_s, accel_m_s2, min_segment_time_s)
            t0 = float(lead_t[0])
    return t0 + np.concatenate(([0.0], np.cumsum(seg)))
