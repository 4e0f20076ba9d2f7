"""The essential matrix on unit rays (central cameras of any field of view).

Convention (docs/conventions.md): X2 = R X1 + t, E = [t]x R, so q2ᵀ E q1 = 0 for corresponding rays
q1 (camera 1), q2 (camera 2). Nothing here divides by z: rays past 90° (z < 0) are as valid as
any other, and cheirality is tested with depths along the rays.

* :func:`essential_8point` -- the linear 8-point algorithm on rays with an isotropic conditioning
  suited to unit vectors (the ray second-moment matrix is whitened, the analogue of Hartley's
  normalisation for points on a sphere), then projection onto the essential manifold.
* :func:`angular_error` -- eq. (11) of Mičušík–Pajdla (Oliensis 2002), closed form, batched.
* :func:`sampson_error` -- the first-order (Sampson) error of q2ᵀ E q1 for perturbations of the
  rays on the sphere.
* :func:`pose_from_essential` -- the four decompositions, chosen by the most positive depths.
"""

from __future__ import annotations

import numpy as np

from core.geometry.errors import DegenerateConfigurationError, GeometryError
from core.geometry.rotations import skew
from core.geometry.triangulation import as_unit_rays, midpoint_depths

_SQRT2 = np.sqrt(2.0)


def essential_from_pose(R, t) -> np.ndarray:
    """E = [t]x R (..., 3, 3) for R (..., 3, 3), t (..., 3) (t is used as given, not normalised)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    if R.shape[-2:] != (3, 3) or t.shape[-1:] != (3,):
        raise GeometryError(f"essential_from_pose needs R (..., 3, 3), t (..., 3), got {R.shape}, {t.shape}")
    return skew(t) @ R


def normalize_essential(E) -> np.ndarray:
    """Scale E (..., 3, 3) to Frobenius norm √2 (that of [t]x R with |t| = 1)."""
    E = np.asarray(E, dtype=float)
    norm = np.linalg.norm(E, axis=(-2, -1), keepdims=True)
    if np.any(norm == 0) or not np.all(np.isfinite(norm)):
        raise GeometryError("an essential matrix must be finite and non-zero")
    return E * (_SQRT2 / norm)


def project_to_essential(E) -> np.ndarray:
    """The nearest essential matrix (..., 3, 3): singular values (σ1, σ2, σ3) -> (1, 1, 0).

    (With Frobenius norm √2; the nearest in Frobenius norm up to that scale.)
    """
    E = np.asarray(E, dtype=float)
    if E.shape[-2:] != (3, 3) or not np.all(np.isfinite(E)):
        raise GeometryError(f"E must be finite (..., 3, 3), got shape {E.shape}")
    U, _, Vt = np.linalg.svd(E)
    return (U * np.array([1.0, 1.0, 0.0])) @ Vt


def ray_conditioning(rays: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The 3x3 conditioning T for unit rays (N, 3): T M Tᵀ = I/3 for M the (weighted) mean of q qᵀ.

    Rays spread over a narrow cone get stretched apart, as Hartley's normalisation does for image
    points; rays over a whole hemisphere or more are left almost unchanged. Eigenvalues of M are
    floored so coplanar ray sets stay finite (they are degenerate for the 8-point anyway).
    Also batched: rays (B, N, 3), weights (B, N) -> T (B, 3, 3).
    """
    w = np.ones(rays.shape[:-1]) if weights is None else weights
    M = np.einsum("...n,...ni,...nj->...ij", w, rays, rays) / w.sum(axis=-1)[..., None, None]
    lam, V = np.linalg.eigh(M)
    lam = np.maximum(lam, 1e-10 * lam[..., -1:])
    return np.einsum("...ik,...jk->...ij", V / np.sqrt(3.0 * lam)[..., None, :], V)


def _design_matrix(rays1: np.ndarray, rays2: np.ndarray) -> np.ndarray:
    """Rows (..., N, 9) with row · vec(E) = q2ᵀ E q1, vec row-major."""
    return (rays2[..., :, None] * rays1[..., None, :]).reshape(rays1.shape[:-1] + (9,))


