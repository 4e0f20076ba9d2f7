"""Line triangulation from measured rays with known poses (LIN and QLIN2 of Bartoli & Sturm §4, spherical form).

Each measured unit ray q of line j in view i (pose cam_from_world R_i, t_i) lies on the interpretation plane
of the line (:mod:`core.geometry.sphere_lines`): qᵀ a_c = qᵀ B_i L = 0 with B_i = [R_i | [t_i]x R_i]. One
linear constraint per ray replaces the endpoint constraint xᵀ P̃ L = 0 of eq. 9.

* LIN: min ‖A L‖ over unit 6-vectors, rows qᵀ B_i, in a world frame normalised by the camera centres
  (X = s X_n + c, c their centroid, s their RMS distance to it; L = D L_n, D = [[s I, [c]x], [0, I]]),
  then the Plücker correction (Table 2).
* QLIN2 (Table 3): rows divided by w = |B_i L_k| · |J_pᵀ n| so that the reweighted algebraic residual is the
  first-order pixel distance of :func:`core.optim.sphere_line_ba.pixel_residuals` (or, with
  ``residual="angular"``, by |B_i L_k| only: the sine of the angular residual); the Klein constraint is
  linearised at L_k, L_{k+1} = V̄ γ. Stops when a line's error changes by less than ``error_tol`` relatively;
  a step that does not lower the error is not taken (the line has converged).
* Two-view start (QLIN2, ``two_view_init``, as in :mod:`core.solvers.line_triangulation`): per view the great
  circle fitted to the line's rays gives the world plane π_i = (R_iᵀ n_i, n_iᵀ t_i); the meet of two such planes
  (eq. 6) over the pair of views with the lowest error in all views replaces the LIN line when better. LIN is
  poor for distant lines seen over a short baseline (measured: 12–19 px on table edges 3 m from a 1 m
  para-catadioptric sequence, where the two-view start gives 0.5 px).

The rays of each line are ragged across views, so every line's system is accumulated as its 6 x 6 normal
matrix AᵀA (one bincount per entry, all lines at once) and solved by a batched symmetric eigen-decomposition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import EstimationError, InputError
from core.geometry.lines import plucker_from_planes
from core.geometry.rotations import skew
from core.geometry.sphere_lines import moment_matrix
from core.solvers.line_triangulation import plucker_correction

METHODS = ("lin", "qlin2")
RESIDUALS = ("pixel", "angular")
_G = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])


@dataclass(frozen=True)
class RayObservations:
    """Measured rays of lines: line (n,) and view (n,) indices, unit rays (n, 3) in camera coordinates and
    their pixel Jacobians dq/dp (n, 3, 2) (None: angular residuals only)."""

    line: np.ndarray
    view: np.ndarray
    rays: np.ndarray
    ray_jacobians: np.ndarray | None = None

    def __post_init__(self) -> None:
        line = np.asarray(self.line)
        view = np.asarray(self.view)
        rays = np.asarray(self.rays, float)
        n = rays.shape[0]
        if rays.shape != (n, 3) or line.shape != (n,) or view.shape != (n,) or n == 0:
            raise InputError(f"ray observations need line (n,), view (n,), rays (n, 3); got {line.shape}, "
                             f"{view.shape}, {rays.shape}")
        if not (np.issubdtype(line.dtype, np.integer) and np.issubdtype(view.dtype, np.integer)):
            raise InputError("line and view indices must be integers")
        if line.min() < 0 or view.min() < 0:
            raise InputError("line and view indices must be >= 0")
        if not np.all(np.isfinite(rays)) or np.any(np.abs(np.linalg.norm(rays, axis=1) - 1) > 1e-6):
            raise InputError("rays must be finite unit vectors")
        if self.ray_jacobians is not None:
            J = np.asarray(self.ray_jacobians, float)
            if J.shape != (n, 3, 2) or not np.all(np.isfinite(J)):
                raise InputError(f"ray_jacobians must be finite (n, 3, 2), got {J.shape}")
            object.__setattr__(self, "ray_jacobians", J)
        object.__setattr__(self, "line", line.astype(np.int64))
        object.__setattr__(self, "view", view.astype(np.int64))
        object.__setattr__(self, "rays", rays)

    @property
    def n_lines(self) -> int:
        return int(self.line.max()) + 1


@dataclass(frozen=True)
class SphereTriangulationOptions:
    max_iterations: int = 20
    error_tol: float = 1e-4
    residual: str = "pixel"
    two_view_init: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise InputError(f"max_iterations must be a positive integer, got {self.max_iterations!r}")
        if not (self.error_tol >= 0 and np.isfinite(self.error_tol)):
            raise InputError(f"error_tol must be >= 0, got {self.error_tol!r}")
        if self.residual not in RESIDUALS:
            raise InputError(f"residual must be one of {RESIDUALS}, got {self.residual!r}")


@dataclass(frozen=True)
class SphereTriangulationResult:
    """Unit Plücker lines (M, 6) in world coordinates, iterations per line (M,), per-line RMS residual (M,)
    (pixels or radians as chosen), method."""

    lines: np.ndarray
    iterations: np.ndarray
    rms: np.ndarray
    method: str


def _frame(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment matrices (V, 3, 6) in the normalised world frame and D (6, 6) with L = D L_n."""
    C = -np.einsum("vji,vj->vi", R, t)
    c = C.mean(axis=0)
    s = float(np.sqrt(((C - c) ** 2).sum(axis=1).mean()))
    s = s if s > 0 else 1.0
    D = np.eye(6)
    D[:3, :3] *= s
    D[:3, 3:] = skew(c)
    t_n = (np.einsum("vij,j->vi", R, c) + t) / s          # X_c / s = R X_n + t_n
    return moment_matrix(R, t_n), D


