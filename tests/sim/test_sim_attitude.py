"""Finite-time attitude law: Lyapunov structure, the finite-time signature, no NaN at zero error."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from links.messages import Setpoint
from sim.airframes import PRESETS
from sim.control.attitude import fts_torque, morse_function
from sim.control.gains import ControllerGains
from sim.dynamics import rotational_step
from sim.so3 import exp_so3, hat, rotation_angle
from sim.vehicle import Vehicle

LEE = PRESETS["lee2010"]
J = LEE.inertia
Z3 = np.zeros(3)


def _gain_args(g: ControllerGains):
    return (
        np.array(g.L_nm),
        np.array(g.morse_weights),
        g.p,
        g.kappa,
        g.k_p,
        g.eps_s,
        g.eps_psi,
    )


def _s_vector(Q, K):
    return sum(K[i] * np.cross(Q.T[:, i], np.eye(3)[i]) for i in range(3))


@settings(max_examples=40, deadline=None)
@given(
    a=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    w=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
)
def test_morse_function_derivative_is_omega_dot_s(a, w) -> None:
    """Phidot = omega^T s, with s = sum a_i (Q^T e_i) x e_i: the law's sign conventions."""
    K = np.array([1.2, 1.1, 1.0])
    Q0, om = exp_so3(np.array(a)), np.array(w)
    eps = 1e-6
    dphi = (
        morse_function(Q0 @ exp_so3(eps * om), np.eye(3), K)
        - morse_function(Q0 @ exp_so3(-eps * om), np.eye(3), K)
    ) / (2 * eps)
    assert abs(dphi - om @ _s_vector(Q0, K)) <= 1e-7 * (1 + abs(dphi))


def test_lyapunov_rate_matches_the_closed_form_along_the_continuous_loop() -> None:
    """Vdot = -k_p kappa (s^T s)^(1/p) - (Psi^T L Psi)^(1/p) (regularisers off), V decreasing."""
    g = dataclasses.replace(ControllerGains.for_airframe(LEE), eps_s=1e-14, eps_psi=0.0)
    L, K, p, kappa, kp, eps_s, eps_psi = _gain_args(g)

    def parts(R, Om):
        s = _s_vector(R, K)
        z = s / (s @ s + eps_s) ** (1 - 1 / p)
        Psi = Om + kappa * z
        V = kp * morse_function(R, np.eye(3), K) + 0.5 * Psi @ J @ Psi
        Vdot = -kp * kappa * (s @ s) ** (1 / p) - (Psi @ L @ Psi) ** (1 / p)
        return V, Vdot

    def rhs(_t, x):
        R, Om = x[:9].reshape(3, 3), x[9:]
        tau = fts_torque(R, Om, np.eye(3), Z3, Z3, J, L, K, p, kappa, kp, eps_s, eps_psi)
        return np.concatenate(
            [(R @ hat(Om)).ravel(), np.linalg.solve(J, np.cross(J @ Om, Om) + tau)]
        )

    R0 = exp_so3(np.deg2rad(120.0) * np.array([1.0, 2.0, -1.0]) / math.sqrt(6))
    x0 = np.concatenate([R0.ravel(), [0.3, -0.2, 0.5]])
    ts = np.linspace(0.0, 0.6, 61)
    sol = solve_ivp(
        rhs, (0, 0.6), x0, t_eval=ts, rtol=1e-11, atol=1e-12, method="DOP853", dense_output=True
    )
    V = np.array([parts(sol.y[:9, k].reshape(3, 3), sol.y[9:, k])[0] for k in range(ts.size)])
    assert np.all(np.diff(V) < 0.0)

    def V_at(t):
        x = sol.sol(t)
        return parts(x[:9].reshape(3, 3), x[9:])[0]

    for t in (0.05, 0.2, 0.4):
        x = sol.sol(t)
        _, vdot = parts(x[:9].reshape(3, 3), x[9:])
        dV = (V_at(t + 1e-5) - V_at(t - 1e-5)) / 2e-5
        assert abs(dV - vdot) <= 2e-3 * abs(vdot)


def _decade_times(law, h=0.001, T=6.0):
    R = exp_so3(np.deg2rad(170.0) * np.array([1.0, -2.0, 2.0]) / 3.0)
    Pi = np.zeros(3)
    Jinv = np.linalg.inv(J)
    times = {}
    for k in range(int(T / h)):
        Om = Jinv @ Pi
        err = rotation_angle(R)
        for d in range(0, 5):
            if d not in times and err < 10.0 ** (-d):
                times[d] = k * h
        if len(times) == 5:
            break
        R, Pi, _, _ = rotational_step(R, Pi, law(R, Om), J, Jinv, h)
    return np.array([times.get(d, np.inf) for d in range(5)])


def test_finite_time_signature_each_decade_faster_than_the_last() -> None:
    g = ControllerGains.for_airframe(LEE)
    args = _gain_args(g)
    t = _decade_times(lambda R, Om: fts_torque(R, Om, np.eye(3), Z3, Z3, J, *args))
    assert np.all(np.isfinite(t)), t
    intervals = np.diff(t)  # time from 1 rad to 0.1, 0.1 to 0.01, ... to 1e-4 rad
    assert np.all(np.diff(intervals) < 0.0), intervals
    assert intervals[-1] < 0.6 * intervals[0]


def test_an_exponential_law_does_not_show_the_signature() -> None:
    """A PD law (exponential) takes about equally long per decade: the test above has teeth."""
    K = np.array([1.2, 1.1, 1.0])
    t = _decade_times(lambda R, Om: -2.0 * _s_vector(R, K) - 1.2 * Om)
    intervals = np.diff(t)
    assert np.all(np.isfinite(intervals))
    assert intervals[-1] > 0.8 * intervals[-2]


def test_zero_error_with_a_moving_reference_gives_no_nan() -> None:
    g = ControllerGains.for_airframe(LEE)
    args = _gain_args(g)
    tau = fts_torque(np.eye(3), np.zeros(3), np.eye(3), np.array([0, 0, 1.0]), Z3, J, *args)
    assert np.all(np.isfinite(tau))
    tau0 = fts_torque(np.eye(3), np.zeros(3), np.eye(3), Z3, Z3, J, *args)
    assert np.all(tau0 == 0.0)
    # the whole vehicle, starting exactly on a reference that turns and climbs at once
    for name in ("x500", "lee2010"):
        v = Vehicle(name, rate_hz=200.0, position_ned_m=(0.0, 0.0, -1.0))
        for k in range(400):
            t = k / 200.0
            s = v.step(
                Setpoint(
                    t,
                    np.array([0.0, 0.0, -1.0 - 0.5 * t]),
                    np.array([0.0, 0.0, -0.5]),
                    np.full(3, np.nan),
                    math.nan,
                    1.0,
                )
            )
            assert np.all(np.isfinite(s.angular_velocity_frd_rad_s))
        assert abs(s.position_ned_m[2] - (-1.0 - 0.5 * 2.0)) < 0.05
