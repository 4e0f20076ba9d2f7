"""PixelScaledEstimator (autocalibration residuals in pixels) and HomographyOnRaysEstimator (a scene plane)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry import so3_exp
from core.geometry.errors import GeometryError
from core.robust.estimator import Estimator
from core.robust.estimators import HomographyOnRaysEstimator, ParacatadioptricEstimator, PixelScaledEstimator
from core.robust.ransac import RansacOptions, ransac
from core.solvers.candidates import Candidate
from tests.core.solver_scenes import make_camera, two_view

R_MAX = 600.0
#: median of |N(0, 1)|: sqrt(eq. 11) is the distance to the best epipolar plane, a 1-D projection of the noise
HALF_NORMAL_MEDIAN = 0.6745


def _paracatadioptric_pair(sigma_px: float, seed: int):
    a = R_MAX / math.tan(0.5 * math.radians(104.0))
    cam = make_camera("paracatadioptric", [a], R_MAX)
    s = two_view(cam, 400, np.random.default_rng(seed), sigma_px=sigma_px)
    vf = cam.view_field
    matches = np.c_[vf.from_precalibrated(s.u1), vf.from_precalibrated(s.u2)]
    return cam, s, matches


@pytest.mark.parametrize("sigma_px", [0.3, 1.0])
def test_pixel_residuals_of_the_true_camera_follow_the_pixel_noise(sigma_px):
    """With Gaussian pixel noise sigma in both images, the residual in pixels of the true camera and pose is
    sigma · |N(0, 1)| (the distance to the best epipolar plane is one projection of the noise): its median is
    0.67 sigma wherever the match lies in the view field, while the same
    residual in radians shrinks towards the rim of a para-catadioptric image (dtheta/dr falls there)."""
    cam, s, matches = _paracatadioptric_pair(sigma_px, seed=4)
    inner = ParacatadioptricEstimator(s.u1, s.u2, R_MAX)
    est = PixelScaledEstimator(inner, cam, cam, matches)
    assert isinstance(est, Estimator) and est.sample_size == inner.sample_size
    truth = Candidate(cam.params.copy(), s.E, 0.0)
    px = est.residuals(truth)
    assert px.shape == (len(matches),)
    assert abs(np.median(px) / sigma_px - HALF_NORMAL_MEDIAN) < 0.15 * HALF_NORMAL_MEDIAN
    r1 = np.linalg.norm(s.u1, axis=1)
    inner_disc, rim = r1 < 0.5 * R_MAX, r1 > 0.8 * R_MAX
    px_ratio = np.median(px[rim]) / np.median(px[inner_disc])
    rad = inner.residuals(truth)
    rad_ratio = np.median(rad[rim]) / np.median(rad[inner_disc])
    assert abs(px_ratio - 1.0) < 0.3 and rad_ratio < 0.8


def test_pixel_scaled_estimator_rejects_what_the_camera_or_the_check_rejects():
    cam, s, matches = _paracatadioptric_pair(0.5, seed=5)
    inner = ParacatadioptricEstimator(s.u1, s.u2, R_MAX)
    a = float(cam.params[0])
    est = PixelScaledEstimator(inner, cam, cam, matches, is_params_admissible=lambda p: p[0] < 2 * a)
    sample = np.arange(inner.sample_size)
    assert est.is_model_valid(Candidate(np.array([a]), s.E, 0.0), sample)
    assert not est.is_model_valid(Candidate(np.array([3 * a]), s.E, 0.0), sample)  # the extra check
    bad = Candidate(np.array([-a]), s.E, 0.0)                                        # a < 0 is no camera
    assert np.all(np.isinf(est.residuals(bad)))
    with pytest.raises(GeometryError, match="matches"):
        PixelScaledEstimator(inner, cam, cam, matches[:, :3])


def test_ransac_finds_the_plane_of_a_ray_homography():
    """Rays of points on a plane (and of points off it) seen by two cameras, also far past 90 degrees:
    RANSAC with the homography estimator keeps the plane's points and H maps their rays."""
    rng = np.random.default_rng(6)
    R = so3_exp(np.array([0.1, -0.3, 0.2]))
    t = np.array([0.5, 0.1, -0.2])
    # 80 points on the floor z = -1 all around camera 1, 40 points elsewhere
    plane = np.c_[rng.uniform(-6, 6, (80, 2)), np.full(80, -1.0)]
    other = rng.normal(size=(40, 3)) * 4.0
    X1 = np.concatenate([plane, other])
    X2 = X1 @ R.T + t
    rays1 = X1 / np.linalg.norm(X1, axis=1, keepdims=True)
    rays2 = X2 / np.linalg.norm(X2, axis=1, keepdims=True)
    assert np.any(rays1[:80, 2] < -0.1) and np.any(np.abs(rays1[:80, 2]) < 0.2)  # down and near the horizon
    est = HomographyOnRaysEstimator(rays1, rays2)
    result = ransac(est, len(X1), RansacOptions(threshold=math.radians(0.1), seed=0, max_iterations=500))
    truth = np.arange(len(X1)) < 80
    assert result.found and np.array_equal(result.inlier_mask, truth)
    # X2 = R X1 + t (nᵀ X1) / d = (R + t nᵀ / d) X1 on the plane nᵀ X1 = d (n = (0, 0, -1), d = 1)
    H_true = R + np.outer(t, [0.0, 0.0, -1.0])
    H = result.model * np.sign(np.sum(result.model * H_true))
    np.testing.assert_allclose(H / np.linalg.norm(H), H_true / np.linalg.norm(H_true), atol=1e-6)
    with pytest.raises(GeometryError, match="differ in shape"):
        HomographyOnRaysEstimator(rays1, rays2[:-1])
