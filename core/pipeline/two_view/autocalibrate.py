"""The two-view autocalibration driver: tentative matches (or two images) in, calibrated camera,
relative pose and 3D points out (Mičušík–Pajdla §4.3; ``omnisfm autocalibrate``).

1. the hierarchy of :mod:`core.pipeline.two_view.hierarchy` (or ``--camera auto``: three families by GRIC);
2. pose and structure: R, t from the refined E with cheirality on rays, angular-optimal triangulation
   (:func:`core.geometry.triangulation.triangulate_optimal`) of the inliers;
3. two-view bundle adjustment (:func:`core.optim.bundle.bundle_adjust`) of the model parameters, the
   second pose and the points, pixel residuals through the model, Cauchy loss (the view-field centre
   and the gauge fixed); for a fish-eye then the lens model chosen by BIC among a ladder of models
   (classic projections, eq. 15, Kannala–Brandt of increasing order), each adjusted by maximum
   likelihood on the inliers (:mod:`core.pipeline.two_view.lens_choice`); then a final re-classification of
   all matches with the chosen camera, and the influence check (:mod:`core.pipeline.two_view.influence`): a
   match whose removal alone would move theta(r) by more than half its standard error is dropped and
   the chosen model adjusted again;
4. statistics over the final inliers: rms_angular_deg (angle between measured rays and the directions
   to the points) and rms_reprojection_px.

From images (:func:`autocalibrate_images`) the view fields are detected (and merged when they agree),
features matched, the above run, and then run once more on the matches of the matcher's two-view
search (:func:`core.features.guided.match_two_views`) through the first calibration.
:func:`result_to_json` writes the RESULT.json of ``cli-contract.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.errors import EstimationError, InputError
from core.features.guided import GuidedOptions
from core.features.refine import RefineOptions, refine_matches
from core.geometry.errors import GeometryError
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.bundle import BundleError
from core.pipeline.two_view.degeneracy import coverage_warning, small_parallax_warning
from core.pipeline.two_view.hierarchy import CAMERA_CHOICES, autocalibrate_hierarchy
from core.pipeline.two_view.influence import INFLUENCE_LIMIT, theta_influence
from core.pipeline.two_view.lens_choice import FISHEYE_LADDER, adjust_candidate, select_lens_model
from core.pipeline.two_view.state import PipelineInputError, TwoViewState
from core.pipeline.two_view.steps import StepOptions, theta_range_of
from core.pipeline.two_view.structure import (BundleStepOptions, TriangulationOptions, bundle_step,
                                     reprojection_errors_px, rescore, triangulate_inliers,
                                     triangulation_step)
from core.viewfield.precalibration import ViewField, shared_view_fields

#: nominal field of view when none is given (deg): between the fish-eyes (180-220) and mirrors
DEFAULT_FOV_DEG = 190.0


@dataclass(frozen=True)
class TwoViewOptions:
    """sigma_px: assumed pixel noise of the matches; seed; steps: per-step options (their seed is
    replaced by ``seed``); bundle: run the two-view bundle adjustment; min_parallax_deg: triangulation;
    polynomial: for fish-eyes choose the lens model among the ladder of :mod:`core.pipeline.two_view.lens_choice` (BIC);
    bundle_passes: most adjustment / re-triangulation rounds."""

    sigma_px: float = 0.5
    seed: int = 0
    steps: StepOptions = field(default_factory=StepOptions)
    bundle: bool = True
    min_parallax_deg: float = 0.2
    polynomial: bool = True
    bundle_passes: int = 3

    def __post_init__(self) -> None:
        if not (isinstance(self.sigma_px, (int, float)) and math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise PipelineInputError(f"sigma_px must be a number > 0, got {self.sigma_px!r}")
        if not (isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise PipelineInputError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not (isinstance(self.bundle_passes, int) and self.bundle_passes >= 1):
            raise PipelineInputError(f"bundle_passes must be an integer >= 1, got {self.bundle_passes!r}")
        if not (0.0 <= self.min_parallax_deg < 45.0):
            raise PipelineInputError(f"min_parallax_deg must be in [0, 45), got {self.min_parallax_deg!r}")


@dataclass(frozen=True, eq=False)
class TwoViewResult:
    """camera (view field of image 1), view_field2 (None when the same), R (3, 3), t (3,) unit with
    X2 = R X1 + t; matches (N, 4), scores (N,) or None, inlier_mask (N,); points3d (K, 3) in camera-1
    coordinates (|t| = 1) of the matches ``point_match_index`` (K,); rms_angular_deg, rms_reprojection_px
    over the final inliers; steps (records), warnings; family; gric (family -> value) and choice
    (the log line) for ``auto``; fov_deg nominal; image_size (W, H); median_parallax_deg of the inliers."""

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

    @property
    def inliers(self) -> np.ndarray:
        return np.flatnonzero(self.inlier_mask)

    def camera2(self) -> Camera:
        vf = self.camera.view_field if self.view_field2 is None else self.view_field2
        return Camera(self.camera.model, self.camera.params, vf)


def _check_image_size(image_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise PipelineInputError(f"image_size must be [W, H], got {image_size!r}") from None
    if w <= 0 or h <= 0:
        raise PipelineInputError(f"image_size must be positive, got {image_size!r}")
    return w, h


def _structure(state: TwoViewState, camera: Camera, R, t, mask, min_parallax_deg: float,
               with_parallax: bool = False):
    """Optimal triangulation of the inliers (:func:`core.pipeline.two_view.structure.triangulate_inliers`):
    (points (K, 3), match indices (K,)[, median parallax deg])."""
    points, idx, parallax = triangulate_inliers(state, camera, R, t, mask, min_parallax_deg)
    return (points, idx, parallax) if with_parallax else (points, idx)


def _adjust(state, camera, R, t, mask, points, idx, options, step_options, reporter):
    """Bundle adjustment passes (at most ``options.bundle_passes``), each a
    :func:`core.pipeline.two_view.structure.bundle_step` (re-classifying all matches against the spread of the
    hierarchy's inliers) followed by re-triangulating the inliers optimally with the adjusted camera
    (:func:`core.pipeline.two_view.structure.triangulate_inliers`): in the flat valley of theta(r) against the
    pose the points' block step speeds the adjustment up a lot. Stops when theta(r) moves by less
    than 0.005 deg. Returns (camera, R, t, mask, points, idx, last bundle record, threshold px,
    total iterations)."""
    r = np.linspace(0.0, camera.r_max, 65)
    bundle_options = BundleStepOptions(sigma_px=options.sigma_px, inlier_sigmas=step_options.inlier_sigmas)
    iterations = 0
    rec = thr = None
    for k in range(options.bundle_passes):
        reporter.update(k / options.bundle_passes, f"bundle adjustment pass {k + 1}")
        adjusted = bundle_step(state.evolve(camera=camera, R=R, t=t, points3d=points, point_inliers=idx),
                               bundle_options, reporter)
        rec = adjusted.steps[-1]
        iterations += rec["iterations"]
        moved = float(np.degrees(np.abs(adjusted.camera.theta_of_r(r) - camera.theta_of_r(r)).max()))
        camera, R, t, mask, thr = adjusted.camera, adjusted.R, adjusted.t, adjusted.inlier_mask, rec["threshold_px"]
        points, idx, _ = triangulate_inliers(state, camera, R, t, mask, options.min_parallax_deg)
        if len(idx) < step_options.min_inliers:
            raise EstimationError(f"only {len(idx)} inliers left after the bundle adjustment")
        if moved < 0.005:
            break
    return camera, R, t, mask, points, idx, rec, thr, iterations


#: the lens-model choice is made again when the re-classification changes this fraction of the inliers
LADDER_RERUN_FRACTION = 0.02
#: the re-classification after the lens-model choice uses the noise estimated by its adjustment, but at least
#: this fraction of the assumed noise (an upper guess within a factor of two: 1 px for real matches at 0.5 px;
#: a gate much tighter than the matches' spread drops good rim matches and lets a free polynomial drift)
NOISE_FLOOR = 0.5


def _lens_model_choice(state, base, options, step_options, reporter):
    """The lens model chosen by BIC among the ladder of :mod:`core.pipeline.two_view.lens_choice`, each adjusted by
    maximum likelihood on the triangulated inliers of the hierarchy's estimate. Then all matches are
    re-classified with the chosen camera at k sigma, sigma the noise estimated by the adjustment (floored at
    NOISE_FLOOR of the assumed one: the assumed noise is an upper guess, e.g. 1 px for real matches that
    reach 0.5 px, and a looser gate lets in mismatches near the epipolar curves whose pull on the weakly
    determined theta(r) is large); when the inliers changed, the choice is made again on the new ones
    (more than LADDER_RERUN_FRACTION of them) or the chosen model adjusted on them, at most
    ``bundle_passes`` times; last the influence check (:func:`_reject_influential`). ``base`` = (camera, R, t,
    mask, points, idx); returns ((camera, R, t, mask, points, idx, threshold px), record with
    ``influence_rejected``, (termination, iterations))."""
    camera, R, t, mask, points, idx = base
    best, rec = select_lens_model(camera, R, t, points, state.matches[idx, :2], state.matches[idx, 2:],
                                  state.view_field2, reporter=SubReporter(reporter, 0.0, 0.5),
                                  theta_range=theta_range_of(state))
    cam, R, t, points = best.camera, best.R, best.t, best.points
    termination, iterations = best.termination, best.iterations
    rerun = False
    for k in range(options.bundle_passes):
        span = SubReporter(reporter, 0.5 + 0.5 * k / options.bundle_passes, 0.5 + 0.5 * (k + 1) / options.bundle_passes)
        sigma = max(rec["sigma_px"], NOISE_FLOOR * state.sigma_px)
        new_mask, _, thr = rescore(state, cam, R, t, step_options.inlier_sigmas, sigma)
        new_points, new_idx = _structure(state, cam, R, t, new_mask, options.min_parallax_deg)
        if np.array_equal(new_idx, idx) or len(new_idx) < step_options.min_inliers:
            mask = new_mask if len(new_idx) >= step_options.min_inliers else mask
            break
        changed = len(np.setxor1d(new_idx, idx)) > LADDER_RERUN_FRACTION * len(idx)
        if changed and not rerun:
            rerun = True
            best, rec = select_lens_model(cam, R, t, new_points, state.matches[new_idx, :2],
                                          state.matches[new_idx, 2:], state.view_field2, reporter=span,
                                          theta_range=theta_range_of(state))
        else:
            zero = dict((label, z) for label, _, z in FISHEYE_LADDER)[best.label]
            best = adjust_candidate(best.label, cam, zero, R, t, new_points, state.matches[new_idx, :2],
                                    state.matches[new_idx, 2:], state.view_field2, reporter=span)
        cam, R, t, points, idx, mask = best.camera, best.R, best.t, best.points, new_idx, new_mask
        termination, iterations = best.termination, iterations + best.iterations
    best, idx, mask, rejected, more = _reject_influential(state, best, idx, mask, step_options.min_inliers)
    cam, R, t, points = best.camera, best.R, best.t, best.points
    iterations += more
    rec = dict(rec, label=best.label, model=cam.model.name, inliers=int(mask.sum()), rerun=rerun,
               threshold_px=float(thr), params={k: float(v) for k, v in zip(cam.model.param_names, cam.params)},
               influence_rejected=int(rejected))
    return (cam, R, t, mask, points, idx, thr), rec, (termination, iterations)


#: most rounds of the influence check (:func:`_reject_influential`)
INFLUENCE_ROUNDS = 3


def _reject_influential(state, best, idx, mask, min_inliers: int):
    """The influence check after the lens-model choice (:mod:`core.pipeline.two_view.influence`): matches whose
    removal alone would move theta(r) by more than INFLUENCE_LIMIT standard errors are not measurements
    of one scene point (false matches lying within the noise of their epipolar curves, which no residual
    gate can reject) and are dropped; the chosen model is adjusted again by maximum likelihood on the
    rest, at most INFLUENCE_ROUNDS times. ``best`` is the adjusted candidate on the matches ``idx`` (K,);
    returns (candidate, idx, mask (N,), number dropped, adjustment iterations)."""
    zero = dict((label, z) for label, _, z in FISHEYE_LADDER)[best.label]
    mask = np.array(mask, bool)
    dropped, iterations = 0, 0
    for _ in range(INFLUENCE_ROUNDS):
        m = state.matches[idx]
        influence = theta_influence(best.camera, best.R, best.t, best.points, m[:, :2], m[:, 2:], zero,
                                    state.camera_for(2, best.camera))
        bad = ~(influence.z <= INFLUENCE_LIMIT)
        if not bad.any() or len(idx) - int(bad.sum()) < min_inliers:
            break
        keep = ~bad
        try:
            adjusted = adjust_candidate(best.label, best.camera, zero, best.R, best.t, best.points[keep],
                                        m[keep, :2], m[keep, 2:], state.view_field2)
        except BundleError:
            break
        mask[idx[bad]] = False
        dropped += int(bad.sum())
        iterations += adjusted.iterations
        best, idx = adjusted, idx[keep]
    return best, idx, mask, dropped, iterations


def _statistics(state: TwoViewState, camera: Camera, R, t, points, idx):
    """rms_angular_deg and rms_reprojection_px of the points (K, 3) of matches idx (K,)."""
    if len(idx) == 0:
        return math.inf, math.inf
    cam1, cam2 = state.camera_for(1, camera), state.camera_for(2, camera)
    X2 = points @ R.T + t
    d1, d2, ok = reprojection_errors_px(state, camera, R, t, points, idx)
    rms_px = float(np.sqrt(np.mean(np.concatenate([d1[ok], d2[ok]]) ** 2 / 2.0))) if ok.any() else math.inf
    m1 = cam1.pixels_to_rays(state.matches[idx, :2])
    m2 = cam2.pixels_to_rays(state.matches[idx, 2:])
    a1 = np.arccos(np.clip(np.einsum("ij,ij->i", m1, points / np.linalg.norm(points, axis=1, keepdims=True)), -1, 1))
    a2 = np.arccos(np.clip(np.einsum("ij,ij->i", m2, X2 / np.linalg.norm(X2, axis=1, keepdims=True)), -1, 1))
    rms_ang = float(np.degrees(np.sqrt(np.mean(np.concatenate([a1, a2]) ** 2))))
    return rms_ang, rms_px


#: a final RMS reprojection error above this many times the assumed noise (sigma_px) is no result: measured,
#: results are at 0.1-0.7 sigma on the real and synthetic pairs; 168 px (168 sigma) on two cut-outs of fish-eye
#: images without a view-field boundary, where a spurious small circle was taken for the view field
RMS_REFUSE_SIGMAS = 10.0


def autocalibrate_two_view(matches, image_size, view_field: ViewField, view_field2: ViewField | None = None,
                           fov_deg: float | None = None, camera: str = "auto", seed: int = 0,
                           reporter: Reporter = NULL_REPORTER, scores=None,
                           options: TwoViewOptions | None = None) -> TwoViewResult:
    """Autocalibrate from tentative matches: the hierarchy of Mičušík–Pajdla §4.2.2 for each camera family.

    Parameters
    ----------
    matches : array (N, 4) or (N, 5)
        [x1, y1, x2, y2] px of tentative matches (outliers allowed), optionally a score column.
    image_size : (W, H)
        Pixels.
    view_field, view_field2 : ViewField
        Of image 1 and 2 (default: the same).
    fov_deg : float, optional
        Nominal full field of view, degrees (default 190).
    camera : str
        ``"auto"`` (the family by GRIC), ``"fisheye"``, ``"paracatadioptric"`` or ``"hyperbolic"``.
    seed : int
    reporter : progress and cancellation (:mod:`core.jobs`)
    scores : array (N,), optional
        The matcher's scores; higher first in PROSAC.
    options : TwoViewOptions, optional

    Returns
    -------
    TwoViewResult
        ``camera`` (a :class:`~core.cameras.base.Camera`), R (3, 3) and t (3,) unit of cam2_from_cam1,
        ``inlier_mask`` (N,), points3d (K, 3) in camera 1 (|t| = 1), RMS errors (deg, px), the step records.

    Raises InputError for bad input (too few matches, non-finite values, bad view field or camera)
    and EstimationError when no model with enough inliers is found.
    """
    t_start = time.perf_counter()
    options = options or TwoViewOptions(seed=seed)
    if options.seed != seed and seed != 0:
        options = replace(options, seed=seed)
    if camera not in CAMERA_CHOICES:
        raise PipelineInputError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERA_CHOICES)}")
    if not isinstance(view_field, ViewField):
        raise PipelineInputError("a view field is required (give view_field or images to detect it in)")
    m = np.asarray(matches, float)
    if m.ndim == 2 and m.shape[1] == 5 and scores is None:
        m, scores = m[:, :4], m[:, 4]
    size = _check_image_size(image_size)
    fov = DEFAULT_FOV_DEG if fov_deg is None else float(fov_deg)
    vf2 = view_field if view_field2 is None else view_field2
    state = TwoViewState(m, view_field, vf2, fov, scores=scores, sigma_px=options.sigma_px)
    step_options = StepOptions(**{**options.steps.__dict__, "seed": int(options.seed)})

    final, choice = autocalibrate_hierarchy(state, camera, step_options, SubReporter(reporter, 0.0, 0.8))
    cam, R, t, mask = final.camera, final.R, final.t, final.inlier_mask
    try:
        triangulated = triangulation_step(final, TriangulationOptions(options.min_parallax_deg),
                                          SubReporter(reporter, 0.8, 0.8))
    except GeometryError as exc:
        raise EstimationError(f"triangulation failed: {exc}") from None
    points, idx = triangulated.points3d, triangulated.point_inliers
    records = list(final.steps)
    warnings = list(triangulated.warnings)
    if options.bundle and len(idx) >= step_options.min_inliers:
        t0 = time.perf_counter()
        try:
            done = False
            if cam.model.family == "fisheye" and options.polynomial:
                # every ladder model is adjusted by maximum likelihood from the hierarchy's estimate
                try:
                    (cam, R, t, mask, points, idx, thr), lr, (termination, iterations) = _lens_model_choice(
                        final, (cam, R, t, mask, points, idx), options, step_options,
                        SubReporter(reporter, 0.8, 0.99))
                    records.append(lr)
                    done = True
                except EstimationError as exc:
                    warnings.append(f"lens model choice failed, the model is the hierarchy's: {exc}")
            if not done:
                cam, R, t, mask, points, idx, ba, thr, iterations = _adjust(
                    final, cam, R, t, mask, points, idx, options, step_options, SubReporter(reporter, 0.8, 0.99))
                termination = ba["termination"]
            records.append({"name": "two-view bundle adjustment", "model": cam.model.name,
                            "inliers": int(mask.sum()), "seconds": time.perf_counter() - t0,
                            "params": {k: float(v) for k, v in zip(cam.model.param_names, cam.params)},
                            "threshold_px": float(thr), "ransac_iterations": 0,
                            "termination": termination, "iterations": int(iterations)})
        except (BundleError, CameraModelError, GeometryError, ValueError, np.linalg.LinAlgError) as exc:
            # a failed adjustment keeps the estimate of the hierarchy (said in the warnings)
            warnings.append(f"bundle adjustment failed, the result is the estimate before it: {exc}")
    if len(idx) == 0:
        raise EstimationError("no inlier could be triangulated in front of both cameras")
    _, _, parallax = _structure(final, cam, R, t, mask, options.min_parallax_deg, with_parallax=True)
    # the parallax of the final model replaces the triangulation step's (one warning, the final number)
    warnings = [w for w in warnings if not w.startswith("small parallax")]
    for warning in (small_parallax_warning(parallax),
                    coverage_warning(m[mask], view_field, view_field2 or view_field, size)):
        if warning is not None:
            warnings.append(warning)
    rms_ang, rms_px = _statistics(final, cam, R, t, points, idx)
    if not (math.isfinite(rms_px) and rms_px <= RMS_REFUSE_SIGMAS * options.sigma_px):
        raise EstimationError(f"no consistent two-view geometry: the final model leaves an RMS reprojection error "
                              f"of {rms_px:.1f} px over its {int(mask.sum())} inliers (the matches' noise is "
                              f"taken as {options.sigma_px:g} px)")
    reporter.update(1.0, f"done: {cam.model.name}, {int(mask.sum())} inliers, RMS {rms_px:.3f} px")
    gric = {} if choice is None else dict(choice.scores)
    return TwoViewResult(
        camera=cam, view_field2=None if view_field2 is None or view_field2 == view_field else view_field2,
        R=np.asarray(R), t=np.asarray(t) / np.linalg.norm(t), matches=m,
        scores=None if scores is None else np.asarray(scores, float), inlier_mask=np.asarray(mask, bool),
        points3d=points, point_match_index=idx, rms_angular_deg=rms_ang, rms_reprojection_px=rms_px,
        steps=tuple(records), warnings=tuple(warnings), family=cam.model.family, gric=gric,
        choice="" if choice is None else choice.reason, fov_deg=fov, image_size=size,
        seconds=time.perf_counter() - t_start, median_parallax_deg=parallax)


#: guided matching of :func:`autocalibrate_images` (:func:`core.features.guided.match_two_views` on the
#: rays of the first calibration; its features and seed replaced by the images' feature options and the
#: seed). On the real pairs a band of 0.8 deg with the tentative matches added did no better than the
#: matcher's 0.4 deg (bench/autocal.py)
GUIDED = GuidedOptions()


#: the refinement options measured best on the real pairs (bench/autocal.py --refine guided): more iterations
#: and looser flags than :class:`core.features.refine.RefineOptions` keep more of the guided matches
REFINE_OPTIONS = RefineOptions(max_iterations=60, max_shift_px=2.5, max_translation_std_px=0.3, min_ncc=0.7)


@dataclass(frozen=True)
class MatchRefinement:
    """Sub-pixel refinement of the matches in :func:`autocalibrate_images`: ``options`` of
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


#: the refinement of :func:`autocalibrate_images` by default: the guided matches, flagged ones dropped
REFINEMENT = MatchRefinement()


def _refine_found(found, f1, f2, grays, vf1: ViewField, vf2: ViewField, refine: MatchRefinement):
    """Matches (M, 4) with the image-2 points refined by least-squares matching
    (:func:`core.features.refine.refine_matches`, started from the SIFT pairs' scale and orientation);
    the flagged ones dropped or kept as found (``refine.drop_flagged``)."""
    from core.features.points import Matches

    i1, i2 = np.asarray(found.index1, int), np.asarray(found.index2, int)
    angles1 = None if f1.angles is None else f1.angles[i1]
    angles2 = None if f2.angles is None else f2.angles[i2]
    refined = refine_matches(grays[0], grays[1], found.xy, f1.sizes[i1], f2.sizes[i2], angles1, angles2,
                             refine.options, vf1, vf2)
    keep = refined.converged_mask if refine.drop_flagged else np.ones(len(found.xy), bool)
    return Matches(refined.matches[keep], np.asarray(found.scores)[keep], i1[keep], i2[keep])


def refinement_possible(vf1: ViewField, vf2: ViewField, feature_options) -> bool:
    """Whether the matches of images detected with ``feature_options`` in these view fields can be refined:
    the refinement needs the full-resolution grey images, which images detected on a reduced copy (a view
    field over ``FeatureOptions.detection_radius_px``) never hold, for memory."""
    from core.features.points import detection_scale

    return min(detection_scale(vf1, feature_options), detection_scale(vf2, feature_options)) >= 1.0


def refine_guided(found, f1, f2, image1: np.ndarray, image2: np.ndarray, vf1: ViewField, vf2: ViewField,
                  refine: MatchRefinement = REFINEMENT):
    """Guided matches ``found`` (a :class:`core.features.points.Matches` over the features f1, f2) refined by
    least-squares matching on the full-resolution images (H, W[, 3]) as in :func:`autocalibrate_images`
    (:func:`_refine_found` with ``refine``, default :data:`REFINEMENT`); returns the refined Matches (M', 4)."""
    from core.features.points import to_gray8

    if not isinstance(refine, MatchRefinement):
        raise PipelineInputError(f"refine must be a MatchRefinement, got {type(refine).__name__}")
    return _refine_found(found, f1, f2, (to_gray8(image1), to_gray8(image2)), vf1, vf2, refine)


def autocalibrate_images(image1: np.ndarray, image2: np.ndarray, fov_deg: float | None = None,
                         camera: str = "auto", seed: int = 0, reporter: Reporter = NULL_REPORTER,
                         view_field: ViewField | None = None, options: TwoViewOptions | None = None,
                         feature_options=None, guided: bool = True,
                         refine: MatchRefinement | None = REFINEMENT) -> TwoViewResult:
    """Autocalibrate from two images (H, W) or (H, W, 3) (BGR): returns a :class:`TwoViewResult`
    (camera, R (3, 3), t (3,) of cam2_from_cam1, matches (N, 4) px with ``inlier_mask`` (N,), points3d
    (K, 3)); ``fov_deg`` (degrees), ``camera``, ``seed`` and ``options`` as :func:`autocalibrate_two_view`.

    Detect the view field in each (unless given; merged when they agree,
    :func:`core.viewfield.precalibration.shared_view_fields`), detect and match
    features inside them (the matcher's settings measured on real fish-eyes), run
    :func:`autocalibrate_two_view` with PROSAC in the matcher's order (neighbourhood support, ties by
    score: :func:`core.features.guided.support_order`); then (``guided``) match again through the
    calibrated camera with the matcher's two-view search (:func:`core.features.guided.match_two_views`
    with :data:`GUIDED`: first-E candidates in support order with retries on hard pairs, guided matching
    along their epipolar curves, the E with most inliers) and run the autocalibration once more on those
    matches, keeping the second result when it has more inliers. With ``refine`` (default :data:`REFINEMENT`:
    the guided matches; None: off) the matches are moved to sub-pixel agreement of their patches first
    (:func:`_refine_found`), unless detection ran on a reduced copy (a view field over
    ``FeatureOptions.detection_radius_px``): the refinement needs the full-resolution grey images."""
    from core.viewfield.detect import detect_view_field, low_confidence_warning

    if image1 is None or image2 is None:
        raise InputError("two images are required")
    vf_warnings: list[str] = []
    if view_field is None:
        d1 = detect_view_field(image1, reporter=SubReporter(reporter, 0.0, 0.05))
        d2 = detect_view_field(image2, reporter=SubReporter(reporter, 0.05, 0.1))
        vf_warnings = [w for w in (low_confidence_warning(d1, "image 1"), low_confidence_warning(d2, "image 2"))
                       if w is not None]
        vf1, vf2 = shared_view_fields([d1.view_field, d2.view_field])
    else:
        vf1 = vf2 = view_field
    result = _calibrate_in_view_fields(image1, image2, vf1, vf2, fov_deg, camera, seed, reporter, options,
                                       feature_options, guided, refine)
    return replace(result, warnings=tuple(vf_warnings) + result.warnings) if vf_warnings else result


def _calibrate_in_view_fields(image1, image2, vf1: ViewField, vf2: ViewField, fov_deg, camera: str, seed: int,
                              reporter: Reporter, options, feature_options, guided: bool,
                              refine: MatchRefinement | None) -> TwoViewResult:
    """:func:`autocalibrate_images` once the view fields are known: features, the first run, guided matching,
    the refinement and the second run."""
    from core.features.guided import STRONG_FEATURES, match_two_views, support_order
    from core.features.points import detect_features, match_features, to_gray8

    reporter.update(0.1, "detecting and matching features")
    fopts = feature_options or STRONG_FEATURES
    f1, f2 = detect_features(image1, vf1, fopts), detect_features(image2, vf2, fopts)
    found = match_features(f1, f2, fopts)
    if refine is not None and not refinement_possible(vf1, vf2, fopts):
        refine = None
    grays = (to_gray8(image1), to_gray8(image2)) if refine is not None else None
    if refine is not None and refine.tentative:
        found = _refine_found(found, f1, f2, grays, vf1, vf2, refine)
    if len(found.xy) < 16:
        raise EstimationError(f"only {len(found.xy)} tentative matches were found between the images "
                              f"(need at least 16)")
    size = (int(image1.shape[1]), int(image1.shape[0]))
    gopts = replace(GUIDED, features=fopts, seed=int(seed))
    order = support_order(found, vf1, vf2, gopts.support_radius)
    result = autocalibrate_two_view(found.xy, size, vf1, vf2, fov_deg, camera, seed,
                                    SubReporter(reporter, 0.2, 0.6 if guided else 1.0), scores=order,
                                    options=options)
    if not guided:
        return result
    reporter.update(0.6, f"guided matching along the epipolar curves ({len(result.inliers)} inliers so far)")
    try:
        again = match_two_views(image1, image2, vf1, result.camera, vf2, result.camera2(), gopts,
                                features=(f1, f2), tentative=found)
    except (InputError, ValueError) as exc:
        return replace(result, warnings=result.warnings + (f"guided matching failed: {exc}",))
    if not again.guided or len(again.matches.xy) < max(16, len(result.inliers)):
        return result
    kept_fraction = 1.0
    n_guided = len(again.matches.xy)
    if refine is not None:
        again = replace(again, matches=_refine_found(again.matches, f1, f2, grays, vf1, vf2, refine))
        if not refine.tentative:
            kept_fraction = len(again.matches.xy) / max(n_guided, 1)
        if len(again.matches.xy) < 16:
            return result
    try:
        second = autocalibrate_two_view(again.matches.xy, size, vf1, vf2, fov_deg, camera, seed,
                                        SubReporter(reporter, 0.65, 1.0), scores=again.matches.scores,
                                        options=options)
    except EstimationError as exc:
        return replace(result, warnings=result.warnings + (f"the run on the guided matches failed ({exc}); "
                                                           f"the result is that of the tentative matches",))
    if second.inlier_mask.sum() <= kept_fraction * result.inlier_mask.sum():
        return result
    note = {"name": "guided matching (epipolar curves of the first calibration)", "model": result.camera.model.name,
            "inliers": int(result.inlier_mask.sum()), "seconds": float(result.seconds),
            "params": {k: float(v) for k, v in zip(result.camera.model.param_names, result.camera.params)},
            "tentative": int(len(found.xy)), "guided": int(n_guided),
            "refined": int(len(again.matches.xy)) if refine is not None else None}
    return replace(second, steps=(note,) + second.steps, seconds=result.seconds + second.seconds)


def result_to_json(result: TwoViewResult) -> dict:
    """The RESULT.json object of ``cli-contract.md`` (plus family, gric, choice, image_size, seconds)."""
    cam = result.camera
    table = cam.theta_of_r_table(64)
    doc = {
        "camera": cam.to_dict(),
        "theta_of_r": [[float(r), float(th)] for r, th in table],
        "R": [[float(v) for v in row] for row in result.R],
        "t": [float(v) for v in result.t],
        "matches": [[float(v) for v in row] for row in result.matches],
        "inliers": [int(i) for i in result.inliers],
        "rms_angular_deg": float(result.rms_angular_deg),
        "rms_reprojection_px": float(result.rms_reprojection_px),
        "points3d": int(len(result.points3d)),
        "steps": [{k: v for k, v in rec.items()} for rec in result.steps],
        "warnings": list(result.warnings),
        "family": result.family,
        "gric": {k: float(v) for k, v in result.gric.items()},
        "choice": result.choice,
        "fov_deg": float(result.fov_deg),
        "image_size": [int(result.image_size[0]), int(result.image_size[1])],
        "seconds": float(result.seconds),
        "median_parallax_deg": float(result.median_parallax_deg),
    }
    if result.view_field2 is not None:
        doc["view_field_2"] = result.view_field2.to_dict()
    return doc
