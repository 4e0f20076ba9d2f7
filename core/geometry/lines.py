"""3D lines: Plücker coordinates and the orthonormal representation (Bartoli & Sturm).

Conventions (Bartoli–Sturm §3.1): a line through the points M = (M̄, m) and N = (N̄, n) has the
Plücker 6-vector L = (a | b) with a = M̄ × N̄, b = m N̄ − n M̄ (eq. 4); for finite points b is the
direction and a the moment. Valid coordinates satisfy the Klein constraint a·b = 0 (eq. 5).
A camera P = (P̄ | p) projects L to the image line l = P̃ L with P̃ = (det(P̄) P̄^-T | [p]x P̄) (eq. 7).

The orthonormal representation (§5.3, Table 4): (a | b) = U Σ with U in SO(3) and
W = (σ1² + σ2²)^-1/2 [[σ1, -σ2], [σ2, σ1]] in SO(2); L ~ (w11 u1 | w21 u2) (eq. 17). It is updated with
4 parameters p = (θ1, θ2, θ3, θ): U <- U Rx(θ1) Ry(θ2) Rz(θ3) (eq. 13), W <- W R(θ), with the
6x4 Jacobian of eq. 18.

Every function is vectorised over leading axes: lines (..., 6), points (..., 3) or (..., 4).
"""

from __future__ import annotations

import numpy as np

from core.geometry.rotations import skew


class LineGeometryError(ValueError):
    """A degenerate line or camera where a line operation needs a proper one."""


# ---- basic constructions -------------------------------------------------------------------

def _homogeneous(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, float)
    if points.shape[-1] == 3:
        return np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1)
    if points.shape[-1] != 4:
        raise LineGeometryError(f"points must have 3 or 4 coordinates, got shape {points.shape}")
    return points


def plucker_from_points(M: np.ndarray, N: np.ndarray) -> np.ndarray:
    """Plücker coordinates (..., 6) of the lines joining points M, N ((..., 3) or homogeneous (..., 4)), eq. 4."""
    M, N = _homogeneous(M), _homogeneous(N)
    a = np.cross(M[..., :3], N[..., :3])
    b = M[..., 3:4] * N[..., :3] - N[..., 3:4] * M[..., :3]
    return np.concatenate([a, b], axis=-1)


