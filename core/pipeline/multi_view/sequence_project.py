"""A sequence reconstruction of a project folder (:mod:`core.io.project`), saved into the project.

Input: the project's images (two or more), their view fields (detected when missing, from all images of the
lens together: :func:`core.viewfield.joint.lens_view_fields`; without a boundary in view, the image centre and
the half diagonal, the centre then refined over the views) and point tracks.
Without tracks the features are detected once per image (:data:`core.features.guided.STRONG_FEATURES`) and
matched for the pairs of :mod:`core.pipeline.multi_view.pair_selection` (every pair of a small set; of a large one
the next images of the project order and the most similar ones by image retrieval), detection and matching as
tasks of one executor (:mod:`core.parallel`); the image order and the pairs come from the pairs' coherent counts
(:func:`core.pipeline.multi_view.view_graph.choose_pairs`): the project's order when each of its consecutive links is
strong, else the best path through the view graph (said in a warning); the closing pair of the order when it
is strong too (else the sequence is open). The sequence is reconstructed in that order and everything is
mapped back to the project's image indices (:func:`to_image_order`). With ``SequenceOptions.structure ==
"incremental"`` the matches of every pair go to :func:`core.pipeline.multi_view.incremental.reconstruct_incremental`
instead (no image order: one pair calibrated, the other images registered; started again from the next pair when
it cannot register an image; with ``SequenceOptions.rematch``, off by default, when every start stopped, the pairs
matched again with its calibrated camera and poses and the reconstruction run again:
:mod:`core.pipeline.multi_view.rematch`), and when it fails (an image it still cannot register, no pair that
calibrates) the sequence above runs, with a warning. With tracks, the pairs are the
consecutive images and the closing pair of the project order, each with the tracks seen in both images as
matches.

The result is checked against the evidence it did not use (:func:`_trust`): the joint view field, the refined
centre, every matched pair's own relative motion (:mod:`core.pipeline.multi_view.pose_consistency`; a group of
images that the pairs across it place better when moved rigidly is moved, matched again through the moved poses and
adjusted, :func:`_realigned`, kept when the poses then agree with the pairs, else named as not trustworthy), the pairs'
own calibrations and, for the camera family, the pairs' inliers against their family-free
start; when they disagree beyond their uncertainties the result carries one warning "the calibration is not
trustworthy: <why>" and its verdict is doubtful.

Output (:func:`reconstruct_project`): the project with the calibration, the reconstruction (poses, points
with the colour of their first image, track ids), the step log and, when the tracks were made here, the
tracks with their inlier flags. Track ids: the project's own when it had tracks (the id of the project track
holding a reconstructed track's first observation), else those of the new tracks.
"""

from __future__ import annotations

import re
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from core.errors import EstimationError, InputError
from core.scene.project import Project, Reconstruction, StepRecord
from core.io.project import save_project
from core.scene.tracks import Tracks
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.parallel import Executor, default_executor
from core.pipeline.multi_view.pair_selection import PairSelection, PairSelectionOptions, select_pairs
from core.pipeline.verdict import (DOUBTFUL, GOOD, Verdict, combine, family_against_start, not_trustworthy,
                                   poses_against_pairs, theta_against_pairs, theta_undetermined)
from core.pipeline.multi_view.sequence import SequenceOptions, SequenceResult, reconstruct_sequence
from core.viewfield.precalibration import ViewField

if TYPE_CHECKING:
    from core.io.image_cache import ImageCache
    from core.viewfield.joint import LensViewFields

#: fewest tentative matches of an automatically matched pair
MIN_PAIR_MATCHES = 16


def _read(path: Path):
    from core.io.images import read_image

    return read_image(path)


def _view_fields(project: Project, images, reporter: Reporter, cache: "ImageCache | None" = None, digests=None,
                 executor: Executor | None = None) -> tuple[list[ViewField], list[str], "LensViewFields | None"]:
    """Each image's view field: the project's where set, else detected (and the lens's view fields of all images,
    :func:`core.viewfield.joint.lens_view_fields`, None for one image or images of several sizes, which the
    trust check compares the result with). Detected ones follow :func:`core.viewfield.joint.view_fields_to_use`:
    the mean of the per-image fits where they agree with the joint view field, else the joint one, else (no
    boundary in view) the image centre and the half diagonal. Also the warnings about the detection: per image
    (:func:`core.viewfield.detect.low_confidence_warning`) with the per-image mean, else the joint detection's. The
    images' own detections come from ``cache`` where it holds them (:func:`core.viewfield.joint.own_detections`;
    ``digests``: the images' :func:`core.io.image_cache.image_digest`); the others are detected one task per image on
    ``executor`` (None: :func:`core.parallel.default_executor`)."""
    from core.viewfield.detect import low_confidence_warning
    from core.viewfield.joint import PER_IMAGE_MERGE, lens_view_fields, own_detections
    from core.viewfield.precalibration import shared_view_fields

    vfs = [info.view_field for info in project.images]
    detected = [k for k, vf in enumerate(vfs) if vf is None]
    names = [info.path for info in project.images]
    lens = None
    if len(images) >= 2 and len({np.asarray(im).shape[:2] for im in images}) == 1:
        reporter.update(0.0, f"detecting the view field of the {len(images)} images together")
        lens = lens_view_fields(images, names, cache=cache, digests=digests,
                                executor=default_executor() if executor is None else executor)
    warnings = []
    if lens is None:
        for k in detected:
            reporter.update(0.0, f"detecting the view field of {project.images[k].path}")
            found = own_detections([images[k]], cache=cache, digests=None if digests is None else [digests[k]])[0]
            if isinstance(found, str):
                raise EstimationError(found)
            vfs[k] = found.view_field
            doubt = low_confidence_warning(found, project.images[k].path)
            if doubt is not None:
                warnings.append(doubt)
        for k, vf in zip(detected, shared_view_fields([vfs[k] for k in detected])):
            vfs[k] = vf
        _add_inner_boundary(vfs, detected, images)
        return vfs, warnings, None
    for k in detected:
        vfs[k] = lens.view_fields[k]
    _add_inner_boundary(vfs, detected, images)
    if detected and lens.source == PER_IMAGE_MERGE:
        warnings += [w for w in (low_confidence_warning(lens.joint.per_image[k].detection, names[k]) for k in detected)
                     if w is not None]
    elif detected:
        warnings.append(lens.message)
        if lens.joint is not None and not lens.refine_centre:
            warnings += list(lens.joint.warnings)
    return vfs, warnings, lens


def _add_inner_boundary(vfs: list, detected: list[int], images) -> None:
    """Give the detected view fields of one lens the inner boundary of a mirror found jointly in their images
    (:func:`core.viewfield.inner.with_inner_boundary`), in place."""
    from core.viewfield.inner import with_inner_boundary

    for k, vf in zip(detected, with_inner_boundary([vfs[k] for k in detected], [images[k] for k in detected])):
        vfs[k] = vf


def _centre_refined(result: SequenceResult) -> dict | None:
    """The record of the last global adjustment that refined the view-field centre (centre_shift_px,
    centre_std_px), None when it stayed fixed."""
    return next((s for s in reversed(result.steps) if "centre_std_px" in s), None)


