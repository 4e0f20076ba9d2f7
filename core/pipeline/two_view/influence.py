"""The influence of single matches on the two-view estimate of theta(r) (regression diagnostics,
Belsley, Kuh & Welsch 1980, "DFBETAS", on the two-view bundle adjustment of Mičušík–Pajdla §4.3).

Two views determine theta(r) only weakly, so a few false matches that lie within the noise of their
epipolar curves pass every residual gate and still move theta(r) far (on a synthetic equisolid lens, 3
of 500 inliers moved it by 0.3 deg while adding 3 px² to a sum of squares of 119 px²). What gives them
away is their leverage: at the maximum-likelihood (ML) solution each match's share of the gradient,
mapped through the inverse of the reduced normal matrix, gives the change of the parameters when the
match is removed (exact for the problem linearised at the solution),

    Δc_i = S⁻¹ Ã_iᵀ (I - H_ii)⁻¹ r̃_i,   Ã_i = Q_i A_i,  r̃_i = Q_i r_i,  Q_i = I - B_i (B_iᵀ B_i)⁻¹ B_iᵀ,
    S = Σ_i Ã_iᵀ Ã_i,   H_ii = Ã_i S⁻¹ Ã_iᵀ (the match's leverage),

with r_i (4,) the pixel reprojection errors of match i in both images, A_i (4, c) their Jacobian in the
shared parameters c = (free lens parameters, rotation ω (3), translation direction (2)) and B_i (4, 3)
in the match's point, eliminated by the projection Q_i (the Schur complement on the points).
Then Δθ_i(r) = ∂θ/∂p(r) Δp_i and the standard error SE(r) = σ̂ sqrt(∂θ/∂p S⁻¹ ∂θ/∂pᵀ) (lens block of
S⁻¹), σ̂² = Σ |r|² / (K - c).

That standard error holds for independent noise of one size. Errors that nearby matches share (the same
texture, the same local distortion of the patches) and a noise that grows towards the rim are not in it, so it
is compared with the block jackknife over G spatial cells of image 1 (BLOCK_SECTORS sectors x BLOCK_RINGS rings
of equal area about the centre; the linearised deletion of cell g is the sum of its matches' Δθ_i):

    SE_blocks(r)² = (G − 1) / G Σ_g (Δθ_g(r) − mean_g Δθ_g(r))²,

and the larger of the two is ``theta_std`` (Efron & Tibshirani 1993, §11; the cluster-robust "sandwich"
covariance). Measured on the rendered zoo's clipped lens at 480 px, pair (3, 4) of 433 inliers at σ̂ 0.17 px:
θ 1.2 deg off at 0.95 r_max where SE says 0.24 deg and SE_blocks 0.40 deg; the truth's own lens fits those
matches 26 χ² units worse than the estimate, so the matches themselves hold an error that no resampling of them
shows in full. The match's influence is z_i = max_r |Δθ_i(r)| / SE(r) (over the radii
where SE is at least a fifth of its largest value: near r = 0 every model pins theta to 0). Under the
model n similar matches each move theta(r) by about SE / sqrt(n) (z ~ 0.05 for 500 matches; the largest
of 500 rim matches in the synthetic benchmarks stays below 0.3); one match worth half the whole
estimate's standard error is not a measurement of the same scene point (:data:`INFLUENCE_LIMIT`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.geometry.rotations import skew
from core.optim.camera_pose import tangent_basis
from core.pipeline.verdict import (GOOD, THETA_SIGMAS, TWO_VIEW_JUDGED_FRACTION, TWO_VIEW_THETA_GOAL_DEG,
                                   theta_undetermined)

#: a match whose removal would move theta(r) by more than this many standard errors of the estimate
INFLUENCE_LIMIT = 0.5
#: the spatial cells of the block jackknife (module docstring): sectors about the view-field centre and rings of
#: equal area; a cell with fewer than MIN_BLOCK_MATCHES matches joins its sector's next ring
BLOCK_SECTORS = 8
BLOCK_RINGS = 3
MIN_BLOCK_MATCHES = 5


@dataclass(frozen=True)
class ThetaInfluence:
    """radii (R,) px; delta_theta (K, R) rad: change of theta(radii) when match k is removed; theta_std (R,) rad:
    standard error of theta(radii), the larger of the model's and the block jackknife's (module docstring);
    z (K,): the influence of each match, in the model's standard errors; sigma_px: σ̂ per pixel coordinate;
    model_std (R,) rad, blocks_std (R,) rad: the two standard errors; n_blocks: the cells G."""

    radii: np.ndarray
    delta_theta: np.ndarray
    theta_std: np.ndarray
    z: np.ndarray
    sigma_px: float
    model_std: np.ndarray | None = None
    blocks_std: np.ndarray | None = None
    n_blocks: int = 0


def spatial_blocks(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """The cell (K,) int of each pixel (K, 2) of the block jackknife (module docstring): its sector about the view
    field's centre and its ring of equal area by precalibrated radius / r_max; a cell with fewer than
    MIN_BLOCK_MATCHES pixels is merged into the next ring inwards of its sector (the innermost into the next
    outwards)."""
    vf = camera.view_field
    u = np.asarray(pixels, float) - np.asarray(vf.center, float)
    sector = np.floor((np.arctan2(u[:, 1], u[:, 0]) + math.pi) / (2 * math.pi) * BLOCK_SECTORS).astype(int)
    sector = np.clip(sector, 0, BLOCK_SECTORS - 1)
    rho = np.clip(vf.precalibrated_radius(pixels) / camera.r_max, 0.0, 1.0)
    ring = np.minimum((rho ** 2 * BLOCK_RINGS).astype(int), BLOCK_RINGS - 1)
    for s in range(BLOCK_SECTORS):
        for g in list(range(BLOCK_RINGS - 1, 0, -1)) + [0]:
            here = (sector == s) & (ring == g)
            if 0 < here.sum() < MIN_BLOCK_MATCHES:
                ring[here] = g - 1 if g > 0 else 1
    return sector * BLOCK_RINGS + ring


def theta_influence(camera: Camera, R: np.ndarray, t: np.ndarray, points: np.ndarray, matches1: np.ndarray,
                    matches2: np.ndarray, fixed: tuple[int, ...] = (), camera2: Camera | None = None,
                    n_radii: int = 12, radii: np.ndarray | None = None) -> ThetaInfluence:
    """Influence of each of K matches (pixels (K, 2), (K, 2), points (K, 3) in camera-1 coordinates, X2 =
    R X1 + t) on theta(r) of ``camera`` at an ML solution (module docstring). ``fixed``: indices of the
    lens parameters held fixed (e.g. the higher Kannala–Brandt terms of a lower-order ladder model);
    ``camera2``: image 2's camera (same lens, its own view field) when it differs. Radii: ``n_radii``
    from 0.05 to 0.95 r_max, or ``radii`` (R,) px when given. Points outside a model's domain get z = inf."""
    cam2 = camera if camera2 is None else camera2
    P = len(camera.params)
    free = np.setdiff1d(np.arange(P), np.asarray(fixed, int))
    X1 = np.asarray(points, float)
    K = len(X1)
    t = np.asarray(t, float) / np.linalg.norm(t)
    RX = X1 @ np.asarray(R, float).T
    X2 = RX + t
    px1, vis1, Jp1, Jq1 = camera.project_with_jacobians(X1)
    px2, vis2, Jp2, Jq2 = cam2.project_with_jacobians(X2)
    r = np.concatenate([px1 - matches1, px2 - matches2], axis=1)                      # (K, 4)
    ok = vis1 & vis2 & np.all(np.isfinite(r), axis=1)
    nc = len(free) + 5
    A = np.zeros((K, 4, nc))
    A[:, :2, :len(free)] = Jq1[:, :, free]
    A[:, 2:, :len(free)] = Jq2[:, :, free]
    A[:, 2:, len(free):len(free) + 3] = -Jp2 @ skew(RX)                               # d X2 / d ω = -[R X]x
    A[:, 2:, len(free) + 3:] = Jp2 @ tangent_basis(t).T                               # t <- t + a e1 + b e2
    B = np.concatenate([Jp1, Jp2 @ np.asarray(R, float)], axis=1)                       # (K, 4, 3)
    A, B, r = (np.where(ok.reshape((-1,) + (1,) * (v.ndim - 1)), v, 0.0) for v in (A, B, r))
    V = np.einsum("kai,kaj->kij", B, B) + 1e-12 * np.eye(3)
    # the point eliminated: project rows off its columns, Q_i = I - B_i V_i⁻¹ B_iᵀ (4, 4)
    Q = np.eye(4) - B @ np.linalg.inv(V) @ np.transpose(B, (0, 2, 1))
    A_red = Q @ A                                                                       # (K, 4, c)
    r_red = np.einsum("kab,kb->ka", Q, r)
    S = np.einsum("kai,kaj->ij", A_red, A_red)
    S_inv = np.linalg.pinv(0.5 * (S + S.T))
    # exact deletion of match i for the linearised problem: Δc_i = S⁻¹ Ãᵢᵀ (I - Hᵢᵢ)⁻¹ r̃ᵢ, Hᵢᵢ = Ãᵢ S⁻¹ Ãᵢᵀ
    H_ii = A_red @ S_inv @ np.transpose(A_red, (0, 2, 1))
    lev = np.linalg.solve(np.eye(4) - H_ii + 1e-12 * np.eye(4), r_red[:, :, None])[:, :, 0]
    dc = np.einsum("kai,ka->ki", A_red, lev) @ S_inv.T                                  # (K, c)
    n_ok = int(ok.sum())
    sigma2 = float(np.sum(r[ok] ** 2)) / max(n_ok - nc, 1)
    radii = np.linspace(0.05, 0.95, n_radii) * camera.r_max if radii is None else np.asarray(radii, float)
    _, _, dth_dp = camera.model.theta_derivatives(radii, camera.params)
    G = dth_dp[:, free]                                                                 # (R, p)
    lens = slice(0, len(free))
    delta = dc[:, lens] @ G.T                                                           # (K, R)
    std = np.sqrt(np.maximum(np.einsum("ri,ij,rj->r", G, S_inv[lens, lens], G) * sigma2, 0.0))
    _, cell = np.unique(spatial_blocks(camera, np.asarray(matches1, float)[ok]), return_inverse=True)
    n_blocks = int(cell.max()) + 1 if len(cell) else 0
    by_cell = np.zeros((n_blocks, len(radii)))
    np.add.at(by_cell, cell, delta[ok])
    blocks = (np.sqrt((n_blocks - 1) / n_blocks * np.sum((by_cell - by_cell.mean(axis=0)) ** 2, axis=0))
              if n_blocks >= 2 else np.zeros(len(radii)))
    use = std >= 0.2 * std.max() if std.max() > 0 else np.zeros(len(std), bool)
    if use.any():
        z = np.max(np.abs(delta[:, use]) / std[use], axis=1)
    else:
        z = np.zeros(K)
    z = np.where(ok, z, np.inf)
    return ThetaInfluence(radii, delta, np.maximum(std, blocks), z, math.sqrt(sigma2), std, blocks, n_blocks)


