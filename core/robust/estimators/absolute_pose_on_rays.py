"""The absolute pose of a calibrated camera from unit rays and the world points they see (registration of a new
image against an existing reconstruction).

Models are (R (3, 3), t (3,)) cam_from_world, from the minimal P3P solver on rays
(:func:`core.solvers.p3p_rays.p3p_rays`). The residual is the angle (rad) between a measured ray f_i and the
direction of its point in the camera, R X_i + t; a point behind the ray (angle > 90°) is an outlier by its
angle, never by a projection plane, so rays beyond 90° off-axis work as any other.
refine: Gauss–Newton on the inliers over R <- exp([ω]x) R and t <- t + δt, minimising Σ |d_i - f_i|² of the unit
directions d_i (the chord, ≈ the angle for small errors).
"""

from __future__ import annotations

import numpy as np

from core.geometry.errors import GeometryError
from core.geometry.rotations import skew, so3_exp
from core.geometry.triangulation import as_unit_rays
from core.robust.samplers import all_distinct
from core.solvers.p3p_rays import p3p_rays

#: Gauss–Newton iterations of ``refine``
REFINE_ITERATIONS = 5


def _directions(model, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(camera points (N, 3), their norms (N,), unit directions (N, 3))."""
    R, t = model
    P = points @ R.T + t
    n = np.maximum(np.linalg.norm(P, axis=1), 1e-300)
    return P, n, P / n[:, None]


class AbsolutePoseOnRaysEstimator:
    """cam_from_world from unit rays (N, 3) in the camera and world points (N, 3): sample 3 (P3P)."""

    sample_size = 3

    def __init__(self, rays, points) -> None:
        self.rays = as_unit_rays(rays, "rays")
        self.points = np.asarray(points, float)
        if self.points.shape != self.rays.shape or not np.all(np.isfinite(self.points)):
            raise GeometryError(f"points must be finite and shaped like the rays {self.rays.shape}, got "
                                f"{self.points.shape}")

    @property
    def n_data(self) -> int:
        return len(self.rays)

    def is_sample_valid(self, sample_indices: np.ndarray) -> bool:
        return len(sample_indices) == 3 and all_distinct(sample_indices)

    def generate_models(self, sample_indices: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        return p3p_rays(self.rays[sample_indices], self.points[sample_indices])

    def residuals(self, model) -> np.ndarray:
        """Angle (N,) rad between each ray and the direction of its point under ``model``."""
        _, _, d = _directions(model, self.points)
        return np.arccos(np.clip(np.einsum("ij,ij->i", d, self.rays), -1.0, 1.0))

    def refine(self, model, inlier_mask: np.ndarray):
        idx = np.flatnonzero(inlier_mask)
        if idx.size < 4:
            return None
        R, t = np.array(model[0], float), np.array(model[1], float)
        f, X = self.rays[idx], self.points[idx]
        for _ in range(REFINE_ITERATIONS):
            P, n, d = _directions((R, t), X)
            # d = P / |P|; dd/dP = (I - d dᵀ) / |P|; dP/dω = -[R X]x (left increment), dP/dt = I
            proj = (np.eye(3)[None] - d[:, :, None] * d[:, None, :]) / n[:, None, None]
            J = np.concatenate([proj @ -skew(P - t), proj], axis=2).reshape(-1, 6)
            r = (d - f).reshape(-1)
            try:
                step = np.linalg.solve(J.T @ J + 1e-12 * np.eye(6), -J.T @ r)
            except np.linalg.LinAlgError:
                return None
            R, t = so3_exp(step[:3]) @ R, t + step[3:]
            if np.linalg.norm(step) < 1e-12:
                break
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            return None
        return R, t
