"""Estimators adapting geometry to the RANSAC protocol (:mod:`core.robust.estimator`).

:class:`EssentialOnRaysEstimator` is the "zero-parameter model" step of the hierarchy: with the
rays of a known (or assumed) camera, the linear 8-point algorithm on rays gives at most one E
per sample; the residual is the **square root** of the angular error eq. (11),
sqrt(min_n sin²φ1 + sin²φ2), in radians (≈ the root of the sum of the two squared angles to the
epipolar plane), so ``RansacOptions.threshold`` is an angle in radians.
"""

from __future__ import annotations

import numpy as np

from core.geometry.errors import GeometryError
from core.geometry.essential import angular_error_unit_rays, essential_8point, essential_8point_batch
from core.geometry.triangulation import as_unit_rays
from core.robust.samplers import all_distinct


class EssentialOnRaysEstimator:
    """E from unit rays1 (N, 3) in camera 1 and rays2 (N, 3) in camera 2 (q2ᵀ E q1 = 0).

    Models are (3, 3) essential matrices with singular values (1, 1, 0).
    refine: ``refine_iterations`` rounds of the weighted 8-point on the inliers with weights
    1 / A_i (A of eq. 11 at the current E), so the weighted algebraic error (q2ᵀEq1)²/A
    approximates the angular error itself (a Sampson-style reweighting).
    """

    sample_size = 8

    def __init__(self, rays1, rays2, refine_iterations: int = 3) -> None:
        self.rays1 = as_unit_rays(rays1, "rays1")
        self.rays2 = as_unit_rays(rays2, "rays2")
        if self.rays1.shape != self.rays2.shape:
            raise GeometryError(f"rays1 and rays2 differ in shape: {self.rays1.shape} vs {self.rays2.shape}")
        if int(refine_iterations) < 1:
            raise GeometryError(f"refine_iterations must be >= 1, got {refine_iterations}")
        self.refine_iterations = int(refine_iterations)

    @property
    def n_data(self) -> int:
        return len(self.rays1)

    def is_sample_valid(self, sample_indices: np.ndarray) -> bool:
        return len(sample_indices) == self.sample_size and all_distinct(sample_indices)

    def generate_models(self, sample_indices: np.ndarray) -> list[np.ndarray]:
        try:
            return [essential_8point(self.rays1[sample_indices], self.rays2[sample_indices])]
        except GeometryError:  # degenerate sample
            return []

    def generate_models_batch(self, samples: np.ndarray) -> list[list[np.ndarray]]:
        """One E (or none, for a degenerate sample) per sample of H samples (H, 8), in one batched
        8-point solve (:func:`core.geometry.essential.essential_8point_batch`)."""
        samples = np.asarray(samples, int)
        E, ok = essential_8point_batch(self.rays1[samples], self.rays2[samples])
        return [[E[h]] if ok[h] else [] for h in range(len(samples))]

    def is_model_valid(self, model: np.ndarray, sample_indices: np.ndarray) -> bool:
        return bool(np.all(np.isfinite(model)))

    def residuals(self, model: np.ndarray) -> np.ndarray:
        """sqrt of eq. (11) (N,), radians."""
        return np.sqrt(angular_error_unit_rays(np.asarray(model)[None], self.rays1, self.rays2)[0])

    def residuals_batch(self, models: list[np.ndarray]) -> np.ndarray:
        """sqrt of eq. (11) (H, N) for H essential matrices at once."""
        return np.sqrt(angular_error_unit_rays(np.stack(models), self.rays1, self.rays2))

    def refine(self, model: np.ndarray, inlier_mask: np.ndarray) -> np.ndarray | None:
        idx = np.flatnonzero(inlier_mask)
        if idx.size < self.sample_size:
            return None
        q1, q2 = self.rays1[idx], self.rays2[idx]
        E = model
        for _ in range(self.refine_iterations):
            Eq1, Etq2 = q1 @ E.T, q2 @ E
            A = np.einsum("ij,ij->i", Eq1, Eq1) + np.einsum("ij,ij->i", Etq2, Etq2)
            weights = 1.0 / np.maximum(A, 1e-12 * max(float(A.max()), 1e-300))
            try:
                E = essential_8point(q1, q2, weights)
            except GeometryError:
                return None
        return E