#: the centre is undetermined when its standard deviation moves θ near the axis by more than this (deg): the
#: accuracy the many-view calibration of a lens without a boundary is to reach
CENTRE_UNDETERMINED_DEG = 0.3
#: the prior standard deviation of a centre that is a guess (the image centre of a lens without a boundary in view),
#: as a fraction of the half diagonal: lens mounts put the optical axis within a few per cent of the frame centre
GUESSED_CENTRE_STD_FRACTION = 0.05


def _no_boundary_note(message: str, result: SequenceResult, fov_deg: float | None, options: SequenceOptions) -> str:
    """The plain warning of a lens without a boundary in view: ``message`` (where the calibration started), the
    nominal field of view it assumed and how far the views moved the centre (:func:`_centre_refined`)."""
    from core.pipeline.two_view.context import DEFAULT_FOV_DEG

    fov = (f"a nominal field of view of {fov_deg:g} deg (given)" if fov_deg is not None else
           f"the default nominal field of view of {DEFAULT_FOV_DEG:g} deg (give --fov-deg if it is known)")
    refined = _centre_refined(result)
    moved = "" if refined is None else (
        f"; the {result.n_images} views moved the centre by {refined['centre_shift_px']:.1f} px to "
        f"({result.camera.view_field.center[0]:.1f}, {result.camera.view_field.center[1]:.1f}), standard "
        f"deviation ({refined['centre_std_px'][0]:.2f}, {refined['centre_std_px'][1]:.2f}) px, with a prior of "
        f"{options.centre_prior_px:.1f} px about the image centre")
    return (f"{message}, with {fov}{moved}; the calibration rests on no boundary at all: give the view field if it "
            f"is known")


def _view_field_reasons(final: ViewField, lens, given: bool, refined_std=None) -> list[str]:
    """The evidence of the view fields against a calibration with the view field ``final``: the images' own fits
    contradict the joint one (:func:`core.viewfield.joint.conflicting_fits`), and ``final`` (given, or with its
    centre refined: ``refined_std`` (2,) px, its standard deviations) lies farther from the joint one than
    DISAGREEMENT_SIGMAS of their uncertainties (:func:`core.viewfield.joint.centre_std_px`; the radius: 1 % of
    r_max). None without a joint view field (one image, or no boundary in view)."""
    from core.viewfield.joint import DISAGREEMENT_SIGMAS, SYSTEMATIC_FRACTION, centre_std_px, conflicting_fits

    joint = None if lens is None or lens.refine_centre else lens.joint
    if joint is None:
        return []
    reasons = []
    conflicting = conflicting_fits(joint.per_image)
    if conflicting:
        far = max(conflicting, key=lambda a: a.centre_offset_px)
        reasons.append(f"the images' own view fields contradict the one of all images: {len(conflicting)} "
                       f"confident fits disagree with it, by up to {far.centre_offset_px:.1f} px ({far.name})")
    vf = joint.view_field
    refined_std = np.zeros(2) if refined_std is None else np.asarray(refined_std, float)
    d = np.subtract(final.center, vf.center)
    z = float(np.hypot(*(d / np.hypot(centre_std_px(vf, joint.centre_sigma_px), refined_std))))
    dr = final.r_max - vf.r_max
    zr = abs(dr) / (SYSTEMATIC_FRACTION * vf.r_max)
    if z > DISAGREEMENT_SIGMAS or zr > DISAGREEMENT_SIGMAS:
        what = ("the given view field" if given else
                "the refined centre" if np.any(refined_std > 0) else "the view field")
        reasons.append(f"{what} (centre ({final.center[0]:.1f}, {final.center[1]:.1f}), radius {final.r_max:.1f} px) "
                       f"lies {float(np.hypot(*d)):.1f} px in the centre and {dr:+.1f} px in the radius from the one "
                       f"found in all images ({vf.center[0]:.1f}, {vf.center[1]:.1f}), {vf.r_max:.1f} px: "
                       f"{max(z, zr):.1f} standard deviations, over {DISAGREEMENT_SIGMAS}")
    return reasons


#: the name of the two-view step record of the one-parameter linear start of every family (eq. 16)
LINEAR_START_MODEL = "fisheye_linear"


def _family_fits(result: SequenceResult) -> tuple[list[int], list[int], list[str]]:
    """Per pair with a two-view result: the inliers of its one-parameter linear start (the first step record of
    model LINEAR_START_MODEL), those of its last later step record of the final camera's family at a threshold
    no tighter than the start's, and the pair's label; pairs without both are left out."""
    from core.cameras.registry import model_class

    family = result.camera.model.family
    start, fitted, names = [], [], []
    for pair in result.pairs:
        if pair.two_view is None:
            continue
        records = [s for s in pair.two_view.steps if "threshold_px" in s and "inliers" in s]
        first = next((k for k, s in enumerate(records) if s.get("model") == LINEAR_START_MODEL), None)
        if first is None:
            continue
        limit = float(records[first]["threshold_px"])
        later = [s for s in records[first + 1:] if float(s["threshold_px"]) >= limit * (1 - 1e-9)
                 and model_class(s["model"]).family == family]
        if later:
            start.append(int(records[first]["inliers"]))
            fitted.append(int(later[-1]["inliers"]))
            names.append(f"({pair.i}, {pair.j})")
    return start, fitted, names


def _pair_matches(matches: dict | None, tracks: Tracks | None, n: int) -> dict[tuple[int, int], np.ndarray]:
    """The matches (M, 4) of every image pair (i, j), i < j, with at least MIN_PAIR_MATCHES: the tentative
    ``matches`` of a project matched here, else those the project's own ``tracks`` give (None: none)."""
    if matches is not None:
        return {key: xy for key, xy in matches.items() if len(xy) >= MIN_PAIR_MATCHES}
    out = {}
    for i in range(n if tracks is not None else 0):
        for j in range(i + 1, n):
            _, ci, cj = tracks.pair(i, j)
            if len(ci) >= MIN_PAIR_MATCHES:
                out[(i, j)] = np.concatenate([ci[:, :2], cj[:, :2]], axis=1)
    return out


#: the name of the step record of the final poses against the pairs' own relative motions (:func:`_poses_reason`)
POSES_STEP = "poses against every matched pair's own relative motion"


def _own_motions(result: SequenceResult, pair_matches: dict, options: SequenceOptions,
                 executor: Executor | None = None, reporter: Reporter = NULL_REPORTER) -> list:
    """Every matched pair's own relative motion under the final cameras
    (:func:`core.pipeline.multi_view.pose_consistency.pair_motions`, each pair also started from the final relative
    rotation, one task per pair on ``executor``, None: in this process)."""
    from core.pipeline.multi_view.pose_consistency import pair_motions

    tv = options.two_view
    return pair_motions(result.cameras, pair_matches, tv.sigma_px, tv.steps.inlier_sigmas, options.seed,
                        executor, reporter, poses=result.poses)


def _poses_reason(result: SequenceResult, pair_matches: dict, options: SequenceOptions,
                  executor: Executor | None = None, reporter: Reporter = NULL_REPORTER, motions=None) -> Verdict:
    """The final poses against every matched pair's own relative motion (``motions``, None: :func:`_own_motions`),
    judged by :func:`core.pipeline.verdict.poses_against_pairs`."""
    from core.pipeline.multi_view.pose_consistency import motion_disagreements

    if motions is None:
        motions = _own_motions(result, pair_matches, options, executor, reporter)
    return poses_against_pairs(motion_disagreements(result.poses, motions), result.n_images)


