"""Lines on omnidirectional cameras: great circles, spherical LIN/QLIN2, the angular/pixel MLE (with points)."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.geometry.lines import LineGeometryError
from core.geometry.sphere_lines import angular_residuals, fit_great_circle, interpretation_normals
from core.optim.bundle import BundleOptions, BundleProblem
from core.optim.line_params import line_plus, line_values
from core.optim.bundle import pose_plus
from core.optim.sphere_line_ba import (LinePixels, SphereLineBAOptions, SphereLineEvaluator, adjust_points_and_lines,
                                       bundle_adjust_sphere_lines, pixel_residuals)
from core.solvers.sphere_line_triangulation import (RayObservations, SphereTriangulationOptions,
                                                    triangulate_lines_from_rays)
from core.geometry.transforms import Rigid3
from core.synthetic import observe_segments
from tests.core.sphere_line_scenes import fisheye_camera, make_scene, paracatadioptric_camera

CAMERAS = {"fisheye190": fisheye_camera, "para210": paracatadioptric_camera}


@pytest.fixture(scope="module", params=list(CAMERAS))
def noisy(request):
    return make_scene(CAMERAS[request.param](), sigma=0.5)


@pytest.fixture(scope="module", params=list(CAMERAS))
def exact(request):
    return make_scene(CAMERAS[request.param](), sigma=0.0)


def _same_line(L, L_true):
    """Lines equal up to scale and sign (M,) -> max |sin| of the angle between the 6-vectors."""
    L = L / np.linalg.norm(L, axis=1, keepdims=True)
    return np.sqrt(np.maximum(0.0, 1 - np.einsum("mi,mi->m", L, L_true) ** 2))


# ---- geometry ---------------------------------------------------------------------------------------
def test_line_images_are_great_circles_also_past_90_degrees(exact):
    n = interpretation_normals(exact.lines[exact.obs.line], exact.R[exact.obs.view], exact.t[exact.obs.view])
    assert np.sum(exact.obs.rays[:, 2] < -0.02) > 20, "the scene must contain rays past 90 deg off-axis"
    assert np.max(np.abs(angular_residuals(n, exact.obs.rays))) < 1e-9
    # the great circle fitted to one line's rays in one view is its interpretation plane
    sel = (exact.obs.line == 0) & (exact.obs.view == exact.obs.view[exact.obs.line == 0][0])
    n_fit = fit_great_circle(exact.obs.rays[sel])
    assert abs(abs(n_fit @ n[sel][0]) - 1) < 1e-12


def test_fit_great_circle_rejects_a_single_direction():
    with pytest.raises(LineGeometryError):
        fit_great_circle(np.tile([0.0, 0.6, 0.8], (5, 1)))


@pytest.mark.parametrize("name", list(CAMERAS))
def test_pixel_residual_is_the_distance_to_the_image_curve(name):
    """Move pixels of a line's image off the curve by known amounts; the residual recovers the distance
    (measured independently, to a densely sampled projection of the true line)."""
    camera = CAMERAS[name]()
    pose = Rigid3(np.eye(3), np.zeros(3))
    segment = np.array([[-3.0, -0.8, -0.5, 3.0, -0.8, 2.5]])             # passes behind the camera (z < 0)
    dense = observe_segments(camera, pose, segment, n_samples=20000)
    curve = dense.pixels_true[0][dense.visible[0]]
    rng = np.random.default_rng(4)
    idx = rng.choice(np.arange(100, len(curve) - 100), 40, replace=False)
    tangent = curve[idx + 1] - curve[idx - 1]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.linalg.norm(tangent, axis=1)[:, None]
    offset = rng.uniform(-2.0, 2.0, 40)
    pixels = curve[idx] + offset[:, None] * normal
    distance = np.min(np.linalg.norm(pixels[:, None] - curve[None], axis=2), axis=1)
    from core.geometry.lines import plucker_from_points
    L = plucker_from_points(segment[:, :3], segment[:, 3:])
    n = interpretation_normals(np.repeat(L, 40, 0), np.eye(3)[None], np.zeros((1, 3)))
    r = pixel_residuals(camera, pixels, n)
    # first order in the offset: the curvature of the image curve makes the error O(offset²/radius)
    assert np.all(np.abs(np.abs(r) - distance) < 0.02 + 0.01 * distance), np.abs(np.abs(r) - distance).max()
    assert distance.max() > 1.5
    assert np.all(np.sign(r) == np.sign(r[0] * offset / offset[0]))


# ---- triangulation ----------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["lin", "qlin2"])
def test_triangulation_is_exact_without_noise(exact, method):
    """QLIN2 on every line; LIN on lines seen in >= 3 views (in two views its null space also holds the
    line through both centres, whose moment vanishes in both cameras)."""
    res = triangulate_lines_from_rays(exact.R, exact.t, exact.obs, method)
    seen = np.zeros((len(exact.lines), len(exact.R)), bool)
    seen[exact.obs.line, exact.obs.view] = True
    check = seen.sum(axis=1) >= (3 if method == "lin" else 2)
    assert check.sum() >= 10
    assert np.max(_same_line(res.lines, exact.lines)[check]) < 1e-7
    assert np.max(res.rms[check]) < 1e-5


def test_qlin2_reaches_the_noise_level(noisy):
    res = triangulate_lines_from_rays(noisy.R, noisy.t, noisy.obs, "qlin2")
    n_rays = np.bincount(noisy.obs.line)
    rms = np.sqrt(np.sum(res.rms ** 2 * n_rays) / n_rays.sum())
    assert rms < 1.1 * noisy.sigma                       # the ML value is about sigma (few params per line)
    assert np.max(res.rms) < 2 * noisy.sigma             # no line left far off (LIN is, on distant lines)


def test_triangulation_rejects_a_line_seen_once(exact):
    o = exact.obs
    keep = (o.line != 0) | (o.view == o.view[o.line == 0][0])
    obs = RayObservations(o.line[keep], o.view[keep], o.rays[keep], o.ray_jacobians[keep])
    with pytest.raises(InputError, match="fewer than 2 views"):
        triangulate_lines_from_rays(exact.R, exact.t, obs)
    with pytest.raises(InputError):
        SphereTriangulationOptions(residual="meters")


# ---- MLE --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("residual", ["pixel", "angular"])
def test_evaluator_jacobians_match_finite_differences(noisy, residual):
    start = triangulate_lines_from_rays(noisy.R, noisy.t, noisy.obs).lines
    ev = SphereLineEvaluator(noisy.obs, residual)
    values = {"lines": line_values(start), "poses": np.concatenate([noisy.R.reshape(-1, 9), noisy.t], 1)}
    r0, jac = ev(values)
    for name, plus, k in (("lines", line_plus, 4), ("poses", pose_plus, 6)):
        J = jac[name].to_sparse(r0.size, len(values[name])).toarray()
        for item in (0, 1):
            for c in range(k):
                d = np.zeros((len(values[name]), k))
                h = 1e-6
                d[item, c] = h
                rp = ev({**values, name: plus(values[name], d)})[0]
                d[item, c] = -h
                rm = ev({**values, name: plus(values[name], d)})[0]
                np.testing.assert_allclose(J[:, item * k + c], (rp - rm) / (2 * h), atol=1e-5 * max(1, abs(r0).max()))


@pytest.mark.parametrize("refine_poses", [False, True])
def test_mle_reaches_the_lower_bound(noisy, refine_poses):
    s = noisy
    rng = np.random.default_rng(7)
    R, t = s.R.copy(), s.t + (0.01 * rng.normal(size=s.t.shape) if refine_poses else 0.0)
    t[0] = s.t[0]
    start = triangulate_lines_from_rays(R, t, s.obs).lines
    res = bundle_adjust_sphere_lines(R, t, s.obs, start, SphereLineBAOptions(refine_poses=refine_poses))
    N, M, V = s.obs.line.size, len(s.lines), len(s.R)
    d = 4 * M + (6 * V - 7 if refine_poses else 0)
    assert res.n_residuals == N and res.n_free == d
    bound = s.sigma * np.sqrt((N - d) / N)
    assert abs(res.rms / bound - 1) < 0.05
    # the ML cost is not above the cost of the true lines (and poses)
    o = s.obs
    n_true = interpretation_normals(s.lines[o.line], s.R[o.view], s.t[o.view])
    assert res.rms <= np.sqrt(np.mean(pixel_residuals(s.camera, s.pixels, n_true) ** 2))
    if refine_poses:   # the perturbed poses (1 cm) are pulled back: directions of the centres seen from pose 0
        assert _direction_errors(res.R, res.t, s).max() < 0.5 * _direction_errors(R, t, s).max()


def _direction_errors(R, t, s):
    """Angles (V - 1,) between estimated and true directions C_i - C_0 (similarity-invariant with pose 0)."""
    def dirs(R, t):
        C = -np.einsum("vji,vj->vi", R, t)
        d = (C[1:] - C[0]) @ R[0].T
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.arccos(np.clip(np.einsum("vi,vi->v", dirs(R, t), dirs(s.R, s.t)), -1, 1))


def test_angular_mle_is_not_below_the_pixel_mle(noisy):
    """The pixel residual is the ML quantity: measured in pixels, the angular fit cannot do better."""
    start = triangulate_lines_from_rays(noisy.R, noisy.t, noisy.obs).lines
    px = bundle_adjust_sphere_lines(noisy.R, noisy.t, noisy.obs, start, SphereLineBAOptions(refine_poses=False))
    ang = bundle_adjust_sphere_lines(noisy.R, noisy.t, noisy.obs, start,
                                     SphereLineBAOptions(refine_poses=False, residual="angular"))
    o = noisy.obs
    n = interpretation_normals(ang.lines[o.line], noisy.R[o.view], noisy.t[o.view])
    ang_px = np.sqrt(np.mean(pixel_residuals(noisy.camera, noisy.pixels, n) ** 2))
    assert ang_px >= px.rms * (1 - 1e-9)


def test_points_lines_and_lens_together_reach_the_lower_bound(noisy):
    """The joint adjustment (lens, poses, points, lines) from perturbed poses, points and lens: the RMS over every
    residual is the ML lower bound sigma sqrt((N - d) / N), and the lens comes back near the truth."""
    s = noisy
    rng = np.random.default_rng(8)
    t0 = s.t + 0.01 * rng.normal(size=s.t.shape)
    t0[0] = s.t[0]
    points0 = s.points + 0.02 * rng.normal(size=s.points.shape)
    n_lens = len(s.camera.params)
    lens0 = s.camera.with_full_params(s.camera.full_params * np.r_[np.full(n_lens, 1.02), 1.0, 1.0])
    problem = BundleProblem(lens0, [Rigid3(R, t) for R, t in zip(s.R, t0)], points0, s.point_obs)
    start = triangulate_lines_from_rays(s.R, t0, s.obs).lines
    options = BundleOptions(loss="linear", freeze_intrinsics=("centre",), pose_std=False)
    res = adjust_points_and_lines(problem, LinePixels(s.obs.line, s.obs.view, s.pixels), start, options)
    N = 2 * len(s.point_obs) + s.obs.line.size
    d = 4 * len(s.lines) + 3 * len(s.points) + 6 * len(s.R) - 7 + n_lens
    rms_all = np.sqrt((res.rms_points_px ** 2 * 2 * len(s.point_obs) + res.rms_lines_px ** 2 * s.obs.line.size) / N)
    assert res.point_inliers.all() and res.line_inliers.all()
    assert abs(rms_all / (s.sigma * np.sqrt((N - d) / N)) - 1) < 0.05
    r = np.linspace(0.0, s.camera.r_max, 50)
    theta_error = np.degrees(np.abs(res.cameras[0].theta_of_r(r) - s.camera.theta_of_r(r))).max()
    start_error = np.degrees(np.abs(lens0.theta_of_r(r) - s.camera.theta_of_r(r))).max()
    assert theta_error < 0.2 < start_error


def test_joint_adjustment_of_exact_data_is_exact(exact):
    """Noise-free points and lines seen through the true lens: the joint adjustment stays at the truth (no bias of
    the line residual's normalisation), with the lens free."""
    s = exact
    problem = BundleProblem(s.camera, [Rigid3(R, t) for R, t in zip(s.R, s.t)], s.points, s.point_obs)
    res = adjust_points_and_lines(problem, LinePixels(s.obs.line, s.obs.view, s.pixels), s.lines,
                                  BundleOptions(loss="cauchy", freeze_intrinsics=("centre",)))
    assert res.rms_points_px < 1e-8 and res.rms_lines_px < 1e-8
    assert np.allclose(res.cameras[0].params, s.camera.params, rtol=1e-8)
    assert _same_line(res.lines, s.lines).max() < 1e-7      # a sine: sqrt of the rounding of its square


def test_joint_adjustment_rejects_lines_of_the_wrong_shape(exact):
    s = exact
    problem = BundleProblem(s.camera, [Rigid3(R, t) for R, t in zip(s.R, s.t)], s.points, s.point_obs)
    with pytest.raises(InputError, match="lines0"):
        adjust_points_and_lines(problem, LinePixels(s.obs.line, s.obs.view, s.pixels), s.lines[:-1])
