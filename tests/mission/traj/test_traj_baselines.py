"""Baselines: splines pass their knots; min-snap equals the closed form and the Q = 0 optimum."""

from __future__ import annotations

import numpy as np
import pytest

from mission.traj import TrajConfig, TrajWeights, generate
from mission.traj import baselines as bl
from mission.types import Waypoints

INDOOR = np.array(
    [(0.6, 1.3, -1.0), (1.6, 2.6, -1.2), (2.2, 4.4, -1.25), (4.5, 4.2, -1.4), (6.6, 2.2, -1.0)]
)


@pytest.mark.parametrize("bc", ["not-a-knot", "clamped"])
def test_cubic_spline_passes_through_knots_on_same_grid(bc: str) -> None:
    wps = Waypoints(INDOOR)
    opt = generate(wps)
    res = bl.cubic_spline(wps, TrajConfig(), bc)  # type: ignore[arg-type]
    assert res.method == "cubic_spline_" + bc.replace("-", "_")
    np.testing.assert_array_equal(res.trajectory.t_s, opt.trajectory.t_s)
    np.testing.assert_array_equal(res.trajectory.waypoint_indices, opt.trajectory.waypoint_indices)
    assert res.max_miss_m < 1e-12
    # derivatives are consistent with positions (central differences)
    tr = res.trajectory
    h = 0.01
    fd = (tr.position_ned_m[2:] - tr.position_ned_m[:-2]) / (2 * h)
    np.testing.assert_allclose(fd, tr.velocity_ned_m_s[1:-1], atol=1e-3)
    if bc == "clamped":
        assert res.end_speed_m_s < 1e-12
        assert np.linalg.norm(tr.velocity_ned_m_s[0]) < 1e-12


def test_min_snap_single_segment_is_the_closed_form_7th_order_polynomial() -> None:
    d = np.array([3.0, -2.0, 1.5])
    t_end = 2.0
    wps = Waypoints(np.array([[0.0, 0.0, 0.0], d]), np.array([0.0, t_end]))
    res = bl.min_snap(wps, TrajConfig())
    tau = res.trajectory.t_s / t_end
    shape = 35 * tau**4 - 84 * tau**5 + 70 * tau**6 - 20 * tau**7
    np.testing.assert_allclose(res.trajectory.position_ned_m, shape[:, None] * d, atol=1e-10)
    dshape = (140 * tau**3 - 420 * tau**4 + 420 * tau**5 - 140 * tau**6) / t_end
    np.testing.assert_allclose(res.trajectory.velocity_ned_m_s, dshape[:, None] * d, atol=1e-9)


def test_min_snap_multi_segment_is_smooth_and_rests() -> None:
    kt = np.array([0.0, 1.5, 4.0, 5.0, 9.0])
    kp = np.random.default_rng(0).uniform(-5, 5, (5, 3))
    coeffs = bl.min_snap_coefficients(kt, kp)
    eps = 1e-9
    t_probe = np.concatenate((kt[1:-1] - eps, kt[1:-1] + eps))
    derivs = bl.sample_polynomials(kt, coeffs, t_probe)
    m = kt.size - 2
    for val in derivs:
        # continuous up to snap across interior knots (optimality makes it C^6, we check C^4)
        np.testing.assert_allclose(val[:m], val[m:], atol=1e-5 * max(1.0, np.abs(val).max()))
    ends = bl.sample_polynomials(kt, coeffs, np.array([0.0, 9.0]))
    np.testing.assert_allclose(ends[0], kp[[0, -1]], atol=1e-10)
    for d in (1, 2, 3):
        np.testing.assert_allclose(ends[d], 0.0, atol=1e-9)


def test_pure_snap_optimum_converges_to_min_snap_polynomial() -> None:
    """Problem 2 with Q = 0 and S, S_T large is the discrete min-snap problem: as h -> 0 its
    solution approaches the continuous Mellinger-Kumar polynomial through the same knots."""
    wps = Waypoints(INDOOR, np.array([0.0, 2.0, 4.0, 6.5, 9.0]))
    errs = []
    for h in (0.02, 0.005):
        cfg = TrajConfig(h_s=h, weights=TrajWeights(q_diag=(0, 0, 0, 0), s=1e10, s_terminal=1e10))
        opt = generate(wps, cfg)
        ms = bl.min_snap(wps, cfg)
        errs.append(np.abs(opt.trajectory.position_ned_m - ms.trajectory.position_ned_m).max())
    assert errs[1] < 1e-3
    assert errs[1] < errs[0] / 2  # converges with h


def test_baselines_handle_one_and_two_waypoints() -> None:
    one = Waypoints(np.array([[1.0, 1.0, -1.0]]))
    two = Waypoints(np.array([[0.0, 0.0, -1.0], [2.0, 0.0, -1.0]]))
    for w in (one, two):
        for res in bl.all_baselines(w):
            assert np.all(np.isfinite(res.trajectory.position_ned_m))
            assert res.max_miss_m < 1e-9


def test_all_baselines_share_thrust_formula() -> None:
    for res in bl.all_baselines(Waypoints(INDOOR)):
        a = res.trajectory.acceleration_ned_m_s2.copy()
        a[:, 2] -= 9.81
        np.testing.assert_allclose(res.trajectory.thrust_newton, 1.5 * np.linalg.norm(a, axis=1))
