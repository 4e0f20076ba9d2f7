"""The Schur system built from dense Jacobian blocks (core.optim.schur.NormalEquations) against the dense
normal equations written out by hand, on random block structures: full and partial kept blocks, frozen items
and coordinates, row weights, and the fall-backs (a sparse kept Jacobian, misaligned rows, shared rows); and on
a small bundle adjustment against JᵀJ of central-difference Jacobians of its residuals."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

from core.errors import InputError
from core.optim.blocks import BlockJacobian, ParameterBlock
from core.optim.bundle import BundleEvaluator, BundleOptions, BundleProblem, gauge_frozen_poses, pose_plus
from core.optim.lm import robust_rho
from core.optim.schur import NormalEquations, SchurSystem, batched_inverse
from core.viewfield.precalibration import ViewField
from tests.core.bundle_scenes import make_truth, registry_camera
from tests.core.optim.test_bundle_jacobians import numeric_jacobian


def _structure(rng, M=60, V=4, K=15, n_cams=2, unique_pairs=False):
    """Observation o (rows 2o, 2o + 1) sees pose img[o], point pt[o], camera cam[o] and the shared lens."""
    img = rng.integers(0, V, M)
    pt = np.concatenate([np.arange(K), np.arange(K), rng.integers(0, K, M - 2 * K)])
    if unique_pairs:          # each point at most once per image, as in bundle adjustment
        img, pt = np.arange(M) // K, np.arange(M) % K
    cam = rng.integers(0, n_cams, M)
    return img, pt, cam


def _problem(rng, frozen_points=None, frozen_poses=None, sparse_lens=False, split_rows=False, unique_pairs=False):
    M, V, K, n_cams = 60, 4, 15, 2
    img, pt, cam = _structure(rng, M, V, K, n_cams, unique_pairs)
    rows = 2 * np.arange(M)
    blocks = [ParameterBlock("poses", np.zeros((V, 6)), frozen=False if frozen_poses is None else frozen_poses),
              ParameterBlock("cams", np.zeros((n_cams, 4))),
              ParameterBlock("lens", np.zeros((1, 5))),
              ParameterBlock("points", np.zeros((K, 3)), frozen=False if frozen_points is None else frozen_points)]
    J_pose = rng.normal(size=(M, 2, 6))
    J_point = rng.normal(size=(M, 2, 3))
    # camera k only on its observations (a partial block), given in a shuffled order
    order = rng.permutation(M)
    J_cam = rng.normal(size=(M, 2, 4))
    J_lens = rng.normal(size=(M, 2, 5))
    jac = {"poses": BlockJacobian(rows, img, J_pose),
           "cams": BlockJacobian(rows[order], cam[order], J_cam[order]),
           "points": BlockJacobian(rows, pt, J_point)}
    if sparse_lens:
        dense = np.zeros((2 * M, 5))
        dense[rows] = J_lens[:, 0]
        dense[rows + 1] = J_lens[:, 1]
        jac["lens"] = sp.csr_matrix(dense)
    elif split_rows:          # one block per scalar row (n = 1): not aligned with the point blocks
        jac["lens"] = BlockJacobian(np.concatenate([rows, rows + 1]), np.zeros(2 * M, np.int64),
                                    np.concatenate([J_lens[:, :1], J_lens[:, 1:]]))
    else:
        jac["lens"] = BlockJacobian(rows, np.zeros(M, np.int64), J_lens)
    # the dense Jacobian over all local coordinates, observation by observation
    J = np.zeros((2 * M, V * 6 + n_cams * 4 + 5 + K * 3))
    o_cam, o_lens, o_pt = V * 6, V * 6 + n_cams * 4, V * 6 + n_cams * 4 + 5
    for o in range(M):
        J[2 * o:2 * o + 2, 6 * img[o]:6 * img[o] + 6] = J_pose[o]
        J[2 * o:2 * o + 2, o_cam + 4 * cam[o]:o_cam + 4 * cam[o] + 4] = J_cam[o]
        J[2 * o:2 * o + 2, o_lens:o_lens + 5] = J_lens[o]
        J[2 * o:2 * o + 2, o_pt + 3 * pt[o]:o_pt + 3 * pt[o] + 3] = J_point[o]
    free = np.concatenate([b.free_mask() for b in blocks])
    return blocks, jac, J[:, free], rng.normal(size=2 * M)


def _check_against_dense(blocks, jac, J, r, w):
    schur, g, diag = NormalEquations(blocks, "points")(jac, r, w)
    w = np.ones(r.size) if w is None else w
    Jw = J * w[:, None]
    H = Jw.T @ Jw
    assert np.allclose(g, Jw.T @ (w * r), rtol=1e-12, atol=1e-10)
    assert np.allclose(diag, np.diag(H), rtol=1e-12, atol=1e-10)
    damping = 1e-2 * np.diag(H) + 1e-3
    delta = schur.solve(damping, g)
    assert np.allclose(delta, np.linalg.solve(H + np.diag(damping), -g), rtol=1e-8, atol=1e-10)
    n_kept = schur.keep.size
    cov = schur.kept_covariance()
    assert np.allclose(cov, np.linalg.inv(H)[:n_kept, :n_kept], rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("variant", ["aligned", "unique_pairs", "many_combos", "sparse_lens", "split_rows"])
def test_block_built_schur_equals_the_dense_normal_equations(variant, monkeypatch):
    if variant == "many_combos":                     # the per-observation products instead of one per combo
        monkeypatch.setattr("core.optim.schur._MAX_COMBO_PRODUCTS", 0)
    rng = np.random.default_rng(3)
    frozen_points = np.zeros((15, 3), bool)
    frozen_points[2] = True                          # a whole point frozen
    frozen_points[5, 1] = True                       # one coordinate of another
    frozen_poses = np.zeros((4, 6), bool)
    frozen_poses[0] = True                           # the gauge: first pose and one translation coordinate
    frozen_poses[1, 4] = True
    blocks, jac, J, r = _problem(rng, frozen_points, frozen_poses, sparse_lens=variant == "sparse_lens",
                                 split_rows=variant == "split_rows", unique_pairs=variant == "unique_pairs")
    w = rng.uniform(0.2, 1.5, size=r.size)
    w[:6] = 0.0                                      # rows dropped (e.g. outliers)
    _check_against_dense(blocks, jac, J, r, w)
    _check_against_dense(blocks, jac, J, r, None)    # unit weights


def test_rows_shared_by_two_blocks_of_one_point_fall_back_and_coupled_points_are_refused():
    rng = np.random.default_rng(4)
    blocks, jac, J, r = _problem(rng)
    Jp = jac["points"]
    # the point Jacobian given as two halves on the same rows (same items): summed, as the sparse matrix does
    half = rng.normal(size=Jp.blocks.shape)
    jac["points"] = BlockJacobian(np.concatenate([Jp.rows, Jp.rows]), np.concatenate([Jp.items, Jp.items]),
                                  np.concatenate([Jp.blocks - half, half]))
    _check_against_dense(blocks, jac, J, r, np.ones(r.size))
    other = (Jp.items + 1) % blocks[3].n_items
    jac["points"] = BlockJacobian(np.concatenate([Jp.rows, Jp.rows]), np.concatenate([Jp.items, other]),
                                  np.concatenate([Jp.blocks, half]))
    with pytest.raises(InputError, match="block diagonal"):
        NormalEquations(blocks, "points")(jac, r)


def test_batched_inverse_of_small_blocks_and_singular_blocks():
    rng = np.random.default_rng(5)
    for k in (1, 2, 3, 4):
        A = rng.normal(size=(50, k, k))
        M = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(k)
        assert np.allclose(batched_inverse(M) @ M, np.eye(k), atol=1e-9)
    singular = np.zeros((2, 3, 3))
    singular[0] = np.eye(3)
    assert not np.all(np.isfinite(batched_inverse(singular)[1]))
    assert np.allclose(batched_inverse(singular)[0], np.eye(3))


def test_schur_solve_reports_a_singular_point_block_as_non_finite():
    rng = np.random.default_rng(6)
    blocks, jac, J, r = _problem(rng)
    schur, g, _ = NormalEquations(blocks, "points")(jac, r)
    assert isinstance(schur, SchurSystem)
    damping = np.zeros(g.size)
    assert np.all(np.isfinite(schur.solve(damping, g)))
    w = np.repeat(jac["points"].items != 14, 2).astype(float)     # every observation of point 14 dropped
    unseen = NormalEquations(blocks, "points")(jac, r, w)[0]
    assert not np.all(np.isfinite(unseen.solve(damping, g)))



def _dense_from_schur(schur: SchurSystem) -> np.ndarray:
    """H (n, n) put back together from the parts U, W and V of a SchurSystem."""
    H = np.zeros((schur.n, schur.n))
    H[np.ix_(schur.keep, schur.keep)] = schur.U.toarray() if sp.issparse(schur.U) else schur.U
    W = schur.W.toarray()
    H[np.ix_(schur.keep, schur.elim)] = W
    H[np.ix_(schur.elim, schur.keep)] = W.T
    for q in range(schur.K):
        used = schur.slot_used[q]
        cols = schur.positions[q, used]
        H[np.ix_(cols, cols)] = schur.V[q][np.ix_(used, used)]
    return H


@pytest.mark.parametrize("residual,share_model", [("pixel", False), ("angular", True)])
def test_bundle_normal_equations_equal_those_of_central_difference_jacobians(residual, share_model):
    """The system that the Levenberg-Marquardt loop solves for a bundle adjustment (3 fish-eye views past
    90 degrees, the gauge frozen, a frozen centre coordinate, a frozen point and a frozen point coordinate,
    Cauchy row weights), assembled from the analytic Jacobian blocks, is JᵀWᵀWJ and JᵀWᵀW r of the
    central-difference Jacobian J of the same residuals."""
    cam = registry_camera("fisheye_asin", 190.0)
    truth = make_truth(3, sigma=0.5, n_points=12, seed=7, camera=cam)
    if share_model:          # one lens, a centre per view field: partial kept blocks
        cam2 = cam.__class__(cam.model, cam.params, ViewField((530.0, 499.0), (470.0, 466.0), -20.0))
        problem = BundleProblem([cam, cam2], truth.poses, truth.points, truth.observations,
                                camera_index=np.array([0, 1, 1]), share_model=True)
    else:
        problem = truth.problem()
    evaluator = BundleEvaluator(problem, residual)
    values = evaluator.initial_values()
    values["points"] = values["points"] + np.random.default_rng(1).normal(scale=0.05, size=values["points"].shape)
    assert np.any(evaluator.points_in_cameras(values)[0][:, 2] < 0)        # rays past 90 degrees
    frozen_points = np.zeros(values["points"].shape, bool)
    frozen_points[0] = True
    frozen_points[3, 2] = True
    blocks = [ParameterBlock("poses", values["poses"], 6, pose_plus, gauge_frozen_poses(problem, BundleOptions()))]
    for name, _, _ in evaluator.intrinsic_layout():
        frozen = np.zeros(values[name].shape, bool)
        frozen[0, -1] = name != "model"                                        # the centre's y
        blocks.append(ParameterBlock(name, values[name], frozen=frozen))
    blocks.append(ParameterBlock("points", values["points"], frozen=frozen_points))

    r, jac = evaluator(values)
    w = np.sqrt(robust_rho(r * r, "cauchy", 1.0)[1])                           # the loop's reweighting
    J = np.hstack([numeric_jacobian(evaluator, values, b.name)[:, b.free_mask()] for b in blocks])
    Jw = J * w[:, None]
    H, g = Jw.T @ Jw, Jw.T @ (w * r)
    schur, g_built, diag_built = NormalEquations(blocks, "points")(jac, r, w)

    scale = np.sqrt(np.outer(np.diag(H), np.diag(H)))                         # |H_ij| <= sqrt(H_ii H_jj)
    H_built = _dense_from_schur(schur)
    assert np.all(np.abs(H_built - H) <= 1e-6 * scale)
    assert np.allclose(diag_built, np.diag(H), rtol=1e-6, atol=0)
    assert np.all(np.abs(g_built - g) <= 1e-6 * np.abs(Jw).T @ np.abs(w * r))
    # the reduction to the kept variables solves the assembled system
    damping = 1e-3 * np.diag(H_built)
    delta = schur.solve(damping, g_built)
    assert np.allclose(delta, np.linalg.solve(H_built + np.diag(damping), -g_built), rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("dense_rows", [0, 5])
def test_reduced_system_by_row_groups_equals_the_dense_product(dense_rows):
    """S = U - W V⁻¹ Wᵀ summed by row groups (rows of one pose see the points of its image; two poses with one
    support share a group and are not contiguous; a shared lens touches every point) against the product
    written out over all points, and the solve of the damped system against a dense solve of the full H."""
    rng = np.random.default_rng(7)
    K, k, n_img = 300, 3, 8
    n_c = 6 * n_img + dense_rows
    W = np.zeros((n_c, K, k))
    seen = [rng.choice(K, 60, replace=False) for _ in range(n_img)]
    seen[5] = seen[2]                                  # images 2 and 5 see the same points: one group
    for im, points in enumerate(seen):
        W[6 * im:6 * im + 6, points] = rng.normal(size=(6, len(points), k))
    W[6 * n_img:, :] = rng.normal(size=(dense_rows, K, k))
    A = rng.normal(size=(K, k, k))
    V = A @ A.transpose(0, 2, 1) + np.eye(k)
    B = rng.normal(size=(n_c, n_c))
    U = B @ B.T + n_c * K * np.eye(n_c)
    positions = n_c + np.arange(K * k).reshape(K, k)
    system = SchurSystem.from_blocks(n_c + K * k, positions, U, W.reshape(n_c, -1), V)
    assert system._row_groups() is not None             # the grouped path is the one tested
    Vinv = np.linalg.inv(V)
    expected = U - np.einsum("cpi,pij,dpj->cd", W, Vinv, W)
    assert np.allclose(system._reduced(Vinv), expected, rtol=1e-12, atol=1e-9 * np.abs(expected).max())
    H = np.zeros((n_c + K * k,) * 2)
    H[:n_c, :n_c] = U
    H[:n_c, n_c:] = W.reshape(n_c, -1)
    H[n_c:, :n_c] = W.reshape(n_c, -1).T
    H[n_c:, n_c:] = scipy.linalg.block_diag(*V)
    damping, g = np.full(len(H), 0.1), rng.normal(size=len(H))
    assert np.allclose(system.solve(damping, g), np.linalg.solve(H + np.diag(damping), -g), rtol=1e-8, atol=1e-10)


def test_w_by_rows_equals_w_whole(monkeypatch):
    """A bundle whose W = J_cᵀ J_e would be too big whole (images x points) is formed by rows, an image's pose
    with the points it sees and the shared camera's rows dense (SchurSystem.from_groups): on 5 fish-eye views past
    90 degrees (the gauge frozen, a frozen point coordinate, Cauchy row weights) the damped solve, the gradient
    and the kept covariance equal those of W whole, and both solve the assembled system."""
    cam = registry_camera("fisheye_asin", 190.0)
    truth = make_truth(5, sigma=0.5, n_points=80, seed=3, camera=cam)
    evaluator = BundleEvaluator(truth.problem(), "pixel")
    values = evaluator.initial_values()
    values["points"] = values["points"] + np.random.default_rng(2).normal(scale=0.02, size=values["points"].shape)
    frozen_points = np.zeros(values["points"].shape, bool)
    frozen_points[3, 2] = True
    blocks = [ParameterBlock("poses", values["poses"], 6, pose_plus,
                             gauge_frozen_poses(truth.problem(), BundleOptions()))]
    blocks += [ParameterBlock(name, values[name]) for name, _, _ in evaluator.intrinsic_layout()]
    blocks.append(ParameterBlock("points", values["points"], frozen=frozen_points))
    r, jac = evaluator(values)
    w = np.sqrt(robust_rho(r * r, "cauchy", 1.0)[1])
    whole, g_whole, diag_whole = NormalEquations(blocks, "points")(jac, r, w)
    assert not whole.by_rows
    monkeypatch.setattr("core.optim.schur.DENSE_W_LIMIT", 6 * len(truth.poses) * 6 * len(truth.poses))
    by_rows, g_rows, diag_rows = NormalEquations(blocks, "points")(jac, r, w)
    assert by_rows.by_rows                                       # the path tested
    assert np.allclose(g_rows, g_whole, rtol=1e-12, atol=1e-12 * np.abs(g_whole).max())
    assert np.allclose(diag_rows, diag_whole, rtol=1e-12, atol=0)
    H = _dense_from_schur(whole)
    damping = 1e-3 * np.diag(H)
    delta = by_rows.solve(damping, g_rows)
    assert np.allclose(delta, np.linalg.solve(H + np.diag(damping), -g_whole), rtol=1e-7, atol=1e-12)
    assert np.allclose(delta, whole.solve(damping, g_whole), rtol=1e-9, atol=1e-14)
    cov = whole.kept_covariance()
    assert np.allclose(by_rows.kept_covariance(), cov, rtol=1e-7, atol=1e-9 * np.abs(cov).max())


def test_a_bundle_of_more_images_than_dense_w_max_items_keeps_w_by_rows_with_the_same_solve(monkeypatch):
    """Past DENSE_W_MAX_ITEMS images W is kept by rows however small it is, and its reduced system (the pose rows'
    sparse product) solves as W whole does; 20 images keep W whole."""
    cam = registry_camera("fisheye_asin", 190.0)
    systems = {}
    for n_views in (20, 24):
        truth = make_truth(n_views, sigma=0.5, n_points=60, seed=5, camera=cam)
        evaluator = BundleEvaluator(truth.problem(), "pixel")
        values = evaluator.initial_values()
        blocks = [ParameterBlock("poses", values["poses"], 6, pose_plus,
                                 gauge_frozen_poses(truth.problem(), BundleOptions()))]
        blocks += [ParameterBlock(name, values[name]) for name, _, _ in evaluator.intrinsic_layout()]
        blocks.append(ParameterBlock("points", values["points"]))
        r, jac = evaluator(values)
        systems[n_views] = NormalEquations(blocks, "points")(jac, r)
    assert not systems[20][0].by_rows
    by_rows, g, _ = systems[24]
    assert by_rows.by_rows
    monkeypatch.setattr("core.optim.schur.DENSE_W_MAX_ITEMS", 100)
    whole = NormalEquations(blocks, "points")(jac, r)[0]
    assert not whole.by_rows
    damping = 1e-3 * np.ones(len(g))
    expected = np.linalg.solve(_dense_from_schur(whole) + np.diag(damping), -g)
    assert np.allclose(whole.solve(damping, g), expected, rtol=1e-7, atol=1e-12)
    assert np.allclose(by_rows.solve(damping, g), expected, rtol=1e-7, atol=1e-12)
