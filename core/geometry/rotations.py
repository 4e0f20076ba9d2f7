"""Rotations: Rodrigues exp/log, unit quaternions, uniform random rotations, rotation distances.

Every function is vectorised over leading axes: rotation vectors ``(..., 3)``, matrices
``(..., 3, 3)``, quaternions ``(..., 4)`` stored **w first** (w, x, y, z), Hamilton convention
(as COLMAP), so that ``matrix_from_quaternion(q) @ v`` rotates v by q.

Stability: ``so3_exp`` uses Taylor series of sin(θ)/θ and (1 − cos θ)/θ² for small θ; ``so3_log``
goes through the quaternion (Shepperd's branch choice) and ``2·atan2(|v|, w)``, which is accurate
both near 0 and near π, where the usual ``arccos((tr R − 1)/2)`` formula loses half the digits.
"""

from __future__ import annotations

import numpy as np

from core.geometry.errors import GeometryError

_SMALL = 1e-4  # below this angle (rad) the Taylor series are exact to double precision


def _as_vectors(x, last: int, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.shape[-1:] != (last,):
        raise GeometryError(f"{name} must have shape (..., {last}), got {arr.shape}")
    return arr


def _as_matrices(R, name: str = "R") -> np.ndarray:
    arr = np.asarray(R, dtype=float)
    if arr.shape[-2:] != (3, 3):
        raise GeometryError(f"{name} must have shape (..., 3, 3), got {arr.shape}")
    return arr


def skew(v) -> np.ndarray:
    """The cross-product matrix [v]x (..., 3, 3) of vectors v (..., 3): [v]x w = v × w."""
    v = _as_vectors(v, 3, "v")
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b (..., 3) of vectors a, b (..., 3) (broadcast): the products and differences of ``np.cross``, so the same
    numbers, without its per-call overhead (moveaxis, which dominates for the small arrays of per-arc loops)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def so3_exp(rotvec) -> np.ndarray:
    """Rodrigues' formula: rotation vectors (..., 3) (axis · angle, rad) -> matrices (..., 3, 3).

    R = I + a [w]x + b [w]x², a = sin θ / θ, b = (1 − cos θ) / θ².
    """
    w = _as_vectors(rotvec, 3, "rotvec")
    theta2 = np.einsum("...i,...i->...", w, w)
    theta = np.sqrt(theta2)
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = skew(w)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def quaternion_from_matrix(R) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4), w first, w >= 0 (Shepperd)."""
    R = _as_matrices(R)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    # four candidate (unnormalised) quaternions; take the one with the largest pivot
    cand = np.stack([
        np.stack([1 + trace, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], -1),
        np.stack([R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0],
                  R[..., 0, 2] + R[..., 2, 0]], -1),
        np.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22,
                  R[..., 1, 2] + R[..., 2, 1]], -1),
        np.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0],
                  R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22], -1),
    ], -2)  # (..., 4, 4): row k has pivot at index k
    pivots = np.stack([1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = np.argmax(pivots, axis=-1)
    q = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quaternion(q) -> np.ndarray:
    """Quaternions (..., 4), w first (normalised here) -> rotation matrices (..., 3, 3)."""
    q = _as_vectors(q, 4, "q")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0) or not np.all(np.isfinite(norm)):
        raise GeometryError("quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def quaternion_multiply(q1, q2) -> np.ndarray:
    """Hamilton product q1 ⊗ q2 (..., 4): the rotation q2 followed by q1."""
    q1, q2 = _as_vectors(q1, 4, "q1"), _as_vectors(q2, 4, "q2")
    w1, x1, y1, z1 = np.moveaxis(q1, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q2, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def _quaternion_angle_axis(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(angle (...,), vector part (..., 3), |vector part| (...,)) of unit quaternions with w >= 0."""
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    return 2.0 * np.arctan2(s, q[..., 0]), v, s


def so3_log(R) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3), angle in [0, π].

    Via the quaternion: θ = 2 atan2(|v|, w), rotvec = θ v / |v| (→ 2 v / w as |v| → 0).
    """
    q = quaternion_from_matrix(R)
    theta, v, s = _quaternion_angle_axis(q)
    w = q[..., 0]
    small = s < _SMALL
    # theta / s = 2 atan(s/w)/s = (2/w)(1 - s²/(3w²) + ...) for small s (then w ≈ 1)
    factor = np.where(small, (2.0 / np.where(small, w, 1.0)) * (1.0 - s * s / 3.0),
                      theta / np.where(small, 1.0, s))
    return factor[..., None] * v


def rotation_angle(R) -> np.ndarray:
    """Rotation angle (...,) in radians, in [0, π], accurate near 0 and near π."""
    return _quaternion_angle_axis(quaternion_from_matrix(R))[0]


def angle_between_rotations(R1, R2) -> np.ndarray:
    """Geodesic distance (...,) rad between rotations: the angle of R1ᵀ R2."""
    R1, R2 = _as_matrices(R1, "R1"), _as_matrices(R2, "R2")
    return rotation_angle(np.swapaxes(R1, -1, -2) @ R2)


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """n rotations (n, 3, 3) uniform on SO(3) (Haar): normalised 4D Gaussian quaternions."""
    if n < 0:
        raise GeometryError(f"the number of rotations must be >= 0, got {n}")
    q = rng.standard_normal((n, 4))
    return matrix_from_quaternion(q)


def rotations_about_random_axes(angles, rng: np.random.Generator) -> np.ndarray:
    """Rotations (N, 3, 3) by the given angles (N,) rad about uniformly random axes."""
    angles = np.atleast_1d(np.asarray(angles, dtype=float))
    axes = rng.standard_normal((angles.size, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return so3_exp(axes * angles[:, None])


def nearest_rotation(M) -> np.ndarray:
    """The rotation (..., 3, 3) closest in Frobenius norm to M (..., 3, 3) (SVD, det = +1)."""
    M = _as_matrices(M, "M")
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.ones(M.shape[:-2] + (3,))
    D[..., 2] = d
    return (U * D[..., None, :]) @ Vt
