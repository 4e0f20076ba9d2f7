"""The lens model chosen again from all views after the global bundle adjustment.

The two-view hierarchy picks the lens model of each pair from that pair alone
(:mod:`core.pipeline.two_view.lens_choice`: every candidate of :data:`FISHEYE_LADDER` adjusted, the lowest BIC
kept); a sequence then averages the pairs' cameras (:mod:`core.pipeline.multi_view.averaging`) and adjusts that
one model over all views. A sub-pixel change of the view field can flip the first pair's choice (from equisolid
to Kannala–Brandt on the real fish-eye of docs/viewfield/README.md), and the sequence never revisits it. Here
every candidate of the ladder is started from the adjusted camera (least squares on theta(r),
:func:`core.pipeline.two_view.lens_choice.start_camera`), adjusted over every view's inlier observations
(:func:`core.pipeline.two_view.lens_choice.adjust_views`: poses and points free up to the similarity gauge,
the view-field centre fixed, the Cauchy loss of the global adjustment), and compared by the same

    BIC = χ² / σ² + k ln(n)

(:func:`core.pipeline.two_view.lens_choice.bic_scores`; σ² from the richest candidate, n the residual count).
A candidate that adds parameters to a lower rung of the same model (Kannala–Brandt (f, k1, k2) over (f, k1),
the full polynomial over (f, k1, k2)) is kept only when every added coefficient is determined:
|p| >= :data:`MIN_ADDED_SIGMAS` standard deviations of the adjustment (a singular covariance determines
nothing). The adjusted camera's own rung, when determined, is replaced only by a rung whose BIC is lower by more
than :data:`MIN_BIC_GAIN`. With many thousands of observations
ln(n) is about 10 per parameter, while the systematic errors of a real lens and view field (a centre a pixel
off) are worth far more than that in χ² / σ², so BIC alone always climbs to the richest polynomial, whose
high-order coefficients then absorb those errors instead of theta(r).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.errors import InputError
from core.geometry.transforms import Rigid3
from core.jobs import NULL_REPORTER, Reporter
from core.optim.camera_pose import THETA_RANGE
from core.pipeline.two_view.lens_choice import (FISHEYE_LADDER, MAX_START_ERROR_DEG, Candidate, adjust_views,
                                                bic_scores, ladder_candidates, ladder_record, start_camera)
from core.scene.project import Reconstruction

#: a coefficient that a rung adds to a lower rung of the same model must be at least this many standard
#: deviations from 0, else the rung is the lower one plus noise and is not kept
MIN_ADDED_SIGMAS = 1.0
#: the adjusted camera's own rung, when determined, is replaced only by a rung whose BIC is lower by more than
#: this: "very strong" evidence on the scale of Kass & Raftery (1995, J. Am. Stat. Assoc. 90, §3.2); weaker
#: preferences flip on sub-pixel changes of the data (the real 4-view fish-eye of docs/viewfield/README.md:
#: Kannala–Brandt (f, k1) 4.0 under equisolid, theta 0.26 / 0.72 deg off OCamCalib against 0.21 / 0.60)
MIN_BIC_GAIN = 10.0

STEP_NAME = "lens model choice, all views (bundle adjustment per model, BIC)"


@dataclass(frozen=True, eq=False)
class LensChoice:
    """The many-view choice: label of the ladder rung kept, camera (view field of image 0), cameras (one per
    image), frozen (indices of ``camera.params`` held at 0 by the rung), poses (V Rigid3 cam_from_world) and
    points (P, 3) of its adjustment, changed (False: the given camera's own rung won and the input is returned
    unchanged), record (the step record: BIC, RMS, determination of the added coefficients, why)."""

    label: str
    camera: Camera
    cameras: tuple[Camera, ...]
    frozen: tuple[int, ...]
    poses: tuple[Rigid3, ...]
    points: np.ndarray
    changed: bool
    record: dict


def ladder_rung(camera: Camera, ladder=FISHEYE_LADDER) -> tuple[str, tuple[int, ...]] | None:
    """(label, fixed indices) of the ladder rung that ``camera`` is an instance of: the first of its model whose
    fixed parameters are all exactly 0; None when its model is not on the ladder."""
    for label, model_name, zero in ladder:
        if model_name == camera.model.name and all(camera.params[i] == 0.0 for i in zero):
            return label, zero
    return None


def added_parameters(ladder=FISHEYE_LADDER) -> dict[str, tuple[int, ...]]:
    """{label: indices of the parameters a rung frees over the previous rung of the same registry model} (empty
    for the first rung of a model)."""
    out: dict[str, tuple[int, ...]] = {}
    previous: dict[str, tuple[int, ...]] = {}
    for label, model_name, zero in ladder:
        lower = previous.get(model_name)
        out[label] = tuple(sorted(set(lower) - set(zero))) if lower is not None else ()
        previous[model_name] = zero
    return out


def _determination(cand: Candidate, zero: tuple[int, ...], added: tuple[int, ...]) -> dict[str, float | None]:
    """{parameter name: |value| / std} of the added parameters of ``cand`` (None when the adjustment gave no
    standard deviation)."""
    free = [i for i in range(len(cand.camera.params)) if i not in zero]
    out = {}
    for i in added:
        std = float(cand.lens_std[free.index(i)])
        value = abs(float(cand.camera.params[i]))
        out[cand.camera.model.param_names[i]] = value / std if std > 0 and math.isfinite(std) else None
    return out


def _common_observations(cameras: Sequence[Camera], poses, points: np.ndarray, obs: np.ndarray,
                         ladder) -> np.ndarray:
    """(M,) bool: the observations every ladder start (within :data:`MAX_START_ERROR_DEG` of the camera) can
    project (a lower-order start may not reach the rim), of points then still seen at least twice: the
    candidates are compared on the same residuals."""
    img, pt = obs[:, 0].astype(np.int64), obs[:, 1].astype(np.int64)
    X = np.empty((len(obs), 3))
    for v, pose in enumerate(poses):
        sel = img == v
        X[sel] = points[pt[sel]] @ np.asarray(pose.R).T + np.asarray(pose.t)
    rays = X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-300)
    keep = np.ones(len(obs), bool)
    for _, model_name, zero in ladder:
        try:
            start, err = start_camera(cameras[0], model_name, zero)
        except (CameraModelError, ValueError, np.linalg.LinAlgError):
            continue
        if not err <= MAX_START_ERROR_DEG:
            continue
        for v, cam in enumerate(cameras):
            sel = img == v
            px, visible = Camera(start.model, start.params, cam.view_field).rays_to_pixels(rays[sel])
            keep[sel] &= np.asarray(visible, bool) & np.isfinite(px).all(axis=1)
    seen = np.bincount(pt[keep], minlength=len(points))
    return keep & (seen[pt] >= 2)


def choose_lens_model(reconstruction: Reconstruction, observations: np.ndarray, camera: Camera | Sequence[Camera],
                      loss_scale_px: float | None = None, ladder=FISHEYE_LADDER, max_iterations: int = 100,
                      point_iterations: int = 0, theta_range: tuple[float, float] = THETA_RANGE,
                      reporter: Reporter = NULL_REPORTER) -> LensChoice:
    """The lens model of a reconstruction chosen from all its views (module docstring).

    reconstruction: V poses (every one placed) and points (P, 3); observations (M, 4) [image, point, x, y] (px)
    into them, the inliers of the last adjustment; camera: the adjusted camera shared by all images, or one per
    image (the same lens in each image's view field). ``loss_scale_px``: the Cauchy scale (None: squared loss);
    ``max_iterations`` / ``point_iterations``: of each candidate's adjustment (:class:`core.optim.bundle.
    BundleOptions`). A camera outside the fish-eye family is returned unchanged with a record saying so.

    Returns a :class:`LensChoice`. Raises InputError for inconsistent input and EstimationError when no
    candidate could be adjusted.
    """
    t0 = time.perf_counter()
    poses = tuple(reconstruction.cams_from_world)
    V = len(poses)
    cameras = (camera,) * V if isinstance(camera, Camera) else tuple(camera)
    obs = np.asarray(observations, float)
    points = np.asarray(reconstruction.points3d, float)
    if len(cameras) != V or not all(isinstance(c, Camera) for c in cameras):
        raise InputError(f"lens choice: need one camera or {V} cameras (one per pose), got {len(cameras)}")
    if not np.all(reconstruction.pose_valid):
        raise InputError(f"lens choice: images {np.flatnonzero(~reconstruction.pose_valid).tolist()} are not placed")
    if obs.ndim != 2 or obs.shape[1] != 4 or not np.all(np.isfinite(obs)):
        raise InputError(f"lens choice: observations must be finite (M, 4) [image, point, x, y], got {obs.shape}")
    if len(obs) and not (0 <= obs[:, 0].min() and obs[:, 0].max() < V and 0 <= obs[:, 1].min()
                         and obs[:, 1].max() < len(points)):
        raise InputError(f"lens choice: observations name images outside 0..{V - 1} or points outside "
                         f"0..{len(points) - 1}")
    base = cameras[0]
    own = ladder_rung(base, ladder)

    def unchanged(record: dict) -> LensChoice:
        return LensChoice(own[0] if own else base.model.name, base, cameras, own[1] if own else (), poses, points,
                          False, record)

    if base.model.family != "fisheye":
        return unchanged({"name": STEP_NAME, "model": base.model.name, "inliers": int(len(obs)),
                          "seconds": time.perf_counter() - t0,
                          "message": f"kept: the ladder holds fish-eye lenses, not a {base.model.family} camera"})
    use = _common_observations(cameras, poses, points, obs, ladder)
    kept = np.unique(obs[use, 1].astype(np.int64))
    renumber = np.full(len(points), -1, np.int64)
    renumber[kept] = np.arange(len(kept))
    obs_used = np.column_stack([obs[use, 0], renumber[obs[use, 1].astype(np.int64)], obs[use, 2:]])
    view_fields = None if all(c.view_field == base.view_field for c in cameras) else [c.view_field for c in cameras]

    def adjust(label, start, zero, sub):
        return adjust_views(label, start, zero, poses, points[kept], obs_used, view_fields, max_iterations, sub,
                            loss_scale_px, point_iterations)

    candidates, skipped = ladder_candidates(base, adjust, ladder, reporter, theta_range)
    scores, sigma = bic_scores(candidates)
    zeros = {label: zero for label, _, zero in ladder}
    added = added_parameters(ladder)
    determination = {c.label: _determination(c, zeros[c.label], added[c.label]) for c in candidates}
    undetermined = [c.label for c in candidates if any(z is None or z < MIN_ADDED_SIGMAS
                                                         for z in determination[c.label].values())]
    eligible = [c for c in candidates if c.label not in undetermined] or candidates
    best = min(eligible, key=lambda c: scores[c.label])
    by_bic = min(candidates, key=lambda c: scores[c.label])
    why = f"lowest BIC: {best.label}"
    if by_bic.label != best.label:
        why += (f" ({by_bic.label}'s is lower but its added coefficients are under {MIN_ADDED_SIGMAS:g} "
                f"standard deviations from 0)")
    own_cand = next((c for c in eligible if own is not None and c.label == own[0]), None)
    if own_cand is not None and best is not own_cand and scores[own_cand.label] - scores[best.label] <= MIN_BIC_GAIN:
        why += (f"; {own_cand.label} kept: its BIC is only {scores[own_cand.label] - scores[best.label]:.1f} higher "
                f"(a change needs more than {MIN_BIC_GAIN:g})")
        best = own_cand
    changed = own is None or best.label != own[0]
    why += f"; {'replaces' if changed else 'confirms'} the sequence's {own[0] if own else base.model.name}"
    record = {**ladder_record(STEP_NAME, best, candidates, scores, sigma, skipped, len(kept),
                              time.perf_counter() - t0),
              "message": why, "views": V, "observations": int(use.sum()),
              "start": own[0] if own else base.model.name, "changed": bool(changed),
              "added_sigmas": determination, "undetermined": undetermined,
              "min_added_sigmas": MIN_ADDED_SIGMAS, "min_bic_gain": MIN_BIC_GAIN}
    if not changed:      # the input camera itself, not its re-adjustment
        return unchanged({**record, "params": {k: float(v) for k, v in zip(base.model.param_names, base.params)}})
    cams = tuple(Camera(best.camera.model, best.camera.params, c.view_field) for c in cameras)
    all_points = points.copy()
    all_points[kept] = best.points
    return LensChoice(best.label, cams[0], cams, zeros[best.label], best.poses, all_points, True, record)


__all__ = ["LensChoice", "MIN_ADDED_SIGMAS", "MIN_BIC_GAIN", "added_parameters", "choose_lens_model", "ladder_rung"]
