"""LGVI dynamics: invariants, the implicit solve, an RK45 reference, closed forms, signs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sim.airframes import PRESETS
from sim.dynamics import (
    RigidBodyState,
    free_body_run,
    implicit_residual,
    lgvi_step,
    rotational_step,
    solve_implicit,
    step_rigid_body,
)
from sim.errors import NumericalError
from sim.so3 import cayley, exp_so3, hat, log_so3, rotation_z, yaw_of

G = 9.81
J_LEE = np.diag([0.0820, 0.0845, 0.1377])
E3 = np.array([0.0, 0.0, 1.0])


def _energy_momentum(R: np.ndarray, Om: np.ndarray, J: np.ndarray) -> tuple[float, np.ndarray]:
    return 0.5 * Om @ J @ Om, R @ (J @ Om)


def test_million_tumbling_steps_keep_so3_energy_and_momentum() -> None:
    # GIVEN a free asymmetric body tumbling near its unstable intermediate axis
    J = J_LEE
    R0 = exp_so3(np.array([0.3, -0.2, 0.1]))
    Om0 = np.array([0.2, 6.0, 0.3])
    E0, pi0 = _energy_momentum(R0, Om0, J)
    # WHEN we take 10^6 LGVI steps without ever re-orthonormalising
    R, Pi, worst = free_body_run(R0, J @ Om0, J, np.linalg.inv(J), 0.002, 1_000_000)
    # THEN R stays on SO(3) and energy and spatial momentum are conserved to round-off
    Om = np.linalg.solve(J, Pi)
    E, pi = _energy_momentum(R, Om, J)
    assert 0 < worst <= 5
    assert np.max(np.abs(R.T @ R - np.eye(3))) <= 1e-12
    assert abs(np.linalg.det(R) - 1.0) <= 1e-12
    assert abs(E - E0) / E0 <= 1e-10
    assert np.max(np.abs(pi - pi0)) / np.linalg.norm(pi0) <= 1e-10
    # and it really tumbled (the intermediate axis flips)
    assert np.sign(Om[1]) != np.sign(Om0[1]) or abs(Om[1]) < 0.9 * abs(Om0[1])


def test_exp_shortcut_fails_the_energy_test() -> None:
    """The paper's F = exp(h Omega) keeps momentum but not energy: the test above has teeth."""
    J = J_LEE
    R, Om = np.eye(3), np.array([0.2, 6.0, 0.3])
    E0, pi0 = _energy_momentum(R, Om, J)
    for _ in range(20000):
        F = exp_so3(0.002 * Om)
        R = R @ F
        Om = np.linalg.solve(J, F.T @ (J @ Om))
    E, pi = _energy_momentum(R, Om, J)
    assert np.max(np.abs(pi - pi0)) / np.linalg.norm(pi0) <= 1e-10
    assert abs(E - E0) / E0 > 1e-4


@settings(max_examples=60, deadline=None)
@given(
    om=st.lists(st.floats(-60.0, 60.0), min_size=3, max_size=3),
    h=st.floats(1e-4, 0.02),
    moments=st.lists(st.floats(0.5, 1.0), min_size=2, max_size=2),
    axis=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
)
def test_implicit_equation_solved_to_round_off(om, h, moments, axis) -> None:
    # a physical, non-diagonal inertia: principal moments obeying the triangle inequality
    d = np.array([moments[0], moments[1], 1.0]) * 0.1
    Q = exp_so3(np.array(axis))
    J = Q @ np.diag(d) @ Q.T
    assume(h * np.linalg.norm(om) <= 0.5)  # up to ~29 degrees per step
    res, iters = implicit_residual(np.array(om), J, h)
    assert 1 <= iters <= 5
    assert res <= 1e-12


def test_solution_satisfies_the_matrix_form_with_Jd() -> None:
    # h hat(J Omega) = F J_d - J_d F^T with J_d = tr(J)/2 I - J (not J itself)
    Om, h = np.array([4.0, -2.0, 7.0]), 0.01
    phi, _ = solve_implicit(h * J_LEE @ Om, J_LEE, 0.5 * h * Om)
    F = cayley(phi)
    Jd = 0.5 * np.trace(J_LEE) * np.eye(3) - J_LEE
    assert np.max(np.abs(hat(h * J_LEE @ Om) - (F @ Jd - Jd @ F.T))) < 1e-15
    assert np.max(np.abs(hat(h * J_LEE @ Om) - (F @ J_LEE - J_LEE @ F.T))) > 1e-6