def _repositioned(result: SequenceResult, motions, features, pairs, pair_matches: dict, options: SequenceOptions,
                  executor: Executor | None = None, reporter: Reporter = NULL_REPORTER
                  ) -> tuple[SequenceResult, Verdict, str] | None:
    """The reconstruction with its camera centres re-estimated, when the pairs' own motions (``motions``) disagree
    with its poses: the centres from the pairs' own translation directions under the final rotations
    (:func:`core.pipeline.multi_view.chaining.centres_from_directions`, weighted by their inliers; the spread of
    the old centres about image 0 kept), then every pair of ``pairs`` matched again through those poses and one
    global adjustment (:func:`core.pipeline.multi_view.densify.densify` on the images' ``features``). Kept only when
    the densification is and the pose check then passes (:func:`_poses_reason`, good): (result, that verdict, a
    sentence saying so); else None. A chain whose three-view scale was unknown has right rotations and
    wrong positions (the rendered zoo's circle inside at 480 px: translation directions up to 131 deg off)."""
    from core.geometry.transforms import Rigid3
    from core.pipeline.multi_view.chaining import ChainingError, centres_from_directions
    from core.pipeline.multi_view.densify import densify

    rotations = [p.R for p in result.poses]
    try:
        centres = centres_from_directions(result.n_images, [(m.i, m.j, -rotations[m.j].T @ m.t) for m in motions],
                                          [m.n_inliers for m in motions])
    except ChainingError:
        return None
    old = np.array([p.center for p in result.poses])
    spread = float(np.sqrt(np.sum((old - old[0]) ** 2)))
    centres = old[0] + centres * spread / max(float(np.sqrt(np.sum(centres ** 2))), 1e-300)
    moved = replace(result, poses=tuple(Rigid3(R, -R @ c) for R, c in zip(rotations, centres)))
    candidate = densify(moved, features, options, reporter=reporter, pairs=pairs)
    if len(candidate.steps) == len(moved.steps):     # the densification was not kept
        return None
    verdict = _poses_reason(candidate, pair_matches, options, executor, reporter)
    if verdict.status != GOOD:
        return None
    note = (f"the camera positions were re-estimated from {len(motions)} pairs' own translation directions under the "
            f"final rotations and adjusted again, because the poses had disagreed with them; now {verdict.reasons[0]}")
    return candidate, verdict, note


def _realigned(result: SequenceResult, motions, features, pairs, pair_matches: dict, options: SequenceOptions,
               executor: Executor | None = None, reporter: Reporter = NULL_REPORTER):
    """The reconstruction with a group of images moved rigidly where the pairs across the group support the move
    better than the final poses (:func:`core.pipeline.multi_view.pose_consistency.realigned_group` on the pairs' own
    ``motions``): (kept, doubt). kept: (result, pose verdict, motions, a sentence saying so) when the moved poses,
    every pair of ``pairs`` matched again through them and adjusted (:func:`core.pipeline.multi_view.densify.densify`
    on the images' ``features``), pass the pose check (:func:`_poses_reason`, good, and no group to move again),
    else None; doubt: the sentence naming the group and the pooled supports when a move was found and not kept (no
    ``features``, the densification not kept, or the check still failing), else None."""
    from core.pipeline.multi_view.densify import densify
    from core.pipeline.multi_view.pose_consistency import realigned_group

    found = realigned_group(result.poses, motions)
    if found is None:
        return None, None
    names = ", ".join(map(str, found.group))
    source = "a turn of the group" if found.via is None else f"pair ({found.via[0]}, {found.via[1]})'s own motion"
    words = (f"images {names} are placed against the others with weaker support than a rigid move of them (started "
             f"from {source}): the {len(found.pairs)} pairs across "
             f"({', '.join(f'({i}, {j})' for i, j in found.pairs)}) keep {found.support} of their matches within "
             f"their thresholds after the move, {found.final_support} under the final poses")
    doubt = "the poses disagree with the pairs across a group of images: " + words
    if features is None:
        return None, doubt
    moved = replace(result, poses=found.poses)
    candidate = densify(moved, features, options, reporter=reporter, pairs=pairs)
    if len(candidate.steps) == len(moved.steps):     # the densification was not kept
        return None, doubt + " (the moved poses' adjustment was not kept)"
    again = _own_motions(candidate, pair_matches, options, executor, reporter)
    verdict = _poses_reason(candidate, pair_matches, options, motions=again)
    if verdict.status != GOOD or realigned_group(candidate.poses, again) is not None:
        return None, doubt + " (the adjusted moved poses still disagree with the pairs)"
    note = f"{words}: they were moved and adjusted again; now {verdict.reasons[0]}"
    return (candidate, verdict, again, note), None


#: a chain's three-view scale is fixed by the final adjustment when SCALE_SIGMAS standard deviations of the log of
#: its baseline ratio turn the outer two images' direction by under the pose check's floor
#: (:data:`core.pipeline.verdict.POSE_DIRECTION_FLOOR_DEG`): a change ε of ln(|C_a - C_b| / |C_b - C_c|) turns the
#: direction from C_a to C_c by at most about ε / 2 rad (legs at right angles; less as they straighten)
SCALE_SIGMAS = 3.0


def _scale_fixed_by_adjustment(covariances, views: tuple[int, int, int]) -> float | None:
    """The standard deviation of the log baseline ratio of images ``views`` in the final adjustment
    (:func:`core.pipeline.multi_view.lens_uncertainty.baseline_ratio_std`) when it fixes their scale (SCALE_SIGMAS
    of it turn the outer direction by under the pose check's floor), else None; None also without ``covariances``
    (a str: they could not be computed)."""
    from core.pipeline.multi_view.lens_uncertainty import baseline_ratio_std
    from core.pipeline.verdict import POSE_DIRECTION_FLOOR_DEG

    if covariances is None or isinstance(covariances, str):
        return None
    std = baseline_ratio_std(covariances, views)
    return std if SCALE_SIGMAS * std / 2.0 <= np.radians(POSE_DIRECTION_FLOOR_DEG) else None


def _unfixed_scales(result: SequenceResult, min_tracks: int, covariances=None) -> list[str]:
    """The triples of views of the pairwise chain whose scale its chaining could not measure (the baselines taken as
    equal: no three-view tracks that triangulate) and that the final adjustment does not fix either: fewer than
    ``min_tracks`` of its points seen in all three images, and fewer than MIN_PAIR_MATCHES in the outer two (whose
    direction would close the triangle and fix the ratio). Their images' positions then rest on that assumption
    (the zoo's circle-inside lens at 480 px: translation directions up to 131 deg off, 4 points in all of (1, 6, 3)).
    A closed chain's views are unrolled, view n being image 0 again: views are images modulo n (the zoo's clipped
    top/bottom lens at 960 px: its closing triple (6, 7, 8) counted no point of image "8" and made a false alarm).
    Nor when the final adjustment fixes the ratio of their baselines through the points of the other images
    (``covariances`` of :func:`_final_covariances`, :func:`_scale_fixed_by_adjustment`; None: not asked)."""
    unknown = [s for step in result.steps for s in step.get("scales", ()) if s.get("spread") is None]
    if not unknown:
        return []
    obs = result.tracks.obs[np.asarray(result.observation_inlier, bool)]
    obs = obs[np.isin(obs[:, 0].astype(np.int64), np.asarray(result.point_track_ids, np.int64))]
    seen = {int(k): set(obs[obs[:, 1] == k, 0].astype(np.int64).tolist()) for k in np.unique(obs[:, 1])}
    reasons = []
    for s in unknown:
        a, b, c = (int(v) % result.n_images for v in s["views"])
        common = len(seen.get(a, set()) & seen.get(b, set()) & seen.get(c, set()))
        outer = len(seen.get(a, set()) & seen.get(c, set()))
        if (common < min_tracks and outer < MIN_PAIR_MATCHES
                and _scale_fixed_by_adjustment(covariances, (a, b, c)) is None):
            reasons.append(f"the scale of images ({a}, {b}, {c}) rests on an assumption: the chaining took their "
                           f"baselines as equal, and after the adjustment {common} points are seen in all three "
                           f"(need {min_tracks}) and {outer} in images {a} and {c} (need {MIN_PAIR_MATCHES})")
    return reasons


