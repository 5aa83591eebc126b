"""A reference sampled slower than the physics step: ``Vehicle.reference_period_s``.

The stream is reconstructed between samples as the built-in vehicle does it (constant-jerk
extrapolation, ``sim.navigator.extrapolate_pva``); the small steps left in R_d at each sample
spiked the one-step differenced Omega_d. Declaring the period filters them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from links.messages import Setpoint
from sim.errors import SimError
from sim.navigator import extrapolate_pva
from sim.vehicle import Vehicle

W = 2 * np.pi / 6  # the figure-8 of test_sim_vehicle (up to 1.6 m/s, 3.3 m/s^2)


def figure8(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s1, c1, s2, c2 = math.sin(W * t), math.cos(W * t), math.sin(2 * W * t), math.cos(2 * W * t)
    p = np.array([1.5 * s1, 0.75 * s2, -1.5 + 0.2 * s1])
    v = np.array([1.5 * W * c1, 1.5 * W * c2, 0.2 * W * c1])
    a = np.array([-1.5 * W * W * s1, -3.0 * W * W * s2, -0.2 * W * W * s1])
    return p, v, a


def sampled_error(stream_hz: float, declare_period: bool, T: float = 12.0) -> float:
    """RMS error over the second half of the figure-8 fed as a ``stream_hz`` sampled stream."""
    veh = Vehicle("x500", rate_hz=500.0, position_ned_m=figure8(0.0)[0])
    if declare_period:
        veh.reference_period_s = 1.0 / stream_hz
    h, every = veh.dt_s, round(500.0 / stream_hz)
    jerk, last = np.zeros(3), None
    errs = []
    for k in range(round(T / h)):
        t = k * h
        if k % every == 0:
            p, v, a = figure8(t)
            if last is not None:
                jerk = (a - last[3]) / (t - last[0])
            last = (t, p, v, a)
        t0, p, v, a = last
        p, v, a = extrapolate_pva(p, v, a, jerk, t - t0, 1.5 / stream_hz)
        s = veh.step(Setpoint(t, p, v, a, 0.0))
        if t >= T / 2:
            errs.append(float(np.linalg.norm(s.position_ned_m - figure8(t + h)[0])))
    return float(np.sqrt(np.mean(np.square(errs))))


@pytest.mark.parametrize("stream_hz", [50.0, 20.0])
def test_declared_period_filters_the_rate_spikes(stream_hz: float) -> None:
    plain = sampled_error(stream_hz, declare_period=False)
    filtered = sampled_error(stream_hz, declare_period=True)
    # Measured: 50 Hz 32 -> 1.6 mm, 20 Hz 18 -> 5.2 mm (offline, every step: 1.1 mm).
    assert filtered < 0.4 * plain, (plain, filtered)
    assert filtered < (4e-3 if stream_hz == 50.0 else 1e-2), (plain, filtered)


def test_reference_period_property() -> None:
    veh = Vehicle("x500", rate_hz=500.0)
    assert veh.reference_period_s == 0.0
    veh.reference_period_s = 0.02
    assert veh.reference_period_s == pytest.approx(0.02)
    veh.reference_period_s = 0.0001  # faster than the step: clipped to w h = 0.5
    assert veh.reference_period_s == pytest.approx(2.0 * veh.dt_s)
    for bad in (-0.01, math.nan, math.inf):
        with pytest.raises(SimError):
            veh.reference_period_s = bad
    veh.reference_period_s = 0.0
    assert veh.reference_period_s == 0.0
