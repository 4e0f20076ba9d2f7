"""Structure steps of the two-view autocalibration: triangulation of the inliers and the two-view
bundle adjustment (Mičušík–Pajdla §4.3, after the hierarchy of :mod:`core.pipeline.two_view.hierarchy`).

Both follow the pipeline's step signature ``step(state, options, reporter) -> TwoViewState``:

* :func:`triangulation_step` -- angular-optimal triangulation (the rays corrected onto the epipolar
  plane minimising eq. 11, :func:`core.geometry.triangulation.triangulate_optimal`) of the state's
  inliers; the state gets ``points3d`` (K, 3) and ``point_inliers`` (K,).
* :func:`bundle_step` -- :func:`core.optim.bundle.bundle_adjust` of the lens parameters (one lens for
  both images), the second pose and the points: pixel residuals through the model, Cauchy loss, the
  view-field centre and the gauge fixed; then ALL matches re-classified by the square root of eq. (11)
  in pixels (:func:`rescore`). Its record holds the adjustment's statistics (rms_px, sigma, intrinsics_std).

The helpers :func:`triangulate_inliers`, :func:`rescore`, :func:`reprojection_errors_px` and
:func:`adjust_two_view` work on an explicit
camera and pose, for the drivers that iterate (:mod:`core.pipeline.two_view.autocalibrate`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from core.cameras.base import Camera
from core.errors import EstimationError
from core.geometry.essential import angular_error
from core.geometry.rotations import skew
from core.geometry.transforms import Rigid3
from core.geometry.triangulation import triangulate_optimal
from core.jobs import NULL_REPORTER, Reporter
from core.optim.bundle import BundleOptions, BundleProblem, bundle_adjust
from core.pipeline.two_view.degeneracy import planar_structure_warning, small_parallax_warning
from core.pipeline.two_view.state import PipelineInputError, TwoViewState
from core.pipeline.two_view.steps import CHI2_MEDIAN
from core.cameras.angle_scale import CHI2_2DOF_99, match_scales


@dataclass(frozen=True)
class TriangulationOptions:
    """min_parallax_deg: points whose rays meet at a smaller angle are dropped (in [0, 45))."""

    min_parallax_deg: float = 0.2

    def __post_init__(self) -> None:
        v = self.min_parallax_deg
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v < 45.0):
            raise PipelineInputError(f"min_parallax_deg must be in [0, 45), got {v!r}")


@dataclass(frozen=True)
class BundleStepOptions:
    """sigma_px: pixel noise (None: the state's); the Cauchy loss scale is ``loss_sigmas`` · sigma (the
    adjustment's inlier gate the 99 % chi(2) quantile · sigma); max_iterations, cost_tol: the adjustment;
    threshold_px: re-classify all matches at this fixed threshold (None: k · sigma_eff, :func:`rescore`,
    with k = ``inlier_sigmas``)."""

    sigma_px: float | None = None
    loss_sigmas: float = 2.0
    inlier_sigmas: float = CHI2_2DOF_99
    max_iterations: int = 200
    cost_tol: float = 1e-12
    threshold_px: float | None = None

    def __post_init__(self) -> None:
        for name in ("sigma_px", "threshold_px"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise PipelineInputError(f"BundleStepOptions.{name} must be None or a number > 0, got {v!r}")
        for name in ("loss_sigmas", "inlier_sigmas", "cost_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise PipelineInputError(f"BundleStepOptions.{name} must be a number > 0, got {v!r}")
        v = self.max_iterations
        if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
            raise PipelineInputError(f"BundleStepOptions.max_iterations must be an integer >= 1, got {v!r}")


def triangulate_inliers(state: TwoViewState, camera: Camera, R, t, mask, min_parallax_deg: float):
    """Optimal triangulation of the matches ``mask`` (N,): (points (K, 3) in camera-1 coordinates,
    match indices (K,), median parallax of the triangulated matches in deg, 0 when none)."""
    idx = np.flatnonzero(mask)
    rays1, rays2 = state.rays(camera)
    tri = triangulate_optimal(rays1[idx], rays2[idx], Rigid3(R, t), min_parallax_deg)
    keep = tri.valid_mask
    parallax = float(np.median(tri.parallax_deg)) if len(idx) else 0.0
    return tri.points[keep], idx[keep], parallax


def rescore(state: TwoViewState, camera: Camera, R, t, k: float, sigma_px: float | None = None,
            threshold_px: float | None = None):
    """All matches re-classified with ``camera`` and pose (R, t): (mask (N,), residuals (N,) rad =
    sqrt of eq. 11, threshold px). The threshold is ``threshold_px`` when given, else k · sigma_eff with
    sigma_eff the larger of ``sigma_px`` (default: the state's) and the robust spread (median / 1.177)
    of the state's inliers."""
    rays1, rays2 = state.rays(camera)
    res = np.sqrt(angular_error(skew(t) @ R, rays1, rays2))
    px = res / match_scales(state.camera_for(1, camera), state.camera_for(2, camera), state.matches)
    if threshold_px is None:
        sigma = state.sigma_px if sigma_px is None else sigma_px
        sigma_eff = max(sigma, float(np.median(px[state.inlier_mask])) / CHI2_MEDIAN)
        threshold_px = k * sigma_eff
    return px <= threshold_px, res, threshold_px


def reprojection_errors_px(state: TwoViewState, camera: Camera, R, t, points, idx):
    """Pixel distances between the matches idx (K,) and the projections of their points (K, 3)
    (camera-1 coordinates, X2 = R X1 + t) into images 1 and 2: (d1 (K,), d2 (K,), visible (K,) in both)."""
    X2 = points @ np.asarray(R).T + t
    px1, vis1 = state.camera_for(1, camera).rays_to_pixels(points)
    px2, vis2 = state.camera_for(2, camera).rays_to_pixels(X2)
    d1 = np.linalg.norm(px1 - state.matches[idx, :2], axis=1)
    d2 = np.linalg.norm(px2 - state.matches[idx, 2:], axis=1)
    return d1, d2, vis1 & vis2


def adjust_two_view(state: TwoViewState, camera: Camera, R, t, points, idx, sigma_px: float,
                    options: BundleStepOptions = BundleStepOptions(), reporter: Reporter = NULL_REPORTER):
    """Two-view bundle adjustment of the lens (shared by both images), the second pose and the points
    (K, 3) of matches idx (K,); the first pose and the view-field centre fixed. Returns (camera, R,
    t unit, points scaled to |t| = 1, BundleResult). Raises EstimationError when the baseline collapses."""
    same = state.view_field1 == state.view_field2
    cams = (camera,) if same else (camera, state.camera_for(2, camera))
    K = len(idx)
    obs = np.concatenate([
        np.column_stack([np.zeros(K), np.arange(K), state.matches[idx, :2]]),
        np.column_stack([np.ones(K), np.arange(K), state.matches[idx, 2:]])])
    problem = BundleProblem(cams, [Rigid3.identity(), Rigid3(R, t)], points, obs,
                            None if same else np.array([0, 1]), share_model=not same)
    ba_options = BundleOptions(loss="cauchy", loss_scale_px=options.loss_sigmas * sigma_px,
                               freeze_intrinsics=("centre",), inlier_threshold_px=CHI2_2DOF_99 * sigma_px,
                               max_iterations=int(options.max_iterations), cost_tol=options.cost_tol,
                               pose_std=False)
    res = bundle_adjust(problem, ba_options, reporter)
    pose = res.poses[1]
    scale = float(np.linalg.norm(pose.t))
    if not (math.isfinite(scale) and scale > 0):
        raise EstimationError("bundle adjustment collapsed the baseline to zero")
    cam = Camera(camera.model, res.cameras[0].params, camera.view_field)
    return cam, np.asarray(pose.R), np.asarray(pose.t) / scale, res.points3d / scale, res


def _params(camera: Camera) -> dict:
    return {k: float(v) for k, v in zip(camera.model.param_names, camera.params)}


def triangulation_step(state: TwoViewState, options: TriangulationOptions = TriangulationOptions(),
                       reporter: Reporter = NULL_REPORTER) -> TwoViewState:
    """Angular-optimal triangulation of the state's inliers with its camera and pose: a new state with
    points3d (K, 3), point_inliers (K,) and a record (points, median_parallax_deg), warned when the
    parallax is small or the points lie on one plane (:mod:`core.pipeline.two_view.degeneracy`). Raises
    EstimationError when no inlier lies in front of both cameras."""
    if state.camera is None or state.R is None or state.t is None or state.inlier_mask is None:
        raise PipelineInputError("triangulation needs a state with a camera, a pose and inliers")
    t0 = time.perf_counter()
    reporter.update(0.1, "triangulating the inliers")
    points, idx, parallax = triangulate_inliers(state, state.camera, state.R, state.t, state.inlier_mask,
                                                options.min_parallax_deg)
    if len(idx) == 0:
        raise EstimationError("no inlier could be triangulated in front of both cameras")
    rec = {"name": "triangulation (angular-optimal)", "model": state.camera.model.name,
           "inliers": state.n_inliers, "seconds": time.perf_counter() - t0, "params": _params(state.camera),
           "points": int(len(idx)), "median_parallax_deg": parallax}
    out = state.evolve(points3d=points, point_inliers=idx).with_record(rec)
    for warning in (small_parallax_warning(parallax), planar_structure_warning(points)):
        if warning is not None:
            out = out.with_warning(warning)
    return out


def bundle_step(state: TwoViewState, options: BundleStepOptions = BundleStepOptions(),
                reporter: Reporter = NULL_REPORTER) -> TwoViewState:
    """Two-view bundle adjustment (:func:`adjust_two_view`) of the state's camera, pose and points
    (``points3d`` of ``point_inliers``, from :func:`triangulation_step`), then all matches re-classified
    (:func:`rescore`). A new state with the adjusted camera, R, t, E, inlier_mask, residuals, points3d
    (same point_inliers) and a record with threshold_px, termination, iterations, rms_px, sigma_px (σ̂)
    and intrinsics_std (parameter name -> standard deviation, the free parameters only). Raises
    BundleError (an InputError) for a problem the adjustment rejects, EstimationError when the baseline
    collapses."""
    if state.camera is None or state.R is None or state.inlier_mask is None or len(state.point_inliers) == 0:
        raise PipelineInputError("the bundle adjustment needs a state with a camera, a pose and 3D points")
    t0 = time.perf_counter()
    sigma = state.sigma_px if options.sigma_px is None else float(options.sigma_px)
    cam, R, t, points, ba = adjust_two_view(state, state.camera, state.R, state.t, state.points3d,
                                            state.point_inliers, sigma, options, reporter)
    mask, res, thr = rescore(state, cam, R, t, options.inlier_sigmas, sigma, options.threshold_px)
    names = cam.model.param_names
    std_all = np.asarray(ba.intrinsics_std[0], float)[:len(names)]
    std = {k: float(s) for k, s in zip(names, std_all) if np.isfinite(s) and s > 0}
    rec = {"name": "two-view bundle adjustment", "model": cam.model.name, "inliers": int(mask.sum()),
           "seconds": time.perf_counter() - t0, "params": _params(cam), "threshold_px": float(thr),
           "termination": ba.termination, "iterations": int(ba.iterations), "rms_px": float(ba.rms_px),
           "sigma_px": float(ba.sigma), "intrinsics_std": std}
    return state.evolve(camera=cam, R=R, t=t, E=skew(t) @ R, inlier_mask=mask, residuals=res,
                        points3d=points).with_record(rec)
