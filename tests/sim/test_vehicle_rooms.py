"""The vehicle's rooms on their own: failures that are counted, not swallowed; pure emitters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from links.codec import MavlinkCodec
from sim.autopilot import Autopilot, AutopilotConfig
from sim.emitters import EMITTERS
from sim.errors import SimError
from sim.mailbox import Mailbox
from sim.offboard import local_ned_setpoint
from sim.params import DEFAULT_PARAMS, ParamTable
from sim.runner import default_vehicle_factory
from sim.snapshot import TruthSample


def test_a_failing_truth_sink_is_counted_and_called_again() -> None:
    got: list[TruthSample] = []
    calls = {"n": 0}

    def sink(sample: TruthSample) -> None:
        calls["n"] += 1
        if calls["n"] <= 3:
            raise OSError("disk full")
        got.append(sample)

    ap = Autopilot(AutopilotConfig(truth_rate_hz=50.0), truth_sink=sink)
    steps_per_sample = round(ap.config.rate_hz / 50.0)
    for _ in range(10 * steps_per_sample):
        ap.step_physics()
    ap.housekeeping()
    s = ap.stats()
    assert s["truth_sink_errors"] == 3
    assert "disk full" in s["truth_sink_last_error"]
    assert len(got) == 10 - 3  # the sink was not dropped after its first error
    assert [x.t_s for x in got] == sorted(x.t_s for x in got)
    assert s["dropped"]["truth_samples"] == 0


def test_missing_gain_parameter_is_an_explicit_error() -> None:
    table = ParamTable(tuple(p for p in DEFAULT_PARAMS if p.name != "SIM_VEL_P"))
    build = default_vehicle_factory(
        table, airframe="x500", rate_hz=500.0, wind_ned_m_s=(0, 0, 0), gust_std_m_s=0, seed=0
    )
    with pytest.raises(SimError, match="SIM_VEL_P"):
        build((0.0, 0.0, 0.0), 0.0)


def test_mailbox_counts_what_it_drops() -> None:
    box: Mailbox[int] = Mailbox(4)
    for i in range(10):
        box.append(i)
    assert box.dropped == 6 and box.drain() == [6, 7, 8, 9] and not box


def test_emitters_are_pure_functions_of_the_snapshot() -> None:
    ap = Autopilot(AutopilotConfig())
    for _ in range(20):
        ap.step_physics()
    snap = ap.runner.snap
    a, b = MavlinkCodec(1, 1), MavlinkCodec(1, 1)
    for name, emit in EMITTERS.items():
        m1, m2 = emit(a.mav, snap), emit(b.mav, snap)
        assert m1.get_type() == name
        assert m1.pack(a.mav) == m2.pack(b.mav), name


def test_offboard_type_mask_and_body_frame() -> None:
    codec = MavlinkCodec(245, 190)
    # Body-frame velocity 2 m/s forward with the vehicle heading east: 2 m/s east in NED.
    msg = codec.mav.set_position_target_local_ned_encode(
        0, 1, 1, 8, 0b0000_1101_1100_0111, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0
    )
    sp = local_ned_setpoint(msg, np.array([1.0, 2.0, -3.0]), math.pi / 2, 5.0)
    assert sp is not None and sp.t_s == 5.0
    assert np.all(np.isnan(sp.position_ned_m)) and np.all(np.isnan(sp.acceleration_ned_m_s2))
    assert sp.velocity_ned_m_s == pytest.approx([0.0, 2.0, 0.0], abs=1e-12)
    assert math.isnan(sp.yaw_rad) and math.isnan(sp.yaw_rate_rad_s)
    # Every axis ignored: not a setpoint (PX4 ignores it).
    none = codec.mav.set_position_target_local_ned_encode(
        0, 1, 1, 1, 0x01FF, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    assert local_ned_setpoint(none, np.zeros(3), 0.0, 0.0) is None