def _rk45_reference(x0, f, M, m, J, T):
    Jinv = np.linalg.inv(J)

    def rhs(_t, x):
        R = x[6:15].reshape(3, 3)
        Om = x[15:18]
        dR = R @ hat(Om)
        dOm = Jinv @ (np.cross(J @ Om, Om) + M)
        dv = G * E3 - f * R[:, 2] / m
        return np.concatenate([x[3:6], dv, dR.ravel(), dOm])

    sol = solve_ivp(rhs, (0.0, T), x0, method="RK45", rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


def _lgvi_run(x0, f, M, m, J, T, n):
    pos, vel = x0[0:3].copy(), x0[3:6].copy()
    R, Pi = x0[6:15].reshape(3, 3).copy(), J @ x0[15:18]
    Jinv = np.linalg.inv(J)
    for _ in range(n):
        pos, vel, R, Pi, _ = lgvi_step(pos, vel, R, Pi, f, M, np.zeros(3), m, G, J, Jinv, T / n)
    return pos, vel, R, Jinv @ Pi


def _errors(x0, f, M, m, J, T, n, ref):
    pos, vel, R, Om = _lgvi_run(x0, f, M, m, J, T, n)
    Rr = ref[6:15].reshape(3, 3)
    return np.array(
        [
            np.linalg.norm(pos - ref[0:3]) + np.linalg.norm(vel - ref[3:6]),
            np.linalg.norm(log_so3(Rr.T @ R)) + np.linalg.norm(Om - ref[15:18]),
        ]
    )


def test_agrees_with_tight_rk45_within_the_integrators_order() -> None:
    m, J, T = 4.34, J_LEE, 0.5
    R0 = exp_so3(np.array([0.2, -0.1, 0.4]))
    x0 = np.concatenate([[1.0, -2.0, -3.0], [0.5, 0.2, -0.1], R0.ravel(), [1.0, -2.0, 3.0]])
    # torque-free rotation with thrust: rotational part 2nd order, translational 1st order
    ref = _rk45_reference(x0, 0.9 * m * G, np.zeros(3), m, J, T)
    e = [_errors(x0, 0.9 * m * G, np.zeros(3), m, J, T, n, ref) for n in (100, 200, 400)]
    order = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    assert np.all((order[:, 0] > 0.9) & (order[:, 0] < 1.2)), order
    assert np.all((order[:, 1] > 1.85) & (order[:, 1] < 2.2)), order
    assert e[-1][0] < 0.05 and e[-1][1] < 1e-3
    # with a held torque the one-sided update (J Omega_{k+1} = F^T J Omega_k + h M) is 1st order
    M = np.array([0.05, -0.03, 0.01])
    ref = _rk45_reference(x0, 0.9 * m * G, M, m, J, T)
    e = [_errors(x0, 0.9 * m * G, M, m, J, T, n, ref) for n in (100, 200, 400)]
    order = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    assert np.all(order > 0.9), order
    assert e[-1][1] < 2e-3


@settings(max_examples=25, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), name=st.sampled_from(sorted(PRESETS)))
def test_exact_hover_at_mg_for_any_yaw(yaw, name) -> None:
    a = PRESETS[name]
    m, J = a.mass_kg, a.inertia
    pos, vel, R, Om = np.array([1.0, 2.0, -3.0]), np.zeros(3), rotation_z(yaw), np.zeros(3)
    for _ in range(500):
        pos, vel, R, Om, _ = lgvi_step(
            pos, vel, R, Om, m * G, np.zeros(3), np.zeros(3), m, G, J, np.linalg.inv(J), 0.002
        )
    assert np.max(np.abs(vel)) <= 1e-12
    assert np.max(np.abs(pos - [1.0, 2.0, -3.0])) <= 1e-12
    assert abs(yaw_of(R) - yaw) <= 1e-12 or abs(abs(yaw_of(R) - yaw) - 2 * math.pi) <= 1e-12


def test_ten_percent_extra_thrust_accelerates_up_at_a_tenth_of_g() -> None:
    m = 2.0
    s = RigidBodyState(np.zeros(3), np.zeros(3), rotation_z(0.7), np.zeros(3))
    s1 = step_rigid_body(s, 1.1 * m * G, np.zeros(3), m, np.eye(3) * 0.03, 0.004, G)
    a_z = s1.velocity_ned_m_s[2] / 0.004
    assert a_z == pytest.approx(-0.1 * G, abs=1e-12)  # NED: up is -D


