"""Exact discretisation (eq. 8) against scipy's matrix exponential; thrust of eq. 22."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from mission.traj.model import continuous_model, discretize, thrust_from_acceleration


@pytest.mark.parametrize("h_s", [1e-4, 0.001, 0.01, 0.05, 0.1, 0.5, 1.0])
def test_discretisation_matches_expm_of_augmented_matrix(h_s: float) -> None:
    a, b = continuous_model()
    aug = np.zeros((5, 5))
    aug[:4, :4] = a
    aug[:4, 4:] = b
    # expm([[A, B], [0, 0]] h) = [[A_d, B_d], [0, I]] (Van Loan)
    e = scipy.linalg.expm(aug * h_s)
    a_d, b_d = discretize(h_s)
    np.testing.assert_allclose(a_d, e[:4, :4], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b_d, e[:4, 4:], rtol=0, atol=1e-12)


def test_continuous_a_is_nilpotent() -> None:
    a, _ = continuous_model()
    assert np.any(np.linalg.matrix_power(a, 3))
    assert not np.any(np.linalg.matrix_power(a, 4))


@pytest.mark.parametrize("h_s", [0.0, -0.01, float("nan"), float("inf")])
def test_discretize_rejects_bad_step(h_s: float) -> None:
    with pytest.raises(ValueError, match="positive"):
        discretize(h_s)


def test_thrust_hover_climb_and_direction() -> None:
    m, g = 1.5, 9.81
    acc = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -2.0], [3.0, 0.0, 0.0], [0.0, 0.0, g]])
    f, d = thrust_from_acceleration(acc, m, g)
    np.testing.assert_allclose(f[:3], [m * g, m * (g + 2.0), m * np.hypot(3.0, g)])
    assert f[3] == 0.0  # free fall needs no thrust
    np.testing.assert_allclose(d[0], [0.0, 0.0, -1.0])  # hover: thrust straight up (-e3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # thrust force m (a - g e3) reproduces the acceleration: a = g e3 + f d / m
    np.testing.assert_allclose(g * np.array([0, 0, 1.0]) + f[:3, None] * d[:3] / m, acc[:3])
