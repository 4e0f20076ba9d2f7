"""Matching again once calibrated: the pairs of an incremental reconstruction that stopped, guided by its camera.

The tentative matches of :func:`core.pipeline.multi_view.sequence_project.match_all_pairs` come from Lowe's ratio
test over every feature of the other image (ratio 0.9), before any geometry is known. Where the images are small
(the zoo's hyperbolic mirror at 480 px: about 1300 features per image, 27 % of the tentative matches within 2 deg of
their epipolar plane) most pairs keep too few right matches, the tracks rarely reach a third image, and the
incremental reconstruction (:func:`core.pipeline.multi_view.incremental.reconstruct_incremental`) stops with images
that see too few triangulated points. By then the lens is calibrated from the strongest pair, and the geometry
it knows restricts the candidates of a feature to a band about its epipolar curve on the sphere (the residual
sqrt of eq. (11), Mičušík–Pajdla), where the ratio test can be relaxed: COLMAP's guided matching. From the poses
the stopped reconstruction had found by the points they see (``IncrementalError.by_points``: the initial pair and
the images registered by absolute pose, before any from a pair's own E), :func:`rematch_pairs`:

1. each pair of posed images is matched along the epipolar curves of its relative pose, E = [t]x R (eq. 10;
   :func:`core.features.guided.match_with_pose`);
2. an image not posed is registered by absolute pose on its rays (P3P in RANSAC,
   :class:`core.robust.estimators.absolute_pose_on_rays.AbsolutePoseOnRaysEstimator`) against the points of the
   posed pairs' guided matches (tracks triangulated from the poses), over its tentative matches to their
   observations (:func:`register_by_points`), and its pairs with posed images are matched as in 1; again while
   images get posed;
3. the pairs of an image still not posed are matched along an E of their own on the calibrated rays
   (:func:`core.features.guided.match_two_views`), for their matches only: such an E may be wrong (on the mirror at
   480 px two of them gathered coherent wrong matches, their rotations 35-43 deg off, session 17), so no pose is
   taken from it.

Each pair keeps the inliers of its guided E where they are more than its tentative matches within the same
threshold of that E (and at least a verified pair's MIN_PAIR_INLIERS), else its tentative matches. The incremental
reconstruction then runs again on them (:func:`reconstruct_after_rematch`) with every image posed from the points it
sees (no registration from a pair's relative pose: ``register_from_pairs=False``), and again after one more re-match
while it registers more images before it stops. It runs only with ``SequenceOptions.rematch`` (off by default: its
docstring has the numbers) and only where every start of the incremental structure stopped
(:func:`core.pipeline.multi_view.sequence_project.reconstruct_project`): a set whose images all register never pays
for it.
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
from core.pipeline.multi_view.incremental import (MIN_PAIR_INLIERS, MIN_REGISTRATION_INLIERS, IncrementalError,
                                                  reconstruct_incremental, registration_threshold_rad)
from core.pipeline.multi_view.posed_matching import has_baseline
from core.pipeline.multi_view.sequence import SequenceOptions, SequenceResult, triangulate_tracks
from core.pipeline.multi_view.tracks import build_tracks
from core.robust.estimators.absolute_pose_on_rays import AbsolutePoseOnRaysEstimator
from core.robust.ransac import RansacOptions, ransac
from core.scene.project import Reconstruction
from core.viewfield.precalibration import ViewField

#: the step record of the re-match
REMATCH_STEP = "guided re-match of the pairs with the calibrated camera"


@dataclass(frozen=True)
class RematchOptions:
    """guided: of the guided matching of a pair (its thresholds are for a calibrated camera; the seed is the
    reconstruction's); max_rounds: re-matches, each followed by the incremental reconstruction again, while it
    registers more images than before; register_unposed: images not posed are registered by absolute pose against the
    points of the posed pairs (:func:`register_by_points`) and their pairs matched along those poses (else only the
    pairs of posed images are matched again); unposed_pairs: the pairs of an image still not posed matched from an E
    on their calibrated rays, for their matches only (a first E guiding from as few inliers as a verified pair has,
    MIN_PAIR_INLIERS, instead of the 25 asked of the nominal camera's)."""

    guided: GuidedOptions = GuidedOptions(min_first_inliers=MIN_PAIR_INLIERS)
    max_rounds: int = 2
    register_unposed: bool = True
    unposed_pairs: bool = True

    def __post_init__(self) -> None:
        if self.max_rounds < 1:
            raise InputError(f"max_rounds must be >= 1, got {self.max_rounds!r}")


#: RANSAC draws of an image's absolute pose over its tentative matches to the points (about a quarter of them right
#: on the mirror at 480 px: 1 - (1 - 0.25^3)^2000 of finding an all-right sample is 1 - 3e-14)
POINT_REGISTRATION_RANSAC_ITERATIONS = 2000


def _within(E: np.ndarray, xy: np.ndarray, camera_i: Camera, camera_j: Camera, threshold_rad: float) -> int:
    """How many matches xy (M, 4) lie within ``threshold_rad`` of the epipolar curves of E (sqrt of eq. 11)."""
    if len(xy) == 0:
        return 0
    residual = angular_error(E, camera_i.pixels_to_rays(xy[:, :2]), camera_j.pixels_to_rays(xy[:, 2:]))
    return int(np.count_nonzero(np.sqrt(residual) <= threshold_rad))


def _kept(found, tentative: np.ndarray, camera_i: Camera, camera_j: Camera, options: GuidedOptions
          ) -> np.ndarray | None:
    """The inliers (M, 4) of a guided matching ``found`` (a TwoViewMatches or None) where they are at least
    MIN_PAIR_INLIERS and more than the pair's ``tentative`` matches within the same threshold of its E, else None."""
    if found is None or not found.guided:
        return None
    own = int(found.inlier_mask.sum())
    if own >= MIN_PAIR_INLIERS and own > _within(found.E, tentative, camera_i, camera_j, options.final_threshold_rad):
        return found.matches.xy[found.inlier_mask]
    return None


def register_by_points(matches: dict[tuple[int, int], np.ndarray], guided: dict[tuple[int, int], np.ndarray],
                       cameras: Sequence[Camera], cams_from_world: dict[int, Rigid3], threshold_rad: float,
                       min_parallax_deg: float, seed: int) -> dict[int, tuple[Rigid3, int, int]]:
    """Absolute poses of the images not in ``cams_from_world`` ({image: Rigid3 cam_from_world}) from the points they
    see: the ``guided`` matches {(i, j): (M, 4)} of posed pairs linked into tracks and triangulated from the poses
    (midpoint on rays, ``min_parallax_deg``), then per image k its tentative ``matches`` {(i, j): (N, 4)} with posed
    images whose other side observes a point: P3P on k's rays in RANSAC (threshold ``threshold_rad``, the
    registration's of :func:`core.pipeline.multi_view.incremental.reconstruct_incremental`). Returns {k: (pose,
    inliers, correspondences)} of the images whose pose at least MIN_REGISTRATION_INLIERS correspondences agree
    with."""
    n = len(cameras)
    linked = [(i, j, xy) for (i, j), xy in sorted(guided.items()) if len(xy)]
    if not linked:
        return {}
    tracks = build_tracks(linked, n).tracks
    if tracks.n_tracks == 0:
        return {}
    points, valid = triangulate_tracks(tracks, [cams_from_world.get(v) for v in range(n)], cameras,
                                       min_parallax_deg)
    track_of = tracks.obs[:, 0].astype(np.int64)
    image_of = tracks.obs[:, 1].astype(np.int64)
    seen = valid[track_of]
    point_at = {(int(v), *np.round(xy, 2).tolist()): int(t)         # (image, x, y) -> its track's point
                for v, xy, t in zip(image_of[seen], tracks.obs[seen, 2:], track_of[seen])}
    out = {}
    for k in range(n):
        if k in cams_from_world:
            continue
        pixels, ids = [], []
        for (i, j), xy in matches.items():
            if k not in (i, j) or (j if i == k else i) not in cams_from_world:
                continue
            other = j if i == k else i
            own_xy, other_xy = (xy[:, :2], xy[:, 2:]) if i == k else (xy[:, 2:], xy[:, :2])
            for p, q in zip(own_xy, np.round(other_xy, 2)):
                t = point_at.get((other, float(q[0]), float(q[1])))
                if t is not None:
                    pixels.append(p)
                    ids.append(t)
        if len(ids) < MIN_REGISTRATION_INLIERS:
            continue
        rays = cameras[k].pixels_to_rays(np.array(pixels, float))
        found = ransac(AbsolutePoseOnRaysEstimator(rays, points[np.array(ids)]), len(ids),
                       RansacOptions(threshold=threshold_rad, seed=seed,
                                     max_iterations=POINT_REGISTRATION_RANSAC_ITERATIONS))
        if found.found and found.n_inliers >= MIN_REGISTRATION_INLIERS:
            out[k] = (Rigid3(*found.model), int(found.n_inliers), len(ids))
    return out


def rematch_pairs(features: Sequence[Features], matches: dict[tuple[int, int], np.ndarray],
                  cameras: Sequence[Camera], cams_from_world: dict[int, Rigid3],
                  options: GuidedOptions = GuidedOptions(), reporter: Reporter = NULL_REPORTER,
                  register_unposed: bool = True, threshold_rad: float | None = None, min_parallax_deg: float = 0.2,
                  unposed_pairs: bool = True) -> tuple[dict[tuple[int, int], np.ndarray], dict]:
    """The matches (M, 4) of each pair (i, j) of ``matches``, i < j, matched again with the calibrated ``cameras``
    (one per image) along the relative poses of ``cams_from_world`` ({image: Rigid3}, the images posed by the points
    they see) and, with ``register_unposed``, of the images :func:`register_by_points` poses (``threshold_rad``, its
    RANSAC threshold, required then; ``min_parallax_deg`` of its triangulation), again while it poses more; with
    ``unposed_pairs`` the pairs of an image still not posed from an E on their calibrated rays
    (:func:`core.features.guided.match_two_views`), matches only: the run after the re-match poses an image from the
    points it sees, never from a pair's E (module docstring). ``features``: one set per image, those the tentative
    matches came from. A pair keeps its tentative matches unless the inliers of its guided E are at least
    MIN_PAIR_INLIERS and more than the tentative matches within the same threshold of that E. Returns (the
    matches, statistics: pairs, pairs improved, matches before and after over all pairs, the images registered by
    points as [image, inliers, correspondences])."""
    n = len(cameras)
    if len(features) != n:
        raise InputError(f"{len(features)} feature sets for {n} cameras")
    if register_unposed and threshold_rad is None:
        raise InputError("registering the images not posed needs the registration's threshold_rad")
    poses = dict(cams_from_world)
    tentative = {key: np.asarray(xy, float).reshape(-1, 4) for key, xy in matches.items()}
    guided: dict[tuple[int, int], np.ndarray] = {}
    tried: set[tuple[int, int]] = set()
    registered: list[list[int]] = []       # [image, inliers, correspondences] of the images posed by points
    keys = sorted(matches)
    while True:
        for i, j in keys:
            reporter.check_cancelled()
            if (i, j) in tried or i not in poses or j not in poses:
                continue
            tried.add((i, j))
            rec = Reconstruction(tuple(poses.get(k, Rigid3.identity()) for k in range(n)),
                                 np.array([k in poses for k in range(n)]))
            if not has_baseline(rec, i, j):
                continue
            reporter.update(len(tried) / max(len(keys), 1), f"guided re-match of images {i} and {j} with the "
                                                            f"calibrated camera ({len(tried)} of {len(keys)} pairs)")
            pose = relative_pose(poses[i], poses[j])
            kept = _kept(match_with_pose((features[i], features[j]), cameras[i], (pose.R, pose.t), cameras[j],
                                         options), tentative[(i, j)], cameras[i], cameras[j], options)
            if kept is not None:
                guided[(i, j)] = kept
        if not register_unposed or len(poses) == n:
            break
        new = register_by_points(tentative, guided, cameras, poses, threshold_rad, min_parallax_deg, options.seed)
        if not new:
            break
        for k, (pose, inliers, total) in new.items():
            poses[k] = pose
            registered.append([int(k), inliers, total])
    for i, j in keys:          # an image still not posed: its pairs from their own E, to be posed by points later
        if unposed_pairs and (i not in poses or j not in poses):
            reporter.check_cancelled()
            kept = _kept(match_two_views(None, None, cameras[i].view_field, cameras[i], cameras[j].view_field,
                                         cameras[j], options, features=(features[i], features[j])),
                         tentative[(i, j)], cameras[i], cameras[j], options)
            if kept is not None:
                guided[(i, j)] = kept
    out = {key: guided.get(key, xy) for key, xy in tentative.items()}
    before = sum(len(xy) for xy in tentative.values())
    after = sum(len(xy) for xy in out.values())
    reporter.update(1.0, f"{len(guided)} of {len(keys)} pairs matched again along their epipolar curves")
    return out, {"pairs": len(keys), "improved_pairs": len(guided), "matches_before": before,
                 "matches_after": after, "registered_by_points": registered}


def reconstruct_after_rematch(stopped: IncrementalError, matches: dict[tuple[int, int], np.ndarray],
                              features: Sequence[Features], n_images: int, view_fields: Sequence[ViewField],
                              image_size, fov_deg: float | None, options: SequenceOptions,
                              reporter: Reporter = NULL_REPORTER, executor: Executor | None = None,
                              rematch: RematchOptions = RematchOptions()
                              ) -> tuple[SequenceResult, dict[tuple[int, int], np.ndarray]]:
    """After :func:`core.pipeline.multi_view.incremental.reconstruct_incremental` of the tentative ``matches``
    ``stopped`` with images it cannot register: the pairs matched again with its camera and the poses it found by
    the points they see (``stopped.points_cameras``, ``stopped.points_cams_from_world``), the images it had not
    posed registered by points where they can be (:func:`rematch_pairs`; ``features``: one set per image, those of
    the matches), and the reconstruction run again on them with every image posed from the points it sees
    (``register_from_pairs=False``), up to ``rematch.max_rounds`` times while each run registers more images than
    the one before. Returns (the result, with the step :data:`REMATCH_STEP` of each re-match, and the matches it
    was made from). Raises the IncrementalError of the run that registered the most images (its message saying the
    re-match and how far the last run came) when no run registers every image."""
    if not stopped.points_cameras:
        raise InputError("the incremental reconstruction that stopped holds no calibrated camera to match with")
    guided = replace(rematch.guided, seed=int(options.seed))
    records = []
    rounds = 0
    while True:
        t0 = time.perf_counter()
        cameras, posed = stopped.points_cameras, stopped.points_cams_from_world
        registered = len(posed)
        threshold_rad = registration_threshold_rad(cameras[0], options.two_view)
        matches, stats = rematch_pairs(features, matches, cameras, posed, guided, SubReporter(reporter, 0.0, 0.2),
                                       rematch.register_unposed, threshold_rad, options.min_parallax_deg,
                                       rematch.unposed_pairs)
        rounds += 1
        by_points = ", ".join(f"{k} ({a} of {b})" for k, a, b in stats["registered_by_points"]) or "none"
        records.append({"name": REMATCH_STEP, "model": cameras[0].model.name,
                        "inliers": int(stats["matches_after"]), "seconds": time.perf_counter() - t0,
                        "message": f"the incremental reconstruction stopped with {len(stopped.cams_from_world)} of "
                                   f"{n_images} images registered, {registered} of them by the points they see "
                                   f"({stopped}); images registered by absolute pose on their tentative matches to "
                                   f"the posed pairs' points (inliers of correspondences): {by_points}; "
                                   f"{stats['improved_pairs']} of {stats['pairs']} pairs matched again along their "
                                   f"epipolar curves: {stats['matches_before']} -> {stats['matches_after']} "
                                   f"matches", **stats})
        try:
            result = reconstruct_incremental(matches, n_images, view_fields, image_size, fov_deg, options,
                                             SubReporter(reporter, 0.2, 1.0), executor, register_from_pairs=False)
        except IncrementalError as exc:
            grew = len(exc.points_cams_from_world) > registered
            if not grew or rounds == rematch.max_rounds:
                best = exc if grew else stopped      # the run that registered the most images names what is left
                raise IncrementalError(f"{best} (the pairs matched again {rounds} time{'' if rounds == 1 else 's'} "
                                       f"with the calibrated camera; the last run registered "
                                       f"{len(exc.cams_from_world)} of {n_images} images)", exc.initial_pair,
                                       best.cameras, best.cams_from_world,
                                       (best.points_cameras, best.points_cams_from_world)) from exc
            stopped = exc
            continue
        return replace(result, steps=tuple(records) + result.steps), matches
