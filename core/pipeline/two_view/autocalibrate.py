"""The two-view autocalibration driver: tentative matches (or two images) in, calibrated camera,
relative pose and 3D points out (Mičušík–Pajdla §4.3; ``omnisfm autocalibrate``).

Both entry points iterate over the one table of steps :data:`core.pipeline.two_view.hierarchy.TWO_VIEW_STEPS`
(the app's walkthrough iterates over the same rows):

* :func:`autocalibrate_two_view` -- from matches: the "calibration" rows of the camera (the hierarchy of §4.2.2 or
  ``--camera auto`` by GRIC, triangulation, the lens-model choice by BIC with the influence check for a fish-eye
  or bundle-adjustment passes for a mirror, the statistics);
* :func:`autocalibrate_images` -- from two images: the view fields detected (merged when they agree), features
  matched, the calibration rows, then guided matching along the epipolar curves of the first calibration with
  sub-pixel refinement and the calibration rows once more on those matches (kept when it has more inliers).

:func:`result_to_json` writes the RESULT.json of ``omnisfm autocalibrate``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from core.errors import InputError
from core.jobs import NULL_REPORTER, Reporter
from core.pipeline.two_view.context import (DEFAULT_FOV_DEG, REFINE_OPTIONS, REFINEMENT, MatchRefinement,
                                            TwoViewContext, TwoViewOptions, TwoViewResult, default_sigma_px)
from core.pipeline.two_view.hierarchy import (CAMERA_CHOICES, GUIDED, RMS_REFUSE_SIGMAS, _refine_found,
                                              refinement_possible, run_steps, steps_for)
from core.pipeline.two_view.family_choice import check_evidence
from core.pipeline.two_view.judges import overall_verdict
from core.pipeline.two_view.state import PipelineInputError
from core.viewfield.precalibration import ViewField


def _check_image_size(image_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise PipelineInputError(f"image_size must be [W, H], got {image_size!r}") from None
    if w <= 0 or h <= 0:
        raise PipelineInputError(f"image_size must be positive, got {image_size!r}")
    return w, h


def resolved_options(options: TwoViewOptions | None, seed: int, from_images: bool = False) -> TwoViewOptions:
    """``options`` (default: TwoViewOptions with ``seed`` and the pixel noise
    :func:`~core.pipeline.two_view.context.default_sigma_px` of matches found in images or given, as the command
    line assumes) with ``seed`` when one other than 0 is given."""
    options = options or TwoViewOptions(seed=seed, sigma_px=default_sigma_px(from_images))
    if options.seed != seed and seed != 0:
        options = replace(options, seed=seed)
    return options


def matches_context(matches, image_size, view_field: ViewField, view_field2: ViewField | None = None,
                    fov_deg: float | None = None, camera: str = "auto", scores=None,
                    family_evidence: str | None = None, executor=None) -> TwoViewContext:
    """The context of a calibration from matches (N, 4) (or (N, 5) with a score column) in pixels;
    ``family_evidence`` and ``executor`` as :class:`~core.pipeline.two_view.context.TwoViewContext`'s."""
    if camera not in CAMERA_CHOICES:
        raise PipelineInputError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERA_CHOICES)}")
    if not isinstance(view_field, ViewField):
        raise PipelineInputError("a view field is required (give view_field or images to detect it in)")
    m = np.asarray(matches, float)
    if m.ndim == 2 and m.shape[1] == 5 and scores is None:
        m, scores = m[:, :4], m[:, 4]
    return TwoViewContext(camera=camera, family_evidence=check_evidence(family_evidence),
                          image_size=_check_image_size(image_size),
                          fov_deg=DEFAULT_FOV_DEG if fov_deg is None else float(fov_deg),
                          view_field1=view_field, view_field2=view_field if view_field2 is None else view_field2,
                          matches=m, scores=scores, t_start=time.perf_counter(), executor=executor)


def images_context(image1: np.ndarray, image2: np.ndarray, fov_deg: float | None = None, camera: str = "auto",
                   view_field: ViewField | None = None, family_evidence: str | None = None) -> TwoViewContext:
    """The context of a calibration from two images (H, W[, 3]) (the view field given, or detected);
    ``family_evidence`` as :class:`~core.pipeline.two_view.context.TwoViewContext`'s."""
    if image1 is None or image2 is None:
        raise InputError("two images are required")
    if camera not in CAMERA_CHOICES:
        raise PipelineInputError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERA_CHOICES)}")
    return TwoViewContext(camera=camera, family_evidence=check_evidence(family_evidence),
                          image_size=(int(image1.shape[1]), int(image1.shape[0])),
                          fov_deg=DEFAULT_FOV_DEG if fov_deg is None else float(fov_deg), images=(image1, image2),
                          view_field1=view_field, view_field2=view_field, t_start=time.perf_counter())


def final_result(ctx: TwoViewContext) -> TwoViewResult:
    """The context's calibration, with the warnings of the view-field detection first, the verdicts of the rows
    that ran and the calibration's own (:func:`core.pipeline.two_view.judges.overall_verdict`)."""
    result = ctx.result
    if ctx.input_warnings:
        result = replace(result, warnings=tuple(ctx.input_warnings) + result.warnings)
    return replace(result, verdicts=dict(ctx.verdicts), verdict=overall_verdict(ctx.verdicts, result.family))