#: the accuracy (deg) a two-view θ(r) is to reach for r <= PRECISION_REACH r_max; with THETA_PRECISION_SIGMAS
#: standard errors beyond it the result says so (:func:`theta_precision_warning`, by
#: :func:`core.pipeline.verdict.theta_undetermined`, whose constants these are; the verdict judges the many-view
#: goal, 1 deg over r <= 0.85 r_max: :func:`core.pipeline.two_view.judges.lens_determined`). Three, not two:
#: measured, the errors of two-view results reach 1.1-4 times the standard error even with the block jackknife (rendered zoo at
#: 480 px: clipped lens 1.2 deg at 0.30, elliptical mirror 0.68 deg at 0.24; real fisheye2 8-15 against
#: OCamCalib 0.74 deg at 0.19)
THETA_GOAL_DEG = TWO_VIEW_THETA_GOAL_DEG
THETA_PRECISION_SIGMAS = THETA_SIGMAS
PRECISION_REACH = TWO_VIEW_JUDGED_FRACTION


def precision_radii(camera: Camera) -> np.ndarray:
    """The radii (px) at which a two-view θ(r) is judged: every 0.05 r_max up to PRECISION_REACH r_max (0.85 r_max,
    the verdict's reach, among them)."""
    return np.arange(1, round(PRECISION_REACH / 0.05) + 1) * 0.05 * camera.r_max