#: the name of the step record of θ(r)'s standard deviation (:func:`_theta_deviation_step`)
THETA_STD_STEP = "θ(r)'s standard deviation (the final adjustment's covariance and the images' sandwich)"


def _final_covariances(result: SequenceResult):
    """The final adjustment's covariances (:func:`core.pipeline.multi_view.lens_uncertainty.final_covariances`), or
    the message of why they cannot be computed (str)."""
    from core.pipeline.multi_view.lens_uncertainty import final_covariances

    try:
        return final_covariances(result)
    except EstimationError as exc:
        return str(exc)


def _theta_deviation(result: SequenceResult, covariances):
    """θ(r)'s standard deviations (:func:`core.pipeline.multi_view.lens_uncertainty.theta_deviation`) at 20 radii up
    to r_max from ``covariances`` (of :func:`_final_covariances`; a str passed on)."""
    from core.pipeline.multi_view.lens_uncertainty import theta_deviation

    if isinstance(covariances, str):
        return covariances
    return theta_deviation(covariances, np.linspace(0.0, result.camera.r_max, 21)[1:])


def _theta_deviation_step(result: SequenceResult, deviation, seconds: float) -> dict:
    """The step record of θ(r)'s standard deviation (``deviation`` of :func:`_theta_deviation`): the deviations in
    degrees at the radii (px), the covariance's and the images' apart, and a message with the rim's."""
    record = {"name": THETA_STD_STEP, "model": result.camera.model.name, "inliers": 0, "seconds": float(seconds)}
    if isinstance(deviation, str):
        return {**record, "message": deviation}
    rim = float(deviation.std_deg[-1])
    return {**record, "r_px": deviation.r_px.tolist(), "theta_std_deg": deviation.std_deg.tolist(),
            "covariance_deg": deviation.covariance_deg.tolist(), "images_deg": deviation.images_deg.tolist(),
            "message": f"θ at the rim (r = {deviation.r_px[-1]:.0f} px): standard deviation {rim:.3f} deg (the "
                       f"adjustment's covariance {deviation.covariance_deg[-1]:.3f}, the {deviation.n_images} images' "
                       f"sandwich {deviation.images_deg[-1]:.3f})"}


def _trust(result: SequenceResult, lens, given: bool, poses: Verdict | None = None,
           min_scale_tracks: int = 5, theta_std=None, covariances=None) -> tuple[Verdict, list[str]]:
    """The evidence against the calibration of ``result``: (:func:`core.pipeline.verdict.not_trustworthy` of the
    reasons, its warnings). Reasons: those of the view fields (:func:`_view_field_reasons`); a refined centre
    the views do not determine (CENTRE_UNDETERMINED_DEG); ``poses``, the final poses against the pairs' own
    relative motions (:func:`_poses_reason`; None: not judged), when not good; the final θ(r) beyond the pairs' own
    (:func:`core.pipeline.verdict.theta_against_pairs`), of the pairwise structure only: the one pair of the
    incremental structure is the start that the other views refine, not a scatter of calibrations (its two-view
    calibration of a shuffled turntable's nearly rotating pair lay 8 deg from the lens at the rim, the final one
    within 0.26 deg of the lens over r <= 0.95 r_max); a chain's scale that rests on an assumption
    (:func:`_unfixed_scales`, with the final adjustment's ``covariances``); θ(r)'s standard deviation ``theta_std``
    (of :func:`_theta_deviation`; None: not judged) that does not exclude missing the many-view goal
    (:func:`core.pipeline.verdict.theta_undetermined`)."""
    cam = result.camera
    refined = _centre_refined(result)
    refined_std = np.asarray(refined["centre_std_px"], float) if refined is not None else np.zeros(2)
    reasons = _view_field_reasons(cam.view_field, lens, given, refined_std)
    if refined is not None:
        slope = float(np.degrees(cam.theta_of_r(np.array([1.0]))[0]))     # deg per px near the axis
        moves = float(np.hypot(*refined_std)) * slope
        if moves > CENTRE_UNDETERMINED_DEG:
            reasons.append(f"the views do not determine the view-field centre: its standard deviation "
                           f"({refined_std[0]:.2f}, {refined_std[1]:.2f}) px moves θ by {moves:.2f} deg near the axis "
                           f"(over {CENTRE_UNDETERMINED_DEG})")
    if poses is not None and poses.status != GOOD:
        reasons.append(poses.reasons[0])
    own = [p for p in result.pairs if p.two_view is not None] if result.structure == "pairwise" else []
    if own:
        r = np.linspace(0.0, 0.95 * cam.r_max, 39)[1:]
        pairs_deg = np.degrees([p.two_view.camera.theta_of_r(r) for p in own])
        against = theta_against_pairs(r, np.degrees(cam.theta_of_r(r)), pairs_deg, [f"({p.i}, {p.j})" for p in own])
        if against.status != GOOD:
            reasons.append(against.reasons[0])
    fits = family_against_start(*_family_fits(result))
    if fits.status != GOOD:
        reasons.append(fits.reasons[0])
    reasons += _unfixed_scales(result, min_scale_tracks, covariances)
    if theta_std is not None and not isinstance(theta_std, str):     # a str: not computed (said in its step)
        determined = theta_undetermined(theta_std.r_px, theta_std.std_deg, cam.r_max,
                                        f" (the larger of the final adjustment's covariance and the "
                                        f"{theta_std.n_images} images' sandwich)")
        if determined.status != GOOD:
            reasons.append(determined.reasons[0])
    verdict = not_trustworthy(reasons)
    return verdict, ([verdict.reasons[0]] if reasons else [])


def _unlinked(tracks: Tracks, n: int) -> list[tuple[int, int]]:
    """The consecutive images (k, k + 1) that share fewer than MIN_PAIR_MATCHES of the tracks (the chain a
    reconstruction from the project's own tracks needs), e.g. a project whose walkthrough matched only its
    first two images."""
    return [(k, k + 1) for k in range(n - 1) if len(tracks.pair(k, k + 1)[0]) < MIN_PAIR_MATCHES]


def _beside(tracks: Tracks, inlier: np.ndarray, other: Tracks, other_inlier: np.ndarray | None
            ) -> tuple[Tracks, np.ndarray]:
    """``tracks`` followed by ``other`` with its ids moved past them (nothing of ``other`` is lost), and the
    inlier flags of both (``other``'s own, else True)."""
    moved = other.obs.copy()
    moved[:, 0] += (int(tracks.obs[:, 0].max()) + 1 if len(tracks.obs) else 0) - int(moved[:, 0].min())
    flags = np.ones(len(moved), bool) if other_inlier is None else np.asarray(other_inlier, bool)
    return Tracks(np.concatenate([tracks.obs, moved])), np.concatenate([np.asarray(inlier, bool), flags])


