"""Conversion to / from OpenCV's fish-eye model, checked against cv2.fisheye itself (an independent
implementation), and model-to-model conversion by least squares on theta(r)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.cameras import (Camera, CameraModelError, cam_from_opencv, fit_model, from_opencv_fisheye,
                          make_model, to_opencv_fisheye)
from core.viewfield.precalibration import ViewField

VF_ROTATED = ViewField((640.3, 480.7), (500.0, 470.0), 30.0)
VF_AXES = ViewField((640.3, 480.7), (500.0, 470.0), 0.0)
OPENCV_LIMIT = math.radians(89.9)  # cv2.fisheye works on x/z, y/z: valid only below 90 deg


def unit(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)


def forward_rays(n=400, theta_max=OPENCV_LIMIT, seed=5):
    rng = np.random.default_rng(seed)
    theta = np.concatenate([[0.0, theta_max], rng.uniform(0, theta_max, n)])
    return unit(theta, rng.uniform(0, 2 * np.pi, len(theta)))


def cv_project(X_cv, K, D):
    """cv2.fisheye.projectPoints of points in the OpenCV frame; the skew goes in through alpha."""
    px, _ = cv2.fisheye.projectPoints(X_cv[:, None, :].astype(np.float64), np.zeros(3), np.zeros(3),
                                      K, D, alpha=K[0, 1] / K[0, 0])
    return px[:, 0]


def tolerance_px(camera, rms_deg, factor=4.0):
    """The fit's RMS angle expressed in pixels: rms * max dr/dtheta below 90 deg (times a max/rms factor)."""
    r = np.linspace(0, camera.r_max, 2000)
    theta, th_r, _ = camera.model.theta_derivatives(r, camera.params)
    dr_dtheta = (1.0 / th_r[theta <= math.pi / 2]).max()
    return factor * math.radians(rms_deg) * dr_dtheta + 1e-6


def test_asin_camera_projects_like_cv2_fisheye_with_the_taylor_coefficients():
    a, b = 300.0, 0.3
    cam = Camera(make_model("fisheye_asin"), [a, b], VF_ROTATED)  # 200 deg field of view
    K, D, rms_deg = to_opencv_fisheye(cam)
    # r = a sin(b theta) / b = a theta (1 - b^2 theta^2/6 + b^4 theta^4/120 - ...): Kannala-Brandt exactly
    # up to theta^11 terms, so the fit must find these coefficients
    taylor = np.array([-b ** 2 / 6, b ** 4 / 120, -b ** 6 / 5040, b ** 8 / 362880])
    theta_edge = math.radians(100.0)
    effect = np.abs(D - taylor) * theta_edge ** np.array([2, 4, 6, 8])  # relative change of r at the rim
    assert effect.max() < 1e-8
    assert rms_deg < 1e-6
    assert K[1, 0] == 0 and K[2].tolist() == [0, 0, 1] and K[0, 1] != 0  # rotated ellipse -> skew
    X = forward_rays()
    px, visible = cam.rays_to_pixels(X)
    assert visible.all()
    R = cam_from_opencv(K)
    cv_px = cv_project(X @ R, K, D)  # rows R^T X: our rays in the OpenCV frame
    assert np.abs(cv_px - px).max() < tolerance_px(cam, rms_deg)
    # the frame rotation matters: without it the pixels are off by up to |psi| r
    assert np.abs(cv_project(X, K, D) - px).max() > 1.0


@pytest.mark.parametrize("name, params", [("paracatadioptric", [442.0]), ("hyperbolic", [0.8, 342.0]),
                                          ("fisheye_rational", [3.5e-3, 2e-7])])
def test_models_outside_the_polynomial_family_agree_within_the_fit_error(name, params):
    cam = Camera(make_model(name), params, VF_ROTATED)
    K, D, rms_deg = to_opencv_fisheye(cam)
    assert 0 < rms_deg < 0.01  # a 9th-degree polynomial is close to, not equal to, these lenses
    X = forward_rays(seed=6)
    px, _ = cam.rays_to_pixels(X)
    err = np.abs(cv_project(X @ cam_from_opencv(K), K, D) - px).max()
    assert err < tolerance_px(cam, rms_deg)


def test_cv2_undistort_points_matches_pixels_to_rays():
    # undistortPoints ignores the skew K[0, 1], so use an axis-aligned ellipse (skew 0)
    cam = Camera(make_model("equisolid"), [334.0], VF_AXES)
    K, D, rms_deg = to_opencv_fisheye(cam)
    assert abs(K[0, 1]) < 1e-9 and K[0, 0] == pytest.approx(334.0, rel=1e-9)
    assert K[1, 1] == pytest.approx(334.0 * 470.0 / 500.0, rel=1e-9)
    # 2 f sin(theta/2) = f theta (1 - theta^2/24 + theta^4/1920 - ...)
    assert D[0] == pytest.approx(-1 / 24, rel=1e-6) and D[1] == pytest.approx(1 / 1920, rel=1e-4)
    X = forward_rays(theta_max=math.radians(80.0), seed=7)
    px, _ = cam.rays_to_pixels(X)
    norm = cv2.fisheye.undistortPoints(px[:, None, :], K, D)[:, 0]
    rays = cam.pixels_to_rays(px)
    ours = rays[:, :2] / rays[:, 2:]
    # the tangent-plane error grows like 1/cos^2(theta): bound it at 80 deg
    assert np.abs(norm - ours).max() < 1e-6 / math.cos(math.radians(80.0)) ** 2


