"""What the steps of the two-view table (:mod:`core.pipeline.two_view.hierarchy`) take and give: their options
(:class:`TwoViewOptions`, :class:`MatchRefinement`), the context passed from step to step
(:class:`TwoViewContext`, never mutated), the estimate after the hierarchy (:class:`Estimate`) and the
calibration's result (:class:`TwoViewResult`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from core.cameras.base import Camera
from core.features.refine import RefineOptions
from core.pipeline.two_view.noncentral import NoncentralStepOptions
from core.pipeline.two_view.state import PipelineInputError, TwoViewState
from core.pipeline.two_view.steps import StepOptions
from core.pipeline.verdict import Verdict
from core.viewfield.precalibration import DEFAULT_FOV_DEG, ViewField


#: the assumed pixel noise when none is given (px): given matches are taken as sub-pixel, SIFT matches found in two
#: images as 1 px (``omnisfm autocalibrate`` and the walkthrough)
SIGMA_PX_MATCHES = 0.5
SIGMA_PX_IMAGES = 1.0


def default_sigma_px(from_images: bool) -> float:
    """The assumed pixel noise of matches found in two images (True) or given (False)."""
    return SIGMA_PX_IMAGES if from_images else SIGMA_PX_MATCHES


#: the refinement options measured best on the real pairs (bench/autocal.py --refine guided): more iterations
#: and looser flags than :class:`core.features.refine.RefineOptions` keep more of the guided matches
REFINE_OPTIONS = RefineOptions(max_iterations=60, max_shift_px=2.5, max_translation_std_px=0.3, min_ncc=0.7)


@dataclass(frozen=True)
class MatchRefinement:
    """Sub-pixel refinement of the matches found in two images: ``options`` of
    :func:`core.features.refine.refine_matches`; drop_flagged: drop the matches whose refinement is flagged
    (else they keep their SIFT positions); tentative: refine the tentative matches too (else only the guided
    ones, and the run on them is kept when it has more inliers than the first run's times the fraction of
    the guided matches the refinement kept).

    Measured on the ten real fish-eye pairs of bench/autocal.py, seeds 0-2 (``--refine guided`` against
    ``--refine off``): refining the guided matches only (the defaults here) brings 14 of the 30 runs within
    1.5 deg of OCamCalib (2 without), with seed 0 five pairs (2 without, both kept), the median of the
    largest theta error from 2.5 to 1.6 deg and the final RMS from 0.37 to 0.24 px; but the final inliers are
    fewer (median 252, was 680), pair 1-5 falls under the issue's 150 and the guided matches under the
    tentative ones on pair 10-12. It is on by default (:data:`REFINEMENT`): theta(r) is what a calibration is
    for. Refining the tentative matches too makes some runs fail by several degrees. It runs on the
    full-resolution grey images (about 14 bytes per pixel), so not on images detected on a reduced copy."""

    options: RefineOptions = REFINE_OPTIONS
    drop_flagged: bool = True
    tentative: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.options, RefineOptions):
            raise PipelineInputError(f"options must be RefineOptions, got {type(self.options).__name__}")


#: the refinement of two images by default: the guided matches, flagged ones dropped
REFINEMENT = MatchRefinement()


@dataclass(frozen=True)
class TwoViewOptions:
    """The options of every step of the two-view table (:data:`core.pipeline.two_view.hierarchy.TWO_VIEW_STEPS`).

    sigma_px: assumed pixel noise of the matches (px); seed; steps: per-step options of the hierarchy (their seed
    is replaced by ``seed``); bundle: run the two-view bundle adjustment; min_parallax_deg: triangulation;
    polynomial: for fish-eyes and mirrors choose the lens model among the family's ladder of
    :mod:`core.pipeline.two_view.lens_choice` (BIC); bundle_passes: most adjustment / re-triangulation rounds. From two images only: features (the
    matcher's :class:`core.features.points.FeatureOptions`, None: its measured STRONG_FEATURES), guided (match
    again along the epipolar curves of the first calibration and calibrate once more), refine (sub-pixel
    refinement of the matches, None: off). After the two views (the walkthrough): noncentral (the mirror and
    lens of the noncentral refinement, None: the defaults of the mirror family)."""

    sigma_px: float = 0.5
    seed: int = 0
    steps: StepOptions = field(default_factory=StepOptions)
    bundle: bool = True
    min_parallax_deg: float = 0.2
    polynomial: bool = True
    bundle_passes: int = 3
    features: object | None = None
    guided: bool = True
    refine: MatchRefinement | None = REFINEMENT
    noncentral: NoncentralStepOptions | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.sigma_px, (int, float)) and math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise PipelineInputError(f"sigma_px must be a number > 0, got {self.sigma_px!r}")
        if not (isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise PipelineInputError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not (isinstance(self.bundle_passes, int) and self.bundle_passes >= 1):
            raise PipelineInputError(f"bundle_passes must be an integer >= 1, got {self.bundle_passes!r}")
        if not (0.0 <= self.min_parallax_deg < 45.0):
            raise PipelineInputError(f"min_parallax_deg must be in [0, 45), got {self.min_parallax_deg!r}")
        if self.refine is not None and not isinstance(self.refine, MatchRefinement):
            raise PipelineInputError(f"refine must be a MatchRefinement or None, got {type(self.refine).__name__}")

    @property
    def step_options(self) -> StepOptions:
        """The hierarchy's step options with this seed."""
        return replace(self.steps, seed=int(self.seed))