def _pairs_from_tracks(tracks: Tracks, n: int) -> list[tuple[int, int, np.ndarray]]:
    keys = [(k, k + 1) for k in range(n - 1)] + ([(n - 1, 0)] if n > 2 else [])
    pairs = []
    for i, j in keys:
        _, ci, cj = tracks.pair(i, j)
        if (i, j) == (n - 1, 0) and len(ci) < MIN_PAIR_MATCHES:
            continue
        pairs.append((i, j, np.concatenate([ci, cj], axis=1)))
    return pairs


def _detect_one(image_and_view_field, options=None):
    """The features of one (image, view field) (a task of :func:`detect_all`) with ``options``
    (:class:`core.features.points.FeatureOptions`; None: STRONG_FEATURES)."""
    from core.features.guided import STRONG_FEATURES
    from core.features.points import detect_features

    image, vf = image_and_view_field
    return detect_features(image, vf, STRONG_FEATURES if options is None else options)


def _match_one(features1, features2, options=None) -> np.ndarray:
    """Tentative matches (M, 4) [x1, y1, x2, y2] of two images' features (a task of :func:`match_all_pairs`) with
    ``options`` (None: STRONG_FEATURES)."""
    from core.features.guided import STRONG_FEATURES
    from core.features.points import match_features

    return np.asarray(match_features(features1, features2, STRONG_FEATURES if options is None else options).xy,
                      float).reshape(-1, 4)


def detect_all(images, vfs, reporter: Reporter = NULL_REPORTER, executor: Executor | None = None,
               cache: "ImageCache | None" = None, digests=None, options=None) -> list:
    """The features of each image (``options``, a :class:`core.features.points.FeatureOptions`; None:
    STRONG_FEATURES, every keypoint SIFT finds up to its 8000, docs/matching.md "Fewer keypoints per image" for
    a cap; inside its view field), one task per image on ``executor``
    (None: :func:`core.parallel.default_executor`); progress per image detected, cancellable. With ``cache``
    (:class:`core.io.image_cache.ImageCache`; ``digests``: the images' :func:`core.io.image_cache.image_digest`)
    the features it holds for an image, its view field and the options are taken from it, and only the others
    detected (and stored)."""
    from functools import partial

    from core.features.guided import STRONG_FEATURES

    options = STRONG_FEATURES if options is None else options
    executor = default_executor() if executor is None else executor
    n = len(images)
    feats = [None] * n if cache is None else [cache.features(digests[k], vfs[k], options) for k in range(n)]
    todo = [k for k in range(n) if feats[k] is None]
    if todo:
        detect = _detect_one if options == STRONG_FEATURES else partial(_detect_one, options=options)
        found = executor.map(detect, [(t,) for t in range(len(todo))], [(images[k], vfs[k]) for k in todo],
                             reporter, f"features of {len(todo)} images detected"
                             + (f" ({n - len(todo)} more from the project's cache)" if len(todo) < n else ""))
        for k, f in zip(todo, found):
            feats[k] = f
            if cache is not None:
                cache.put_features(digests[k], vfs[k], options, f)
    else:
        reporter.update(1.0, f"features of {n} images from the project's cache")
    return feats


def pairs_to_match(n: int, features=None, options: PairSelectionOptions = PairSelectionOptions()) -> PairSelection:
    """The image pairs matched automatically (:func:`core.pipeline.multi_view.pair_selection.select_pairs`): every
    pair up to ``options.exhaustive_max_images`` images, else the neighbours in the project order and, given the
    images' ``features`` (:func:`detect_all`), the most similar images by retrieval; each pair with its reason."""
    return select_pairs(n, None if features is None else [f.descriptors for f in features], options)


def match_all_pairs(images, vfs, n: int, reporter: Reporter = NULL_REPORTER, features=None,
                    selection: PairSelection | None = None, executor: Executor | None = None, options=None
                    ) -> dict[tuple[int, int], np.ndarray]:
    """Tentative matches (M, 4) of the image pairs (i, j), i < j, of ``selection`` (None: :func:`pairs_to_match`
    of the features): features detected once per image with ``options`` (None: STRONG_FEATURES; or ``features``,
    as :func:`detect_all` gives them), matched with the same options; one task per pair on ``executor`` (None:
    :func:`core.parallel.default_executor`). Progress per image detected and per pair matched ("d done, l
    left"); cancellable between them."""
    from functools import partial

    executor = default_executor() if executor is None else executor
    feats = features
    if feats is None:
        feats = detect_all(images, vfs, SubReporter(reporter, 0.0, 0.3), executor, options=options)
    selection = pairs_to_match(n, feats) if selection is None else selection
    keys = selection.keys
    start = 0.0 if features is not None else 0.3
    match = _match_one if options is None else partial(_match_one, options=options)
    found = executor.map(match, keys, feats, SubReporter(reporter, start, 1.0),
                         f"pairs matched ({', '.join(f'{r} {c}' for r, c in selection.counts().items())})")
    return dict(zip(keys, found))


def _match_pairs(matches: dict[tuple[int, int], np.ndarray], vfs, n: int
                 ) -> tuple[list[int], list[tuple[int, int, np.ndarray]], list[str]]:
    """(order, pairs, notes) of the tentative matches of the image pairs (:func:`match_all_pairs`): the image
    order chosen from their coherent counts (:func:`core.pipeline.multi_view.view_graph.choose_pairs`; the
    project's own when all its links are strong) and the pairs in chain positions (a, b, matches (M, 4) of
    images order[a], order[b])."""
    from core.pipeline.multi_view.view_graph import KEEP_ORDER_MIN_SUPPORT, choose_pairs, coherent_counts, pair_xy

    S = coherent_counts(matches, vfs)
    order, chosen = choose_pairs(S)
    notes = []
    if order != list(range(n)):
        links = ", ".join(str(int(S[a, b])) for a, b in zip(order[:-1], order[1:]))
        weak = min(int(S[k, k + 1]) for k in range(n - 1))
        notes.append(f"image order chosen from the matches: {order} (coherent matches of the consecutive images "
                     f"{links}; the project order has a link of only {weak} < {KEEP_ORDER_MIN_SUPPORT})")
    weak_links = [(a, b) for a, b in zip(order[:-1], order[1:]) if S[a, b] < KEEP_ORDER_MIN_SUPPORT]
    if weak_links:
        names = "; ".join(f"images ({a}, {b}): {int(S[a, b])}" for a, b in weak_links)
        notes.append(f"weak links in the chain (coherent matches < {KEEP_ORDER_MIN_SUPPORT}): {names}; "
                     f"the relative pose of such a pair may be wrong, and with it the images beyond it (more "
                     f"images that overlap both sides make the chain stronger)")
    if n >= 4 and (n - 1, 0) not in chosen:
        notes.append(f"the closing pair ({order[-1]}, {order[0]}) has only {int(S[order[-1], order[0]])} coherent "
                     f"matches (< {KEEP_ORDER_MIN_SUPPORT}): the sequence is open")
    pairs = []
    for a, b in chosen:
        i, j = order[a], order[b]
        xy = pair_xy(matches, i, j)
        if len(xy) < MIN_PAIR_MATCHES:
            raise EstimationError(f"only {len(xy)} tentative matches between images {i} and {j} "
                                  f"(need {MIN_PAIR_MATCHES})")
        pairs.append((a, b, xy))
    return order, pairs, notes