def test_from_opencv_fisheye_reproduces_cv2_projection_exactly():
    K = np.array([[310.0, 4.5, 652.2], [0.0, 296.0, 470.9], [0.0, 0.0, 1.0]])
    D = np.array([-0.012, 0.0021, -3e-4, 2e-5])
    cam = from_opencv_fisheye(K, D, (1280, 960))
    assert cam.model.name == "kannala_brandt"
    assert cam.view_field.center == (652.2, 470.9)
    corners = np.array([[-0.5, -0.5], [1279.5, -0.5], [-0.5, 959.5], [1279.5, 959.5]])
    assert cam.view_field.contains(corners, margin=-1e-6).all()  # the whole image is covered
    X_cv = forward_rays(seed=8)
    X = X_cv @ cam_from_opencv(K).T  # into our frame
    px, visible = cam.rays_to_pixels(X)
    assert visible.all()
    assert np.abs(px - cv_project(X_cv, K, D)).max() < 1e-6
    # and back: unprojecting OpenCV's pixels gives the rays again
    ours = cam.pixels_to_rays(cv_project(X_cv, K, D))
    assert np.abs(ours - X).max() < 1e-9


def test_from_opencv_fisheye_takes_the_extent_of_a_given_view_field():
    K = np.array([[300.0, 0.0, 640.0], [0.0, 300.0, 480.0], [0.0, 0.0, 1.0]])
    cam = from_opencv_fisheye(K, np.zeros(4), (1280, 960), view_field=ViewField.circle(640, 480, 470.0))
    assert cam.r_max == 470.0
    assert cam.fov_deg() == pytest.approx(math.degrees(2 * 470.0 / 300.0), rel=1e-12)


def test_opencv_round_trip_of_a_kannala_brandt_camera_is_exact():
    params = [300.0, -0.02, 0.003, -1e-4, 1e-5]
    cam = Camera(make_model("kannala_brandt"), params, ViewField.circle(640.0, 480.0, 500.0))
    K, D, rms_deg = to_opencv_fisheye(cam)
    assert rms_deg < 1e-9
    assert np.allclose(K, [[300.0, 0, 640.0], [0, 300.0, 480.0], [0, 0, 1]], rtol=1e-9, atol=1e-9)
    assert np.allclose(D, params[1:], rtol=1e-7, atol=1e-12)
    again = from_opencv_fisheye(K, D, (1280, 960), view_field=cam.view_field)
    X = forward_rays(theta_max=math.radians(98.0), seed=9)  # beyond 90 deg: no OpenCV involved here
    assert np.abs(again.rays_to_pixels(X)[0] - cam.rays_to_pixels(X)[0]).max() < 1e-6


@pytest.mark.parametrize("K, D", [
    (np.eye(2), np.zeros(4)),
    (np.array([[300.0, 0, 1], [5.0, 300, 1], [0, 0, 1]]), np.zeros(4)),
    (np.array([[-300.0, 0, 1], [0, 300, 1], [0, 0, 1]]), np.zeros(4)),
    (np.array([[300.0, 0, 1], [0, 300, 1], [0, 0, 1]]), np.zeros(3)),
    (np.array([[300.0, 0, 1], [0, 300, 1], [0, 0, 1]]), np.array([0, 0, np.nan, 0])),
])
def test_bad_opencv_intrinsics_raise_a_clear_error(K, D):
    with pytest.raises(CameraModelError, match="K|D"):
        from_opencv_fisheye(K, D, (640, 480))


# ---- model-to-model conversion -----------------------------------------------------------------------
@pytest.mark.parametrize("src, params, target, expected", [
    ("stereographic", [221.0], "paracatadioptric", [442.0]),          # 2 atan(r / 2f) = 2 atan(r / a)
    ("fisheye_linear", [0.0034], "fisheye_linear_inv", [1 / 0.0034]),  # a r = r / a'
    ("equisolid", [334.0], "spherical", [668.0]),                      # 2 asin(r / 2f) = 2 asin(r / R)
    ("fisheye_asin", [300.0, 0.3], "fisheye_asin_1p", [0.3]),          # eq. 17 is eq. 15 reparametrised
    ("paracatadioptric", [442.0], "hyperbolic", [1.0, 442.0]),         # xi = 1, gamma = a
    ("kannala_brandt", [300.0, 0, 0, 0, 0], "fisheye_asin", [300.0, 0.0]),
])
def test_fit_model_recovers_exact_equivalents(src, params, target, expected):
    cam = Camera(make_model(src), params, VF_ROTATED)
    fitted, rms_deg = fit_model(cam, target)
    assert fitted.model.name == target and fitted.view_field == cam.view_field
    assert rms_deg < 1e-6
    assert np.allclose(fitted.params, expected, rtol=1e-6, atol=2e-3 if target == "fisheye_asin" else 1e-9)
    px = VF_ROTATED.boundary(64) * 0.5 + np.asarray(VF_ROTATED.center) * 0.5
    assert np.abs(fitted.pixels_to_rays(px) - cam.pixels_to_rays(px)).max() < 1e-7


def test_fit_model_fills_eq17_constants_from_the_source():
    cam = Camera(make_model("fisheye_asin"), [300.0, 0.3], VF_ROTATED)
    fitted, rms_deg = fit_model(cam, "fisheye_rational_1p")
    assert fitted.model.constants() == {"theta_max": pytest.approx(math.radians(100.0)), "r_max": 500.0}
    # both lenses pass through (r_max, theta_max); the Nikon form bends differently in between
    assert 1e-4 < rms_deg < 0.5


def test_fit_model_reports_a_hopeless_target_by_its_error():
    cam = Camera(make_model("fisheye_asin"), [300.0, 0.3], VF_ROTATED)  # 200 deg
    fitted, rms_deg = fit_model(cam, "perspective")  # a pinhole stops short of 90 deg
    assert np.all(np.isfinite(fitted.params)) and rms_deg > 5.0
