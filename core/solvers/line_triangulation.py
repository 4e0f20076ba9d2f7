"""Line triangulation with known cameras (Bartoli & Sturm §4): LIN, Plücker correction, QLIN1, QLIN2.

Inputs everywhere: cameras P (V, 3, 4), measured image segments (M, V, 4) = (x0, y0, x1, y1) in pixels and a
visibility mask (M, V). Every line is solved independently but all lines at once (batched SVDs).

* LIN (§4.1, eqs. 9–10): min ||A L|| with one row x^T P̃ per endpoint, in normalised coordinates: per-view
  image similarities T_i (centroid to 0, RMS radius sqrt 2) and a world similarity X = s X_n + c (c the
  centroid of the camera centres, s their RMS distance to it), under which a line transforms by L = D L_n,
  D = [[s I, [c]x], [0, I]] (from eq. 4). The Plücker correction and the unit-norm constraint are
  frame-dependent; this frame gave the lowest errors on the simulated set-up and the three VGG sets.
* Plücker correction (§4.2, Table 2): the closest 6-vector satisfying a·b = 0.
* QLIN1 (§4.3): LIN, correction, then reweighting by 1/(s_i w_i) (eq. 8) and repeated LIN + correction.
* QLIN2 (§4.3, Table 3): reweighting with the Klein constraint linearised at L_k, L_{k+1} = V̄ γ.
  The weights include the image normalisation scale s_i, so the reweighted algebraic error is the
  perpendicular distance in pixels.
Both quasi-linear methods stop when the change of a line's reprojection error falls below
``error_tol`` times the error (or after ``max_iterations``). Two safeguards, both switchable:
``step_halvings`` — a step that raises the error is halved towards L_k (the error never increases; a line
whose step cannot be made to decrease it has converged); with ``stop_on_halving`` such a line takes its
halved step and stops: a full step that raises the error means the reweighting has reached its fixed point,
which is not the ML line, and further halved steps only crawl towards the ML line (on lines imaged a few
pixels long or near an epipolar plane, up to 14 iterations for < 1 % of the error): that is NLIN's job.
With error_tol = 1e-2 and stop_on_halving QLIN2 takes at most 5 iterations on the §6.1 set-up (Table 3
stopping rule, "within 5 iterations" in the paper) and its error differs from error_tol = 1e-3 without
stopping by < 0.06 % (measured at 10-30 m, 1-2 px and on VGG).
``two_view_init`` (QLIN2) — L_0 is the better, in
reprojection error, of the corrected LIN line and the best two-view plane intersection (eq. 6), which
rescues lines on which LIN is far off (lines near epipolar planes, as in VGG merton1 and corridor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import EstimationError, InputError
from core.geometry.lines import line_projection_matrix, plucker_from_planes, point_line_distance
from core.geometry.rotations import skew

ERROR_FLOOR = 1e-24   # px²: changes below this are converged (noise-free data)
METHODS = ("lin", "qlin1", "qlin2")


@dataclass(frozen=True)
class TriangulationOptions:
    """Options of the quasi-linear methods (LIN ignores them)."""

    max_iterations: int = 20
    error_tol: float = 1e-2        # stop when |E_k - E_{k+1}| <= error_tol * E_k (+ an absolute floor)
    normalise: bool = True         # per-view image similarities and the camera-centred world similarity
    step_halvings: int = 4         # halvings of a step that raises the error (0: plain iteration)
    two_view_init: bool = True     # QLIN2: start from the better of LIN and the best two-view line
    stop_on_halving: bool = True   # a line whose full step had to be halved takes that step and stops

    def __post_init__(self) -> None:
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise InputError(f"max_iterations must be a positive integer, got {self.max_iterations!r}")
        if not (self.error_tol >= 0 and np.isfinite(self.error_tol)):
            raise InputError(f"error_tol must be >= 0, got {self.error_tol!r}")
        if not (isinstance(self.step_halvings, int) and self.step_halvings >= 0):
            raise InputError(f"step_halvings must be an integer >= 0, got {self.step_halvings!r}")


@dataclass(frozen=True)
class TriangulationResult:
    """Plücker lines (M, 6) (unit norm, a·b = 0), iterations per line (M,), per-line RMS error in px (M,)."""

    lines: np.ndarray
    iterations: np.ndarray
    rms_px: np.ndarray
    method: str


# ---- Plücker correction (Table 2) ----------------------------------------------------------

def plucker_correction(L: np.ndarray) -> np.ndarray:
    """The closest Plücker coordinates (..., 6) (in the L2 norm) to 6-vectors L (..., 6), Table 2.

    SVD (a b) = Ū Σ̄ V̄ᵀ, Z̄ = Σ̄ V̄ᵀ = (z1 z2), T = [z2ᵀ; z1ᵀ M] with M the rotation by π/2; v̂ the
    right singular vector of T for its smallest singular value, V̂ = [[v1, -v2], [v2, v1]],
    (u v) = Ū V̂ diag(V̂ᵀ Z̄).
    """
    L = np.asarray(L, float)
    C = np.stack([L[..., :3], L[..., 3:]], axis=-1)            # (..., 3, 2)
    Ub, sb, Vbt = np.linalg.svd(C, full_matrices=False)       # (...,3,2), (...,2), (...,2,2)
    Z = sb[..., :, None] * Vbt                                 # Σ̄ V̄ᵀ (..., 2, 2)
    z1, z2 = Z[..., :, 0], Z[..., :, 1]
    z1M = np.stack([z1[..., 1], -z1[..., 0]], -1)             # z1ᵀ M with M = [[0, -1], [1, 0]]
    T = np.stack([z2, z1M], axis=-2)
    v = np.linalg.svd(T)[2][..., -1, :]                        # (..., 2)
    Vh = np.stack([np.stack([v[..., 0], -v[..., 1]], -1), np.stack([v[..., 1], v[..., 0]], -1)], -2)
    sigma_hat = np.einsum("...ji,...ji->...i", Vh, Z)          # diag(V̂ᵀ Z̄)
    C_hat = Ub @ (Vh * sigma_hat[..., None, :])
    return np.concatenate([C_hat[..., :, 0], C_hat[..., :, 1]], axis=-1)


# ---- the linear system -----------------------------------------------------------------------

def _check_inputs(P, segments, visible):
    P = np.asarray(P, float)
    segments = np.asarray(segments, float)
    visible = np.asarray(visible, bool)
    if P.ndim != 3 or P.shape[1:] != (3, 4):
        raise InputError(f"cameras must have shape (V, 3, 4), got {P.shape}")
    V = P.shape[0]
    if segments.ndim != 3 or segments.shape[1:] != (V, 4):
        raise InputError(f"segments must have shape (M, {V}, 4), got {segments.shape}")
    if visible.shape != segments.shape[:2]:
        raise InputError(f"visible must have shape {segments.shape[:2]}, got {visible.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError("camera matrices are not finite")
    if not np.all(np.isfinite(segments[visible])):
        raise InputError("visible segments have non-finite coordinates")
    few = np.flatnonzero(visible.sum(axis=1) < 2)
    if few.size:
        raise InputError(f"line {int(few[0])} is seen in fewer than 2 views ({few.size} such lines)")
    return P, np.where(visible[..., None], segments, 0.0), visible


@dataclass(frozen=True)
class _Normalisation:
    Pt_n: np.ndarray        # (V, 3, 6) line projection matrices of the normalised cameras
    pts_n: np.ndarray       # (M, V, 2, 3) normalised homogeneous endpoints (0 where invisible)
    scale: np.ndarray       # (V,) image scale s_i (normalised distance = s_i * pixel distance)
    D: np.ndarray           # (6, 6) L = D L_n (normalised -> original world)


def _normalise(P, segments, visible, enabled: bool) -> _Normalisation:
    M, V = visible.shape
    pts = segments.reshape(M, V, 2, 2)
    T = np.tile(np.eye(3), (V, 1, 1))
    scale = np.ones(V)
    D = np.eye(6)
    Pn = P.copy()
    if enabled:
        w = np.repeat(visible[:, :, None], 2, axis=2).astype(float)  # (M, V, 2)
        n = np.maximum(w.sum(axis=(0, 2)), 1.0)
        centroid = np.einsum("mve,mvek->vk", w, pts) / n[:, None]
        rms = np.sqrt(np.einsum("mve,mve->v", w, ((pts - centroid[None, :, None]) ** 2).sum(-1)) / n)
        scale = np.sqrt(2.0) / np.where(rms > 0, rms, 1.0)
        T[:, 0, 0] = T[:, 1, 1] = scale
        T[:, :2, 2] = -scale[:, None] * centroid
        centres = np.linalg.svd(P)[2][:, -1, :]                     # null vectors of P
        finite = np.abs(centres[:, 3]) > 1e-12 * np.linalg.norm(centres, axis=1)
        if finite.sum() >= 2:
            C = centres[finite, :3] / centres[finite, 3:]
            c = C.mean(axis=0)
            s = float(np.sqrt(((C - c) ** 2).sum(axis=1).mean()))
            if s > 0:
                H_inv = np.eye(4)              # X = H_inv X_n: X = s X_n + c
                H_inv[:3, :3] *= s
                H_inv[:3, 3] = c
                Pn = P @ H_inv
                D[:3, :3] = s * np.eye(3)
                D[:3, 3:] = skew(c)
    return _normalise_with(segments, visible, T, scale, D, Pn)


def _normalise_with(segments, visible, T, scale, D, Pn) -> _Normalisation:
    M, V = visible.shape
    pts = segments.reshape(M, V, 2, 2)
    Pn = T @ Pn
    Pn = Pn / np.linalg.norm(Pn, axis=(1, 2), keepdims=True)
    Pt_n = line_projection_matrix(Pn)
    Pt_n = Pt_n / np.linalg.norm(Pt_n, axis=(1, 2), keepdims=True)
    pts_h = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1)
    pts_n = np.einsum("vij,mvej->mvei", T, pts_h) * visible[:, :, None, None]
    return _Normalisation(Pt_n, pts_n, scale, D)


def _design(norm: _Normalisation, weights: np.ndarray) -> np.ndarray:
    """A (M, 2V, 6): rows x^T P̃ / weight per endpoint (zero rows for invisible views)."""
    A = np.einsum("mvei,vij->mvej", norm.pts_n, norm.Pt_n) / weights[:, :, None, None]
    return A.reshape(A.shape[0], -1, 6)


def _weights(norm: _Normalisation, Ln: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """s_i w_i (M, V) of eq. 8 in normalised coordinates; 1 where invisible."""
    l = np.einsum("vij,mj->mvi", norm.Pt_n, Ln)
    w = np.hypot(l[..., 0], l[..., 1]) * norm.scale[None, :]
    ok = visible & (w > 1e-300)
    return np.where(ok, w, 1.0)


def _smallest_right_vector(A: np.ndarray) -> np.ndarray:
    return np.linalg.svd(A, full_matrices=False)[2][:, -1, :]


def _to_world(norm: _Normalisation, Ln: np.ndarray) -> np.ndarray:
    L = Ln @ norm.D.T
    return L / np.linalg.norm(L, axis=1, keepdims=True)


def reprojection_rms(P: np.ndarray, lines: np.ndarray, segments: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per-line RMS (M,) over visible (view, endpoint) of the perpendicular pixel distance to P̃ L."""
    d2 = squared_distances(P, lines, segments, visible)
    return np.sqrt(d2.sum(axis=1) / (2 * visible.sum(axis=1)))


