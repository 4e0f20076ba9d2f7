"""Triangulation of rays: exact recovery (also z < 0 for a fish-eye), cheirality and parallax
masks, the angular-optimal correction of eq. (11), n-view midpoint."""

import numpy as np
import pytest

from core.geometry import (GeometryError, Rigid3, angular_error, essential_from_pose, so3_exp,
                           triangulate_midpoint, triangulate_midpoint_n, triangulate_optimal)


def _scene(rng, n, fov_deg=200.0):
    cos_max = np.cos(np.radians(fov_deg / 2))
    z = rng.uniform(cos_max, 1.0, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    X1 = np.stack([s * np.cos(phi), s * np.sin(phi), z], 1) * rng.uniform(2, 8, (n, 1))
    pose = Rigid3(so3_exp([0.1, -0.3, 0.2]), np.array([0.6, 0.0, 0.8]))
    X2 = pose.apply(X1)
    return X1, X2, pose


def _unit(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("method", [triangulate_midpoint, triangulate_optimal])
def test_exact_rays_give_exact_points_also_behind_the_image_plane(method):
    rng = np.random.default_rng(0)
    X1, X2, pose = _scene(rng, 500)
    behind_plane = X1[:, 2] < 0
    assert behind_plane.sum() > 20
    tri = method(_unit(X1), _unit(X2), pose)
    assert np.abs(tri.points - X1).max() < 1e-9
    assert np.allclose(tri.depths1, np.linalg.norm(X1, axis=1))
    assert np.allclose(tri.depths2, np.linalg.norm(X2, axis=1))
    assert tri.cheirality_mask.all()
    assert tri.valid_mask[behind_plane].all()


def test_points_behind_a_camera_centre_are_flagged():
    rng = np.random.default_rng(1)
    X1, X2, pose = _scene(rng, 100)
    q1, q2 = _unit(X1), _unit(X2)
    flip = np.zeros(100, bool)
    flip[::3] = True
    q1_obs = np.where(flip[:, None], -q1, q1)  # the point lies behind camera 1's centre
    for method in (triangulate_midpoint, triangulate_optimal):
        tri = method(q1_obs, q2, pose)
        assert np.all(tri.depths1[flip] < 0)
        assert not tri.cheirality_mask[flip].any()
        assert tri.cheirality_mask[~flip].all()
        # the point itself is still recovered (the ray line passes through it)
        assert np.abs(tri.points - X1).max() < 1e-9


def test_parallel_rays_fail_the_parallax_test_without_nan():
    pose = Rigid3(np.eye(3), np.array([1.0, 0.0, 0.0]))
    rays = _unit(np.array([[0.0, 0.0, 1.0], [0.0, 0.3, -1.0], [0.2, 0.1, 1.0]]))
    for method in (triangulate_midpoint, triangulate_optimal):
        tri = method(rays, rays, pose)  # points at infinity
        assert np.all(np.isfinite(tri.points)) and np.all(np.isfinite(tri.depths1))
        assert not tri.parallax_mask.any()
        assert np.allclose(tri.parallax_deg, 0, atol=1e-6)


def test_optimal_correction_realises_eq11_and_beats_the_midpoint():
    rng = np.random.default_rng(2)
    X1, X2, pose = _scene(rng, 2000)
    sigma = 2e-3
    def noisy(q):
        d = sigma * rng.standard_normal(q.shape)
        d -= np.einsum("ij,ij->i", d, q)[:, None] * q
        return _unit(q + d)
    q1, q2 = noisy(_unit(X1)), noisy(_unit(X2))
    opt = triangulate_optimal(q1, q2, pose)
    # the corrections are the minimal ones of eq. (11): their squared sines sum to ε
    sin2 = (1 - np.einsum("ij,ij->i", opt.rays1, q1) ** 2) + (1 - np.einsum("ij,ij->i", opt.rays2, q2) ** 2)
    eps = angular_error(essential_from_pose(pose.R, pose.t), q1, q2)
    assert np.allclose(sin2, eps, rtol=1e-6, atol=1e-15)
    # and the corrected rays are coplanar with the baseline: zero epipolar error
    assert angular_error(essential_from_pose(pose.R, pose.t), opt.rays1, opt.rays2).max() < 1e-25
    mid = triangulate_midpoint(q1, q2, pose)
    err_opt = np.linalg.norm(opt.points - X1, axis=1)
    err_mid = np.linalg.norm(mid.points - X1, axis=1)
    assert np.median(err_opt) <= np.median(err_mid) * 1.05
    # depth error of the order of sigma times distance² / baseline
    assert np.median(err_opt / np.linalg.norm(X1, axis=1) ** 2) < 10 * sigma


def test_n_view_midpoint_recovers_points_and_flags_bad_ones():
    rng = np.random.default_rng(3)
    centres = rng.standard_normal((4, 3))
    X = rng.standard_normal((50, 3)) * 5
    dirs = X[:, None, :] - centres[None]  # (50, 4, 3)
    dirs[:5, 2] *= -1  # five points seen backwards from camera 2 (behind its centre)
    C = np.broadcast_to(centres, dirs.shape)
    tri = triangulate_midpoint_n(C, dirs)
    assert np.abs(tri.points[5:] - X[5:]).max() < 1e-9
    assert tri.cheirality_mask[5:].all() and not tri.cheirality_mask[:5].all()
    assert np.allclose(tri.depths[5:], np.linalg.norm(dirs[5:], axis=2))
    parallel = triangulate_midpoint_n(np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.array([[0.0, 0, 1], [0, 0, 1]]))
    assert not parallel.parallax_mask and np.all(np.isfinite(parallel.points))


def test_invalid_input_raises():
    pose = Rigid3(np.eye(3), np.array([1.0, 0, 0]))
    with pytest.raises(GeometryError):
        triangulate_midpoint(np.zeros((3, 3)), np.ones((3, 3)), pose)
    with pytest.raises(GeometryError):
        triangulate_optimal(np.ones((3, 3)), np.ones((3, 3)), Rigid3(np.eye(3), np.zeros(3)))
    with pytest.raises(GeometryError):
        triangulate_midpoint(np.ones((3, 3)), np.ones((3, 3)), pose, min_parallax_deg=-1)
