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

The great-circle helpers live here, for every user (line detection, line images, epipolar curves):
:func:`great_circle_through` (the circle of two rays), :func:`fit_great_circle` (the circle of many),
:func:`great_circle_points` / :func:`great_circle_angles` (sampling a circle from its normal, and the
inverse), :func:`great_circle_arcs` (the shorter arc between two rays).

Pure geometry on rays: the measured rays and their pixel Jacobians come from the camera model
(:func:`core.optim.sphere_line_ba.ray_pixel_jacobians`, which reuses the point bundle adjustment's
measured-ray Jacobian), so this module imports no camera and no optimiser.
"""

from __future__ import annotations

import numpy as np

from core.geometry.errors import GeometryError
from core.geometry.lines import LineGeometryError
from core.geometry.rotations import cross, skew


def line_moments_in_camera(lines: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Moments a_c = R a + [t]x R b (..., 3) of lines (..., 6) in cameras R (..., 3, 3), t (..., 3) (broadcast)."""
    lines = np.asarray(lines, float)
    Ra = np.einsum("...ij,...j->...i", R, lines[..., :3])
    Rb = np.einsum("...ij,...j->...i", R, lines[..., 3:])
    return Ra + cross(t, Rb)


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


def great_circle_through(directions0: np.ndarray, directions1: np.ndarray,
                         min_angle_rad: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The great circles through pairs of directions: unit normals n (..., 3) ∝ d0 × d1 of the planes
    through the origin and directions d0, d1 (..., 3) (unit rays, or points in the camera frame), and a
    mask (...) of the pairs more than ``min_angle_rad`` apart; parallel pairs have no circle and get n = 0."""
    d0, d1 = np.asarray(directions0, float), np.asarray(directions1, float)
    c = cross(d0, d1)
    norm = np.linalg.norm(c, axis=-1)
    lengths = np.linalg.norm(d0, axis=-1) * np.linalg.norm(d1, axis=-1)
    valid = norm > np.sin(min_angle_rad) * lengths
    return np.where(valid[..., None], c / np.where(valid, norm, 1.0)[..., None], 0.0), valid


def _circle_basis(normals: np.ndarray, start: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal e1, e2 = n × e1 (..., 3) of the planes of unit normals (..., 3); e1 is ``start`` (..., 3)
    projected into the plane, or (None) n × the axis along n's smallest component."""
    n = np.asarray(normals, float)
    if start is None:
        axis = np.eye(3)[np.argmin(np.abs(n), axis=-1)]
        e1 = cross(n, axis)
    else:
        start = np.asarray(start, float)
        e1 = start - n * np.sum(n * start, axis=-1, keepdims=True)
    length = np.linalg.norm(e1, axis=-1, keepdims=True)
    if np.any(length <= 1e-12):
        raise GeometryError("great circle: the start direction is along the circle's normal")
    e1 = e1 / length
    return e1, cross(n, e1)


def great_circle_points(normals: np.ndarray, angles: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Unit rays (..., 3) at ``angles`` (...) rad along the great circles of unit normals (..., 3)
    (broadcast): cos φ e1 + sin φ (n × e1), counter-clockwise about n, from e1 = ``start`` (..., 3)
    projected into the circle's plane (default: a fixed direction of the plane). Sampling a whole circle:
    ``great_circle_points(n, np.linspace(0, 2 * np.pi, k, endpoint=False))`` (k, 3)."""
    e1, e2 = _circle_basis(normals, start)
    a = np.asarray(angles, float)[..., None]
    return np.cos(a) * e1 + np.sin(a) * e2


def great_circle_angles(normals: np.ndarray, rays: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Angles φ (...) in (-π, π] rad of rays (..., 3) along the great circles of unit normals (..., 3)
    (broadcast), from ``start`` (..., 3) projected into the circle's plane: the inverse of
    :func:`great_circle_points` for rays on the circle (rays off it are projected onto it)."""
    e1, e2 = _circle_basis(normals, start)
    rays = np.asarray(rays, float)
    return np.arctan2(np.sum(rays * e2, axis=-1), np.sum(rays * e1, axis=-1))


def great_circle_arcs(rays0: np.ndarray, rays1: np.ndarray, n: int = 32) -> np.ndarray:
    """Points (L, n, 3) on the shorter great-circle arcs from the unit rays0 (L, 3) to rays1 (L, 3), evenly
    spaced in angle (slerp); end points included. Antipodal or equal pairs give the constant ray0."""
    if n < 2:
        raise GeometryError(f"an arc needs n >= 2 samples, got {n}")
    a = np.atleast_2d(np.asarray(rays0, float))
    b = np.atleast_2d(np.asarray(rays1, float))
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    omega = np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0))               # (L,)
    s = np.linspace(0.0, 1.0, n)                                                 # (n,)
    sin_omega = np.sin(omega)
    ok = sin_omega > 1e-9
    safe = np.where(ok, sin_omega, 1.0)
    w0 = np.where(ok[:, None], np.sin((1.0 - s)[None] * omega[:, None]) / safe[:, None], 1.0 - s[None])
    w1 = np.where(ok[:, None], np.sin(s[None] * omega[:, None]) / safe[:, None], s[None])
    arcs = w0[..., None] * a[:, None] + w1[..., None] * b[:, None]
    return arcs / np.linalg.norm(arcs, axis=2, keepdims=True)
