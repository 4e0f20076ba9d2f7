"""Absolute pose from three unit rays and their three world points (P3P), Grunert's solution.

Given unit rays f_k (3, 3) in the camera (any direction, also beyond 90° off-axis: the solver never uses a
projection plane) and the world points X_k (3, 3) they see, the depths s_k > 0 with s_k f_k = R X_k + t
satisfy the law of cosines on the three sides a = |X2 - X3|, b = |X1 - X3|, c = |X1 - X2|:

    a² = s2² + s3² - 2 s2 s3 cos α,  b² = s1² + s3² - 2 s1 s3 cos β,  c² = s1² + s2² - 2 s1 s2 cos γ,

cos α = f2·f3, cos β = f1·f3, cos γ = f1·f2. With s2 = u s1, s3 = v s1 they reduce to Grunert's quartic
A4 v⁴ + ... + A0 = 0 (Haralick, Lee, Ottenberg & Nölle, "Review and analysis of solutions of the three point
perspective pose estimation problem", IJCV 13(3), 1994, §2.1); each real root gives u, s1 and the camera
points s_k f_k, and the rigid motion mapping X_k onto them (Kabsch / Horn, exact for three correct points)
is a candidate cam_from_world. Up to four candidates; a fourth ray resolves them (RANSAC does).

This is the minimal solver of the registration of a new image in the incremental reconstruction
(:mod:`core.pipeline.multi_view.incremental`); its RANSAC adapter is
:class:`core.robust.estimators.absolute_pose_on_rays.AbsolutePoseOnRaysEstimator`.
"""

from __future__ import annotations

import numpy as np

from core.solvers.errors import SolverError

#: smallest side of the world triangle relative to its largest, and smallest sine between two rays, of a
#: sample the solver accepts (a flatter triangle or nearly parallel rays leave the depths undetermined)
MIN_RELATIVE_SIDE = 1e-6
MIN_RAY_SINE = 1e-6


def rigid_from_points(world: np.ndarray, camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) minimising Σ |R X_k + t - P_k|² for world points X (K, 3) and camera points P (K, 3),
    K >= 3 (Kabsch / Horn, proper rotation)."""
    mw, mc = world.mean(axis=0), camera.mean(axis=0)
    H = (world - mw).T @ (camera - mc)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, mc - R @ mw


def _check(rays: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rays = np.asarray(rays, float)
    points = np.asarray(points, float)
    if rays.shape != (3, 3) or points.shape != (3, 3):
        raise SolverError(f"P3P needs rays (3, 3) and points (3, 3), got {rays.shape} and {points.shape}")
    if not (np.all(np.isfinite(rays)) and np.all(np.isfinite(points))):
        raise SolverError("P3P: rays and points must be finite")
    norms = np.linalg.norm(rays, axis=1)
    if np.any(norms < 1e-12):
        raise SolverError("P3P: a ray has zero length")
    return rays / norms[:, None], points


def p3p_rays(rays, points) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate cam_from_world poses [(R (3, 3), t (3,)), ...] (0 to 4) from unit rays (3, 3) in the camera and
    the world points (3, 3) they see (module docstring). A degenerate sample (collinear points, parallel rays)
    gives no candidate; only solutions with all three points in front along their rays (s_k > 0) are returned.
    Raises SolverError for malformed input."""
    f, X = _check(rays, points)
    a2 = float(np.sum((X[1] - X[2]) ** 2))
    b2 = float(np.sum((X[0] - X[2]) ** 2))
    c2 = float(np.sum((X[0] - X[1]) ** 2))
    largest = max(a2, b2, c2)
    if largest <= 0 or min(a2, b2, c2) < (MIN_RELATIVE_SIDE ** 2) * largest:
        return []
    if np.linalg.norm(np.cross(X[1] - X[0], X[2] - X[0])) < MIN_RELATIVE_SIDE * largest:
        return []
    ca, cb, cg = float(f[1] @ f[2]), float(f[0] @ f[2]), float(f[0] @ f[1])
    if min(1 - ca * ca, 1 - cb * cb, 1 - cg * cg) < MIN_RAY_SINE ** 2:
        return []
    p = (a2 - c2) / b2          # (a² - c²) / b²
    q = (a2 + c2) / b2
    A4 = (p - 1) ** 2 - 4 * c2 / b2 * ca * ca
    A3 = 4 * (p * (1 - p) * cb - (1 - q) * ca * cg + 2 * c2 / b2 * ca * ca * cb)
    A2 = 2 * (p * p - 1 + 2 * p * p * cb * cb + 2 * (b2 - c2) / b2 * ca * ca
              - 4 * q * ca * cb * cg + 2 * (b2 - a2) / b2 * cg * cg)
    A1 = 4 * (-p * (1 + p) * cb + 2 * a2 / b2 * cg * cg * cb - (1 - q) * ca * cg)
    A0 = (1 + p) ** 2 - 4 * a2 / b2 * cg * cg
    coeffs = np.array([A4, A3, A2, A1, A0])
    if not np.all(np.isfinite(coeffs)) or np.max(np.abs(coeffs)) == 0:
        return []
    coeffs = coeffs / np.max(np.abs(coeffs))
    roots = np.roots(np.trim_zeros(coeffs, "f"))
    scale = max(1.0, float(np.max(np.abs(roots)))) if roots.size else 1.0
    out = []
    for v in roots[np.abs(roots.imag) <= 1e-6 * scale].real:
        if v <= 0:
            continue
        den = 2 * (cg - v * ca)
        if abs(den) < 1e-12:
            continue
        u = ((p - 1) * v * v - 2 * p * cb * v + 1 + p) / den
        d1 = 1 + v * v - 2 * v * cb
        if u <= 0 or d1 <= 0:
            continue
        s1 = np.sqrt(b2 / d1)
        depths = np.array([s1, u * s1, v * s1])
        R, t = rigid_from_points(X, depths[:, None] * f)
        if np.all(np.isfinite(R)) and np.all(np.isfinite(t)):
            out.append((R, t))
    return out
