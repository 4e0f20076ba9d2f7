"""The homography of unit rays, q2 ∝ H q1, as a RANSAC estimator (protocol of :mod:`core.robust.estimator`).

A scene plane (a floor, a checkerboard) seen by two central cameras maps the rays of camera 1 to those of
camera 2 by one 3x3 homography H, for any field of view. :func:`core.features.diagnostics.plane_fraction`
uses it to measure how much of an essential matrix's support one plane explains. The residual is the
angle (radians) between the line of q2 and H q1, sign-free, so rays past 90 degrees off-axis are fine.
"""

from __future__ import annotations

import numpy as np

from core.geometry.errors import GeometryError
from core.geometry.triangulation import as_unit_rays


class HomographyOnRaysEstimator:
    """H (3, 3) with q2 ∝ H q1 from unit rays1 (N, 3) in camera 1 and rays2 (N, 3) in camera 2.

    Models are (3, 3) homographies of unit Frobenius norm, from the DLT on q2 × (H q1) = 0 (two
    independent equations per ray pair): 4 rays per minimal sample, all inliers in ``refine``.
    Residuals (N,) are angles in radians, so ``RansacOptions.threshold`` is an angle.
    """

    sample_size = 4

    def __init__(self, rays1, rays2) -> None:
        self.rays1 = as_unit_rays(rays1, "rays1")
        self.rays2 = as_unit_rays(rays2, "rays2")
        if self.rays1.shape != self.rays2.shape:
            raise GeometryError(f"rays1 and rays2 differ in shape: {self.rays1.shape} vs {self.rays2.shape}")

    def _fit(self, idx: np.ndarray) -> np.ndarray | None:
        q1, q2 = self.rays1[idx], self.rays2[idx]
        z = np.zeros_like(q1)
        # rows of q2 × (H q1) = 0: two independent equations per correspondence
        r1 = np.concatenate([z, -q2[:, 2:3] * q1, q2[:, 1:2] * q1], axis=1)
        r2 = np.concatenate([q2[:, 2:3] * q1, z, -q2[:, 0:1] * q1], axis=1)
        r3 = np.concatenate([-q2[:, 1:2] * q1, q2[:, 0:1] * q1, z], axis=1)
        _, sv, vt = np.linalg.svd(np.concatenate([r1, r2, r3]))
        if len(idx) == 4 and sv[7] < 1e-9 * sv[0]:
            return None
        H = vt[-1].reshape(3, 3)
        return H if np.all(np.isfinite(H)) else None

    def generate_models(self, sample_indices: np.ndarray) -> list[np.ndarray]:
        H = self._fit(sample_indices)
        return [] if H is None else [H]

    def residuals(self, H: np.ndarray) -> np.ndarray:
        """Angles (N,) in radians between the lines of q2 and H q1."""
        p = self.rays1 @ np.asarray(H).T
        c = np.abs(np.einsum("ij,ij->i", p, self.rays2)) / np.maximum(np.linalg.norm(p, axis=1), 1e-300)
        return np.arccos(np.clip(c, 0.0, 1.0))

    def refine(self, H: np.ndarray, inlier_mask: np.ndarray) -> np.ndarray | None:
        """The DLT on all inliers (N,) bool, or None with fewer than 4."""
        idx = np.flatnonzero(inlier_mask)
        return self._fit(idx) if idx.size >= 4 else None