@dataclass(frozen=True, eq=False)
class TwoViewResult:
    """camera (view field of image 1), view_field2 (None when the same), R (3, 3), t (3,) unit with
    X2 = R X1 + t; matches (N, 4), scores (N,) or None, inlier_mask (N,); points3d (K, 3) in camera-1
    coordinates (|t| = 1) of the matches ``point_match_index`` (K,); rms_angular_deg, rms_reprojection_px
    over the final inliers; steps (records), warnings; family; gric (family -> value) and choice
    (the log line) for ``auto``; fov_deg nominal; image_size (W, H); median_parallax_deg of the inliers;
    verdicts: row key of the two-view table -> its :class:`core.pipeline.verdict.Verdict`, verdict: the
    calibration's (:func:`core.pipeline.two_view.judges.overall_verdict`; None until the run is finished);
    family_choice: the family-choice record of ``auto`` (:meth:`core.pipeline.two_view.family_choice.Choice.to_dict`:
    the evidence, every candidate's GRIC, why families were left out, hyperbolic against parabolic), else None;
    theta_deviation: θ(r)'s standard deviation at the final estimate
    (:func:`core.pipeline.two_view.judges.theta_deviation_of`: a ThetaDeviation, or the str of why it could not be
    computed), found once for the warning and the verdict; None when not computed."""

    camera: Camera
    view_field2: ViewField | None
    R: np.ndarray
    t: np.ndarray
    matches: np.ndarray
    scores: np.ndarray | None
    inlier_mask: np.ndarray
    points3d: np.ndarray
    point_match_index: np.ndarray
    rms_angular_deg: float
    rms_reprojection_px: float
    steps: tuple[dict, ...]
    warnings: tuple[str, ...]
    family: str
    gric: dict[str, float]
    choice: str
    fov_deg: float
    image_size: tuple[int, int]
    seconds: float
    median_parallax_deg: float = 0.0
    verdicts: dict = field(default_factory=dict)
    verdict: Verdict | None = None
    family_choice: dict | None = None
    theta_deviation: object = None

    @property
    def inliers(self) -> np.ndarray:
        return np.flatnonzero(self.inlier_mask)

    def camera2(self) -> Camera:
        vf = self.camera.view_field if self.view_field2 is None else self.view_field2
        return Camera(self.camera.model, self.camera.params, vf)


@dataclass(frozen=True, eq=False)
class Estimate:
    """The estimate after the hierarchy: camera, R (3, 3), t (3,) unit, inlier_mask (N,), points3d (K, 3) of
    the matches point_match_index (K,), threshold_px of the last classification (None: the hierarchy's);
    candidate: the lens-model choice's adjusted candidate (:class:`core.pipeline.two_view.lens_choice.Candidate`)
    while the influence check has still to run on it."""

    camera: Camera
    R: np.ndarray
    t: np.ndarray
    inlier_mask: np.ndarray
    points3d: np.ndarray
    point_match_index: np.ndarray
    threshold_px: float | None = None
    candidate: object | None = None


