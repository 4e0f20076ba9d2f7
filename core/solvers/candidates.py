"""Candidate (camera parameters, E) pairs of the autocalibration solvers: scoring, ranking, polishing.

Mičušík–Pajdla §4.3 steps 4–5: keep the real positive finite solutions, compute the 3D rays
with each candidate's parameters, score by the angular error of eq. (11) summed over the
correspondences, and take the smallest. Shared by :mod:`core.solvers.paracatadioptric_9pt`
and :mod:`core.solvers.radial_qep`.

A *ray function* ``rays_of(params, u) -> rays (N, 3) | None`` maps precalibrated points u (N, 2)
to unit rays with the candidate parameters, or returns None when the parameters are outside the
model's domain (the candidate is dropped, never NaN).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
from scipy.optimize import minimize

from core.geometry import angular_error
from core.solvers.errors import SolverError

RayFunction = Callable[[np.ndarray, np.ndarray], Optional[np.ndarray]]

_SQRT2 = np.sqrt(2.0)


@dataclass(frozen=True)
class Candidate:
    """One solution: model parameters (P,) in the model's own (pixel) units, E (3, 3) with
    q2ᵀ E q1 = 0 on unit rays (Frobenius norm √2, sign arbitrary), and the sum of eq. (11)
    over the correspondences it was scored on (squared sines, ≈ rad²)."""

    params: np.ndarray
    E: np.ndarray
    sample_error: float


def check_points(u1, u2, min_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate precalibrated points u1, u2 (N, 2) (or (H, N, 2)); returns float arrays."""
    u1 = np.asarray(u1, float)
    u2 = np.asarray(u2, float)
    if u1.shape != u2.shape or u1.ndim not in (2, 3) or u1.shape[-1] != 2:
        raise SolverError(f"u1 and u2 must both have shape (N, 2) or (H, N, 2), got {u1.shape}, {u2.shape}")
    if u1.shape[-2] < min_count:
        raise SolverError(f"the solver needs at least {min_count} correspondences, got {u1.shape[-2]}")
    if not (np.all(np.isfinite(u1)) and np.all(np.isfinite(u2))):
        raise SolverError("precalibrated points contain non-finite values")
    return u1, u2


def degeneracy_reasons(u1: np.ndarray, u2: np.ndarray, r_max: float) -> list[Optional[str]]:
    """Cheap checks of samples u1, u2 (H, N, 2): a reason string per degenerate sample, else None.

    * all points at the view-field centre (the rays do not depend on the camera parameters);
    * duplicated correspondences (two equal rows: fewer independent equations than unknowns);
    * points of one image all on one radial line (the rays are coplanar: E is not determined);
    * all points on one circle in both images (g(r) is then known only up to an additive
      constant, cf. Theorem 2 and eq. 22).
    """
    H, N, _ = u1.shape
    tol = 1e-9 * r_max
    r1 = np.linalg.norm(u1, axis=2)
    r2 = np.linalg.norm(u2, axis=2)
    reasons: list[Optional[str]] = [None] * H
    centre = np.all(r1 <= 1e-6 * r_max, axis=1) & np.all(r2 <= 1e-6 * r_max, axis=1)
    both = np.concatenate([u1, u2], axis=2)                       # (H, N, 4)
    diff = np.abs(both[:, :, None, :] - both[:, None, :, :]).max(axis=3)
    diff[:, np.arange(N), np.arange(N)] = np.inf
    duplicated = np.any(diff <= tol, axis=(1, 2))
    s1 = np.linalg.svd(u1, compute_uv=False)                      # (H, 2)
    s2 = np.linalg.svd(u2, compute_uv=False)
    radial_line = (s1[:, 1] <= 1e-9 * np.maximum(s1[:, 0], tol)) | (s2[:, 1] <= 1e-9 * np.maximum(s2[:, 0], tol))
    one_circle = (np.ptp(r1, axis=1) <= tol) & (np.ptp(r2, axis=1) <= tol)
    for h in range(H):
        if centre[h]:
            reasons[h] = "all points are at the view-field centre"
        elif duplicated[h]:
            reasons[h] = "the sample contains duplicated correspondences"
        elif radial_line[h]:
            reasons[h] = "the points of one image lie on one radial line (coplanar rays)"
        elif one_circle[h]:
            reasons[h] = "all points lie on one circle about the centre in both images"
    return reasons


