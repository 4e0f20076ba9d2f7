"""Matching again once calibrated: the pairs of an incremental reconstruction that stopped, guided by its camera.

The tentative matches of :func:`core.pipeline.multi_view.sequence_project.match_all_pairs` come from Lowe's ratio
test over every feature of the other image (ratio 0.9), before any geometry is known. Where the images are small
(the zoo's hyperbolic mirror at 480 px: about 1300 features per image, 27 % of the tentative matches within 2 deg of
their epipolar plane) most pairs keep too few right matches, the tracks rarely reach a third image, and the
incremental reconstruction (:func:`core.pipeline.multi_view.incremental.reconstruct_incremental`) stops with images
that see too few triangulated points. By then the lens is calibrated from the strongest pair, and the geometry
it knows restricts the candidates of a feature to a band about its epipolar curve on the sphere (the residual
sqrt of eq. (11), Mičušík–Pajdla), where the ratio test can be relaxed: COLMAP's guided matching. Per matched pair
(:func:`rematch_pairs`):

* both images posed: the relative pose of the reconstruction gives E = [t]x R (eq. 10), and the guided matching
  follows its curves (:func:`core.features.guided.match_with_pose`);
* else: E on the calibrated rays by RANSAC over the pair's tentative matches, then the guided matching along its
  curves (:func:`core.features.guided.match_two_views` with the calibrated camera).

Each pair keeps the inliers of its guided E where they are more than its tentative matches within the same
threshold of that E (and at least a verified pair's MIN_PAIR_INLIERS), else its tentative matches. The incremental reconstruction then runs again on them (:func:`reconstruct_after_rematch`), and
again after one more re-match while it registers more images before it stops. It runs only with
``SequenceOptions.rematch`` (off by default: its docstring has the numbers) and only where every start of the
incremental structure stopped (:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`): a set whose
images all register never pays for it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from core.cameras.base import Camera
from core.errors import InputError
from core.features.guided import GuidedOptions, match_two_views, match_with_pose
from core.features.points import Features
from core.geometry.essential import angular_error
from core.geometry.transforms import Rigid3, relative_pose
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.parallel import Executor
from core.pipeline.multi_view.incremental import MIN_PAIR_INLIERS, IncrementalError, reconstruct_incremental
from core.pipeline.multi_view.posed_matching import has_baseline
from core.pipeline.multi_view.sequence import SequenceOptions, SequenceResult
from core.scene.project import Reconstruction
from core.viewfield.precalibration import ViewField

#: the step record of the re-match
REMATCH_STEP = "guided re-match of the pairs with the calibrated camera"


@dataclass(frozen=True)
class RematchOptions:
    """guided: of the guided matching of a pair (its thresholds are for a calibrated camera; the seed is the
    reconstruction's; a first E of the calibrated rays guides with as few inliers as a verified pair has,
    MIN_PAIR_INLIERS, instead of the 25 asked of the nominal camera's); max_rounds: re-matches, each followed by
    the incremental reconstruction again, while it registers more images than before; unposed_pairs: also the
    pairs with an image not posed, from their own E on the calibrated rays (else only the pairs of posed images
    are matched again)."""

    guided: GuidedOptions = GuidedOptions(min_first_inliers=MIN_PAIR_INLIERS)
    max_rounds: int = 2
    unposed_pairs: bool = True

    def __post_init__(self) -> None:
        if self.max_rounds < 1:
            raise InputError(f"max_rounds must be >= 1, got {self.max_rounds!r}")


def _within(E: np.ndarray, xy: np.ndarray, camera_i: Camera, camera_j: Camera, threshold_rad: float) -> int:
    """How many matches xy (M, 4) lie within ``threshold_rad`` of the epipolar curves of E (sqrt of eq. 11)."""
    if len(xy) == 0:
        return 0
    residual = angular_error(E, camera_i.pixels_to_rays(xy[:, :2]), camera_j.pixels_to_rays(xy[:, 2:]))
    return int(np.count_nonzero(np.sqrt(residual) <= threshold_rad))


def rematch_pairs(features: Sequence[Features], matches: dict[tuple[int, int], np.ndarray],
                  cameras: Sequence[Camera], cams_from_world: dict[int, Rigid3],
                  options: GuidedOptions = GuidedOptions(), reporter: Reporter = NULL_REPORTER,
                  unposed_pairs: bool = True) -> tuple[dict[tuple[int, int], np.ndarray], dict]:
    """The matches (M, 4) of each pair (i, j) of ``matches``, i < j, matched again with the calibrated ``cameras``
    (one per image) and, where both images are posed apart (``cams_from_world``, {image: Rigid3}), their relative
    pose (module docstring). ``features``: one set per image, those the tentative matches came from. A pair keeps
    its tentative matches unless the inliers of its guided E are at least MIN_PAIR_INLIERS and more than the
    tentative matches within the same threshold of that E. Returns
    (the matches, statistics: pairs re-matched, pairs improved, matches before and after over all pairs)."""
    n = len(cameras)
    if len(features) != n:
        raise InputError(f"{len(features)} feature sets for {n} cameras")
    poses = [cams_from_world.get(k, Rigid3.identity()) for k in range(n)]
    rec = Reconstruction(tuple(poses), np.array([k in cams_from_world for k in range(n)]))
    out: dict[tuple[int, int], np.ndarray] = {}
    improved = before = after = 0
    keys = sorted(matches)
    for rank, (i, j) in enumerate(keys):
        reporter.check_cancelled()
        reporter.update(rank / max(len(keys), 1), f"guided re-match of images {i} and {j} with the calibrated "
                                                  f"camera ({rank + 1} of {len(keys)} pairs)")
        tentative = np.asarray(matches[(i, j)], float).reshape(-1, 4)
        out[(i, j)] = tentative
        if has_baseline(rec, i, j):
            pose = relative_pose(poses[i], poses[j])
            found = match_with_pose((features[i], features[j]), cameras[i], (pose.R, pose.t), cameras[j], options)
        elif unposed_pairs:
            found = match_two_views(None, None, cameras[i].view_field, cameras[i], cameras[j].view_field, cameras[j],
                                    options, features=(features[i], features[j]))
        else:
            found = None
        if found is not None and found.guided:
            own = int(found.inlier_mask.sum())
            if own >= MIN_PAIR_INLIERS and own > _within(found.E, tentative, cameras[i], cameras[j],
                                                         options.final_threshold_rad):
                out[(i, j)] = found.matches.xy[found.inlier_mask]
                improved += 1
        before += len(tentative)
        after += len(out[(i, j)])
    reporter.update(1.0, f"{improved} of {len(keys)} pairs matched again along their epipolar curves")
    return out, {"pairs": len(keys), "improved_pairs": improved, "matches_before": before, "matches_after": after}


def reconstruct_after_rematch(stopped: IncrementalError, matches: dict[tuple[int, int], np.ndarray],
                              features: Sequence[Features], n_images: int, view_fields: Sequence[ViewField],
                              image_size, fov_deg: float | None, options: SequenceOptions,
                              reporter: Reporter = NULL_REPORTER, executor: Executor | None = None,
                              rematch: RematchOptions = RematchOptions()
                              ) -> tuple[SequenceResult, dict[tuple[int, int], np.ndarray]]:
    """After :func:`core.pipeline.multi_view.incremental.reconstruct_incremental` of the tentative ``matches``
    ``stopped`` with images it cannot register: the pairs matched again with its camera and poses
    (:func:`rematch_pairs`; ``features``: one set per image, those of the matches) and the reconstruction run again
    on them, up to ``rematch.max_rounds`` times while each run registers more images than the one before. Returns
    (the result, with the step :data:`REMATCH_STEP` of each re-match, and the matches it was made from). Raises
    the IncrementalError of the run that registered the most images (its message saying the re-match and how far
    the last run came) when no run registers every image."""
    if not stopped.cameras:
        raise InputError("the incremental reconstruction that stopped holds no calibrated camera to match with")
    guided = replace(rematch.guided, seed=int(options.seed))
    records = []
    rounds = 0
    while True:
        t0 = time.perf_counter()
        registered = len(stopped.cams_from_world)
        matches, stats = rematch_pairs(features, matches, stopped.cameras, stopped.cams_from_world, guided,
                                       SubReporter(reporter, 0.0, 0.2), rematch.unposed_pairs)
        rounds += 1
        records.append({"name": REMATCH_STEP, "model": stopped.cameras[0].model.name,
                        "inliers": int(stats["matches_after"]), "seconds": time.perf_counter() - t0,
                        "message": f"the incremental reconstruction stopped with {registered} of {n_images} images "
                                   f"registered ({stopped}); {stats['improved_pairs']} of {stats['pairs']} pairs "
                                   f"matched again along their epipolar curves: {stats['matches_before']} -> "
                                   f"{stats['matches_after']} matches", **stats})
        try:
            result = reconstruct_incremental(matches, n_images, view_fields, image_size, fov_deg, options,
                                             SubReporter(reporter, 0.2, 1.0), executor)
        except IncrementalError as exc:
            grew = len(exc.cams_from_world) > registered
            if not grew or rounds == rematch.max_rounds:
                best = exc if grew else stopped      # the run that registered the most images names what is left
                raise IncrementalError(f"{best} (the pairs matched again {rounds} time{'' if rounds == 1 else 's'} "
                                       f"with the calibrated camera; the last run registered "
                                       f"{len(exc.cams_from_world)} of {n_images} images)", exc.initial_pair,
                                       best.cameras, best.cams_from_world) from exc
            stopped = exc
            continue
        return replace(result, steps=tuple(records) + result.steps), matches
