"""Projection of scene points by a noncentral catadioptric camera: the iterative method of §5.2.

There is no closed form for the image u of a point X. Starting from the central approximation
(§5.1, :func:`~core.cameras.noncentral.model.central_approximation`) or from a given guess, Gauss–Newton
over the two coordinates of u minimises the perpendicular offset of X from the reflected ray of u,

    e(u) = (I − p pᵀ) (X − x(u))   (3,),  (x(u), p(u)) the ray of eq. (24),

vectorised over points; ∂e/∂u by central differences of the back-projection. At the solution e = 0, so
the implicit function theorem gives the projection's Jacobians: du = −J_u⁺ (∂e/∂X dX + ∂e/∂θ dθ), with
∂e/∂X = I − p pᵀ and J_u⁺ = (J_uᵀ J_u)⁻¹ J_uᵀ (used by :mod:`core.optim.noncentral_ba`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.cameras.noncentral.model import MIRROR_FROM_CENTRAL, NoncentralCatadioptric, central_approximation
from core.errors import InputError

#: central-difference step (px) of the back-projection derivative
PIXEL_STEP = 1e-3


@dataclass(frozen=True)
class ProjectionOptions:
    """Gauss–Newton stopping rule: |Δu| < pixel_tol (px) within max_iterations; steps capped at max_step px."""

    pixel_tol: float = 1e-9
    max_iterations: int = 30
    max_step: float = 50.0

    def __post_init__(self) -> None:
        if not self.pixel_tol > 0:
            raise InputError(f"pixel_tol must be > 0, got {self.pixel_tol!r}")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise InputError(f"max_iterations must be an integer >= 1, got {self.max_iterations!r}")
        if not self.max_step > 0:
            raise InputError(f"max_step must be > 0, got {self.max_step!r}")


@dataclass(frozen=True)
class Projection:
    """Pixels (N, 2); converged (N,): Gauss–Newton met the tolerance with X in front of its ray; visible (N,):
    converged and the pixel sees the mirror; distance (N,) of X from the final ray (scene units);
    J_u (N, 3, 2) = ∂e/∂u and the ray directions (N, 3) at the solution (for the Jacobians)."""

    pixels: np.ndarray
    converged: np.ndarray
    visible: np.ndarray
    distance: np.ndarray
    J_u: np.ndarray
    directions: np.ndarray
    iterations: int


def offset_from_ray(model: NoncentralCatadioptric, params: np.ndarray, pixels: np.ndarray, X: np.ndarray,
                    bounded: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """e(u) (N, 3) = (I − p pᵀ)(X − x), the ray directions p (N, 3), depth (X − x)·p (N,), validity (N,)
    (on the mirror surface continued past its rim unless ``bounded``)."""
    rays = model.backproject(pixels, params, bounded)
    v = X - rays.points
    depth = np.sum(v * rays.directions, axis=1)
    return v - depth[:, None] * rays.directions, rays.directions, depth, rays.valid


def offset_jacobian_u(model: NoncentralCatadioptric, params: np.ndarray, pixels: np.ndarray, X: np.ndarray
                      ) -> np.ndarray:
    """∂e/∂u (N, 3, 2) by central differences of step PIXEL_STEP px."""
    cols = []
    for k in range(2):
        h = np.zeros(2)
        h[k] = PIXEL_STEP
        e_plus = offset_from_ray(model, params, pixels + h, X)[0]
        e_minus = offset_from_ray(model, params, pixels - h, X)[0]
        cols.append((e_plus - e_minus) / (2 * PIXEL_STEP))
    return np.stack(cols, axis=2)


def initial_pixels(model: NoncentralCatadioptric, params: np.ndarray, X: np.ndarray) -> np.ndarray:
    """First guess (N, 2) from the central approximation (§5.2, first step)."""
    camera = central_approximation(model, params)
    pixels, _ = camera.rays_to_pixels(np.atleast_2d(X) @ MIRROR_FROM_CENTRAL)
    return pixels


def project(model: NoncentralCatadioptric, params: np.ndarray, X: np.ndarray, initial: np.ndarray | None = None,
            options: ProjectionOptions = ProjectionOptions()) -> Projection:
    """Project mirror-frame points X (N, 3) to pixels by the iterative method of §5.2.

    ``initial`` (N, 2): a starting guess (e.g. the measured pixels in bundle adjustment); by default the
    central approximation's projection. Non-converged points keep finite pixels and converged = False.
    """
    params = model.validate(params)
    X = np.atleast_2d(np.asarray(X, float))
    u = initial_pixels(model, params, X) if initial is None else np.array(initial, float).reshape(-1, 2)
    if u.shape != (len(X), 2):
        raise InputError(f"initial pixels must be ({len(X)}, 2), got {u.shape}")
    e, p, depth, valid = offset_from_ray(model, params, u, X)
    active = np.ones(len(X), bool)
    done = np.zeros(len(X), bool)
    iterations = 0
    for iterations in range(1, options.max_iterations + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        J = offset_jacobian_u(model, params, u[idx], X[idx])
        JtJ = np.einsum("nki,nkj->nij", J, J)
        g = np.einsum("nki,nk->ni", J, e[idx])
        det = JtJ[:, 0, 0] * JtJ[:, 1, 1] - JtJ[:, 0, 1] * JtJ[:, 1, 0]
        ok = np.isfinite(det) & (np.abs(det) > 1e-300)
        det_s = np.where(ok, det, 1.0)
        step = -np.stack([JtJ[:, 1, 1] * g[:, 0] - JtJ[:, 0, 1] * g[:, 1],
                          -JtJ[:, 1, 0] * g[:, 0] + JtJ[:, 0, 0] * g[:, 1]], axis=1) / det_s[:, None]
        step = np.where(ok[:, None], step, 0.0)
        norm = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, options.max_step / np.maximum(norm, 1e-300))[:, None]
        # halve steps that leave the mirror or increase the offset
        old = np.linalg.norm(e[idx], axis=1)
        scale = np.ones(idx.size)
        for _ in range(8):
            trial = u[idx] + scale[:, None] * step
            e_t, p_t, d_t, v_t = offset_from_ray(model, params, trial, X[idx])
            better = v_t & (np.linalg.norm(e_t, axis=1) <= old * (1 + 1e-12) + 1e-15)
            if np.all(better):
                break
            scale = np.where(better, scale, 0.5 * scale)
        accept = better
        u[idx[accept]] = trial[accept]
        e[idx[accept]], p[idx[accept]], depth[idx[accept]], valid[idx[accept]] = (
            e_t[accept], p_t[accept], d_t[accept], v_t[accept])
        small = np.linalg.norm(scale[:, None] * step, axis=1) < options.pixel_tol
        finished = (accept & small) | ~ok
        done[idx[finished & ok]] = True
        active[idx[finished | ~accept]] = False
        # a rejected step that is already below the tolerance is converged too
        done[idx[~accept & small]] = True
    J_u = offset_jacobian_u(model, params, u, X)
    distance = np.linalg.norm(e, axis=1)
    converged = done & valid & (depth > 0) & np.isfinite(distance)
    seen = model.backproject(u, params).valid
    return Projection(u, converged, converged & seen, distance, J_u, p, iterations)
