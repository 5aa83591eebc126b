"""SO(3) identities: hat/vee, exp/log (the factor-2 pitfall), Cayley, quaternions wxyz."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.so3 import (
    cayley,
    cross,
    exp_so3,
    hat,
    log_so3,
    mm,
    mv,
    quat_from_rotation,
    reorthonormalise,
    rotation_angle,
    rotation_from_quat,
    rotation_z,
    vee,
    yaw_of,
)

vec3 = st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3).map(np.array)
unit = vec3.filter(lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))


@settings(max_examples=50, deadline=None)
@given(a=vec3, b=vec3)
def test_hat_vee_cross(a, b) -> None:
    assert np.allclose(hat(a) @ b, np.cross(a, b), atol=1e-12)
    assert np.allclose(cross(a, b), np.cross(a, b), atol=1e-12)
    assert np.allclose(vee(hat(a)), a)
    assert np.allclose(hat(a), -hat(a).T)


@settings(max_examples=60, deadline=None)
@given(n=unit, e=st.floats(-9.0, math.log10(math.pi - 1e-6)))
def test_log_inverts_exp_from_1e9_to_pi(n, e) -> None:
    th = 10.0**e
    R = exp_so3(th * n)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(R) - 1.0) < 1e-14
    assert np.allclose(log_so3(R), th * n, atol=1e-9 * max(1.0, th), rtol=1e-9)
    assert abs(rotation_angle(R) - th) < 1e-9
    # vee(R - R^T) = 2 sin(theta) n: the factor 2 of pitfall 2
    assert np.allclose(vee(R - R.T), 2.0 * math.sin(th) * n, atol=1e-14)


@settings(max_examples=40, deadline=None)
@given(phi=vec3)
def test_cayley_is_a_rotation_and_matches_its_definition(phi) -> None:
    F = cayley(phi)
    assert np.allclose(F.T @ F, np.eye(3), atol=1e-13)
    assert abs(np.linalg.det(F) - 1.0) < 1e-13
    P = hat(phi)
    assert np.allclose(F, (np.eye(3) + P) @ np.linalg.inv(np.eye(3) - P), atol=1e-12)
    # a rotation by 2 atan|phi| about phi
    if np.linalg.norm(phi) > 1e-6:
        assert abs(rotation_angle(F) - 2 * math.atan(np.linalg.norm(phi))) < 1e-10


@settings(max_examples=60, deadline=None)
@given(w=vec3.filter(lambda v: np.linalg.norm(v) < math.pi - 1e-3))
def test_quaternion_round_trip_and_antipodes(w) -> None:
    R = exp_so3(w)
    q = quat_from_rotation(R)
    assert q[0] >= 0.0 and abs(np.linalg.norm(q) - 1.0) < 1e-14
    assert np.allclose(rotation_from_quat(q), R, atol=1e-13)
    assert np.allclose(rotation_from_quat(-q), R, atol=1e-13)  # q and -q: same attitude
    # wxyz: vector part along the rotation axis, w = cos(theta / 2)
    th = np.linalg.norm(w)
    assert abs(q[0] - math.cos(th / 2)) < 1e-12


@settings(max_examples=30, deadline=None)
@given(yaw=st.floats(-math.pi + 1e-9, math.pi))
def test_heading(yaw) -> None:
    R = rotation_z(yaw)
    assert abs(yaw_of(R) - yaw) < 1e-12
    assert np.allclose(R @ [1.0, 0.0, 0.0], [math.cos(yaw), math.sin(yaw), 0.0])


def test_small_products_and_reorthonormalise() -> None:
    rng = np.random.default_rng(0)
    A, B, x = rng.normal(size=(3, 3)), rng.normal(size=(3, 4)), rng.normal(size=3)
    assert np.allclose(mm(A, B), A @ B) and np.allclose(mv(A, x), A @ x)
    assert np.allclose(mm(A.T, A), A.T @ A)  # transposed (non-contiguous) operands
    R = exp_so3(np.array([0.3, -1.0, 2.0]))
    Rn = reorthonormalise(R + 1e-6 * rng.normal(size=(3, 3)))
    assert np.allclose(Rn.T @ Rn, np.eye(3), atol=1e-14) and np.allclose(Rn, R, atol=1e-5)