def theta_precision(camera: Camera, R: np.ndarray, t: np.ndarray, points: np.ndarray, matches1: np.ndarray,
                    matches2: np.ndarray, camera2: Camera | None = None) -> ThetaInfluence:
    """:func:`theta_influence` of a result at :func:`precision_radii`, the lens parameters that are exactly 0 held
    fixed (those a lower rung of a model ladder holds: a fitted parameter is never exactly 0)."""
    fixed = tuple(int(k) for k in np.flatnonzero(np.asarray(camera.params, float) == 0.0))
    return theta_influence(camera, R, t, points, matches1, matches2, fixed, camera2, radii=precision_radii(camera))


def theta_precision_warning(deviation, r_max: float) -> str | None:
    """The warning that θ(r) is not determined to THETA_GOAL_DEG: ``deviation`` (a
    :class:`core.pipeline.multi_view.lens_uncertainty.ThetaDeviation` at :func:`precision_radii`, or the str of why
    it could not be computed) judged by :func:`core.pipeline.verdict.theta_undetermined` (THETA_PRECISION_SIGMAS
    times the larger of the adjustment's covariance and the sandwich over parts of the image beyond the goal at
    some r <= PRECISION_REACH ``r_max``); None when it is determined."""
    if isinstance(deviation, str):
        return f"two views do not determine θ(r) to {THETA_GOAL_DEG:g} deg: {deviation}"
    verdict = theta_undetermined(deviation.r_px, deviation.std_deg, r_max, goal_deg=THETA_GOAL_DEG,
                                 judged_fraction=PRECISION_REACH)
    if verdict.status == GOOD:
        return None
    spread = THETA_PRECISION_SIGMAS * deviation.std_deg
    r, k = deviation.r_px, int(np.flatnonzero(~(spread <= THETA_GOAL_DEG))[0])
    return (f"two views do not determine θ(r) to {THETA_GOAL_DEG:g} deg: {THETA_PRECISION_SIGMAS:g} standard errors "
            f"of θ are {spread[k]:.2f} deg at r = {r[k]:.0f} px and {spread[-1]:.2f} deg at {r[-1]:.0f} px (the larger "
            f"of the adjustment's, {THETA_PRECISION_SIGMAS * deviation.covariance_deg[-1]:.2f}, and that of "
            f"the sandwich over {deviation.n_images} {deviation.clusters}, "
            f"{THETA_PRECISION_SIGMAS * deviation.images_deg[-1]:.2f}); from r = {r[k]:.0f} px on θ may "
            f"be off by more: more images (omnisfm reconstruct) or matches nearer the rim determine it")


__all__ = ["BLOCK_RINGS", "BLOCK_SECTORS", "INFLUENCE_LIMIT", "MIN_BLOCK_MATCHES", "PRECISION_REACH", "THETA_GOAL_DEG",
           "THETA_PRECISION_SIGMAS", "ThetaInfluence", "precision_radii", "spatial_blocks", "theta_influence",
           "theta_precision", "theta_precision_warning"]