_INDEX_TUPLE = re.compile(r"\((\d+(?:, \d+)+)\)")


def _relabel(text: str, order: Sequence[int]) -> str:
    """``text`` with every integer tuple "(a, b[, c])" (chain positions; n = position 0 again) as image indices."""
    n = len(order)
    return _INDEX_TUPLE.sub(lambda m: "(" + ", ".join(str(order[int(v) % n]) for v in m.group(1).split(", "))
                            + ")", text)


def _relabel_step(step: dict, order: Sequence[int]) -> dict:
    n = len(order)
    out = {k: (_relabel(v, order) if isinstance(v, str) and k in ("name", "message") else v) for k, v in step.items()}
    if "pair" in out:
        out["pair"] = [order[int(v) % n] for v in out["pair"]]
    if "scales" in out:
        out["scales"] = [{**s, "views": [order[int(v) % n] for v in s["views"]]} for s in out["scales"]]
    return out


def to_image_order(result: SequenceResult, order: Sequence[int]) -> SequenceResult:
    """``result`` of views in chain order (view a = image order[a]) with everything per image in the
    project's image indices: poses, cameras (camera: that of image 0), tracks' image column, pairs, step
    records, warnings and the verdict's reasons. The world frame stays that of the first view of the chain (image order[0]);
    ``trajectories`` stay in chain order."""
    order = [int(v) for v in order]
    n = len(order)
    if sorted(order) != list(range(n)) or n != result.n_images:
        raise InputError(f"order {order} is not a permutation of the {result.n_images} views")
    if order == list(range(n)):
        return result
    position = np.argsort(order)
    lookup = np.asarray(order, np.int64)
    obs = result.tracks.obs.copy()
    obs[:, 1] = lookup[obs[:, 1].astype(np.int64)]
    cameras = tuple(result.cameras[position[k]] for k in range(n))
    pairs = tuple(replace(p, i=order[p.i], j=order[p.j]) for p in result.pairs)
    return replace(result, camera=cameras[0], cameras=cameras, poses=tuple(result.poses[position[k]]
                                                                            for k in range(n)),
                   tracks=Tracks(obs), pairs=pairs, steps=tuple(_relabel_step(s, order) for s in result.steps),
                   warnings=tuple(_relabel(w, order) for w in result.warnings),
                   verdict=Verdict(result.verdict.status, tuple(_relabel(r, order) for r in result.verdict.reasons),
                                   result.verdict.levels))


def _colours(images, tracks: Tracks, track_ids: np.ndarray) -> np.ndarray:
    """RGB (P, 3) uint8 of each track's first observation."""
    obs = tracks.obs
    ids = obs[:, 0].astype(np.int64)
    first = np.full(tracks.n_tracks, -1, np.int64)
    first[ids[::-1]] = np.arange(len(obs))[::-1]
    rows = first[track_ids]
    out = np.zeros((len(track_ids), 3), np.uint8)
    img_of = obs[rows, 1].astype(np.int64)
    for k in np.unique(img_of):
        sel = img_of == k
        im = images[k]
        xy = obs[rows[sel], 2:]
        x = np.clip(np.round(xy[:, 0]).astype(int), 0, im.shape[1] - 1)
        y = np.clip(np.round(xy[:, 1]).astype(int), 0, im.shape[0] - 1)
        out[sel] = im[y, x, ::-1]
    return out


def _project_ids(project_tracks: Tracks, tracks: Tracks, decimals: int = 2) -> np.ndarray:
    """For each track of ``tracks`` (ids 0..T-1) the project track id holding its first observation."""
    def key(rows):
        return [(int(r[1]), int(round(r[2] * 10 ** decimals)), int(round(r[3] * 10 ** decimals))) for r in rows]

    lookup = dict(zip(key(project_tracks.obs), project_tracks.obs[:, 0].astype(np.int64)))
    obs = tracks.obs
    first = np.full(tracks.n_tracks, -1, np.int64)
    first[obs[::-1, 0].astype(np.int64)] = np.arange(len(obs))[::-1]
    return np.array([lookup.get(k, -1) for k in key(obs[first])], np.int64)


def _incremental_on_tracks(tracks: Tracks, n: int, vfs, size, fov_deg, options: SequenceOptions,
                           failure: EstimationError, notes: list[str], reporter: Reporter,
                           executor: Executor | None) -> SequenceResult | None:
    """The incremental structure on the pairs' matches that a project's own ``tracks`` give (nothing detected or
    matched again), after the pairwise structure on them failed with ``failure``; None when it fails too. A project
    that ``reconstruct`` made holds the incremental structure's tracks, whose consecutive pairs are weak links of a
    chain (the 15 fisheye2 images: pair (0, 1) 45 tracked matches, 23 within the threshold, not more than chance),
    while any pair can start the incremental one. Appends the note saying so to ``notes``."""
    from core.pipeline.multi_view.incremental import reconstruct_incremental

    try:
        result = reconstruct_incremental(_pair_matches(None, tracks, n), n, vfs, size, fov_deg, options, reporter,
                                         default_executor() if executor is None else executor)
    except EstimationError:
        return None
    notes.append(f"the pairwise structure on the project's tracks failed ({failure}): the incremental one was run "
                 f"on them instead")
    return result


#: the initial pairs an incremental reconstruction of matched images is started from, the best-supported first,
#: while it stops with images it cannot register, before the pairwise structure runs instead: every later step
#: follows the initial pair's lens, so a start the other images do not take up is as likely a wrong lens as weak
#: images, and the pairwise structure after it may take up the same lens. Measured (docs/generalisation.md,
#: session 17): fisheye2 13, 14, 15, 6 at seed 1 stopped from pair (2, 3) (images 0 and 1 not registered) and the
#: pairwise structure ran to a lens 3.9 / 4.8 deg off OCamCalib, rotations 11 / 22 deg off the board's, with a good
#: verdict; started again from the next pair, (0, 2), it registered every image: 0.76 / 1.68 deg, rotations
#: 1.5 / 2.7 deg, doubtful (θ's standard deviation). The start after that, pair (1, 2), gave 4.4 / 6.9 deg: one restart
INCREMENTAL_STARTS = 2


