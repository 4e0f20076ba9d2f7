"""Rotations: Rodrigues exp/log near 0 and π, quaternions, Haar-random rotations, distances."""

import numpy as np
import pytest

from core.geometry import (GeometryError, angle_between_rotations, matrix_from_quaternion,
                           nearest_rotation, quaternion_from_matrix, quaternion_multiply,
                           random_rotations, rotation_angle, skew, so3_exp, so3_log)


def _axis_angle_matrix(axis, angle):
    """Independent reference: R = cos θ I + sin θ [k]x + (1 − cos θ) k kᵀ, in closed form."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.cross(k, np.eye(3)).T              # column j is k × e_j
    return np.cos(angle) * np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * np.outer(k, k)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-7, 1e-3, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-7, np.pi])
def test_exp_matches_closed_form_and_log_inverts_it(angle):
    rng = np.random.default_rng(3)
    axes = rng.standard_normal((20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R = so3_exp(axes * angle)
    ref = np.stack([_axis_angle_matrix(a, angle) for a in axes])
    assert np.abs(R - ref).max() < 1e-14 + 1e-15 * angle
    w = so3_log(R)
    if angle < np.pi - 1e-6:
        assert np.abs(w - axes * angle).max() < 1e-9 * max(angle, 1e-3)
    else:  # near/at π the axis sign is ambiguous: compare the rotations and the angle
        assert np.abs(np.linalg.norm(w, axis=1) - angle).max() < 1e-8
        assert np.abs(so3_exp(w) - R).max() < 1e-12
    assert np.abs(rotation_angle(R) - angle).max() < 1e-8


def test_log_near_zero_keeps_relative_precision():
    w = np.array([[3e-10, -1e-10, 2e-10]])
    assert np.allclose(so3_log(so3_exp(w)), w, rtol=1e-6, atol=0)


def test_quaternion_round_trip_and_product_is_composition():
    rng = np.random.default_rng(0)
    R1, R2 = random_rotations(50, rng), random_rotations(50, rng)
    q1, q2 = quaternion_from_matrix(R1), quaternion_from_matrix(R2)
    assert np.all(q1[:, 0] >= 0)
    assert np.allclose(np.linalg.norm(q1, axis=1), 1)
    assert np.abs(matrix_from_quaternion(q1) - R1).max() < 1e-14
    assert np.abs(matrix_from_quaternion(quaternion_multiply(q1, q2)) - R1 @ R2).max() < 1e-14
    # w first, Hamilton: a rotation by θ about z is (cos θ/2, 0, 0, sin θ/2)
    q = quaternion_from_matrix(_axis_angle_matrix([0, 0, 1], 0.6))
    assert np.allclose(q, [np.cos(0.3), 0, 0, np.sin(0.3)])


def test_random_rotations_are_rotations_and_uniform():
    rng = np.random.default_rng(1)
    R = random_rotations(20000, rng)
    assert np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max() < 1e-12
    assert np.all(np.abs(np.linalg.det(R) - 1) < 1e-12)
    # Haar measure: E[R] = 0 (each entry has variance 1/3), and the angle has density (1 − cos θ)/π
    assert np.abs(R.mean(axis=0)).max() < 5 * np.sqrt(1 / 3 / 20000)
    angles = rotation_angle(R)
    frac_below_half_pi = np.mean(angles < np.pi / 2)  # ∫0^{π/2} (1 − cos θ)/π dθ = 1/2 − 1/π
    assert abs(frac_below_half_pi - (0.5 - 1 / np.pi)) < 0.015


def test_angle_between_rotations_and_nearest_rotation():
    rng = np.random.default_rng(2)
    R = random_rotations(10, rng)
    delta = np.stack([_axis_angle_matrix(rng.standard_normal(3), 0.25) for _ in range(10)])
    assert np.allclose(angle_between_rotations(R, R @ delta), 0.25, atol=1e-12)
    noisy = R + 1e-3 * rng.standard_normal(R.shape)
    Rn = nearest_rotation(noisy)
    assert np.abs(np.swapaxes(Rn, 1, 2) @ Rn - np.eye(3)).max() < 1e-12
    assert np.all(angle_between_rotations(Rn, R) < 5e-3)


def test_skew_is_cross_product_and_bad_shapes_raise():
    rng = np.random.default_rng(4)
    v, w = rng.standard_normal((5, 3)), rng.standard_normal((5, 3))
    assert np.allclose(np.einsum("nij,nj->ni", skew(v), w), np.cross(v, w))
    # any leading dimensions: (2, 4, 3) -> (2, 4, 3, 3), and one vector (3,) -> (3, 3)
    v, w = rng.standard_normal((2, 4, 3)), rng.standard_normal((2, 4, 3))
    assert skew(v).shape == (2, 4, 3, 3)
    assert np.allclose(np.einsum("abij,abj->abi", skew(v), w), np.cross(v, w))
    assert np.allclose(skew(v[0, 0]) @ w[0, 0], np.cross(v[0, 0], w[0, 0]))
    with pytest.raises(GeometryError):
        skew(np.zeros((4, 2)))
    with pytest.raises(GeometryError):
        so3_exp(np.zeros((3, 2)))
    with pytest.raises(GeometryError):
        matrix_from_quaternion(np.zeros(4))


def test_cross_is_numpys_cross_number_for_number_with_broadcasting():
    from core.geometry.rotations import cross

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(50, 3)) * 1e3, rng.normal(size=(50, 3))
    assert np.array_equal(cross(a, b), np.cross(a, b))
    assert np.array_equal(cross(a[0], b), np.cross(a[0], b))             # one vector against many
    assert np.array_equal(cross(a[:, None], b[None, :4]), np.cross(a[:, None], b[None, :4]))
    assert np.allclose(cross(a, a), 0.0) and np.allclose(np.sum(cross(a, b) * a, axis=1), 0.0)
