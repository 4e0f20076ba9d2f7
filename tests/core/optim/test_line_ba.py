"""Line bundle adjustment: NLIN (cameras fixed) and MLE (metric and projective cameras), Bartoli & Sturm §5."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.geometry.lines import orthonormal_from_plucker, orthonormal_update, plucker_from_orthonormal, project_lines
from core.optim.line_ba import (REFLECTION, LineBAOptions, bundle_adjust_lines, camera_parameter_count,
                                decompose_projection, line_image_jacobian_wrt_camera, refine_lines)
from core.solvers.line_triangulation import reprojection_rms, triangulate_lines
from core.synthetic.lines import LineSceneOptions, perturb_cameras, simulate_line_scene


def _truth_cos(lines, truth):
    truth = truth / np.linalg.norm(truth, axis=1, keepdims=True)
    return np.abs(np.einsum("mi,mi->m", lines / np.linalg.norm(lines, axis=1, keepdims=True), truth))


def test_line_image_jacobian_wrt_camera_matches_central_differences():
    rng = np.random.default_rng(0)
    P, L = rng.normal(size=(6, 3, 4)), rng.normal(size=(6, 6))
    J = line_image_jacobian_wrt_camera(P, L)
    h = 1e-6
    J_num = np.zeros_like(J)
    for k in range(12):
        E = np.zeros(12)
        E[k] = h
        J_num[:, :, k] = (project_lines(P + E.reshape(3, 4), L) - project_lines(P - E.reshape(3, 4), L)) / (2 * h)
    assert np.max(np.abs(J - J_num)) < 1e-7


def test_decomposition_reproduces_the_camera():
    scene = simulate_line_scene(LineSceneOptions(n_views=4, seed=1))
    for P in (scene.P, -3.0 * scene.P):
        K, R, t = decompose_projection(P)
        assert np.allclose(np.linalg.det(R), 1)
        assert np.allclose(K, scene.K, atol=1e-6)
        rebuilt = K @ np.concatenate([R, t[:, :, None]], axis=2)
        cos = np.einsum("vij,vij->v", rebuilt, P) / (np.linalg.norm(rebuilt, axis=(1, 2)) * np.linalg.norm(P, axis=(1, 2)))
        assert np.allclose(np.abs(cos), 1)


def test_nlin_recovers_the_lines_from_a_perturbed_start_without_noise():
    scene = simulate_line_scene(LineSceneOptions(n_lines=25, n_views=3, noise_px=0.0, seed=2))
    rng = np.random.default_rng(2)
    U, W = orthonormal_from_plucker(scene.lines)
    start = plucker_from_orthonormal(*orthonormal_update(U, W, rng.normal(scale=0.01, size=(25, 4))))
    assert np.sqrt(np.mean(reprojection_rms(scene.P, start, scene.segments, scene.visible) ** 2)) > 1.0
    res = refine_lines(scene.P, scene.segments, scene.visible, start)
    assert res.rms_px < 1e-6
    assert np.allclose(_truth_cos(res.lines, scene.lines), 1, atol=1e-10)


@pytest.mark.parametrize("camera_model", ["metric", "projective"])
def test_mle_recovers_from_perturbed_cameras_without_noise(camera_model):
    scene = simulate_line_scene(LineSceneOptions(n_lines=30, n_views=4, noise_px=0.0, seed=3))
    P0 = perturb_cameras(scene.P, scene.endpoints.reshape(-1, 3), 2.0, seed=3)
    start = triangulate_lines(P0, scene.segments, scene.visible, "qlin2")
    assert np.sqrt(np.mean(start.rms_px ** 2)) > 0.3          # the perturbation is visible
    res = bundle_adjust_lines(P0, scene.segments, scene.visible, start.lines, LineBAOptions(camera_model))
    assert res.rms_px < 1e-4
    # the reconstruction reprojects exactly: projective ambiguity allowed, the reprojections are not
    assert reprojection_rms(res.P, res.lines, scene.segments, scene.visible).max() < 1e-4
    if camera_model == "metric":   # the similarity gauge is that of the input: first camera's pose kept
        _, R_in, t_in = decompose_projection(P0[:1])
        _, R_out, t_out = decompose_projection(res.P[:1])
        assert np.allclose(R_out, R_in, atol=1e-9) and np.allclose(t_out, t_in, atol=1e-9)


def test_perturbation_has_the_requested_size():
    scene = simulate_line_scene(LineSceneOptions(n_lines=40, n_views=3, seed=4))
    X = scene.endpoints.reshape(-1, 3)
    P1 = perturb_cameras(scene.P, X, 1.5, seed=7)
    Xh = np.hstack([X, np.ones((len(X), 1))])
    for P, Q in zip(scene.P, P1):
        a, b = Xh @ P.T, Xh @ Q.T
        d = a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]
        assert np.sqrt(np.mean(np.sum(d ** 2, axis=1))) == pytest.approx(1.5, rel=1e-6)
    assert np.array_equal(perturb_cameras(scene.P, X, 0.0), scene.P)


def test_mle_in_a_reflected_frame_gives_the_same_result():
    """VGG model_house / corridor: P' = P diag(-1,-1,-1,1) with X' = -X projects identically."""
    scene = simulate_line_scene(LineSceneOptions(n_lines=20, n_views=3, noise_px=0.5, seed=5))
    P0 = perturb_cameras(scene.P, scene.endpoints.reshape(-1, 3), 1.0, seed=5)
    start = triangulate_lines(P0, scene.segments, scene.visible, "qlin2")
    direct = bundle_adjust_lines(P0, scene.segments, scene.visible, start.lines)
    flip = np.array([1, 1, 1, -1, -1, -1.0])
    reflected = bundle_adjust_lines(P0 @ REFLECTION, scene.segments, scene.visible, start.lines * flip)
    assert not direct.reflected and reflected.reflected
    assert reflected.rms_px == pytest.approx(direct.rms_px, rel=1e-3)
    assert np.allclose(_truth_cos(reflected.lines * flip, direct.lines), 1, atol=1e-4)


def test_mle_reaches_the_bound_and_the_paper_ordering():
    """1 px noise, cameras perturbed by 1 px, 40 lines in 4 views (moderate size)."""
    sums = dict(lin=0.0, qlin1=0.0, qlin2=0.0, nlin=0.0, mle=0.0)
    n_total, d_total = 0, 0
    for seed in range(4):
        sc = simulate_line_scene(LineSceneOptions(n_lines=40, n_views=4, noise_px=1.0, seed=seed))
        P0 = perturb_cameras(sc.P, sc.endpoints.reshape(-1, 3), 1.0, seed=seed)
        n = 2 * sc.visible.sum()
        for m in ("lin", "qlin1", "qlin2"):
            r = triangulate_lines(P0, sc.segments, sc.visible, m)
            sums[m] += np.sum(r.rms_px ** 2 * 2 * sc.visible.sum(axis=1))
        sums["nlin"] += refine_lines(P0, sc.segments, sc.visible, r.lines).rms_px ** 2 * n
        mle = bundle_adjust_lines(P0, sc.segments, sc.visible, r.lines, LineBAOptions("projective"))
        sums["mle"] += mle.rms_px ** 2 * n
        n_total += n
        d_total += 4 * 40 + camera_parameter_count("projective", 4)
    rms = {k: np.sqrt(v / n_total) for k, v in sums.items()}
    assert rms["lin"] >= rms["qlin1"] > rms["qlin2"] >= rms["mle"]
    assert abs(rms["qlin2"] - rms["nlin"]) <= 0.01 * rms["nlin"]
    bound = np.sqrt((n_total - d_total) / n_total)
    # chi-square with n_total - d_total = 4 x 131 dof: relative std of the RMS sqrt(1 / (2 * 524)) = 3.1 %
    assert abs(rms["mle"] - bound) < 3 * 0.031 * bound


# ---- constrained cases (§5.3 table) and shared intrinsics ----------------------------------------------

def _moved(lines, p):
    """Lines (M, 6) moved by the orthonormal update p (4,) of Table 4."""
    U, W = orthonormal_from_plucker(lines)
    return plucker_from_orthonormal(*orthonormal_update(U, W, np.broadcast_to(p, (lines.shape[0], 4))))


def _direction(L):
    b = L[:, 3:] / np.linalg.norm(L[:, 3:], axis=1, keepdims=True)
    return b * np.sign(b[:, :1] + 1e-300)


def _normal(L):
    a = L[:, :3] / np.linalg.norm(L[:, :3], axis=1, keepdims=True)
    return a * np.sign(a[:, :1] + 1e-300)


def _distance(L):
    return np.linalg.norm(L[:, :3], axis=1) / np.linalg.norm(L[:, 3:], axis=1)


@pytest.mark.parametrize("constraint, move, invariant", [
    ("fixed_direction", (0.0, 0.05, 0.0, 0.05), _direction),
    ("fixed_plane", (0.05, 0.0, 0.0, 0.05), _normal),
    ("fixed_distance", (0.04, -0.03, 0.05, 0.0), _distance),
])
def test_constrained_nlin_keeps_its_invariant_and_finds_lines_that_satisfy_it(constraint, move, invariant):
    """Noise-free data, start moved off the truth along the constraint's own family: the constrained NLIN
    returns the true lines (to numerical precision) and the constrained quantity of the start exactly."""
    scene = simulate_line_scene(LineSceneOptions(n_lines=10, n_views=3, noise_px=0.0, seed=4))
    start = _moved(scene.lines, np.array(move))
    assert np.allclose(invariant(start), invariant(scene.lines), atol=1e-12)
    assert reprojection_rms(scene.P, start, scene.segments, scene.visible).min() > 0.5
    res = refine_lines(scene.P, scene.segments, scene.visible, start, constraints=constraint)
    assert np.allclose(invariant(res.lines), invariant(start), atol=1e-10)
    assert res.rms_px < 1e-6
    assert _truth_cos(res.lines, scene.lines).min() > 1 - 1e-10


def test_a_constraint_binds():
    """Start with a wrong direction: fixed-direction NLIN keeps it (the error stays high), free NLIN finds
    the true line; per-line constraints mix both."""
    scene = simulate_line_scene(LineSceneOptions(n_lines=6, n_views=3, noise_px=0.0, seed=2))
    start = _moved(scene.lines, np.array([0.05, 0.0, 0.05, 0.0]))
    fixed = refine_lines(scene.P, scene.segments, scene.visible, start, constraints="fixed_direction")
    assert np.allclose(_direction(fixed.lines), _direction(start), atol=1e-10)
    assert fixed.rms_px > 0.1
    mixed = refine_lines(scene.P, scene.segments, scene.visible, start,
                         constraints=("free",) * 3 + ("fixed_direction",) * 3)
    rms = reprojection_rms(scene.P, mixed.lines, scene.segments, scene.visible)
    assert rms[:3].max() < 1e-6 and rms[3:].min() > 0.1
    assert np.allclose(_direction(mixed.lines[3:]), _direction(start[3:]), atol=1e-10)


@pytest.mark.parametrize("camera_model", ["metric", "projective"])
def test_mle_with_fixed_directions_keeps_them_exactly(camera_model):
    scene = simulate_line_scene(LineSceneOptions(n_lines=30, n_views=4, noise_px=0.5, seed=6))
    P0 = perturb_cameras(scene.P, scene.endpoints.reshape(-1, 3), 0.5, seed=7)
    start = triangulate_lines(P0, scene.segments, scene.visible, "qlin2").lines
    free = bundle_adjust_lines(P0, scene.segments, scene.visible, start, LineBAOptions(camera_model))
    res = bundle_adjust_lines(P0, scene.segments, scene.visible, start,
                              LineBAOptions(camera_model, line_constraints="fixed_direction"))
    assert np.allclose(_direction(res.lines), _direction(start), atol=1e-9)
    assert free.rms_px <= res.rms_px < reprojection_rms(P0, start, scene.segments, scene.visible).max()


def test_line_constraint_options_validate():
    with pytest.raises(InputError, match="constraint"):
        LineBAOptions(line_constraints="fixed_everything")
    scene = simulate_line_scene(LineSceneOptions(n_lines=4, n_views=3, noise_px=0.0))
    with pytest.raises(InputError, match="4 lines"):
        refine_lines(scene.P, scene.segments, scene.visible, scene.lines, constraints=("free", "free"))
    with pytest.raises(InputError, match="metric"):
        LineBAOptions("projective", shared_intrinsics=True)


def test_mle_with_shared_intrinsics():
    """One K for all views (the simulated cameras share theirs): the result has identical intrinsics in every
    view, and its RMS meets the bound with d = 4 M + 6 V - 2 (poses, one K, minus a similarity); per-view
    intrinsics (more parameters) fit at least as well."""
    noise, M, V, seeds = 1.0, 40, 6, range(3)
    sq = {"shared": 0.0, "per_view": 0.0}
    N = d = 0
    for seed in seeds:
        scene = simulate_line_scene(LineSceneOptions(n_lines=M, n_views=V, noise_px=noise, seed=seed))
        P0 = perturb_cameras(scene.P, scene.endpoints.reshape(-1, 3), noise, seed=seed + 50)
        start = triangulate_lines(P0, scene.segments, scene.visible, "qlin2").lines
        for key, shared in (("shared", True), ("per_view", False)):
            res = bundle_adjust_lines(P0, scene.segments, scene.visible, start,
                                      LineBAOptions("metric", shared_intrinsics=shared))
            sq[key] += res.rms_px ** 2 * 2 * scene.visible.sum()
            if shared:
                K = decompose_projection(res.P)[0]
                assert np.allclose(K, K[0], atol=1e-8 * K[0, 0, 0])
        N += 2 * int(scene.visible.sum())
        d += 4 * M + camera_parameter_count("metric", V, shared_intrinsics=True)
    assert camera_parameter_count("metric", V, shared_intrinsics=True) == 6 * V - 2
    rms = {k: np.sqrt(v / N) for k, v in sq.items()}
    bound = noise * np.sqrt((N - d) / N)
    # relative std of the RMS: 1 / sqrt(2 (N - d)) = 2.4 % for 3 x 286 degrees of freedom; 3 sigma
    assert abs(rms["shared"] / bound - 1) < 3 / np.sqrt(2 * (N - d))
    assert rms["per_view"] <= rms["shared"] * (1 + 1e-6)


def _reprojection_jacobian(scene):
    """Central-difference Jacobian (N, 12 V + 4 M) of the signed endpoint distances with respect to the camera
    entries (step relative to each camera row) and the 4-parameter line updates (Table 4), columns unit-norm."""
    from core.geometry.lines import line_projection_matrix, point_line_distance
    from core.optim.line_params import line_plus, line_values, lines_from_values
    M, V = scene.visible.shape
    pix = scene.segments.reshape(M, V, 2, 2)
    x0 = line_values(scene.lines)

    def residuals(P, x):
        l = np.einsum("vij,mj->mvi", line_projection_matrix(P), lines_from_values(x))
        return point_line_distance(pix, l[:, :, None, :]).ravel()

    h, cols = 1e-5, []
    for k in range(12 * V):
        dP = np.zeros_like(scene.P)
        dP.flat[k] = h * np.linalg.norm(scene.P[k // 12, (k % 12) // 4])
        cols.append(residuals(scene.P + dP, x0) - residuals(scene.P - dP, x0))
    for k in range(4 * M):
        dx = np.zeros((M, 4))
        dx.flat[k] = h
        cols.append(residuals(scene.P, line_plus(x0, dx)) - residuals(scene.P, line_plus(x0, -dx)))
    J = np.array(cols).T
    return J / np.linalg.norm(J, axis=0)


@pytest.mark.parametrize("distance", [10.0, 30.0])
def test_the_bound_counts_every_absorbed_dimension(distance):
    """The bound σ √((N − d)/N) uses d = 4 M + 11 V − 15: the rank of the reprojection Jacobian over the
    projective cameras and the lines (12 V entries, minus a scale per camera and the 15-dimensional
    projective gauge). Checked independently of the MLE at 10 m and at 30 m, where the MLE at 1 px falls
    3–4 % below the bound: the Jacobian still has exactly d non-zero singular values, with a gap of over four
    orders of magnitude to the gauge, so d is not what goes wrong at long range (docs/lines.md: the bound is
    first order; at 0.1 px the MLE meets it at 30 m too)."""
    scene = simulate_line_scene(LineSceneOptions(n_lines=20, n_views=3, noise_px=0.0, distance=distance, seed=0))
    s = np.linalg.svd(_reprojection_jacobian(scene), compute_uv=False)
    d = 4 * 20 + camera_parameter_count("projective", 3)
    assert d == 98 and s.size == 12 * 3 + 4 * 20
    assert s[d - 1] / s[0] > 1e-3                  # the smallest absorbed dimension is observable
    assert s[d] / s[d - 1] < 1e-4                  # the rest is gauge (camera scales, projective frame)