def test_torque_signs_frd() -> None:
    J = J_LEE
    for axis, check in (
        (0, lambda R: R[2, 1] > 0.0),  # +roll: right side (b2) goes down (+D)
        (1, lambda R: R[2, 0] < 0.0),  # +pitch: nose (b1) goes up (-D)
        (2, lambda R: yaw_of(R) > 0.0),  # +yaw: heading turns clockwise from above (N -> E)
    ):
        M = np.zeros(3)
        M[axis] = 0.1
        R, Pi = np.eye(3), np.zeros(3)
        for _ in range(50):
            R, Pi, _, _ = rotational_step(R, Pi, M, J, np.linalg.inv(J), 0.002)
        assert Pi[axis] > 0.0
        assert check(R)


def test_spinning_free_fall_matches_closed_form() -> None:
    # an axisymmetric body spinning about its tilted symmetry axis keeps R e3 constant, so
    # under constant thrust it moves with constant acceleration; its spin is the Cayley angle
    m, h, n, w = 1.3, 0.005, 400, 25.0
    J = np.diag([0.02, 0.02, 0.035])
    R0 = exp_so3(np.array([0.35, -0.2, 0.0]))
    f = 0.6 * m * G
    pos, vel, R = np.array([0.0, 0.0, -50.0]), np.array([1.0, 0.5, -2.0]), R0
    Pi = J @ np.array([0.0, 0.0, w])
    v0, b0 = vel.copy(), pos.copy()
    for _ in range(n):
        pos, vel, R, Pi, _ = lgvi_step(
            pos, vel, R, Pi, f, np.zeros(3), np.zeros(3), m, G, J, np.linalg.inv(J), h
        )
    Om = np.linalg.solve(J, Pi)
    acc = G * E3 - f * R0[:, 2] / m
    t = n * h
    assert np.max(np.abs(vel - (v0 + acc * t))) <= 1e-11
    # eq. 27 is explicit Euler in position: b_n = b0 + n h v0 + h^2 n (n-1)/2 a, exactly
    assert np.max(np.abs(pos - (b0 + t * v0 + h * h * n * (n - 1) / 2 * acc))) <= 1e-10
    # ... and first order away from the continuous b0 + v0 t + a t^2 / 2
    assert np.linalg.norm(pos - (b0 + t * v0 + 0.5 * acc * t * t)) <= np.linalg.norm(acc) * t * h
    phi3 = (1.0 - math.sqrt(1.0 - (h * w) ** 2)) / (h * w)
    spin = R0.T @ R
    assert np.max(np.abs(spin - exp_so3(np.array([0.0, 0.0, n * 2.0 * math.atan(phi3)])))) < 1e-10
    assert np.max(np.abs(Om - [0, 0, w])) <= 1e-12


def test_world_velocity_form_equals_the_papers_body_velocity_form() -> None:
    """Eq. 28 in body velocity nu (a second formulation) against the world-velocity kernel."""
    m, h = 4.34, 0.004
    J = J_LEE
    Jinv = np.linalg.inv(J)
    rng = np.random.default_rng(3)
    pos, vel, R = np.zeros(3), np.array([1.0, -1.0, 0.3]), exp_so3(rng.normal(size=3))
    Pi = J @ np.array([2.0, -3.0, 5.0])
    b, nu, Rb, Pib = pos.copy(), R.T @ vel, R.copy(), Pi.copy()
    for k in range(1500):
        f = m * G * (1.0 + 0.3 * math.sin(0.01 * k))
        M = 0.02 * np.array([math.sin(0.02 * k), math.cos(0.03 * k), 0.5])
        pos, vel, R, Pi, _ = lgvi_step(pos, vel, R, Pi, f, M, np.zeros(3), m, G, J, Jinv, h)
        R1, Pi1, F, _ = rotational_step(Rb, Pib, M, J, Jinv, h)
        b = b + h * Rb @ nu  # eq. 27: R_k nu_k
        nu = F.T @ nu + h * G * R1.T @ E3 - h * f / m * E3  # eq. 28: gravity through R_{k+1}
        Rb, Pib = R1, Pi1
    assert np.max(np.abs(pos - b)) < 1e-9
    assert np.max(np.abs(vel - Rb @ nu)) < 1e-9


def test_newton_failure_is_a_typed_error_not_nan() -> None:
    s = RigidBodyState(np.zeros(3), np.zeros(3), np.eye(3), np.array([1e9, -3e9, 2e9]))
    with pytest.raises(NumericalError):
        step_rigid_body(s, 1.0, np.zeros(3), 1.0, np.diag([1.0, 2.0, 2.5]), 0.01)
