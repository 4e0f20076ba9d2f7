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
S⁻¹), σ̂² = Σ |r|² / (K - c). The match's influence is z_i = max_r |Δθ_i(r)| / SE(r) (over the radii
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

#: a match whose removal would move theta(r) by more than this many standard errors of the estimate
INFLUENCE_LIMIT = 0.5


@dataclass(frozen=True)
class ThetaInfluence:
    """radii (R,) px; delta_theta (K, R) rad: change of theta(radii) when match k is removed; theta_std (R,) rad: standard error of theta(radii); z (K,): the influence of each
    match (module docstring); sigma_px: σ̂ per pixel coordinate."""

    radii: np.ndarray
    delta_theta: np.ndarray
    theta_std: np.ndarray
    z: np.ndarray
    sigma_px: float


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
    use = std >= 0.2 * std.max() if std.max() > 0 else np.zeros(len(std), bool)
    if use.any():
        z = np.max(np.abs(delta[:, use]) / std[use], axis=1)
    else:
        z = np.zeros(K)
    z = np.where(ok, z, np.inf)
    return ThetaInfluence(radii, delta, std, z, math.sqrt(sigma2))


__all__ = ["INFLUENCE_LIMIT", "ThetaInfluence", "theta_influence"]