def essential_from_vector(f: np.ndarray) -> np.ndarray:
    """f = (E11, E12, ..., E33) (9,) -> E (3, 3) scaled to Frobenius norm √2."""
    E = np.asarray(f[:9], float).reshape(3, 3)
    return E * (_SQRT2 / np.linalg.norm(E))


def total_error(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray) -> float:
    """Σ eq. (11) over correspondences rays1, rays2 (N, 3)."""
    return float(np.sum(angular_error(E, rays1, rays2)))


def score_candidates(rays_of: RayFunction, params: list[np.ndarray], vectors: list[np.ndarray],
                     u1: np.ndarray, u2: np.ndarray) -> list[Candidate]:
    """Candidates (params, E from the first nine entries of each vector) scored on u1, u2 (N, 2),
    sorted by increasing error; parameters outside the model's domain are dropped."""
    out = []
    for p, f in zip(params, vectors):
        p = np.asarray(p, float)
        if not np.all(np.isfinite(p)) or not np.all(np.isfinite(f)) or np.linalg.norm(f[:9]) == 0:
            continue
        rays1, rays2 = rays_of(p, u1), rays_of(p, u2)
        if rays1 is None or rays2 is None:
            continue
        E = essential_from_vector(f)
        out.append(Candidate(p, E, total_error(E, rays1, rays2)))
    out.sort(key=lambda c: c.sample_error)
    return out


def algebraic_fit(rays1: np.ndarray, rays2: np.ndarray) -> tuple[float, np.ndarray]:
    """min over |E| = 1 of Σ (q2ᵀ E q1)² on unit rays (N, 3): (σ_min², E (3, 3))."""
    design = (rays2[:, :, None] * rays1[:, None, :]).reshape(len(rays1), 9)
    _, s, Vt = np.linalg.svd(design, full_matrices=False)
    return float(s[-1] ** 2), Vt[-1].reshape(3, 3)


def polish(rays_of: RayFunction, start: Candidate, scales: np.ndarray, u1: np.ndarray,
           u2: np.ndarray, max_evals: int = 400) -> Candidate:
    """Least-squares polish of a candidate on all correspondences u1, u2 (N, 2).

    Minimises the algebraic error σ_min² of the unit-ray design matrix over the model parameters
    (exact rays, no linearisation), E eliminated as the smallest right singular vector; Nelder–Mead
    in the scaled coordinates (params - start) / scales. Returns the better (by eq. 11) of the
    start and the polished candidate.
    """
    p0 = np.asarray(start.params, float)
    scales = np.asarray(scales, float)
    if p0.size == 0:
        return start

    def cost(x: np.ndarray) -> float:
        p = p0 + x * scales
        r1, r2 = rays_of(p, u1), rays_of(p, u2)
        if r1 is None or r2 is None:
            return np.inf
        return algebraic_fit(r1, r2)[0]

    res = minimize(cost, np.zeros(p0.size), method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-30, "maxfev": max_evals,
                            "initial_simplex": np.vstack([np.zeros(p0.size),
                                                          0.01 * np.eye(p0.size)])})
    p = p0 + res.x * scales
    r1, r2 = rays_of(p, u1), rays_of(p, u2)
    if r1 is None or r2 is None or not np.isfinite(res.fun):
        return start
    E = essential_from_vector(algebraic_fit(r1, r2)[1].reshape(-1))
    polished = Candidate(p, E, total_error(E, r1, r2))
    return polished if polished.sample_error <= start.sample_error else start
