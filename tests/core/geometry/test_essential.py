"""The essential matrix on rays: 8-point, pose decomposition, eq. (11) and the Sampson error,
also for a 200-degree fish-eye (rays with z < 0)."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from core.geometry import (DegenerateConfigurationError, GeometryError, Rigid3, angle_between_rotations,
                           angular_error, decompose_essential, essential_8point, essential_from_pose,
                           pose_from_essential, project_to_essential, random_rotations,
                           sampson_error, so3_exp, triangulate_midpoint)


def directions_in_fov(rng, n, fov_deg):
    """Unit rays (n, 3) uniform over the spherical cap of half-angle fov/2 around +z."""
    cos_max = np.cos(np.radians(fov_deg / 2))
    z = rng.uniform(cos_max, 1.0, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def two_view_scene(rng, n, fov_deg=200.0, rotation_deg=30.0):
    """Points seen by both cameras of field of view fov_deg; X2 = R X1 + t, |t| = 1."""
    axis = rng.standard_normal(3)
    R = so3_exp(axis / np.linalg.norm(axis) * np.radians(rotation_deg))
    t = rng.standard_normal(3)
    t /= np.linalg.norm(t)
    X1 = directions_in_fov(rng, 4 * n, fov_deg) * rng.uniform(2.0, 10.0, (4 * n, 1))
    X2 = X1 @ R.T + t
    q1 = X1 / np.linalg.norm(X1, axis=1, keepdims=True)
    q2 = X2 / np.linalg.norm(X2, axis=1, keepdims=True)
    seen = q2[:, 2] >= np.cos(np.radians(fov_deg / 2))
    return q1[seen][:n], q2[seen][:n], X1[seen][:n], R, t


def perturb_rays(rng, q, sigma):
    """Isotropic tangent noise of sigma rad per axis, renormalised."""
    d = sigma * rng.standard_normal(q.shape)
    d -= np.einsum("ij,ij->i", d, q)[:, None] * q
    p = q + d
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def same_up_to_sign(E1, E2):
    E1 = E1 / np.linalg.norm(E1)
    E2 = E2 / np.linalg.norm(E2)
    return min(np.abs(E1 - E2).max(), np.abs(E1 + E2).max())


@pytest.mark.parametrize("fov_deg", [90.0, 200.0])
def test_8point_recovers_exact_E_and_pose(fov_deg):
    rng = np.random.default_rng(int(fov_deg))
    for n in (8, 100):
        q1, q2, _, R, t = two_view_scene(rng, n, fov_deg)
        if fov_deg > 180:
            assert np.any(q1[:, 2] < 0) or n == 8
        E = essential_8point(q1, q2)
        assert same_up_to_sign(E, essential_from_pose(R, t)) < 1e-9
        assert np.allclose(np.linalg.svd(E, compute_uv=False), [1, 1, 0], atol=1e-12)
        R_est, t_est, mask = pose_from_essential(E, q1, q2)
        assert angle_between_rotations(R_est, R) < 1e-9
        assert np.abs(t_est - t).max() < 1e-9
        assert mask.all()


def test_pose_from_essential_with_backward_rays_in_both_images():
    """Many correspondences have z < 0 in both cameras; the cheirality test must not care."""
    rng = np.random.default_rng(7)
    q1, q2, _, R, t = two_view_scene(rng, 300, 200.0, rotation_deg=10.0)
    back_both = (q1[:, 2] < 0) & (q2[:, 2] < 0)
    assert back_both.sum() >= 10
    R_est, t_est, mask = pose_from_essential(essential_from_pose(R, t), q1, q2)
    assert angle_between_rotations(R_est, R) < 1e-10 and np.allclose(t_est, t)
    assert mask[back_both].all()
    # each of the three other decompositions puts a good share of the points behind a camera
    Rs, ts = decompose_essential(essential_from_pose(R, t))
    for R_k, t_k in zip(Rs, ts):
        if angle_between_rotations(R_k, R) < 1e-9 and np.allclose(t_k, t):
            continue
        X1 = triangulate_midpoint(q1, q2, Rigid3(R_k, t_k))
        assert X1.cheirality_mask.mean() < 0.9


def test_8point_with_noise_is_accurate_and_weights_exclude_outliers():
    rng = np.random.default_rng(11)
    sigma = 1e-3
    q1, q2, _, R, t = two_view_scene(rng, 400, 200.0)
    n1, n2 = perturb_rays(rng, q1, sigma), perturb_rays(rng, q2, sigma)
    R_est, t_est, _ = pose_from_essential(essential_8point(n1, n2), n1, n2)
    # with 400 rays at 1 mrad the pose is good to well under a degree
    assert np.degrees(angle_between_rotations(R_est, R)) < 0.2
    assert np.degrees(np.arccos(np.clip(t_est @ t, -1, 1))) < 1.0
    # a corrupted quarter with zero weight does not influence the fit
    bad = rng.random(400) < 0.25
    n2_bad = n2.copy()
    n2_bad[bad] = perturb_rays(rng, n2[bad], 0.3)
    E_w = essential_8point(n1, n2_bad, weights=(~bad).astype(float))
    assert same_up_to_sign(E_w, essential_8point(n1[~bad], n2[~bad])) < 1e-9


def test_8point_rejects_too_few_and_degenerate_input():
    rng = np.random.default_rng(3)
    q1, q2, _, _, _ = two_view_scene(rng, 20)
    with pytest.raises(GeometryError, match="at least 8"):
        essential_8point(q1[:7], q2[:7])
    with pytest.raises(DegenerateConfigurationError):
        essential_8point(np.repeat(q1[:1], 10, 0), np.repeat(q2[:1], 10, 0))
    with pytest.raises(GeometryError):
        essential_8point(q1[:, :2], q2[:, :2])


def brute_force_eq11(E_R, E_t, q1, q2):
    """min over planes through the baseline of sin²φ1 + sin²φ2, numerically (n on the circle of
    unit vectors ⊥ baseline in camera 1; the plane is R n in camera 2)."""
    c2 = -E_R.T @ E_t
    b = c2 / np.linalg.norm(c2)
    e1 = np.cross(b, [1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(b, e1)
    out = []
    for a, c in zip(q1, q2):
        def f(alpha):
            n = np.cos(alpha) * e1 + np.sin(alpha) * e2
            return (n @ a) ** 2 + ((E_R @ n) @ c) ** 2
        grid = np.linspace(0, np.pi, 721)
        a0 = grid[np.argmin([f(g) for g in grid])]
        res = minimize_scalar(f, bounds=(a0 - np.pi / 720, a0 + np.pi / 720), method="bounded",
                              options={"xatol": 1e-12})
        out.append(res.fun)
    return np.array(out)


def test_angular_error_is_zero_on_exact_data_and_equals_the_brute_force_minimum():
    rng = np.random.default_rng(5)
    q1, q2, _, R, t = two_view_scene(rng, 40, 200.0)
    E = essential_from_pose(R, t)
    assert angular_error(E, q1, q2).max() < 1e-28
    n1, n2 = perturb_rays(rng, q1, 0.02), perturb_rays(rng, q2, 0.02)
    eps = angular_error(3.7 * E, n1, n2)  # the scale of E must not matter
    ref = brute_force_eq11(R, t, n1, n2)
    assert np.allclose(eps, ref, rtol=1e-6, atol=1e-14)
    assert eps.min() > 0


def test_angular_error_statistics_batching_and_sampson():
    """At the true E, with tangent noise sigma per axis, eq. (11) is a sum of two squared normal
    components minimised over one plane angle: sigma² chi²(1), mean sigma²."""
    rng = np.random.default_rng(9)
    sigma = 1e-3
    q1, q2, _, R, t = two_view_scene(rng, 3000, 200.0)
    n1, n2 = perturb_rays(rng, q1, sigma), perturb_rays(rng, q2, sigma)
    E = essential_from_pose(R, t)
    eps = angular_error(E, n1, n2)
    assert abs(eps.mean() / sigma**2 - 1.0) < 0.1  # 3000 chi²(1): std of the mean 2.6 %
    E_wrong = essential_from_pose(R @ so3_exp([0.0, 0.02, 0.0]), t)
    batch = angular_error(np.stack([E, E_wrong, -E]), n1, n2)
    assert batch.shape == (3, len(n1))
    assert np.allclose(batch[0], eps) and np.allclose(batch[2], eps)
    assert batch[1].mean() > 10 * eps.mean()
    samp = sampson_error(np.stack([E]), n1, n2)[0]
    assert np.allclose(samp, eps, rtol=1e-2, atol=1e-12)  # first-order agreement for small errors
    assert np.all(np.isfinite(angular_error(E, n1, n1)))


def test_projection_onto_the_essential_manifold():
    rng = np.random.default_rng(4)
    R, t = random_rotations(1, rng)[0], np.array([0.0, 0.6, 0.8])
    E = essential_from_pose(R, t)
    P = project_to_essential(E + 1e-3 * rng.standard_normal((3, 3)))
    s = np.linalg.svd(P, compute_uv=False)
    assert np.allclose(s, [1, 1, 0], atol=1e-12)
    assert same_up_to_sign(P, E) < 5e-3