def _normal_matrices(rows: np.ndarray, line: np.ndarray, M: int) -> np.ndarray:
    """Σ over each line's rows of r rᵀ: (M, 6, 6)."""
    outer = (rows[:, :, None] * rows[:, None, :]).reshape(-1, 36)
    out = np.stack([np.bincount(line, weights=outer[:, k], minlength=M) for k in range(36)], axis=1)
    return out.reshape(M, 6, 6)


def _smallest_eigenvector(N: np.ndarray) -> np.ndarray:
    return np.linalg.eigh(N)[1][..., 0]


def _weights(obs: RayObservations, B_obs: np.ndarray, Ln: np.ndarray, residual: str) -> np.ndarray:
    a_c = np.einsum("nij,nj->ni", B_obs, Ln[obs.line])
    na = np.linalg.norm(a_c, axis=1)
    w = na
    if residual == "pixel":
        n = a_c / np.maximum(na, 1e-300)[:, None]
        w = w * np.linalg.norm(np.einsum("nij,ni->nj", obs.ray_jacobians, n), axis=1)
    return np.where(w > 1e-300, w, 1.0)


def _errors(obs, B_obs, Ln, residual, M) -> np.ndarray:
    """Sum of squared residuals per line (M,) (pixels or sines of the angles)."""
    r = np.einsum("ni,nij,nj->n", obs.rays, B_obs, Ln[obs.line]) / _weights(obs, B_obs, Ln, residual)
    return np.bincount(obs.line, weights=r * r, minlength=M)


def view_planes(R: np.ndarray, t: np.ndarray, obs: RayObservations) -> tuple[np.ndarray, np.ndarray]:
    """World planes (M, V, 4) of the great circles fitted (unweighted, least squares on n · q) to each line's
    rays in each view, and a mask (M, V) of the (line, view) pairs with at least 3 rays."""
    M, V = obs.n_lines, R.shape[0]
    pair = obs.line * V + obs.view
    outer = (obs.rays[:, :, None] * obs.rays[:, None, :]).reshape(-1, 9)
    S = np.stack([np.bincount(pair, weights=outer[:, k], minlength=M * V) for k in range(9)], axis=1)
    n = _smallest_eigenvector(S.reshape(M, V, 3, 3))                            # (M, V, 3)
    counts = np.bincount(pair, minlength=M * V).reshape(M, V)
    planes = np.concatenate([np.einsum("vji,mvj->mvi", R, n), np.einsum("mvi,vi->mv", n, t)[..., None]], -1)
    return planes, counts >= 3