def _incremental_with_restarts(matches: dict, n: int, vfs, size, fov_deg, options: SequenceOptions, notes: list[str],
                               reporter: Reporter, executor: Executor | None, stops: list | None = None
                               ) -> tuple[SequenceResult | None, str | None]:
    """(result, why it stopped) of :func:`core.pipeline.multi_view.incremental.reconstruct_incremental` on the
    ``matches`` of the ``n`` images, started again from the next best-supported pair while it stops with images it
    cannot register, up to INCREMENTAL_STARTS starts: the first that registers every image, said in ``notes``, and
    None; or None and the first start's reason (with the later starts' appended) when none does or one fails
    otherwise (no pair calibrates, the adjustment). ``stops``: an empty list the IncrementalError of each start that
    stopped is appended to (:func:`_incremental_structure` takes them up)."""
    from core.pipeline.multi_view.incremental import IncrementalError, reconstruct_incremental

    stops: list[IncrementalError] = [] if stops is None else stops
    for _ in range(INCREMENTAL_STARTS):
        try:
            result = reconstruct_incremental(matches, n, vfs, size, fov_deg, options, reporter,
                                             default_executor() if executor is None else executor,
                                             not_initial=[e.initial_pair for e in stops if e.initial_pair])
        except IncrementalError as exc:
            stops.append(exc)
            continue
        except EstimationError as exc:
            return None, "; ".join([str(e) for e in stops] + [f"started again: {exc}" if stops else str(exc)])
        if stops:
            notes.append("the incremental reconstruction from pair " + ", then from pair ".join(
                f"{e.initial_pair} stopped ({e})" for e in stops) + ": started again from the next "
                "best-supported pair, it registered every image")
        return result, None
    first, *later = stops
    return None, "; ".join([str(first)] + [f"started again from pair {e.initial_pair}: {e}" for e in later])


def _incremental_structure(matches: dict, features, n: int, vfs, size, fov_deg, options: SequenceOptions,
                           notes: list[str], reporter: Reporter, executor: Executor | None
                           ) -> tuple[SequenceResult | None, dict, str | None]:
    """(result, the matches it was made from, why it stopped) of :func:`_incremental_with_restarts`; with
    ``SequenceOptions.rematch`` (off by default), when every start stopped with images it cannot register, then the
    guided re-match (:func:`core.pipeline.multi_view.rematch.reconstruct_after_rematch`; ``features``: one set per
    image, those of ``matches``) from the start that posed the most images by the points they see (the initial pair
    and the absolute registrations before any from a pair's own E), the first of those: its success
    said in ``notes``, its failure appended to the reason."""
    stops: list = []
    result, stopped = _incremental_with_restarts(matches, n, vfs, size, fov_deg, options, notes, reporter, executor,
                                                 stops)
    if result is not None or not options.rematch or len(stops) < INCREMENTAL_STARTS:
        return result, matches, stopped
    from core.pipeline.multi_view.incremental import IncrementalError
    from core.pipeline.multi_view.rematch import reconstruct_after_rematch

    # the start that posed the most images by the points they see (max keeps the first of equals)
    most = max(stops, key=lambda e: len(e.points_cams_from_world))
    try:
        result, used = reconstruct_after_rematch(most, matches, features, n, vfs, size, fov_deg, options, reporter,
                                                 default_executor() if executor is None else executor)
    except IncrementalError as exc:
        return None, matches, f"{stopped}; matched again from the start from pair {most.initial_pair}: {exc}"
    notes.append(f"the incremental reconstruction stopped ({stopped}): the pairs matched again with the calibrated "
                 f"camera of the start from pair {most.initial_pair}, it registered every image")
    return result, used, None


def both_structures_failed(incremental: str, pairwise: str) -> str:
    """The message of a reconstruction whose incremental structure stopped (``incremental``: its reason, e.g. the
    images it could not register) and whose pairwise fallback then failed (``pairwise``: its reason, e.g. the
    weak link of its chain): both, the first first (the pairwise chain only runs because of it)."""
    return (f"the incremental reconstruction stopped: {incremental}; the pairwise one run instead failed too: "
            f"{pairwise}")