@dataclass(frozen=True, eq=False)
class TwoViewContext:
    """What the steps of the table pass on (never mutated: ``evolve`` returns a new one).

    camera: the family asked for or "auto"; family_evidence: what the images show of the camera ("mirror",
    "fisheye" or None: unknown), which decides the candidates of ``auto``
    (:func:`core.pipeline.two_view.family_choice.admits`; a family asked for is run whatever it says); images: the two images (H, W[, 3]) or None (from matches);
    image_size (W, H); fov_deg; view_field1/2; input_warnings: of the view-field detection; features (f1, f2)
    and tentative (:class:`core.features.points.Matches`) when matched here; matches (N, 4) px, scores (N,) or
    None; hierarchy: family (or "shared") -> its latest :class:`TwoViewState`; failed: family -> why it was
    left out (``auto``); state: the hierarchy's final state (points3d after the triangulation); choice: the
    GRIC choice of ``auto``; structure: the triangulated estimate of the hierarchy; estimate: the estimate so
    far; lens_failed / bundle_failed: the lens-model choice fell back to the bundle passes / the adjustment
    failed (the estimate is the hierarchy's); records, warnings: after the hierarchy; result: the
    calibration's :class:`TwoViewResult`; first: the calibration of the tentative matches; guided
    (:class:`core.features.points.Matches`), guided_found (their number before the refinement) and
    kept_fraction: the guided matches; second: the calibration on them; project: the whole project (the
    multi-view step); noncentral, sequence: the results of the steps after the two views; lines: the line step's
    (project with the 3D segments, RESULT.json's line keys) (:func:`core.pipeline.lines.multi_view_lines.add_project_lines`); verdicts: row key ->
    the row's :class:`core.pipeline.verdict.Verdict`; t_start: when the calibration started (perf_counter s);
    executor: where the lens ladder's rungs are adjusted (a :class:`core.parallel.Executor`, one task per rung;
    None: in this process), which changes no result."""

    camera: str = "auto"
    family_evidence: str | None = None
    image_size: tuple[int, int] | None = None
    fov_deg: float = DEFAULT_FOV_DEG
    images: tuple | None = None
    view_field1: ViewField | None = None
    view_field2: ViewField | None = None
    input_warnings: tuple[str, ...] = ()
    features: tuple | None = None
    tentative: object | None = None
    matches: np.ndarray | None = None
    scores: np.ndarray | None = None
    hierarchy: dict = field(default_factory=dict)
    failed: dict = field(default_factory=dict)
    state: TwoViewState | None = None
    choice: object | None = None
    structure: Estimate | None = None
    estimate: Estimate | None = None
    lens_failed: bool = False
    bundle_failed: bool = False
    records: tuple[dict, ...] = ()
    warnings: tuple[str, ...] = ()
    result: TwoViewResult | None = None
    first: TwoViewResult | None = None
    guided: object | None = None
    guided_found: int = 0
    kept_fraction: float = 1.0
    second: TwoViewResult | None = None
    project: object | None = None
    noncentral: object | None = None
    sequence: object | None = None
    lines: tuple | None = None
    verdicts: dict = field(default_factory=dict)
    t_start: float = 0.0
    executor: object | None = None

    def evolve(self, **changes) -> "TwoViewContext":
        return replace(self, **changes)

    @property
    def family(self) -> str:
        """The family of the calibration so far: the one asked for, or the GRIC choice of ``auto``."""
        if self.result is not None:
            return self.result.family
        if self.camera != "auto":
            return self.camera
        return self.choice.family if self.choice is not None else "auto"

    def calibration_start(self) -> "TwoViewContext":
        """This context with the calibration cleared (the inputs kept): where a calibration of its matches
        starts."""
        return replace(self, hierarchy={}, failed={}, state=None, choice=None, structure=None, estimate=None,
                       lens_failed=False, bundle_failed=False, records=(), warnings=(), result=None,
                       t_start=time.perf_counter())