def _eight_point_batch(q1: np.ndarray, q2: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 8-point core on B sets of unit rays (B, N, 3) with weights (B, N): E (B, 3, 3) (singular
    values 1, 1, 0) and whether the system determined E (B,) (null space of dimension 1)."""
    B, n, _ = q1.shape
    T1, T2 = ray_conditioning(q1, w), ray_conditioning(q2, w)
    c1 = np.einsum("bni,bji->bnj", q1, T1)
    c2 = np.einsum("bni,bji->bnj", q2, T2)
    c1 /= np.linalg.norm(c1, axis=2, keepdims=True)
    c2 /= np.linalg.norm(c2, axis=2, keepdims=True)
    D = _design_matrix(c1, c2) * np.sqrt(w)[..., None]
    if n < 9:  # pad to 9 rows so the thin SVD still returns the whole right null space
        D = np.concatenate([D, np.zeros((B, 9 - n, 9))], axis=1)
    _, s, Vt = np.linalg.svd(D, full_matrices=False)
    ok = s[:, 7] > 1e-10 * s[:, 0]
    E = np.einsum("bki,bkl,blj->bij", T2, Vt[:, -1].reshape(B, 3, 3), T1)
    return project_to_essential(E), ok


def essential_8point(rays1, rays2, weights=None) -> np.ndarray:
    """Linear 8-point essential matrix from rays1, rays2 (N, 3), N >= 8, optional weights (N,) >= 0.

    Minimises Σ w_i (q2'ᵀ E' q1')² over |E'| = 1 on conditioned, re-normalised rays q' = T q / |T q|,
    maps back E = T2ᵀ E' T1 and projects onto the essential manifold (singular values 1, 1, 0).
    Raises :class:`DegenerateConfigurationError` when the system has a null space of dimension > 1.
    """
    q1, q2 = as_unit_rays(rays1, "rays1"), as_unit_rays(rays2, "rays2")
    if q1.shape != q2.shape:
        raise GeometryError(f"rays1 and rays2 differ in shape: {q1.shape} vs {q2.shape}")
    n = len(q1)
    if weights is None:
        w = np.ones(n)
    else:
        w = np.asarray(weights, dtype=float).reshape(-1)
        if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise GeometryError(f"weights must be {n} finite non-negative numbers")
    if np.count_nonzero(w > 0) < 8:
        raise GeometryError(f"the 8-point algorithm needs at least 8 correspondences with "
                            f"positive weight, got {np.count_nonzero(w > 0)}")
    E, ok = _eight_point_batch(q1[None], q2[None], w[None])
    if not ok[0]:
        raise DegenerateConfigurationError(
            "the 8-point system is rank deficient: the correspondences do not determine E")
    return E[0]


def essential_8point_batch(rays1: np.ndarray, rays2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`essential_8point` on B samples at once: unit rays (B, N, 3), N >= 8, already validated
    (the RANSAC hot path). Returns E (B, 3, 3) and ok (B,): False where the sample does not determine
    E (those E are meaningless and must be dropped)."""
    q1 = np.asarray(rays1, dtype=float)
    q2 = np.asarray(rays2, dtype=float)
    if q1.ndim != 3 or q1.shape != q2.shape or q1.shape[2] != 3 or q1.shape[1] < 8:
        raise GeometryError(f"essential_8point_batch needs rays (B, N >= 8, 3) twice, got {q1.shape}, {q2.shape}")
    return _eight_point_batch(q1, q2, np.ones(q1.shape[:2]))


def decompose_essential(E) -> tuple[np.ndarray, np.ndarray]:
    """The four (R, t) with E ∝ [t]x R: R (4, 3, 3), t (4, 3) unit (Hartley–Zisserman §9.6.2)."""
    E = np.asarray(E, dtype=float)
    if E.shape != (3, 3) or not np.all(np.isfinite(E)):
        raise GeometryError(f"E must be a finite (3, 3) matrix, got shape {E.shape}")
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Ra, Rb = U @ W @ Vt, U @ W.T @ Vt
    t = U[:, 2]
    return np.stack([Ra, Ra, Rb, Rb]), np.stack([t, -t, t, -t])


#: fewest correspondences of parallax above ``min_parallax_rad`` that :func:`pose_from_essential` lets vote alone
MIN_PARALLAX_VOTES = 8


def pose_from_essential(E, rays1, rays2, min_parallax_rad: float = 0.0
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relative pose from E and the rays: (R (3, 3), t (3,) unit, cheirality mask (N,)).

    Of the four decompositions the one with the most correspondences at positive depth along
    both rays (midpoint triangulation) is chosen; the mask marks those correspondences.
    With ``min_parallax_rad`` > 0 only the correspondences whose rays meet at more than that angle
    under a decomposition vote for it, when at least MIN_PARALLAX_VOTES do for one of them: the
    depth sign of a point of lower parallax is the noise's, so a pair close to a pure rotation
    otherwise picks -t about as often as t.
    """
    q1, q2 = as_unit_rays(rays1, "rays1"), as_unit_rays(rays2, "rays2")
    if q1.shape != q2.shape:
        raise GeometryError(f"rays1 and rays2 differ in shape: {q1.shape} vs {q2.shape}")
    Rs, ts = decompose_essential(E)
    centers2 = -np.einsum("kji,kj->ki", Rs, ts)  # (4, 3): camera-2 centre in frame 1
    dirs2 = np.einsum("nj,kji->kni", q2, Rs)  # (4, N, 3): Rᵀ q2
    dirs1 = np.broadcast_to(q1, dirs2.shape)
    d1, d2, sin2 = midpoint_depths(dirs1, centers2, dirs2)
    front = (d1 > 0) & (d2 > 0) & (sin2 > 1e-12)
    votes = front.sum(axis=1)
    if min_parallax_rad > 0:
        wide = (front & (sin2 > np.sin(min(float(min_parallax_rad), np.pi / 2)) ** 2)).sum(axis=1)
        votes = wide if wide.max() >= MIN_PARALLAX_VOTES else votes
    k = int(np.argmax(votes))
    return Rs[k], ts[k], front[k]


def _batched(E) -> tuple[np.ndarray, bool]:
    E = np.asarray(E, dtype=float)
    if E.shape[-2:] != (3, 3) or E.ndim not in (2, 3):
        raise GeometryError(f"E must be (3, 3) or (H, 3, 3), got {E.shape}")
    return normalize_essential(E.reshape(-1, 3, 3)), E.ndim == 2


def _terms_unit(Eb: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (H, N) and B (H, N) of eq. (11) for Eb (H, 3, 3) of norm √2 and unit rays (N, 3)."""
    Eq1 = np.matmul(q1, Eb.transpose(0, 2, 1))  # (H, N, 3): E q1 (matmul: ~5x einsum's speed)
    Etq2 = np.matmul(q2, Eb)                     # Eᵀ q2
    algebraic = np.einsum("ni,hni->hn", q2, Eq1)
    A = np.einsum("hni,hni->hn", Eq1, Eq1) + np.einsum("hni,hni->hn", Etq2, Etq2)
    return A, algebraic * algebraic


def _error_terms(E, rays1, rays2):
    Eb, single = _batched(E)
    q1, q2 = as_unit_rays(rays1, "rays1"), as_unit_rays(rays2, "rays2")
    if q1.shape != q2.shape:
        raise GeometryError(f"rays1 and rays2 differ in shape: {q1.shape} vs {q2.shape}")
    A, B = _terms_unit(Eb, q1, q2)
    return A, B, single


def _eq11(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    denom = 0.5 * A + np.sqrt(np.maximum(0.25 * A * A - B, 0.0))
    return np.where(denom > 0, B / np.where(denom > 0, denom, 1.0), 0.0)


def angular_error(E, rays1, rays2) -> np.ndarray:
    """Eq. (11): ε = min over epipolar planes of sin²φ1 + sin²φ2 = A/2 − sqrt(A²/4 − B).

    A = q1ᵀEᵀEq1 + q2ᵀEEᵀq2, B = (q2ᵀEq1)², with E scaled to Frobenius norm √2 (|t| = 1).
    E (3, 3) -> (N,), or E (H, 3, 3) -> (H, N). Evaluated as B / (A/2 + sqrt(max(A²/4 − B, 0)))
    (no cancellation for small errors, no square root of a negative); 0 where A = 0.
    Units: squared sines (≈ rad²); its square root is the angular residual in radians.
    """
    A, B, single = _error_terms(E, rays1, rays2)
    eps = _eq11(A, B)
    return eps[0] if single else eps


def angular_error_unit_rays(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray) -> np.ndarray:
    """:func:`angular_error` (H, N) for E (H, 3, 3) and rays already validated as unit (N, 3).

    Skips the input checks and copies: the RANSAC hot path, where the rays never change.
    """
    return _eq11(*_terms_unit(normalize_essential(E), rays1, rays2))


def sampson_error(E, rays1, rays2) -> np.ndarray:
    """First-order error on the sphere: (q2ᵀEq1)² / (|P1 Eᵀq2|² + |P2 E q1|²), P = I − q qᵀ.

    Equals B / (A − 2B) with A, B of :func:`angular_error`; same shapes and units (≈ rad²).
    """
    A, B, single = _error_terms(E, rays1, rays2)
    denom = A - 2.0 * B
    err = np.where(denom > 0, B / np.where(denom > 0, denom, 1.0), 0.0)
    return err[0] if single else err
