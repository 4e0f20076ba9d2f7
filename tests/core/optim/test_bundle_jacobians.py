"""Analytic Jacobians of the point bundle adjustment against central differences, and the Schur solver."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from core.errors import InputError
from core.optim.bundle import BundleEvaluator, pose_plus, rays_with_jacobian, tangent_residuals
from core.optim.schur import SchurSystem, elimination_positions
from tests.core.bundle_scenes import make_truth, registry_camera

MODELS = [("fisheye_asin", 190.0), ("paracatadioptric", 210.0), ("kannala_brandt", 195.0),
          ("equisolid", 185.0), ("perspective", 100.0)]


def _local_plus(name, values, delta):
    if name == "poses":
        return pose_plus(values, delta)
    return values + delta


def numeric_jacobian(evaluator, values, name):
    """Central differences (M * 2, K * local) of the evaluator's residuals over every local coordinate of a block
    (pose_plus for the poses, Euclidean for the others)."""
    base = values[name]
    K, k = base.shape[0], (6 if name == "poses" else base.shape[1])
    cols = []
    for c in range(K * k):
        # relative steps for the camera parameters (their magnitudes differ by orders), absolute otherwise
        h = 1e-6 if name in ("poses", "points") else 1e-6 * max(1e-2, abs(base.ravel()[c]))
        d = np.zeros(K * k)
        d[c] = h
        plus = dict(values, **{name: _local_plus(name, base, d.reshape(K, k))})
        minus = dict(values, **{name: _local_plus(name, base, -d.reshape(K, k))})
        cols.append((evaluator(plus)[0] - evaluator(minus)[0]) / (2 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("residual", ["pixel", "angular"])
@pytest.mark.parametrize("name,fov", MODELS)
def test_bundle_jacobians_match_central_differences(name, fov, residual):
    cam = registry_camera(name, fov)
    truth = make_truth(3, sigma=0.5, n_points=40, seed=2, camera=cam)
    problem = truth.problem()
    ev = BundleEvaluator(problem, residual)
    values = ev.initial_values()
    # move the points a little off their measurements so that residuals are not zero
    values["points"] = values["points"] + np.random.default_rng(0).normal(scale=0.01, size=values["points"].shape)
    r, jac = ev(values)
    assert np.all(np.isfinite(r))
    wide = ev.points_in_cameras(values)[0]
    if fov > 180:   # the test covers rays past 90 degrees off-axis
        assert np.any(wide[:, 2] < 0)
    for block, J in jac.items():
        dense = J.to_sparse(r.size, values[block].shape[0]).toarray()
        num = numeric_jacobian(ev, values, block)
        scale = np.abs(num).max(axis=0)          # per column: parameters of very different magnitudes
        assert np.all(np.abs(dense - num).max(axis=0) <= 1e-5 * np.maximum(scale, 1e-6)), block


@pytest.mark.parametrize("residual", ["pixel", "angular"])
def test_shared_model_jacobians_match_central_differences(residual):
    from core.optim.bundle import BundleProblem
    from core.viewfield.precalibration import ViewField
    cam1 = registry_camera("fisheye_asin", 190.0)
    cam2 = cam1.__class__(cam1.model, cam1.params, ViewField((530.0, 499.0), (470.0, 466.0), -20.0))
    truth = make_truth(3, sigma=0.5, n_points=40, seed=3, camera=cam1)
    problem = BundleProblem([cam1, cam2], truth.poses, truth.points, truth.observations,
                            camera_index=np.array([0, 1, 1]), share_model=True)
    ev = BundleEvaluator(problem, residual)
    values = ev.initial_values()
    assert sorted(values) == ["centre_0", "centre_1", "model", "points", "poses"]
    r, jac = ev(values)
    for block in ("model", "centre_0", "centre_1"):
        dense = jac[block].to_sparse(r.size, 1).toarray()
        num = numeric_jacobian(ev, values, block)
        assert np.all(np.abs(dense - num).max(axis=0) <= 1e-5 * np.maximum(np.abs(num).max(axis=0), 1e-6))


@pytest.mark.parametrize("name,fov", MODELS)
def test_measured_rays_and_their_jacobian(name, fov):
    cam = registry_camera(name, fov)
    rng = np.random.default_rng(1)
    u = cam.r_max * 0.98 * np.sqrt(rng.uniform(size=(50, 1))) * np.stack(
        [np.cos(phi := rng.uniform(0, 2 * np.pi, 50)), np.sin(phi)], 1)
    pixels = np.vstack([cam.view_field.from_precalibrated(u), cam.view_field.center])   # also the centre
    m, J = rays_with_jacobian(cam, pixels)
    assert np.allclose(m, cam.pixels_to_rays(pixels), atol=1e-12)
    full = cam.full_params
    num = np.empty_like(J)
    for c in range(full.size):
        h = 1e-6 * max(1.0, abs(full[c]))
        d = np.zeros(full.size)
        d[c] = h
        num[:, :, c] = (cam.with_full_params(full + d).pixels_to_rays(pixels)
                        - cam.with_full_params(full - d).pixels_to_rays(pixels)) / (2 * h)
    assert np.abs(J - num).max() <= 1e-6 * max(1.0, np.abs(num).max())


def test_tangent_residuals_are_the_sine_of_the_angle_and_basis_free():
    rng = np.random.default_rng(3)
    m = rng.normal(size=(200, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    d = m + 0.1 * rng.normal(size=m.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    e, de_dd, de_dm = tangent_residuals(m, d)
    angle = np.arccos(np.clip(np.einsum("ni,ni->n", m, d), -1, 1))
    assert np.allclose(np.linalg.norm(e, axis=1), np.sin(angle), atol=1e-12)
    assert np.allclose(de_dd @ m[:, :, None], 0.0, atol=1e-12)     # the basis is tangent at m
    h = 1e-7
    for c in range(3):
        dm = np.zeros(3)
        dm[c] = h
        num = (tangent_residuals(m + dm, d)[0] - tangent_residuals(m - dm, d)[0]) / (2 * h)
        assert np.abs(de_dm[:, :, c] - num).max() < 1e-6


def _block_problem(rng, n_items=30, k=3, n_keep=8):
    """A random SPD H whose last n_items * k columns are block diagonal with (k, k) blocks."""
    n = n_keep + n_items * k
    J_rows = []
    for i in range(n_items):
        for _ in range(4):          # 4 residual rows per item, each touching one item and the kept columns
            row = np.zeros(n)
            row[:n_keep] = rng.normal(size=n_keep)
            row[n_keep + i * k: n_keep + (i + 1) * k] = rng.normal(size=k)
            J_rows.append(row)
    J = np.array(J_rows)
    return J.T @ J, n_keep


def test_schur_solution_equals_the_direct_solution():
    rng = np.random.default_rng(4)
    H, n_keep = _block_problem(rng)
    n = H.shape[0]
    g = rng.normal(size=n)
    damping = 1e-2 * np.diag(H)
    positions = elimination_positions(np.ones(n - n_keep, bool), 3, n_keep)
    delta = SchurSystem(sp.csr_matrix(H), positions).solve(damping, g)
    direct = np.linalg.solve(H + np.diag(damping), -g)
    assert np.allclose(delta, direct, rtol=1e-9, atol=1e-12)
    cov = SchurSystem(sp.csr_matrix(H), positions).kept_covariance()
    assert np.allclose(cov, np.linalg.inv(H)[:n_keep, :n_keep], rtol=1e-8)


def test_schur_with_frozen_coordinates_equals_the_reduced_direct_solution():
    rng = np.random.default_rng(5)
    H, n_keep = _block_problem(rng)
    free = np.ones(H.shape[0] - n_keep, bool)
    free[[0, 4, 5, 20]] = False                      # some point coordinates frozen
    keep_cols = np.concatenate([np.arange(n_keep), n_keep + np.flatnonzero(free)])
    Hr = H[np.ix_(keep_cols, keep_cols)]
    g = rng.normal(size=Hr.shape[0])
    positions = elimination_positions(free, 3, n_keep)
    delta = SchurSystem(sp.csr_matrix(Hr), positions).solve(np.zeros(Hr.shape[0]), g)
    assert np.allclose(delta, np.linalg.solve(Hr, -g), rtol=1e-9, atol=1e-12)


def test_schur_refuses_coupled_items():
    rng = np.random.default_rng(6)
    H, n_keep = _block_problem(rng, n_items=4)
    H[n_keep, n_keep + 3] = H[n_keep + 3, n_keep] = 0.5      # couple item 0 and item 1
    positions = elimination_positions(np.ones(12, bool), 3, n_keep)
    with pytest.raises(InputError, match="block diagonal"):
        SchurSystem(sp.csr_matrix(H), positions)


def test_lm_schur_option_matches_sparse_lu_and_validates():
    from core.optim.bundle import BundleOptions, bundle_adjust
    from tests.core.bundle_scenes import perturb_camera, perturb_poses
    truth = make_truth(3, sigma=0.5, n_points=150, seed=21)
    rng = np.random.default_rng(2)
    problem = truth.problem(camera=perturb_camera(truth.camera, rng), poses=perturb_poses(truth.poses, rng))
    schur = bundle_adjust(problem, BundleOptions(linear_solver="schur", max_iterations=8, cost_tol=0.0))
    lu = bundle_adjust(problem, BundleOptions(linear_solver="lu", max_iterations=8, cost_tol=0.0))
    assert schur.iterations == lu.iterations == 8
    assert np.isclose(schur.final_cost, lu.final_cost, rtol=1e-9)
    assert np.allclose(schur.points3d, lu.points3d, atol=1e-8)
    from core.optim.lm import LMOptions
    with pytest.raises(InputError):
        LMOptions(linear_solver="schur")                  # which block to eliminate?
    with pytest.raises(InputError):
        LMOptions(linear_solver="cholmod", eliminate="points")
