"""3D lines seen by central omnidirectional cameras: great circles on the ray sphere.

A central camera with pose cam_from_world (R, t), X_c = R X + t, sees the points of a 3D line L = (a | b)
(Bartoli–Sturm eq. 4: a = M̄ × N̄ the moment, b the direction) along the rays of its *interpretation plane*,
the plane through the camera centre and the line. Its normal is the line's moment in camera coordinates

    a_c = R a + [t]x R b          (a point M on L: (R M + t) × (R b) = R (M × b) + t × R b),

and the image of the line is the great circle {q : a_c · q = 0} of the unit ray sphere, for any field of
view (also rays past 90 degrees). This replaces the image line l = P̃ L of eq. 7, which only exists for
perspective images. Residuals of a measured unit ray q to the circle with n = a_c / |a_c|:

* angular: asin(n · q), the signed angle between the ray and the plane;
* pixels: (n · q) / |J_pᵀ n| with J_p = dq/dp (3, 2) the ray's Jacobian with respect to its pixel. This is
  the first-order distance in pixels from the measured pixel to the image curve of the great circle
  {p : n · q(p) = 0} (the analogue of eq. 1's |lᵀx| / |(l1, l2)|), so with i.i.d. Gaussian pixel noise the
  sum of its squares is the negative log-likelihood to first order, unlike the angle whose pixel scale
  differs radially and tangentially and across the view field of a fish-eye.

Pure geometry on rays: the measured rays and their pixel Jacobians come from the camera model
(:func:`core.optim.sphere_line_ba.ray_pixel_jacobians`, which reuses the point bundle adjustment's
measured-ray Jacobian), so this module imports no camera and no optimiser.
"""

from __future__ import annotations

import numpy as np

from core.geometry.lines import LineGeometryError
from core.geometry.rotations import skew


def line_moments_in_camera(lines: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Moments a_c = R a + [t]x R b (..., 3) of lines (..., 6) in cameras R (..., 3, 3), t (..., 3) (broadcast)."""
    lines = np.asarray(lines, float)
    Ra = np.einsum("...ij,...j->...i", R, lines[..., :3])
    Rb = np.einsum("...ij,...j->...i", R, lines[..., 3:])
    return Ra + np.cross(np.broadcast_to(t, Rb.shape), Rb)


def moment_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """B = [R | [t]x R] (..., 3, 6), a_c = B L: the linear map used by the spherical triangulation."""
    R = np.asarray(R, float)
    return np.concatenate([R, skew(np.asarray(t, float)) @ R], axis=-1)


def interpretation_normals(lines: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit normals n (..., 3) of the interpretation planes; raises LineGeometryError for a line through a
    camera centre (no plane)."""
    a_c = line_moments_in_camera(lines, R, t)
    norm = np.linalg.norm(a_c, axis=-1, keepdims=True)
    scale = np.linalg.norm(np.asarray(lines, float), axis=-1, keepdims=True)
    if np.any(norm <= 1e-12 * np.broadcast_to(scale, norm.shape)):
        raise LineGeometryError("a line passes through a camera centre: its image is not a great circle")
    return a_c / norm


def angular_residuals(normals: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Signed angles (...) in radians of unit rays (..., 3) to the planes with unit normals (..., 3)."""
    s = np.einsum("...i,...i->...", normals, rays)
    return np.arcsin(np.clip(s, -1.0, 1.0))


def pixel_scales(jacobians: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """|J_pᵀ n| (N,) in radians per pixel: the rate at which n · q changes across the image curve."""
    return np.linalg.norm(np.einsum("nij,ni->nj", jacobians, normals), axis=-1)


def pixel_distances(rays: np.ndarray, jacobians: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """First-order pixel distances (N,) of measured unit rays q (N, 3) with pixel Jacobians J_p = dq/dp
    (N, 3, 2) to the image curves of the great circles with unit normals (N, 3): (n · q) / |J_pᵀ n| (module
    docstring). The camera-level form, from pixels, is :func:`core.optim.sphere_line_ba.pixel_residuals`."""
    return np.einsum("ni,ni->n", normals, rays) / pixel_scales(jacobians, normals)


def fit_great_circle(rays: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Unit normals n (..., 3) of the great circles best fitting rays (..., K, 3): min Σ w_k² (n · q_k)²,
    the smallest right singular vector of diag(w) Q (weighted SVD). weights (..., K) (0 drops a ray).
    Raises LineGeometryError when fewer than two independent rays are given."""
    rays = np.asarray(rays, float)
    w = np.ones(rays.shape[:-1]) if weights is None else np.asarray(weights, float)
    A = rays * w[..., None]
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    if np.any(s[..., 1] <= 1e-12 * np.maximum(s[..., 0], 1e-300)):
        raise LineGeometryError("a great circle needs at least two independent rays")
    n = Vt[..., -1, :]
    return n / np.linalg.norm(n, axis=-1, keepdims=True)