def autocalibrate_two_view(matches, image_size, view_field: ViewField, view_field2: ViewField | None = None,
                           fov_deg: float | None = None, camera: str = "auto", seed: int = 0,
                           reporter: Reporter = NULL_REPORTER, scores=None,
                           options: TwoViewOptions | None = None, family_evidence: str | None = None,
                           executor=None) -> TwoViewResult:
    """Autocalibrate from tentative matches: the "calibration" rows of ``camera`` in
    :data:`core.pipeline.two_view.hierarchy.TWO_VIEW_STEPS` (the hierarchy of Mičušík–Pajdla §4.2.2, §4.3).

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
    family_evidence : {"mirror", "fisheye", None}
        What the images show of the camera: under ``"auto"`` only the families it admits are candidates
        (:func:`core.pipeline.two_view.family_choice.admits`); None: the GRIC choice among all.
    executor : core.parallel.Executor, optional
        Where the lens ladder's rungs are adjusted, one task each (None: in this process); the result is the same.

    Returns
    -------
    TwoViewResult
        ``camera`` (a :class:`~core.cameras.base.Camera`), R (3, 3) and t (3,) unit of cam2_from_cam1,
        ``inlier_mask`` (N,), points3d (K, 3) in camera 1 (|t| = 1), RMS errors (deg, px), the step records.

    Raises InputError for bad input (too few matches, non-finite values, bad view field or camera)
    and EstimationError when no model with enough inliers is found.
    """
    options = resolved_options(options, seed)
    ctx = matches_context(matches, image_size, view_field, view_field2, fov_deg, camera, scores, family_evidence,
                          executor)
    ctx = run_steps(ctx, steps_for(camera, ("calibration",)), options, reporter)
    return final_result(ctx)


def autocalibrate_images(image1: np.ndarray, image2: np.ndarray, fov_deg: float | None = None,
                         camera: str = "auto", seed: int = 0, reporter: Reporter = NULL_REPORTER,
                         view_field: ViewField | None = None, options: TwoViewOptions | None = None,
                         feature_options=None, guided: bool = True,
                         refine: MatchRefinement | None = REFINEMENT,
                         family_evidence: str | None = None) -> TwoViewResult:
    """Autocalibrate from two images (H, W) or (H, W, 3) (BGR): returns a :class:`TwoViewResult`
    (camera, R (3, 3), t (3,) of cam2_from_cam1, matches (N, 4) px with ``inlier_mask`` (N,), points3d
    (K, 3)); ``fov_deg`` (degrees), ``camera``, ``seed`` and ``options`` as :func:`autocalibrate_two_view`.

    From two images: every row of ``camera`` in :data:`core.pipeline.two_view.hierarchy.TWO_VIEW_STEPS`
    up to the guided stage -- the view field of each image detected (unless given; merged when they agree),
    features detected and matched inside them, the calibration rows with PROSAC in the matcher's order, then
    (``guided``) the matcher's two-view search through the calibrated camera, the sub-pixel refinement of those
    matches (``refine``, default :data:`REFINEMENT`; None: off) and the calibration rows once more on them,
    kept when it has more inliers. ``feature_options``, ``guided`` and ``refine`` replace those of ``options``;
    ``family_evidence`` as :func:`autocalibrate_two_view`'s."""
    options = replace(resolved_options(options, seed, from_images=True), features=feature_options, guided=bool(guided), refine=refine)
    ctx = images_context(image1, image2, fov_deg, camera, view_field, family_evidence)
    ctx = run_steps(ctx, steps_for(camera), options, reporter)
    return final_result(ctx)


def refine_guided(found, f1, f2, image1: np.ndarray, image2: np.ndarray, vf1: ViewField, vf2: ViewField,
                  refine: MatchRefinement = REFINEMENT):
    """Guided matches ``found`` (a :class:`core.features.points.Matches` over the features f1, f2) refined by
    least-squares matching on the full-resolution images (H, W[, 3]) as in :func:`autocalibrate_images`
    (with ``refine``, default :data:`REFINEMENT`); returns the refined Matches (M', 4)."""
    from core.features.points import to_gray8

    if not isinstance(refine, MatchRefinement):
        raise PipelineInputError(f"refine must be a MatchRefinement, got {type(refine).__name__}")
    return _refine_found(found, f1, f2, (to_gray8(image1), to_gray8(image2)), vf1, vf2, refine)


def verdict_json(verdict, verdicts: dict) -> dict:
    """RESULT.json's ``"verdict"``: the overall {"status", "reasons"} with "steps": one {"key", "title",
    "status", "reasons"} per row of the two-view table that ran (in the table's order)."""
    from core.pipeline.two_view.hierarchy import TWO_VIEW_STEPS

    rows = [dict(key=s.key, title=s.title, **verdicts[s.key].to_dict()) for s in TWO_VIEW_STEPS if s.key in verdicts]
    return dict(verdict.to_dict(), steps=rows)


def result_to_json(result: TwoViewResult) -> dict:
    """The RESULT.json object of ``omnisfm autocalibrate`` (plus family, gric, choice, image_size, seconds)."""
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
    if result.verdict is not None:
        doc["verdict"] = verdict_json(result.verdict, result.verdicts)
    if result.family_choice is not None:
        doc["family_choice"] = result.family_choice
    if result.view_field2 is not None:
        doc["view_field_2"] = result.view_field2.to_dict()
    return doc


__all__ = ["DEFAULT_FOV_DEG", "GUIDED", "REFINEMENT", "REFINE_OPTIONS", "RMS_REFUSE_SIGMAS", "MatchRefinement",
           "TwoViewOptions", "TwoViewResult", "autocalibrate_images", "autocalibrate_two_view", "images_context",
           "matches_context", "refine_guided", "refinement_possible", "result_to_json", "verdict_json"]