def plucker_from_planes(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Plücker coordinates (..., 6) of the meet of the planes P, Q (..., 4) (eq. 6, dual of eq. 4).

    With planes (P̄, p), (Q̄, q): L ~ (p Q̄ − q P̄ | P̄ × Q̄), the same line as eq. 4 gives for two of its points.
    """
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    a = P[..., 3:4] * Q[..., :3] - Q[..., 3:4] * P[..., :3]
    b = np.cross(P[..., :3], Q[..., :3])
    return np.concatenate([a, b], axis=-1)


def klein_constraint(L: np.ndarray) -> np.ndarray:
    """C(L) = a·b (...), zero for valid Plücker coordinates (eq. 5)."""
    L = np.asarray(L, float)
    return np.einsum("...i,...i->...", L[..., :3], L[..., 3:])


def cofactor(A: np.ndarray) -> np.ndarray:
    """det(A) A^-T (..., 3, 3) without inverting: rows r2 x r3, r3 x r1, r1 x r2 (defined for singular A too)."""
    r1, r2, r3 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
    return np.stack([np.cross(r2, r3), np.cross(r3, r1), np.cross(r1, r2)], axis=-2)


def line_projection_matrix(P: np.ndarray) -> np.ndarray:
    """P̃ = (det(P̄) P̄^-T | [p]x P̄) (..., 3, 6) of cameras P (..., 3, 4), eq. 7: l = P̃ L."""
    P = np.asarray(P, float)
    Pbar, p = P[..., :3], P[..., 3]
    return np.concatenate([cofactor(Pbar), skew(p) @ Pbar], axis=-1)


def project_lines(P: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Image lines l = P̃ L (..., 3) for cameras (..., 3, 4) and lines (..., 6), broadcasting."""
    return np.einsum("...ij,...j->...i", line_projection_matrix(P), np.asarray(L, float))


def point_line_distance(points: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Signed perpendicular distance (...) of pixels (..., 2) to image lines (..., 3), eq. 1."""
    points, lines = np.asarray(points, float), np.asarray(lines, float)
    norm = np.hypot(lines[..., 0], lines[..., 1])
    return (points[..., 0] * lines[..., 0] + points[..., 1] * lines[..., 1] + lines[..., 2]) / norm


# ---- orthonormal representation ------------------------------------------------------------

def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _any_orthogonal(v: np.ndarray) -> np.ndarray:
    """A unit vector orthogonal to each v (..., 3) (v may be zero)."""
    axis = np.zeros_like(v)
    idx = np.argmin(np.abs(v), axis=-1)
    np.put_along_axis(axis, idx[..., None], 1.0, axis=-1)
    w = np.cross(v, axis)
    bad = np.linalg.norm(w, axis=-1) < 1e-300
    w[bad] = np.array([1.0, 0.0, 0.0])
    return _unit(w)


def orthonormal_from_plucker(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(U (..., 3, 3) in SO(3), W (..., 2, 2) in SO(2)) of Plücker lines L (..., 6) (Table 4, QR of (a | b)).

    The QR factorisation (a | b) = U [[σ1, 0], [0, σ2], [0, 0]] is done by Gram–Schmidt with a
    determinant fix; the (1, 2) entry is zero by the Klein constraint (a tiny violation is dropped).
    Lines through the origin (a = 0) or at infinity (b = 0) are handled by completing U arbitrarily.
    """
    L = np.asarray(L, float)
    scale = np.linalg.norm(L, axis=-1)
    if np.any(~np.isfinite(scale)) or np.any(scale == 0):
        raise LineGeometryError("a Plücker vector is zero or not finite")
    a, b = L[..., :3], L[..., 3:]
    tiny = 1e-14 * scale[..., None]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    u1 = np.where(na > tiny, a / np.maximum(na, 1e-300), _any_orthogonal(b))
    b_perp = b - np.einsum("...i,...i->...", u1, b)[..., None] * u1
    nb = np.linalg.norm(b_perp, axis=-1, keepdims=True)
    u2 = np.where(nb > tiny, b_perp / np.maximum(nb, 1e-300), _any_orthogonal(u1))
    u2 = _unit(u2 - np.einsum("...i,...i->...", u1, u2)[..., None] * u1)
    u3 = np.cross(u1, u2)
    U = np.stack([u1, u2, u3], axis=-1)
    s1 = np.einsum("...i,...i->...", u1, a)
    s2 = np.einsum("...i,...i->...", u2, b)
    n = np.hypot(s1, s2)
    W = np.stack([np.stack([s1, -s2], -1), np.stack([s2, s1], -1)], -2) / n[..., None, None]
    return U, W


def plucker_from_orthonormal(U: np.ndarray, W: np.ndarray) -> np.ndarray:
    """L = (w11 u1 | w21 u2) (..., 6), eq. 17 (unit norm)."""
    return np.concatenate([W[..., 0, 0, None] * U[..., :, 0], W[..., 1, 0, None] * U[..., :, 1]], axis=-1)


def rotation_xyz(theta: np.ndarray) -> np.ndarray:
    """R(θ) = Rx(θ1) Ry(θ2) Rz(θ3) (..., 3, 3) of angles (..., 3), eq. 13."""
    theta = np.asarray(theta, float)
    c, s = np.cos(theta), np.sin(theta)
    one, zero = np.ones_like(c[..., 0]), np.zeros_like(c[..., 0])
    Rx = np.stack([np.stack([one, zero, zero], -1),
                   np.stack([zero, c[..., 0], -s[..., 0]], -1),
                   np.stack([zero, s[..., 0], c[..., 0]], -1)], -2)
    Ry = np.stack([np.stack([c[..., 1], zero, s[..., 1]], -1),
                   np.stack([zero, one, zero], -1),
                   np.stack([-s[..., 1], zero, c[..., 1]], -1)], -2)
    Rz = np.stack([np.stack([c[..., 2], -s[..., 2], zero], -1),
                   np.stack([s[..., 2], c[..., 2], zero], -1),
                   np.stack([zero, zero, one], -1)], -2)
    return Rx @ Ry @ Rz


def rotation_2d(theta: np.ndarray) -> np.ndarray:
    """R(θ) (..., 2, 2)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def orthonormal_update(U: np.ndarray, W: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 4-parameter update of Table 4: U <- U R(θ1, θ2, θ3), W <- W R(θ), p = (θ1, θ2, θ3, θ) (..., 4)."""
    p = np.asarray(p, float)
    return U @ rotation_xyz(p[..., :3]), W @ rotation_2d(p[..., 3])


def orthonormal_jacobian(U: np.ndarray, W: np.ndarray) -> np.ndarray:
    """dL/dp (..., 6, 4) at p = 0, eq. 18, for L = plucker_from_orthonormal(U, W).

    Columns θ1, θ2, θ3, θ: (0 | σ2 u3), (−σ1 u3 | 0), (σ1 u2 | −σ2 u1), (−σ2 u1 | σ1 u2), σ1 = w11, σ2 = w21.
    """
    s1, s2 = W[..., 0, 0, None], W[..., 1, 0, None]
    u1, u2, u3 = U[..., :, 0], U[..., :, 1], U[..., :, 2]
    zero = np.zeros_like(u1)
    cols = [np.concatenate([zero, s2 * u3], -1),
            np.concatenate([-s1 * u3, zero], -1),
            np.concatenate([s1 * u2, -s2 * u1], -1),
            np.concatenate([-s2 * u1, s1 * u2], -1)]
    return np.stack(cols, axis=-1)


def orthonormal_to_vector(U: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Flat storage (..., 11) of (U, W): U row-major then the first column of W."""
    return np.concatenate([U.reshape(U.shape[:-2] + (9,)), W[..., :, 0]], axis=-1)


def orthonormal_from_vector(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`orthonormal_to_vector`."""
    x = np.asarray(x, float)
    U = x[..., :9].reshape(x.shape[:-1] + (3, 3))
    s1, s2 = x[..., 9], x[..., 10]
    W = np.stack([np.stack([s1, -s2], -1), np.stack([s2, s1], -1)], -2)
    return U, W


# ---- points on lines and finite segments ---------------------------------------------------

def closest_point_and_direction(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point of each finite line closest to the origin, b x a / |b|², and unit direction b / |b| ((..., 3) each)."""
    L = np.asarray(L, float)
    a, b = L[..., :3], L[..., 3:]
    bb = np.einsum("...i,...i->...", b, b)[..., None]
    if np.any(bb <= 1e-300 * np.einsum("...i,...i->...", a, a)[..., None]):
        raise LineGeometryError("a line at infinity has no finite point")
    return np.cross(b, a) / bb, b / np.sqrt(bb)


def points_from_plucker(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two points (..., 3) on each finite line: the closest point to the origin and one unit further along it."""
    X0, d = closest_point_and_direction(L)
    return X0, X0 + d


def segment_parameters(P: np.ndarray, L: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Positions t (...) along the lines of the 3D points X0 + t d whose images are the orthogonal projections
    of pixels (..., 2) onto the image lines l = P̃ L.

    The back-projected plane of the image line through the pixel and perpendicular to l, π = Pᵀ l⊥,
    is intersected with L (X0, d from :func:`closest_point_and_direction`).
    Shapes broadcast: P (..., 3, 4), L (..., 6), pixels (..., 2).
    """
    pixels = np.asarray(pixels, float)
    l = project_lines(P, L)
    l = np.broadcast_to(l, np.broadcast_shapes(l.shape[:-1], pixels.shape[:-1]) + (3,))
    # the image line through the pixel perpendicular to l: direction (l1, l2), normal (-l2, l1)
    perp = np.stack([-l[..., 1], l[..., 0], l[..., 1] * pixels[..., 0] - l[..., 0] * pixels[..., 1]], -1)
    plane = np.einsum("...ji,...j->...i", np.asarray(P, float), perp)
    X0, d = closest_point_and_direction(L)
    denom = np.einsum("...i,...i->...", plane[..., :3], d)
    num = np.einsum("...i,...i->...", plane[..., :3], X0) + plane[..., 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -num / denom
    return np.where(np.abs(denom) > 1e-300, t, 0.0)


def finite_segments(P: np.ndarray, L: np.ndarray, segments: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """3D segments (M, 6) = (X0, Y0, Z0, X1, Y1, Z1) spanning every measured endpoint projected onto the line.

    P (V, 3, 4) cameras, L (M, 6) finite lines, segments (M, V, 4) measured image segments (x0, y0, x1, y1),
    visible (M, V) bool. Each endpoint is projected orthogonally onto the reprojected image line and lifted
    onto L (Bartoli–Sturm §6.2: "orthogonally projecting their images onto the image of the line"); the
    3D segment is the extent of all of them.
    """
    X0, d = closest_point_and_direction(L)
    pix = segments.reshape(segments.shape[:2] + (2, 2))  # (M, V, 2, 2)
    t = segment_parameters(P[None, :, None], L[:, None, None, :], pix)  # (M, V, 2)
    mask = np.repeat(visible[:, :, None], 2, axis=2)
    t_lo = np.where(mask, t, np.inf).min(axis=(1, 2))
    t_hi = np.where(mask, t, -np.inf).max(axis=(1, 2))
    return np.concatenate([X0 + t_lo[:, None] * d, X0 + t_hi[:, None] * d], axis=1)
