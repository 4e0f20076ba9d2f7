"""From pixel noise to angles: the local pixel-to-angle scale of a radial camera.

A pixel displacement dp at precalibrated radius r moves the ray by dtheta/dr · |dp| radially and by
sin(theta)/r · |dp| tangentially (the azimuth changes by |dp| / r on a circle of angular radius theta).
For a displacement in a random direction the RMS angle per pixel is

    s(r) = sqrt((theta_r² + (sin theta / r)²) / 2),       s(0) = theta_r(0),

(the precalibration A stretches by at most a/b; we use the precalibrated radius, exact for circles).
The residual of a match, sqrt of eq. (11), is ≈ the root of the two squared angles to the epipolar
plane, each the 1-D projection of an isotropic pixel error: with pixel noise sigma it has
E[res²] ≈ sigma² (s1² + s2²) / 2 per image pair, i.e. res / s_match ~ sigma · chi(2 dof), where
s_match = sqrt((s1² + s2²) / 2). Thresholds are therefore ``k · sigma · s_match`` with k = sqrt of
the chi-square(2) quantile (k = 3.03 keeps 99 % of the inliers).
"""

from __future__ import annotations

import numpy as np

from core.cameras.base import Camera

#: sqrt(chi2_2 quantile 0.99): the inlier threshold in units of sigma
CHI2_2DOF_99 = float(np.sqrt(-2.0 * np.log(0.01)))


def angle_per_pixel(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """RMS angle (rad) per pixel of displacement s(r) (N,) at pixels (N, 2) of the camera's image."""
    r = camera.view_field.precalibrated_radius(np.atleast_2d(pixels))
    r_safe = np.clip(r, 1e-9 * camera.r_max, None)
    theta, th_r, _ = camera.model.theta_derivatives(r_safe, camera.params)
    tangential = np.where(r > 1e-6 * camera.r_max, np.sin(theta) / r_safe, th_r)
    return np.sqrt(0.5 * (th_r ** 2 + tangential ** 2))


def match_scales(camera1: Camera, camera2: Camera, matches: np.ndarray) -> np.ndarray:
    """s_match (N,) = sqrt((s1² + s2²) / 2) of matches (N, 4), rad per px; floored above 0."""
    s1 = angle_per_pixel(camera1, matches[:, :2])
    s2 = angle_per_pixel(camera2, matches[:, 2:])
    s = np.sqrt(0.5 * (s1 ** 2 + s2 ** 2))
    return np.maximum(s, 1e-6 * float(np.median(s)) + 1e-300)


def residuals_to_pixels(residuals_rad: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Angular residuals (N,) rad -> equivalent pixel residuals (N,) through the local scales (N,)."""
    return np.asarray(residuals_rad, float) / scales