def _best_two_view(R, t, obs, residual, M):
    """The meet of two view planes per line over the view pair of lowest error: lines (M, 6), errors (M,) (inf
    and zeros for a line no two of whose views hold 3 rays each). Only the pairs of views that see a line are
    tried, each on that line's rays alone, all (line, pair) candidates at once; of equal errors the first pair
    in the order of ``np.triu_indices`` wins."""
    planes, ok = view_planes(R, t, obs)
    first, second = np.triu_indices(R.shape[0], 1)
    line_of, pair_of = np.nonzero(ok[:, first] & ok[:, second])          # by line, then in the pairs' order
    cand = plucker_from_planes(planes[line_of, first[pair_of]], planes[line_of, second[pair_of]])
    norm = np.linalg.norm(cand, axis=1)
    valid = norm > 1e-12
    line_of, cand = line_of[valid], cand[valid] / norm[valid, None]
    best, best_err = np.zeros((M, 6)), np.full(M, np.inf)
    if len(line_of) == 0:
        return best, best_err
    by_line = np.argsort(obs.line, kind="stable")                         # each line's rays, contiguous
    starts = np.searchsorted(obs.line[by_line], np.arange(M + 1))
    counts = np.diff(starts)[line_of]
    cand_of_ray = np.repeat(np.arange(len(line_of)), counts)
    within = np.arange(len(cand_of_ray)) - np.repeat(np.cumsum(counts) - counts, counts)
    ray = by_line[starts[line_of][cand_of_ray] + within]
    # the moment a_c = B_i L of each (candidate, view) once; a ray's residual (q · a_c) / |J_pᵀ a_c| (pixels) or
    # (q · a_c) / |a_c| (angular), as _errors computes it
    V = R.shape[0]
    key, at = np.unique(cand_of_ray * V + obs.view[ray], return_inverse=True)
    moments = np.einsum("kij,kj->ki", moment_matrix(R, t)[key % V], cand[key // V])[at]
    with np.errstate(all="ignore"):
        scale = (np.linalg.norm(np.einsum("nij,ni->nj", obs.ray_jacobians[ray], moments), axis=1)
                 if residual == "pixel" else np.linalg.norm(moments, axis=1))
        r = np.einsum("ni,ni->n", obs.rays[ray], moments) / np.where(scale > 1e-300, scale, 1.0)
        err = np.bincount(cand_of_ray, weights=r * r, minlength=len(line_of))
    err = np.where(np.isfinite(err), err, np.inf)
    pick = np.lexsort((np.arange(len(err)), err, line_of))                # per line: the lowest, the first of ties
    head = pick[np.r_[True, line_of[pick][1:] != line_of[pick][:-1]]]
    head = head[np.isfinite(err[head])]
    best[line_of[head]], best_err[line_of[head]] = cand[head], err[head]
    return best, best_err


def triangulate_lines_from_rays(R: np.ndarray, t: np.ndarray, obs: RayObservations, method: str = "qlin2",
                                options: SphereTriangulationOptions = SphereTriangulationOptions()
                                ) -> SphereTriangulationResult:
    """Triangulate lines from rays with known poses cam_from_world R (V, 3, 3), t (V, 3).

    Every line needs rays from at least two views. Raises InputError for malformed input or a line seen in
    fewer than two views, EstimationError if a line comes out non-finite.
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    R, t = np.asarray(R, float), np.asarray(t, float)
    V = R.shape[0]
    if R.shape != (V, 3, 3) or t.shape != (V, 3) or V < 2:
        raise InputError(f"poses must be R (V, 3, 3), t (V, 3) with V >= 2, got {R.shape}, {t.shape}")
    if obs.view.max() >= V:
        raise InputError(f"view index {int(obs.view.max())} out of range for {V} poses")
    if method == "qlin2" and options.residual == "pixel" and obs.ray_jacobians is None:
        raise InputError("pixel residuals need the rays' pixel Jacobians (RayObservations.ray_jacobians)")
    M = obs.n_lines
    rays_per_line = np.bincount(obs.line, minlength=M)
    seen = np.zeros((M, V), bool)
    seen[obs.line, obs.view] = True
    few = np.flatnonzero(seen.sum(axis=1) < 2)
    if few.size:
        raise InputError(f"line {int(few[0])} is seen in fewer than 2 views ({few.size} such lines)")
    if np.any(rays_per_line < 4):
        raise InputError("every line needs at least 4 rays")
    B, D = _frame(R, t)
    B_obs = B[obs.view]
    base_rows = np.einsum("ni,nij->nj", obs.rays, B_obs)                    # qᵀ B_i (n, 6)
    Ln = plucker_correction(_smallest_eigenvector(_normal_matrices(base_rows, obs.line, M)))
    Ln /= np.linalg.norm(Ln, axis=1, keepdims=True)
    iterations = np.zeros(M, dtype=np.int64)
    if method == "qlin2":
        error = _errors(obs, B_obs, Ln, options.residual, M)
        if options.two_view_init:
            L2, err2 = _best_two_view(R, t, obs, options.residual, M)
            L2n = L2 @ np.linalg.inv(D).T
            L2n /= np.linalg.norm(L2n, axis=1, keepdims=True)
            use = err2 < error
            Ln[use], error[use] = L2n[use], err2[use]
        active = np.ones(M, bool)
        for _ in range(options.max_iterations):
            if not active.any():
                break
            w = _weights(obs, B_obs, Ln, options.residual)
            N = _normal_matrices(base_rows / w[:, None], obs.line, M)
            basis = np.linalg.svd((Ln @ _G)[:, None, :])[2][:, 1:, :]          # (M, 5, 6) null space
            gamma = _smallest_eigenvector(basis @ N @ np.transpose(basis, (0, 2, 1)))
            L_new = np.einsum("mk,mki->mi", gamma, basis)
            L_new = plucker_correction(L_new)
            L_new /= np.linalg.norm(L_new, axis=1, keepdims=True)
            new_error = _errors(obs, B_obs, L_new, options.residual, M)
            take = active & (new_error < error)
            change = np.where(take, error - new_error, 0.0)
            Ln[take], iterations[active] = L_new[take], iterations[active] + 1
            active &= take & (change > options.error_tol * error + 1e-30)
            error = np.where(take, new_error, error)
    lines = Ln @ D.T
    lines /= np.linalg.norm(lines, axis=1, keepdims=True)
    if not np.all(np.isfinite(lines)):
        raise EstimationError(f"{method}: spherical line triangulation produced non-finite lines")
    residual = options.residual if obs.ray_jacobians is not None else "angular"
    err = _errors(obs, moment_matrix(R, t)[obs.view], lines, residual, M)
    return SphereTriangulationResult(lines, iterations, np.sqrt(err / rays_per_line), method)
