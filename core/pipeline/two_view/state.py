"""The state passed from step to step of the two-view autocalibration (Mičušík–Pajdla §4.2.2, §4.3).

A step never mutates a state: it returns a new :class:`TwoViewState` (``evolve``) with its camera,
essential matrix, inlier mask and one more step record. The state holds the tentative matches in
pixels, their optional scores (PROSAC), the view field(s), the nominal field of view, and the current
estimate; ``camera_for(view)`` places the current model into the view field of image 1 or 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from core.cameras.base import Camera
from core.errors import InputError
from core.viewfield.precalibration import ViewField

#: fewest tentative matches the pipeline accepts (the 15-point step needs 15 inliers, and more)
MIN_MATCHES = 16


class PipelineInputError(InputError):
    """Bad input to the two-view pipeline (the message names the value)."""


@dataclass(frozen=True, eq=False)
class TwoViewState:
    """matches (N, 4) [x1, y1, x2, y2] px; scores (N,) or None (higher is better); view_field1/2;
    fov_deg: nominal full field of view; camera: the current estimate (its view field is image 1's);
    E (3, 3) with q2ᵀ E q1 = 0, R (3, 3), t (3,) unit (X2 = R X1 + t); inlier_mask (N,);
    residuals (N,) the current angular residuals (rad); points3d (K, 3) in camera-1 coordinates;
    sigma_px: the assumed pixel noise; steps: records (dicts with name, model, inliers, seconds,
    params, threshold_deg); warnings: strings; inlier_history: the inlier mask of each step."""

    matches: np.ndarray
    view_field1: ViewField
    view_field2: ViewField
    fov_deg: float
    scores: np.ndarray | None = None
    sigma_px: float = 0.5
    camera: Camera | None = None
    E: np.ndarray | None = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    inlier_mask: np.ndarray | None = None
    residuals: np.ndarray | None = None
    points3d: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    point_inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    steps: tuple[dict, ...] = ()
    warnings: tuple[str, ...] = ()
    sideways: bool = False

    def __post_init__(self) -> None:
        m = np.asarray(self.matches, float)
        if m.ndim != 2 or m.shape[1] != 4:
            raise PipelineInputError(f"matches must have shape (N, 4), got {m.shape}")
        if len(m) < MIN_MATCHES:
            raise PipelineInputError(f"too few matches: {len(m)} (the autocalibration needs at least "
                                     f"{MIN_MATCHES})")
        if not np.all(np.isfinite(m)):
            raise PipelineInputError("matches contain non-finite values")
        n_distinct = len(np.unique(m, axis=0))
        if n_distinct < MIN_MATCHES:  # repeated rows add no constraint (e.g. a file of duplicates only)
            raise PipelineInputError(f"too few distinct matches: {n_distinct} of {len(m)} (the autocalibration "
                                     f"needs at least {MIN_MATCHES})")
        if self.scores is not None:
            s = np.asarray(self.scores, float).reshape(-1)
            if s.shape != (len(m),) or not np.all(np.isfinite(s)):
                raise PipelineInputError(f"scores must be {len(m)} finite numbers")
            object.__setattr__(self, "scores", s)
        fov = float(self.fov_deg)
        if not (math.isfinite(fov) and 30.0 <= fov < 360.0):
            raise PipelineInputError(f"fov_deg must be in [30, 360), got {self.fov_deg!r}")
        if not (math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise PipelineInputError(f"sigma_px must be > 0, got {self.sigma_px!r}")
        object.__setattr__(self, "matches", m)
        object.__setattr__(self, "fov_deg", fov)
        object.__setattr__(self, "steps", tuple(self.steps))
        object.__setattr__(self, "warnings", tuple(self.warnings))

    # ---- derived --------------------------------------------------------------------------
    @property
    def n_matches(self) -> int:
        return len(self.matches)

    @property
    def theta_max(self) -> float:
        """Nominal half field of view (rad), capped below pi."""
        return min(math.radians(0.5 * self.fov_deg), math.pi * (1 - 1e-6))

    @property
    def r_max(self) -> float:
        return self.view_field1.r_max

    @property
    def u1(self) -> np.ndarray:
        """Precalibrated points of image 1 (N, 2), eq. (4)."""
        return self.view_field1.to_precalibrated(self.matches[:, :2])

    @property
    def u2(self) -> np.ndarray:
        return self.view_field2.to_precalibrated(self.matches[:, 2:])

    @property
    def n_inliers(self) -> int:
        return 0 if self.inlier_mask is None else int(np.count_nonzero(self.inlier_mask))

    def camera_for(self, view: int, camera: Camera | None = None) -> Camera:
        """The camera (default: the current one) placed into the view field of image ``view`` (1 or 2)."""
        cam = self.camera if camera is None else camera
        if cam is None:
            raise PipelineInputError("the state has no camera yet")
        vf = self.view_field1 if view == 1 else self.view_field2
        return Camera(cam.model, cam.params, vf)

    def rays(self, camera: Camera | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays (N, 3), (N, 3) of all matches through the camera (default: the current one)."""
        return (self.camera_for(1, camera).pixels_to_rays(self.matches[:, :2]),
                self.camera_for(2, camera).pixels_to_rays(self.matches[:, 2:]))

    def evolve(self, **changes) -> "TwoViewState":
        """A new state with some fields replaced (steps/warnings are appended via ``record``/``warn``)."""
        return replace(self, **changes)

    def with_record(self, record: dict) -> "TwoViewState":
        return replace(self, steps=self.steps + (record,))

    def with_warning(self, message: str) -> "TwoViewState":
        if message in self.warnings:
            return self
        return replace(self, warnings=self.warnings + (message,))