def squared_distances(P, lines, segments, visible) -> np.ndarray:
    """Sum over both endpoints of squared perpendicular distances (M, V), 0 where invisible (eq. 3)."""
    l = np.einsum("vij,mj->mvi", line_projection_matrix(P), lines)
    pix = segments.reshape(segments.shape[:2] + (2, 2))
    d = point_line_distance(pix, l[:, :, None, :])
    return np.where(visible, (d ** 2).sum(axis=2), 0.0)


def best_two_view_lines(P: np.ndarray, segments: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each line the meet of two back-projected planes π_i = P_iᵀ l_i (eq. 6, l_i the measured segment's
    line) over the pair of views with the lowest reprojection error in all views: lines (M, 6), errors (M,)
    (sum of squared pixel distances). Exact for noise-free data and independent of the world frame.
    Vectorised over lines and view pairs, in chunks of lines to bound the memory (M x pairs x V)."""
    M, V = visible.shape
    i, j = np.triu_indices(V, 1)
    chunk = max(1, int(2_000_000 // max(1, i.size * V)))
    lines, errors = np.zeros((M, 6)), np.zeros(M)
    Pt = line_projection_matrix(P)
    for start in range(0, M, chunk):
        sl = slice(start, min(M, start + chunk))
        lines[sl], errors[sl] = _best_pair(P, Pt, segments[sl], visible[sl], i, j)
    return lines, errors


def _best_pair(P, Pt, segments, visible, i, j):
    M, V = visible.shape
    pix = segments.reshape(M, V, 2, 2)
    h = np.concatenate([pix, np.ones((M, V, 2, 1))], axis=-1)
    l_meas = np.cross(h[:, :, 0], h[:, :, 1])                         # (M, V, 3)
    planes = np.einsum("vji,mvj->mvi", P, l_meas)                     # (M, V, 4)
    planes /= np.maximum(np.linalg.norm(planes, axis=-1, keepdims=True), 1e-300)
    cand = plucker_from_planes(planes[:, i], planes[:, j])            # (M, K, 6)
    norm = np.linalg.norm(cand, axis=-1, keepdims=True)
    ok = visible[:, i] & visible[:, j] & (norm[..., 0] > 1e-300)
    cand = cand / np.where(norm > 1e-300, norm, 1.0)
    l = np.einsum("vij,mkj->mkvi", Pt, cand)                          # (M, K, V, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = point_line_distance(pix[:, None, :, :, :], l[:, :, :, None, :])   # (M, K, V, 2)
        err = np.where(visible[:, None, :], (d ** 2).sum(-1), 0.0).sum(-1)
    err = np.where(ok & np.isfinite(err), err, np.inf)
    best = np.argmin(err, axis=1)
    return cand[np.arange(M), best], err[np.arange(M), best]


# ---- the methods -----------------------------------------------------------------------------

def triangulate_lines(P: np.ndarray, segments: np.ndarray, visible: np.ndarray, method: str = "qlin2",
                      options: TriangulationOptions = TriangulationOptions()) -> TriangulationResult:
    """Triangulate M lines from V views with cameras fixed (LIN, QLIN1 or QLIN2; see the module docstring).

    P (V, 3, 4), segments (M, V, 4) pixels, visible (M, V) bool (every line in >= 2 views).
    Raises InputError for malformed input, EstimationError if a line comes out non-finite.
    """
    if method not in METHODS:
        raise InputError(f"unknown triangulation method {method!r}; choose one of {', '.join(METHODS)}")
    P, segments, visible = _check_inputs(P, segments, visible)
    M = visible.shape[0]
    norm = _normalise(P, segments, visible, options.normalise)
    ones = np.ones(visible.shape)
    Ln = plucker_correction(_smallest_right_vector(_design(norm, ones)))
    iterations = np.zeros(M, dtype=int)
    if method != "lin":
        G = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
        if method == "qlin2" and options.two_view_init:
            L2, err2 = best_two_view_lines(P, segments, visible)
            L2n = L2 @ np.linalg.inv(norm.D).T
            L2n /= np.linalg.norm(L2n, axis=1, keepdims=True)
            use = err2 < _algebraic_error(norm, Ln, _weights(norm, Ln, visible))
            Ln[use] = L2n[use]
        weights = _weights(norm, Ln, visible)
        error = _algebraic_error(norm, Ln, weights)
        best = Ln.copy()
        active = np.ones(M, bool)
        for _ in range(options.max_iterations):
            if not active.any():
                break
            idx = np.flatnonzero(active)
            sub = _subset(norm, idx)
            A = _design(sub, weights[idx])
            if method == "qlin1":
                L_new = plucker_correction(_smallest_right_vector(A))
            else:
                basis = np.linalg.svd((Ln[idx] @ G)[:, None, :])[2][:, 1:, :]    # (m, 5, 6) null space
                gamma = _smallest_right_vector(A @ np.transpose(basis, (0, 2, 1)))
                L_new = np.einsum("mk,mki->mi", gamma, basis)
            L_old = Ln[idx]
            L_new = L_new * np.sign(np.einsum("mi,mi->m", L_new, L_old) + 1e-300)[:, None]
            iterations[idx] += 1
            # step control: the first of tau = 1, 1/2, ... that lowers the error
            chosen = L_new.copy()
            chosen_error = np.full(idx.size, np.inf)
            pending = np.ones(idx.size, bool)
            halved = np.zeros(idx.size, bool)
            for tau in 0.5 ** np.arange(options.step_halvings + 1):
                halved |= pending & (tau < 1.0)
                L_tau = L_old + tau * (L_new - L_old)
                L_tau /= np.linalg.norm(L_tau, axis=1, keepdims=True)
                cand = plucker_correction(L_tau)
                e_tau = _algebraic_error(sub, cand, _weights(sub, cand, visible[idx]))
                take = pending & (e_tau < error[idx])
                chosen[take], chosen_error[take] = L_tau[take], e_tau[take]
                best[idx[take]] = cand[take]
                pending &= ~take
                if not pending.any():
                    break
            improved = ~pending
            change = np.where(improved, error[idx] - chosen_error, 0.0)
            converged = ~improved | (change <= options.error_tol * error[idx] + ERROR_FLOOR)
            if options.stop_on_halving:
                converged |= halved
            Ln[idx] = np.where(improved[:, None], chosen, L_old)
            error[idx] = np.where(improved, chosen_error, error[idx])
            weights[idx] = _weights(sub, Ln[idx], visible[idx])
            active[idx[converged]] = False
        Ln = best
    lines = _to_world(norm, Ln)
    if not np.all(np.isfinite(lines)):
        raise EstimationError(f"{method}: triangulation produced non-finite lines")
    return TriangulationResult(lines, iterations, reprojection_rms(P, lines, segments, visible), method)


def _subset(norm: _Normalisation, idx: np.ndarray) -> _Normalisation:
    return _Normalisation(norm.Pt_n, norm.pts_n[idx], norm.scale, norm.D)


def _algebraic_error(norm: _Normalisation, Ln: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Sum of squared reweighted residuals (M,), i.e. the pixel reprojection error once weights match Ln."""
    r = np.einsum("mki,mi->mk", _design(norm, weights), Ln / np.linalg.norm(Ln, axis=1, keepdims=True))
    return (r ** 2).sum(axis=1)
