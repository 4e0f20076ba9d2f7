"""Autocalibration residuals in pixels: an estimator wrapper (protocol of :mod:`core.robust.estimator`).

The autocalibration estimators (:mod:`core.robust.estimators.autocalibration`) measure a match by the
square root of eq. (11), an angle. A fixed angular threshold favours candidates that compress theta(r):
they make every angle smaller, the outliers' included. Dividing each residual by the local
pixel-to-angle scale of its match under the *candidate's own* camera (:mod:`core.cameras.angle_scale`)
gives pixels, and a threshold in pixels means the same for every candidate.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from core.cameras.angle_scale import match_scales
from core.cameras.base import Camera, CameraModelError
from core.geometry.errors import GeometryError


class PixelScaledEstimator:
    """Residuals of ``inner`` in pixels: sqrt(eq. 11) (rad) / s_match (rad/px) per match.

    Parameters
    ----------
    inner
        An estimator whose models carry camera parameters ``model.params`` (P,) (e.g.
        :class:`~core.robust.estimators.autocalibration.RadialQepEstimator`) over the same N matches.
    camera1, camera2 : Camera
        The camera of the model family being estimated, in the view field of image 1 and of image 2;
        each candidate's parameters replace theirs to compute its pixel scales.
    matches : ndarray (N, 4)
        The matches [x1, y1, x2, y2] in pixels.
    is_params_admissible : callable, optional
        ``is_params_admissible(params) -> bool``, an extra check of a candidate's parameters
        (e.g. :func:`core.optim.camera_pose.admissible` with the nominal field of view's range).
    """

    def __init__(self, inner, camera1: Camera, camera2: Camera, matches: np.ndarray,
                 is_params_admissible: Callable[[np.ndarray], bool] | None = None) -> None:
        self.matches = np.asarray(matches, float)
        if self.matches.ndim != 2 or self.matches.shape[1] != 4:
            raise GeometryError(f"matches must have shape (N, 4), got {self.matches.shape}")
        if camera1.model.name != camera2.model.name:
            raise GeometryError(f"camera1 and camera2 must share one model, got {camera1.model.name} and "
                                f"{camera2.model.name}")
        self.inner = inner
        self.camera1, self.camera2 = camera1, camera2
        self.is_params_admissible = is_params_admissible
        self.sample_size = inner.sample_size

    def is_sample_valid(self, sample_indices: np.ndarray) -> bool:
        return self.inner.is_sample_valid(sample_indices)

    def is_model_valid(self, model, sample_indices: np.ndarray) -> bool:
        return (self.inner.is_model_valid(model, sample_indices)
                and (self.is_params_admissible is None or bool(self.is_params_admissible(model.params))))

    def generate_models(self, sample_indices: np.ndarray) -> list:
        return self.inner.generate_models(sample_indices)

    def generate_models_batch(self, samples: np.ndarray) -> list[list]:
        return self.inner.generate_models_batch(samples)

    def residuals(self, model) -> np.ndarray:
        """Pixel residuals (N,); inf for every match when the candidate's parameters make no camera."""
        res = self.inner.residuals(model)
        try:
            scales = match_scales(self.camera1.with_params(model.params), self.camera2.with_params(model.params),
                                  self.matches)
        except (CameraModelError, ValueError):
            return np.full(len(self.matches), np.inf)
        return res / scales