def reconstruct_project(project: Project, options: SequenceOptions | None = None,
                        reporter: Reporter = NULL_REPORTER, executor: Executor | None = None,
                        pair_options: PairSelectionOptions = PairSelectionOptions(),
                        cache: "ImageCache | None" = None, reposition: bool = False) -> tuple[SequenceResult, Project]:
    """Reconstruct the project's images (at least 2): of images matched here, by ``options.structure`` (the default
    "incremental": :func:`core.pipeline.multi_view.incremental.reconstruct_incremental`, falling back to the
    pairwise one with a warning), else pairwise autocalibration, parameter averaging, chaining and a global bundle
    adjustment with shared intrinsics (Mičušík–Pajdla §4.1.3).

    The project's own tracks are used when they link its images, else every pair is matched. Returns
    (result, the updated project, not yet saved: :func:`core.io.project.save_project`). The result
    (:class:`~core.pipeline.multi_view.sequence.SequenceResult`) holds the camera, n poses cam_from_world
    (world = camera 0, first baseline 1), points3d (P, 3) in that world and rms_reprojection_px; the
    project gets the calibration, the reconstruction (poses (n, 3, 4), points) and the log. The images' own
    view-field detections, feature detection and pair matching run as tasks on ``executor`` (None: :func:`core.parallel.default_executor`); the pairs
    matched are those of :func:`pairs_to_match` with ``pair_options``, recorded in the step
    :data:`core.pipeline.multi_view.view_graph.VIEW_GRAPH_STEP` with the pairs the sequence chained. With ``cache``
    (:class:`core.io.image_cache.ImageCache`, e.g. of the project's folder) the images' own view-field detections and
    features are taken from it where it holds them for the same pixels and options, and stored there otherwise; what
    went wrong with it (a damaged entry, a folder that cannot be written) is in the result's warnings. With
    ``reposition``, poses that the pairs' own motions contradict get their centres re-estimated from those motions
    and adjusted again, kept when the pose check then passes (:func:`_repositioned`, said in a warning; off by
    default: on the zoo's circle inside at 480 px it left directions 15 deg off and passed, docs/autocal_synthetic.md).
    Before that, always: a group of images that the pairs across it place better when moved rigidly is moved and
    adjusted again (:func:`_realigned`, said in a warning), or named in the not-trustworthy reason.
    """
    n = len(project.images)
    if n < 2:
        raise InputError(f"project {project.folder}: a reconstruction needs at least 2 images, it has {n}")
    options = options or SequenceOptions()
    if options.camera == "auto" and project.camera_type in ("fisheye", "paracatadioptric", "hyperbolic"):
        options = replace(options, camera=project.camera_type)
    images = [_read(project.image_path(k)) for k in range(n)]
    digests = None
    if cache is not None:
        from core.io.image_cache import image_digest

        digests = [image_digest(im) for im in images]
    given = all(info.view_field is not None for info in project.images)
    vfs, notes, lens = _view_fields(project, images, reporter, cache, digests, executor)
    guessed = lens is not None and lens.refine_centre and not given
    if guessed:    # no boundary in view: the image centre is a guess the views must correct
        options = replace(options, refine_centre=True,
                          centre_prior_px=options.centre_prior_px or GUESSED_CENTRE_STD_FRACTION * vfs[0].r_max)
    order = list(range(n))
    unlinked = _unlinked(project.points, n) if len(project.points) > 0 else []
    own_tracks = len(project.points) > 0 and not unlinked
    set_aside = project.points if unlinked else None
    if set_aside is not None:
        a, b = unlinked[0]
        notes.append(f"the project's {set_aside.n_tracks} tracks do not link images {a} and {b}: every pair was "
                     f"matched here instead; they are kept in the project beside the new tracks")
    features = selection = pairs = matches = None
    size = project.images[0].size
    # a project's own tracks take the pairwise structure (the walkthrough's and the app's tracks follow the images'
    # chain); the incremental one runs on them when that fails (:func:`_incremental_on_tracks`)
    incremental = options.structure == "incremental" and not own_tracks
    densified = options.densify and not incremental
    structure_reporter = SubReporter(reporter, 0.2 if not own_tracks else 0.0, 0.8 if densified else 1.0)
    result = None
    stopped = None     # why the incremental reconstruction stopped, when it did
    if own_tracks:
        pairs = _pairs_from_tracks(project.points, n)
    else:
        features = detect_all(images, vfs, SubReporter(reporter, 0.0, 0.05), executor, cache, digests)
        selection = pairs_to_match(n, features, pair_options)
        reporter.update(0.05, selection.summary())
        matches = match_all_pairs(images, vfs, n, SubReporter(reporter, 0.05, 0.2), features=features,
                                  selection=selection, executor=executor)
    if matches is not None and incremental:
        result, matches, stopped = _incremental_structure(matches, features, n, vfs, size, project.fov_deg, options,
                                                          notes, structure_reporter, executor)
        if result is None:     # e.g. images it cannot register, or no pair that calibrates
            notes.append(f"the incremental reconstruction stopped ({stopped}): the pairwise one was run instead")
            densified = options.densify
    if matches is not None and result is None:
        order, pairs, order_notes = _match_pairs(matches, vfs, n)
        notes += order_notes
    if result is None:
        try:
            result = reconstruct_sequence(pairs, n, [vfs[k] for k in order], size, project.fov_deg, options,
                                          structure_reporter)
        except EstimationError as exc:
            if own_tracks and options.structure == "incremental":
                result = _incremental_on_tracks(project.points, n, vfs, size, project.fov_deg, options, exc, notes,
                                                structure_reporter, executor)
            if result is None:
                message = str(exc) if order == list(range(n)) else _relabel(str(exc), order)
                doubts = _view_field_reasons(vfs[0], lens, given)
                if doubts:     # a failure the view field explains says so
                    message += "; " + not_trustworthy(doubts).reasons[0]
                if stopped is not None:     # the first failure is the one to fix: say both
                    message = both_structures_failed(stopped, message)
                if message == str(exc):
                    raise
                raise EstimationError(message) from exc
        result = to_image_order(result, order)
    if densified:
        from core.pipeline.multi_view.densify import ALL_TRACKS, adjust_over_tracks, densify

        final = SubReporter(reporter, 0.8, 1.0)
        result = (adjust_over_tracks(result, project.points, options, ALL_TRACKS, reporter=final) if own_tracks
                  else densify(result, features, options, reporter=final, pairs=selection.keys))
    if guessed:
        notes = [_no_boundary_note(notes[0], result, project.fov_deg, options)] + notes[1:]
    t_poses = time.perf_counter()
    pair_matches = _pair_matches(matches, project.points if own_tracks else None, n)
    check_executor = default_executor() if executor is None else executor
    motions = _own_motions(result, pair_matches, options, check_executor, SubReporter(reporter, 0.99, 1.0))
    poses_verdict = _poses_reason(result, pair_matches, options, motions=motions)
    realigned, doubt = _realigned(result, motions, features, None if selection is None else selection.keys,
                                  pair_matches, options, check_executor, SubReporter(reporter, 0.99, 1.0))
    if realigned is not None:
        result, poses_verdict, motions, note = realigned
        result = replace(result, warnings=result.warnings + (note,))
    elif doubt is not None:     # the pose check's own reason first, where it has one
        poses_verdict = Verdict(DOUBTFUL, ((poses_verdict.reasons[0] + "; " + doubt) if poses_verdict.status != GOOD
                                           else (doubt + "; " + poses_verdict.reasons[0]),))
    if poses_verdict.status != GOOD and features is not None and reposition:
        found = _repositioned(result, motions, features, selection.keys, pair_matches, options, check_executor,
                              SubReporter(reporter, 0.99, 1.0))
        if found is not None:
            result, poses_verdict, note = found
            result = replace(result, warnings=result.warnings + (note,))
    t_theta = time.perf_counter()
    covariances = _final_covariances(result)
    theta_std = _theta_deviation(result, covariances)
    theta_step = (_theta_deviation_step(result, theta_std, time.perf_counter() - t_theta),)
    trust, doubts = _trust(result, lens, given, poses_verdict, options.min_scale_tracks, theta_std, covariances)
    # recorded beside the view field's and the view graph's records, before the reconstruction's own steps (whose
    # last one stays the last adjustment)
    poses_step = (({"name": POSES_STEP, "model": result.camera.model.name, "inliers": 0,
                    "seconds": time.perf_counter() - t_poses, "message": poses_verdict.reasons[0]},)
                  if poses_verdict.reasons else ())
    view_field_step = () if lens is None else ({
        "name": "view field (all images)", "model": result.camera.model.name, "inliers": 0, "seconds": 0.0,
        "message": notes[0] if guessed else ("given in the project" if given else lens.message),
        "source": "given" if given else lens.source},)
    if selection is not None:
        from core.pipeline.multi_view.view_graph import view_graph_step

        chained = None if pairs is None else [(order[a], order[b]) for a, b, _ in pairs]
        view_field_step += (view_graph_step(selection, result.camera.model.name, chained),)
    cache_notes = () if cache is None else tuple(cache.warnings)
    result = replace(result, warnings=cache_notes + tuple(notes) + result.warnings + tuple(doubts),
                     steps=view_field_step + poses_step + theta_step + result.steps,
                     verdict=combine(result.verdict, trust))
    colours = _colours(images, result.tracks, result.point_track_ids)
    if own_tracks:
        track_ids = _project_ids(project.points, result.tracks)[result.point_track_ids]
        points, point_inlier = project.points, project.point_inlier
    else:
        track_ids = result.point_track_ids.astype(np.int64)
        points, point_inlier = result.tracks, result.observation_inlier
        if set_aside is not None:
            points, point_inlier = _beside(points, point_inlier, set_aside, project.point_inlier)
    rec = Reconstruction(cams_from_world=result.poses, pose_valid=np.ones(n, bool),
                         points3d=np.asarray(result.points3d, float),
                         point_colors=colours, point_track_ids=track_ids)
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    log = [StepRecord(s["name"], s["model"], int(s["inliers"]), float(s["seconds"]), s.get("message", ""), stamp,
                      {k: float(v) for k, v in s.get("params", {}).items()}) for s in result.steps]
    log += [StepRecord("warning", result.camera.model.name, 0, 0.0, w, stamp) for w in result.warnings]
    vf_images = tuple(replace(im, view_field=cam.view_field if im.view_field is None else im.view_field)
                      for im, cam in zip(project.images, result.cameras))
    # the many-view calibration (central cameras only) replaces the pair's: a noncentral rig compared with that
    # one no longer describes the project's camera
    updated = replace(project, images=vf_images, calibration=result.camera, noncentral=None, points=points,
                      point_inlier=point_inlier, reconstruction=rec, log=project.log + tuple(log),
                      inlier_step=project.inlier_step if own_tracks else "",   # new tracks: flags of no step
                      camera_type=result.camera.model.family
                      if result.camera.model.family in ("fisheye", "paracatadioptric", "hyperbolic")
                      else project.camera_type)
    return result, updated


def reconstruct_and_save(folder: str | Path, options: SequenceOptions | None = None,
                         reporter: Reporter = NULL_REPORTER) -> tuple[SequenceResult, Project]:
    """Load the project in ``folder``, reconstruct it and save it back (atomically per file)."""
    from core.io.project import load_project

    project = load_project(folder)
    result, updated = reconstruct_project(project, options, reporter)
    return result, save_project(updated, folder)
