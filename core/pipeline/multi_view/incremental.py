"""Incremental reconstruction of a set of images of one camera: calibrate once, register the rest by absolute
pose on rays (the structure of COLMAP's incremental mapper, with the paper's two-view autocalibration as its
initialisation; ``omnisfm reconstruct --structure incremental``).

1. the initial pair: the pair with the most coherent matches (:func:`core.pipeline.multi_view.view_graph.coherent_counts`),
   autocalibrated by the two-view hierarchy (:mod:`core.pipeline.two_view.autocalibrate`, Mičušík–Pajdla §4.2);
   when it fails, the next pairs by count;
2. every other matched pair is verified with that camera, one task per pair (:mod:`core.parallel`): RANSAC of
   the 8-point algorithm on rays (eq. 10, the residual eq. 11;
   :class:`core.robust.estimators.essential_on_rays.EssentialOnRaysEstimator`), its inliers linked into tracks
   (:func:`core.pipeline.multi_view.tracks.build_tracks`);
3. the tracks of the initial pair are triangulated (midpoint on rays); then, repeatedly, the image that sees the
   most triangulated tracks is registered by P3P / RANSAC on its rays against those points
   (:class:`core.robust.estimators.absolute_pose_on_rays.AbsolutePoseOnRaysEstimator`); when no image has enough
   points for that, an image is registered from its verified pair with a registered image (:func:`_pose_from_pair`:
   the relative pose of E on the pair's rays, the baseline length from the few points it sees). Only the tracks the
   new image sees are triangulated (those with two registered views, again those with a point): the map
   (:class:`_MapState`) is updated for the affected tracks only, so a step costs what the new image sees, not what
   the map holds (COLMAP's incremental mapper);
4. the adjustments of :class:`BundleSchedule` (COLMAP's rule: a global one with the shared intrinsics free,
   :func:`core.pipeline.multi_view.sequence.global_bundle`, when the map has grown by a ratio, else a local one of the
   new image and its neighbours, :func:`local_bundle`; then every track is triangulated again from its poses); by
   default (:data:`DEFAULT_SCHEDULE`, measured there against COLMAP's own numbers) a global one of 5 iterations at
   each doubling of the registered images and no local one, and a last one over all images.

The result is a :class:`core.pipeline.multi_view.sequence.SequenceResult` in the images' own order, the world
frame that of image 0 with the baseline of images 0 and 1 of length 1, like the pairwise path's.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from core.cameras.angle_scale import match_scales
from core.cameras.base import Camera
from core.errors import EstimationError, InputError
from core.geometry.errors import GeometryError
from core.geometry.essential import essential_8point, pose_from_essential
from core.geometry.rotations import skew
from core.geometry.transforms import Rigid3
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.bundle import BundleError, BundleOptions, BundleProblem, bundle_adjust, projectable_observations
from core.parallel import Executor, SerialExecutor
from core.pipeline.multi_view.averaging import average_cameras
from core.pipeline.multi_view.sequence import (SEQUENCE_POINT_ITERATIONS, PairSummary, SequenceOptions,
                                               SequenceResult, _two_view_with_retries, cameras_of,
                                               gate_record, global_bundle, refiltered_bundle, sequence_verdict, step_record,
                                               triangulate_tracks)
from core.pipeline.multi_view.tracks import build_tracks
from core.pipeline.multi_view.view_graph import coherent_counts
from core.pipeline.two_view.context import TwoViewResult
from core.robust.estimators.absolute_pose_on_rays import AbsolutePoseOnRaysEstimator
from core.robust.estimators.essential_on_rays import EssentialOnRaysEstimator
from core.robust.ransac import RansacOptions, ransac
from core.scene.tracks import Tracks
from core.viewfield.precalibration import ViewField

#: fewest coherent matches of a pair that is verified and linked into tracks
MIN_PAIR_SUPPORT = 16
#: fewest RANSAC inliers of a verified pair, and of a registered image (points seen)
MIN_PAIR_INLIERS = 16
MIN_REGISTRATION_INLIERS = 12
#: initial pairs tried, best coherent count first, before the reconstruction fails
INITIAL_PAIR_TRIALS = 3
#: the initial pair's translation sign is voted by the inliers whose rays meet at over this many inlier thresholds
#: (:func:`_initial_pose`; the threshold is about 3 sigma of one ray, so 9 sigma of the parallax noise)
CHEIRALITY_PARALLAX_THRESHOLDS = 3.0


@dataclass(frozen=True)
class BundleSchedule:
    """When the incremental mapper adjusts, after COLMAP's ``IncrementalPipelineOptions`` (its ``ba_*`` options).

    After each registration either a global adjustment with the shared lens free
    (:func:`core.pipeline.multi_view.sequence.global_bundle`, ``intermediate_iterations``), when the registered images
    reached ``global_images_ratio`` times, or the triangulated points ``global_points_ratio`` times, those of the last
    global one (``ba_global_images_ratio``, ``ba_global_points_ratio``; :meth:`global_due`), or else a local one
    (:func:`local_bundle`, ``IterativeLocalRefinement``): the new image and the ``local_images`` - 1 registered images
    sharing the most points with it free (:func:`local_images`, ``ba_local_num_images``), the points they see, the
    other images that see those points held, the lens held (COLMAP holds a camera shared with images outside the
    local set), at most ``local_iterations`` (``ba_local_max_num_iterations``) of the robust loss, no squared refit;
    ``local_images`` 0: none. The last global adjustment, over all images, runs ``SequenceOptions.max_iterations``.
    ``global_points_ratio`` inf: the images alone decide (2.0 and inf with no local adjustment: the schedule before
    issue 17, 2 intermediate adjustments at 4 and 8 of the 15 fisheye2 images).
    """

    local_images: int = 6
    local_iterations: int = 25
    global_images_ratio: float = 1.1
    global_points_ratio: float = 1.1
    intermediate_iterations: int = 15

    def __post_init__(self) -> None:
        for name, lo in (("local_images", 0), ("local_iterations", 1), ("intermediate_iterations", 1)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                raise InputError(f"{name} must be an integer >= {lo}, got {v!r}")
        if self.local_images == 1:
            raise InputError("local_images must be 0 (no local adjustment) or at least 2 (the new image and a neighbour)")
        for name in ("global_images_ratio", "global_points_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 1.0):
                raise InputError(f"{name} must be a number > 1 (inf: never), got {v!r}")

    def global_due(self, n_images: int, n_points: int, last_images: int, last_points: int) -> bool:
        """True when ``n_images`` registered images or ``n_points`` triangulated points have grown by their ratio
        since the last global adjustment (``last_images``, ``last_points``; 11 images after 10 have grown by 1.1,
        although 1.1 * 10 is 11.000000000000002 in floating point)."""
        slack = 1e-9
        return (n_images >= self.global_images_ratio * last_images - slack
                or n_points >= self.global_points_ratio * last_points - slack)


#: COLMAP's own numbers (IncrementalPipelineOptions' defaults), measured against the others in :data:`DEFAULT_SCHEDULE`
COLMAP_SCHEDULE = BundleSchedule()
#: the schedule before issue 17: a global adjustment at each doubling of the registered images (15 intermediate
#: iterations), nothing between; with 1.5 instead of 2.0 the 15 fisheye2 images (seed 1, no lines) had 4 intermediate
#: adjustments (at 3, 5, 8, 12) instead of 2, 124 instead of 106 CPU s in all, θ error 0.080 / 0.483 instead of
#: 0.079 / 0.472 deg
DOUBLING_SCHEDULE = BundleSchedule(local_images=0, global_images_ratio=2.0, global_points_ratio=math.inf)
#: the schedule of :func:`reconstruct_incremental`: the doubling one with 5 intermediate iterations instead of 15
#: (COLMAP's "fewer iterations while growing, a full adjustment at the end"). On the matches of the 15 fisheye2 images
#: (``omnisfm reconstruct --no-lines --jobs 1``, seeds 1 / 2 / 3; CPU s of :func:`reconstruct_incremental`, of it the
#: adjustments; θ error median / max in deg against OCamCalib as bench/colmap_side_by_side.py measures it):
#:
#: ====================================  ====================  ===============================================
#: schedule                              CPU s (adjustments)    θ error, seeds 1 / 2 / 3
#: ====================================  ====================  ===============================================
#: doubling, 15 iterations (before)      38.7 (27.2) seed 1     0.079/0.471, 0.349/0.547, 0.324/0.525
#: doubling, 5 iterations (this)         23.5 (15.7) seed 1     0.159/0.371, 0.315/0.513, 0.317/0.518
#: COLMAP's (local 6 images, 1.1, 1.1)   91.0 (83.3) seed 1     0.084/0.527
#: COLMAP's with 5 global iterations     45.4 (36.0) seed 1     0.182/0.396
#: doubling and local adjustments        65.1 (54.6) seed 1     0.085/0.545
#: local adjustments only                55.2 (44.8) seed 1     0.149/0.668
#: ====================================  ====================  ===============================================
#:
#: Our adjustments cost about the same per iteration whatever their size (0.1 s for a local one of 6 images, 0.15 s
#: for the global one of 15), so COLMAP's many small ones cost more than they save, and a local one with the lens
#: held leaves the lens of the initial pair in the poses (the max error grows). The last adjustment is most of what
#: remains: about 115 iterations, of them 98 in four squared-loss refits on the inliers (``refit_on_inliers`` runs its 3
#: rounds and one more, the inlier set not yet stable), whatever the schedule before it. Most of those were points with
#: almost parallel inlier rays crawling towards infinity; since the refits of the final adjustment stop at a tenth of a
#: standard deviation (:data:`core.pipeline.multi_view.sequence.SEQUENCE_REFIT_STD_TOL`) it takes 33-72 iterations
#: (seeds 0-2).
DEFAULT_SCHEDULE = replace(DOUBLING_SCHEDULE, intermediate_iterations=5)
#: RANSAC draws of a pair's verification and of a registration (inlier ratios are high: these are generous)
PAIR_RANSAC_ITERATIONS = 300
REGISTRATION_RANSAC_ITERATIONS = 500
#: candidate baseline lengths tried (one per triangulated point, evenly picked) by the registration of an image from
#: a verified pair when too few points register it by absolute pose
MAX_SCALE_CANDIDATES = 200


class IncrementalError(EstimationError):
    """The incremental reconstruction could not register every image (the message names them); ``initial_pair``:
    the (i, j) it had started from; ``cameras``: the calibrated camera of each image where it stopped,
    ``cams_from_world``: the poses of the images it had registered ({image: Rigid3}); ``by_points``: (cameras,
    cams_from_world) as they were before the first image registered from a pair's relative pose (the initial pair
    and the images posed by absolute pose on their points; default: those where it stopped, none was), the poses a
    caller can match the pairs again with (:mod:`core.pipeline.multi_view.rematch`): an image registered from a pair's
    own E takes that E's errors (the zoo's hyperbolic mirror at 480 px: rotations 22-31 deg off), and every later
    adjustment spreads them."""

    def __init__(self, message: str, initial_pair: tuple[int, int] | None = None, cameras: Sequence[Camera] = (),
                 cams_from_world: dict | None = None,
                 by_points: tuple[Sequence[Camera], dict] | None = None) -> None:
        super().__init__(message)
        self.initial_pair = initial_pair
        self.cameras = tuple(cameras)
        self.cams_from_world = dict(cams_from_world or {})
        cameras_then, poses_then = by_points if by_points is not None else (self.cameras, self.cams_from_world)
        self.points_cameras = tuple(cameras_then)
        self.points_cams_from_world = dict(poses_then)


def registration_threshold_rad(camera: Camera, two_view) -> float:
    """The inlier threshold (rad) of an image's registration and of a pair's verification with the calibrated
    ``camera``: ``two_view.steps.inlier_sigmas`` times ``two_view.sigma_px`` (a TwoViewOptions) in pixels, converted
    by the mean angle per pixel to the rim (θ(r_max) / r_max)."""
    return two_view.steps.inlier_sigmas * two_view.sigma_px / (camera.r_max / float(camera.theta_of_r(
        np.array([camera.r_max]))[0]))


def _pair_inliers(arguments: tuple[Camera, Camera, np.ndarray, float, float, int]) -> np.ndarray | None:
    """(N,) inlier mask of the tentative matches (N, 4) of one pair under the calibrated cameras (RANSAC of E on
    rays; threshold ``threshold_sigmas`` sigma_px in pixels, converted by the median angle per pixel), or None
    when fewer than MIN_PAIR_INLIERS agree. ``arguments``: (camera_i, camera_j, xy, threshold_sigmas, sigma_px,
    seed), one entry of the executor's table (a task of :func:`reconstruct_incremental`)."""
    camera_i, camera_j, xy, threshold_sigmas, sigma_px, seed = arguments
    rays_i, rays_j = camera_i.pixels_to_rays(xy[:, :2]), camera_j.pixels_to_rays(xy[:, 2:])
    threshold = threshold_sigmas * sigma_px * float(np.median(match_scales(camera_i, camera_j, xy)))
    found = ransac(EssentialOnRaysEstimator(rays_i, rays_j), len(xy),
                   RansacOptions(threshold=threshold, max_iterations=PAIR_RANSAC_ITERATIONS, seed=seed))
    if not found.found or found.n_inliers < MIN_PAIR_INLIERS:
        return None
    return found.inlier_mask


def _initial_pose(first: TwoViewResult, camera_i: Camera, camera_j: Camera, min_parallax_rad: float) -> Rigid3:
    """cam_j_from_cam_i of the initial pair: the two-view result's (R, t) with the sign of t decided by the
    cheirality of its inliers whose rays meet at over ``min_parallax_rad``
    (:func:`core.geometry.essential.pose_from_essential`). The two-view run counts every inlier, and the depth
    sign of a point of lower parallax is the noise's: of a pair close to a pure rotation (a turntable's neighbours,
    0.5 deg median parallax) its -t won 257 to 216, where the 63 inliers above 1 deg chose t 60 to 3."""
    xy = first.matches[first.inlier_mask]
    rays_i, rays_j = camera_i.pixels_to_rays(xy[:, :2]), camera_j.pixels_to_rays(xy[:, 2:])
    try:
        R, t, _ = pose_from_essential(skew(first.t) @ first.R, rays_i, rays_j, min_parallax_rad)
    except GeometryError:
        return Rigid3(first.R, first.t)
    return Rigid3(R, t)


def _pose_from_pair(camera_k: Camera, camera_j: Camera, pose_j: Rigid3, xy_jk: np.ndarray, pixels_k: np.ndarray,
                    points: np.ndarray, threshold_rad: float, min_points: int) -> tuple[Rigid3, int] | None:
    """The pose cam_from_world of image k from the verified matches (N, 4) [xj, yj, xk, yk] of a registered image
    j (pose ``pose_j``): the relative pose cam_k_from_cam_j (R, t̂) of E by the 8-point algorithm on their rays
    (eq. 10; t̂ by cheirality; the adjustments that follow refine it), and the one unknown left, the length s of the baseline, from the triangulated
    points (P, 3) that k sees at ``pixels_k`` (P, 2): per point the s that puts it on k's ray, their median over
    the points in front. Returns (pose, points within ``threshold_rad`` of their rays), or None when fewer than
    ``min_points`` agree."""
    rays_j, rays_k = camera_j.pixels_to_rays(xy_jk[:, :2]), camera_k.pixels_to_rays(xy_jk[:, 2:])
    try:
        R, t, _ = pose_from_essential(essential_8point(rays_j, rays_k), rays_j, rays_k)
    except GeometryError:
        return None
    m = camera_k.pixels_to_rays(pixels_k)
    a = (points @ pose_j.R.T + pose_j.t) @ R.T              # the points in k's frame, before the baseline s t̂
    mt, ma = np.cross(m, t), np.cross(m, a)
    s_point = -np.einsum("ij,ij->i", mt, ma) / np.maximum(np.einsum("ij,ij->i", mt, mt), 1e-300)
    candidates = s_point[np.unique(np.linspace(0, len(s_point) - 1, min(len(s_point), MAX_SCALE_CANDIDATES)
                                               ).astype(np.int64))]
    X = a[:, None, :] + candidates[None, :, None] * t                                  # (P, C, 3) per candidate s
    ok = np.einsum("pci,pi->pc", X, m) > 0
    angle = np.arccos(np.clip(np.einsum("pci,pi->pc", X, m) / np.maximum(np.linalg.norm(X, axis=2), 1e-300),
                              -1.0, 1.0))
    support = (ok & (angle <= threshold_rad)).sum(axis=0)                              # per candidate s
    best = int(np.argmax(support))
    if support[best] < min_points:
        return None
    agree = ok[:, best] & (angle[:, best] <= threshold_rad)
    s = float(np.median(s_point[agree]))
    pose = Rigid3(R @ pose_j.R, R @ pose_j.t + s * t)
    return pose, int(agree.sum())


def _registered_subset(tracks: Tracks, registered: Sequence[int]) -> tuple[Tracks, np.ndarray, np.ndarray]:
    """The observations of ``tracks`` in the images ``registered``, with the image column renumbered to positions
    in ``registered`` and the track ids to 0..T'-1; also the rows of ``tracks.obs`` they are (M,) and the
    original id of each new track id (T',)."""
    position = np.full(int(tracks.obs[:, 1].max()) + 1, -1, np.int64)
    position[np.asarray(registered, np.int64)] = np.arange(len(registered))
    rows = np.flatnonzero(position[tracks.image_column] >= 0)
    obs = tracks.obs[rows].copy()
    obs[:, 1] = position[obs[:, 1].astype(np.int64)]
    old_ids, obs[:, 0] = np.unique(obs[:, 0].astype(np.int64), return_inverse=True)
    return Tracks(obs), rows, old_ids


def _to_world_of(poses: dict[int, Rigid3], points: np.ndarray, first: int, second: int
                 ) -> tuple[dict[int, Rigid3], np.ndarray]:
    """Poses and points (P, 3) re-expressed in the frame of camera ``first``, scaled so that the centre of
    ``second`` lies at distance 1 (a similarity; the reprojections do not change)."""
    ref = poses[first]
    scale = 1.0 / max(float(np.linalg.norm(poses[second].center - ref.center)), 1e-300)
    out = {}
    for k, pose in poses.items():
        R = pose.R @ ref.R.T
        out[k] = Rigid3(R, scale * (pose.t - R @ ref.t))
    return out, scale * (points @ ref.R.T + ref.t)


def local_images(state: "_MapState", k: int, n_local: int) -> list[int]:
    """Image k and the (at most) ``n_local`` - 1 other registered images that see the most of the triangulated
    tracks k sees (ties: the lower image index), best first: the free images of a local adjustment (COLMAP's
    ``FindLocalBundle``, without its triangulation-angle tie-break)."""
    tracks_k = np.unique(state.track_of[state.rows_with_point(k)])
    rows = state.registered_rows_of_tracks(tracks_k)
    shared = np.bincount(state.image_of[rows], minlength=len(state.registered))
    shared[k] = 0
    ranked = np.argsort(-shared, kind="stable")
    return [int(k)] + [int(v) for v in ranked[:n_local - 1] if shared[v] > 0]


def local_bundle(state: "_MapState", free: Sequence[int], poses: dict[int, Rigid3], cams: Sequence[Camera],
                 options: SequenceOptions, schedule: BundleSchedule) -> dict | None:
    """Adjust the poses of the images ``free`` and the triangulated points they see, the other registered images that
    see those points held and the lens held (:class:`BundleSchedule`; Cauchy loss of the global adjustments, no
    squared refit). ``poses`` and the map's points are updated in place; a point left with fewer than two inlier
    observations loses its point. Returns the step's record, or None when there is nothing to adjust (no point, or
    an adjustment that fails: the map is then left as it was)."""
    t0 = time.perf_counter()
    ids = np.unique(np.concatenate([state.track_of[state.rows_with_point(v)] for v in free]))
    rows = state.registered_rows_of_tracks(ids)
    image = state.image_of[rows]
    held = [int(v) for v in np.unique(image) if v not in set(free)]
    views = held + list(free)                       # held first: with one held, it is also the gauge's pose 0
    index = np.full(len(state.registered), -1, np.int64)
    index[views] = np.arange(len(views))
    point = np.searchsorted(ids, state.track_of[rows])
    obs = np.column_stack([index[image], point, state.obs[rows, 2:]])
    problem = BundleProblem([cams[v] for v in views], [poses[v] for v in views], state.points[ids], obs)
    ok = projectable_observations(problem)
    ok &= np.bincount(point[ok], minlength=len(ids))[point] >= 2
    if ok.sum() < 8:
        return None
    used, point_used = np.unique(point[ok], return_inverse=True)
    problem = BundleProblem(problem.cameras, problem.poses, state.points[ids[used]],
                            np.column_stack([obs[ok, :1], point_used, obs[ok, 2:]]))
    ba_options = BundleOptions(loss="cauchy", loss_scale_px=options.loss_scale_sigmas * options.two_view.sigma_px,
                               freeze_intrinsics=("all",), held_poses=tuple(range(len(held))),
                               max_iterations=schedule.local_iterations, pose_std=False, refit_inliers=False,
                               point_iterations=SEQUENCE_POINT_ITERATIONS)
    try:
        ba = bundle_adjust(problem, ba_options)
    except (BundleError, GeometryError, np.linalg.LinAlgError):
        return None
    poses.update({v: ba.poses[len(held) + a] for a, v in enumerate(free)})
    inliers_per_point = np.bincount(point_used[ba.inlier_mask], minlength=len(used))
    state.update_points(ids[used], ba.points3d, inliers_per_point >= 2)
    return {"name": f"local bundle adjustment (images {', '.join(map(str, free))}; {len(held)} held)",
            "model": cams[0].model.name, "inliers": int(ba.inlier_mask.sum()), "seconds": time.perf_counter() - t0,
            "points3d": int(len(used)), "iterations": int(ba.iterations)}


def reconstruct_incremental(matches: dict[tuple[int, int], np.ndarray], n_images: int,
                            view_fields: Sequence[ViewField], image_size, fov_deg: float | None = None,
                            options: SequenceOptions | None = None,
                            reporter: Reporter = NULL_REPORTER, executor: Executor | None = None,
                            schedule: BundleSchedule | None = None,
                            not_initial: Sequence[tuple[int, int]] = (),
                            register_from_pairs: bool = True) -> SequenceResult:
    """Reconstruct ``n_images`` images of one camera from the tentative matches of image pairs
    {(i, j): (M, 4) [xi, yi, xj, yj]} (i < j; outliers allowed), one view field per image, image_size (W, H)
    (module docstring). The initial pair's lens ladder (one task per rung,
    :func:`core.pipeline.two_view.lens_choice.ladder_candidates`) and the pairs' verifications (step 2) are tasks of
    ``executor`` (None: in this process; the result is the same on any executor, each task seeded alike); ``schedule``: when the adjustments run while the map
grows (:class:`BundleSchedule`; None: :data:`DEFAULT_SCHEDULE`); ``not_initial``: pairs (i, j) not to start from (those a
    reconstruction that stopped had started from); ``register_from_pairs``: an image too few points register by
    absolute pose is registered from a verified pair's relative pose (:func:`_pose_from_pair`); False: it is not,
    every image is posed from the points it sees or the reconstruction stops (the run after a guided re-match,
    :mod:`core.pipeline.multi_view.rematch`). Raises IncrementalError (with the initial pair) when an image
    cannot be registered and EstimationError when no initial pair can be calibrated or the global adjustment fails."""
    t_start = time.perf_counter()
    options = options or SequenceOptions()
    schedule = schedule or DEFAULT_SCHEDULE
    n = int(n_images)
    vfs = tuple(view_fields)
    if len(vfs) != n or n < 2:
        raise InputError(f"an incremental reconstruction needs n_images >= 2 and one view field per image, got "
                         f"{n} images and {len(vfs)} view fields")
    tv = replace(options.two_view, seed=int(options.seed))
    steps: list[dict] = []
    warnings: list[str] = []

    # 1. the initial pair: the best coherent count that calibrates
    S = coherent_counts(matches, list(vfs))
    iu = np.triu_indices(n, 1)
    ranked = sorted(((int(S[i, j]), int(i), int(j)) for i, j in zip(*iu) if (i, j) in matches), reverse=True)
    skipped = {(min(i, j), max(i, j)) for i, j in not_initial}
    ranked = [(s, i, j) for s, i, j in ranked if s >= MIN_PAIR_SUPPORT and (i, j) not in skipped]
    if not ranked:
        besides = f" besides the pairs {sorted(skipped)} started from before" if skipped else ""
        raise EstimationError(f"no image pair has {MIN_PAIR_SUPPORT} coherent matches{besides}: nothing to start from")
    errors = []
    for s, i0, j0 in ranked[:INITIAL_PAIR_TRIALS]:
        reporter.check_cancelled()
        reporter.update(0.0, f"initial pair ({i0}, {j0}) ({s} coherent matches): two-view autocalibration")
        try:
            first = _two_view_with_retries(matches[(i0, j0)], image_size, vfs[i0], vfs[j0], fov_deg, options.camera,
                                           tv, options.pair_retries, SubReporter(reporter, 0.0, 0.4), executor)
            break
        except (EstimationError, InputError) as exc:
            errors.append(f"pair ({i0}, {j0}): {exc}")     # "pair (i, j)": the app names it by its images
    else:
        raise EstimationError("no initial pair could be calibrated: " + "; ".join(errors))
    if errors:
        warnings.append("initial pairs that failed before (" + f"{i0}, {j0}" + "): " + "; ".join(errors))
    if first.choice:
        steps.append({"name": "model selection (GRIC, initial pair)", "model": first.camera.model.name,
                      "inliers": int(first.inlier_mask.sum()), "seconds": 0.0, "message": first.choice})
    steps.append(step_record(f"pair ({i0}, {j0}) two-view autocalibration (initial pair)", first.camera,
                             int(first.inlier_mask.sum()), first.seconds,
                             rms_reprojection_px=float(first.rms_reprojection_px), pair=[i0, j0]))
    cams = [Camera(first.camera.model, first.camera.params, vf) for vf in vfs]
    threshold_rad = registration_threshold_rad(cams[0], tv)
    initial_pose = _initial_pose(first, cams[i0], cams[j0], CHEIRALITY_PARALLAX_THRESHOLDS * threshold_rad)
    if initial_pose.t @ first.t < 0:
        steps[-1]["message"] = (f"the translation's sign decided again by the inliers whose rays meet at over "
                                f"{math.degrees(CHEIRALITY_PARALLAX_THRESHOLDS * threshold_rad):.2f} deg: -t")

    # 2. every other pair verified with the camera (one task per pair on the executor), tracks
    t0 = time.perf_counter()
    reporter.update(0.4, "verifying the pairs with the calibrated camera")
    pairs = [((i, j), np.asarray(xy, float).reshape(-1, 4)) for (i, j), xy in sorted(matches.items())
             if (i, j) == (i0, j0) or S[i, j] >= MIN_PAIR_SUPPORT]
    others = [(key, xy) for key, xy in pairs if key != (i0, j0)]
    found_masks = (SerialExecutor() if executor is None else executor).map(
        _pair_inliers, [(k,) for k in range(len(others))],
        [(cams[i], cams[j], xy, tv.steps.inlier_sigmas, tv.sigma_px, int(options.seed)) for (i, j), xy in others],
        SubReporter(reporter, 0.4, 0.45), "pairs verified with the camera")
    mask_of = dict(zip([key for key, _ in others], found_masks))
    mask_of[(i0, j0)] = first.inlier_mask
    linked, masks = [], []
    for (i, j), xy in pairs:
        if mask_of[(i, j)] is not None:
            linked.append((i, j, xy))
            masks.append(mask_of[(i, j)])
    verified = {(i, j): xy[mask] for (i, j, xy), mask in zip(linked, masks)}
    pair_tracks = build_tracks(linked, n, masks=masks)
    tracks = pair_tracks.tracks
    steps.append({**step_record("pairs verified with the camera (8-point on rays), tracks", cams[0],
                                int(tracks.n_tracks), time.perf_counter() - t0),
                  "pairs": len(linked), "conflicting_tracks": pair_tracks.n_conflicting})

    # 3. registration by absolute pose, triangulation of the new image's tracks, global adjustments
    t0 = time.perf_counter()
    poses: dict[int, Rigid3] = {i0: Rigid3.identity(), j0: initial_pose}
    order = [i0, j0]
    state = _MapState(tracks, n)
    state.register(i0)
    state.register(j0)
    state.triangulate(state.tracks_of_image(j0), poses, cams, options.min_parallax_deg)
    last_images, last_points = 2, int(state.has_point.sum())
    by_points = None          # (cameras, poses) before the first registration from a pair's relative pose
    while len(order) < n:
        reporter.check_cancelled()
        seen = np.where(state.registered, -1, state.seen)
        failures, chosen, pose_by_pair = [], None, None
        for k in np.argsort(-seen, kind="stable")[:n - len(order)]:   # the best seen first, then the next
            k = int(k)
            if seen[k] < MIN_REGISTRATION_INLIERS:
                failures.append(f"the others see {int(seen[k])} or fewer")
                break
            rows = state.rows_with_point(k)
            rays = cams[k].pixels_to_rays(tracks.obs[rows, 2:])
            found = ransac(AbsolutePoseOnRaysEstimator(rays, state.points[state.track_of[rows]]), len(rows),
                           RansacOptions(threshold=threshold_rad, seed=int(options.seed),
                                         max_iterations=REGISTRATION_RANSAC_ITERATIONS))
            if found.found and found.n_inliers >= MIN_REGISTRATION_INLIERS:
                chosen = k
                break
            failures.append(f"image {k}: {found.n_inliers if found.found else 0} of its {len(rows)} triangulated "
                            f"points agree with one pose")
        if chosen is None and not register_from_pairs:
            failures.append("no image is registered from a pair's relative pose in this run")
        elif chosen is None:      # too few points for an absolute pose: the relative pose of a verified pair
            for k in np.argsort(-seen, kind="stable")[:n - len(order)]:
                k = int(k)
                if seen[k] < options.min_scale_tracks:
                    break
                shared = [(int(verified[key].shape[0]), v, key) for v in order
                          for key in ((min(v, k), max(v, k)),) if key in verified]
                if not shared:
                    continue
                _, j, key = max(shared)
                xy = verified[key] if key[0] == j else verified[key][:, [2, 3, 0, 1]]
                rows = state.rows_with_point(k)
                by_pair = _pose_from_pair(cams[k], cams[j], poses[j], xy, tracks.obs[rows, 2:],
                                          state.points[state.track_of[rows]], threshold_rad, options.min_scale_tracks)
                if by_pair is not None:
                    chosen, (pose_by_pair, n_agree) = k, by_pair
                    break
                failures.append(f"image {k}: the relative pose of pair {key} puts fewer than "
                                f"{options.min_scale_tracks} of its {len(rows)} triangulated points on their rays")
        if chosen is None:
            left = [v for v in range(n) if v not in poses]
            raise IncrementalError(f"images {left} cannot be registered (each needs {MIN_REGISTRATION_INLIERS} "
                                   f"triangulated points that agree with one pose; " + "; ".join(failures) + ")",
                                   initial_pair=(i0, j0), cameras=cams, cams_from_world=poses, by_points=by_points)
        k = chosen
        if pose_by_pair is None:
            poses[k], n_agree, how = Rigid3(*found.model), int(found.n_inliers), "P3P on rays, RANSAC"
        else:
            if by_points is None:
                by_points = (tuple(cams), dict(poses))
            poses[k], how = pose_by_pair, f"relative pose of pair {key} on rays, scale from its points"
        order.append(k)
        state.register(k)
        n_new = state.triangulate(state.tracks_of_image(k), poses, cams, options.min_parallax_deg)
        reporter.update(0.45 + 0.4 * len(order) / n, f"image {k} registered ({n_agree} of {len(rows)} "
                                                     f"points, {how}), {len(order)} of {n}")
        steps.append({"name": f"image {k} registered ({how})", "model": cams[0].model.name,
                      "inliers": n_agree, "seconds": float(found.seconds) if pose_by_pair is None else 0.0,
                      "points": int(len(rows)), "new_points": int(n_new)})
        if len(order) == n:
            continue                                # the last global adjustment follows
        if schedule.global_due(len(order), int(state.has_point.sum()), last_images, last_points):
            t_ba = time.perf_counter()
            sub, _, old_ids = _registered_subset(tracks, order)
            # the squared refits run to their cost tolerance as before: capped at intermediate_iterations, the
            # noise rule saves little here, but it moves the registrations that follow (15 fisheye2 images, seed 2:
            # theta error 0.315/0.513 -> 0.367/0.564 deg with it, the final adjustment alone on either start neutral);
            # so does the measured noise model (SequenceOptions.noise_model): the assumed one here, as the rule's
            ba = global_bundle([cams[v] for v in order], [poses[v] for v in order], sub,
                               replace(options, max_iterations=schedule.intermediate_iterations,
                                       noise_model="assumed"), NULL_REPORTER, refit_std_tol=0.0)[0]
            cams = _cameras_after(ba, cams)
            poses.update({v: ba.poses[a] for a, v in enumerate(order)})
            state.triangulate(old_ids, poses, cams, options.min_parallax_deg)     # every track, from the new poses
            last_images, last_points = len(order), int(state.has_point.sum())
            steps.append({**step_record(f"intermediate global bundle adjustment ({len(order)} images)", cams[0],
                                        int(ba.inlier_mask.sum()), time.perf_counter() - t_ba),
                          "points3d": int(len(ba.points3d)), "iterations": int(ba.iterations), **gate_record(ba)})
        elif schedule.local_images:
            record = local_bundle(state, local_images(state, k, schedule.local_images), poses, cams, options,
                                  schedule)
            if record is not None:
                steps.append(record)
    steps.append({"name": "registration of every image (absolute pose on rays)", "model": cams[0].model.name,
                  "inliers": int(n), "seconds": time.perf_counter() - t0})

    # 4. the last global adjustment, in the frame of image 0
    t0 = time.perf_counter()
    reporter.update(0.85, "global bundle adjustment")
    poses, _ = _to_world_of(poses, np.zeros((0, 3)), 0, 1)
    everything = list(range(n))
    sub, _, _ = _registered_subset(tracks, everything)
    ba, keep_ids, ba_rows = global_bundle([cams[k] for k in everything], [poses[k] for k in everything], sub, options,
                                          SubReporter(reporter, 0.85, 0.95))
    steps.append({**step_record("global bundle adjustment", ba.cameras[0], int(ba.inlier_mask.sum()),
                                time.perf_counter() - t0),
                  "rms_reprojection_px": float(ba.rms_px), "points3d": int(len(keep_ids)),
                  "iterations": int(ba.iterations), "termination": ba.termination, **gate_record(ba)})
    ba, keep_ids, _, points3d, inlier, readjusted = refiltered_bundle(ba, keep_ids, ba_rows, sub, options, warnings,
                                                                      SubReporter(reporter, 0.95, 1.0))
    steps.extend(readjusted)
    cams = list(cameras_of(ba, [c.view_field for c in cams]))
    final_poses = list(ba.poses)
    # the similarity of the adjustment keeps image 0's frame only up to the gauge: re-express once more
    pose_map, points3d = _to_world_of(dict(enumerate(final_poses)), points3d, 0, 1)
    final_poses = [pose_map[k] for k in range(n)]
    avg = average_cameras([first.camera], [int(first.inlier_mask.sum())], vfs[0], options.n_mad)
    rms = float(ba.rms_px)
    reporter.update(1.0, f"done: {n} views, {len(points3d)} points, RMS {rms:.3f} px")
    return SequenceResult(
        camera=cams[0], cameras=tuple(cams), averaged=avg, poses=tuple(final_poses), points3d=points3d,
        point_track_ids=keep_ids, tracks=sub, observation_inlier=inlier, rms_reprojection_px=rms,
        pairs=(PairSummary(i0, j0, matches[(i0, j0)], first, None),), closed=False, gaps={},
        trajectories={"bundle": np.array([q.center for q in final_poses])}, steps=tuple(steps),
        warnings=tuple(warnings), seconds=time.perf_counter() - t_start, structure="incremental",
        verdict=sequence_verdict({(i0, j0): first}, None, {
            (i, j): _median_parallax_deg(cams[i], cams[j], final_poses[i], final_poses[j], xy)
            for (i, j), xy in verified.items()}))


def _median_parallax_deg(camera_i: Camera, camera_j: Camera, pose_i: Rigid3, pose_j: Rigid3, xy: np.ndarray
                         ) -> float:
    """The median angle (deg) between the world rays of the matches (N, 4) [xi, yi, xj, yj] of images i and j
    (poses cam_from_world): the parallax of the pair's inliers under the final reconstruction, what the two-view
    runs of the pairwise structure report per pair."""
    world_i = camera_i.pixels_to_rays(xy[:, :2]) @ pose_i.R
    world_j = camera_j.pixels_to_rays(xy[:, 2:]) @ pose_j.R
    return float(np.degrees(np.median(np.arccos(np.clip(np.einsum("ij,ij->i", world_i, world_j), -1.0, 1.0)))))


class _MapState:
    """The map of the registration: which images are registered, which tracks have a point (and where), and per
    image how many of its observations see a point (the next image's score). Every update touches the rows of the
    affected tracks or images only, found through per-track and per-image indexes of ``tracks.obs`` (M, 4), so a
    step costs what the new image sees, not what the map holds."""

    def __init__(self, tracks: Tracks, n_images: int) -> None:
        self.obs = tracks.obs
        self.track_of, self.image_of = tracks.track_column, tracks.image_column
        T = int(self.track_of.max()) + 1 if len(self.obs) else 0
        self.by_track = np.argsort(self.track_of, kind="stable")
        self.track_start = np.searchsorted(self.track_of[self.by_track], np.arange(T + 1))
        self.by_image = np.argsort(self.image_of, kind="stable")
        self.image_start = np.searchsorted(self.image_of[self.by_image], np.arange(n_images + 1))
        self.registered = np.zeros(n_images, bool)
        self.points = np.zeros((T, 3))
        self.has_point = np.zeros(T, bool)
        self.registered_views = np.zeros(T, np.int64)        # per track: its observations in registered images
        self.seen = np.zeros(n_images, np.int64)             # per image: its observations of tracks with a point

    def rows_of_image(self, k: int) -> np.ndarray:
        return self.by_image[self.image_start[k]:self.image_start[k + 1]]

    def rows_of_tracks(self, ids: np.ndarray) -> np.ndarray:
        """(R,) the rows of ``obs`` of the tracks ``ids`` (distinct), in registered and other images."""
        first, last = self.track_start[ids], self.track_start[ids + 1]
        length = last - first
        offset = np.repeat(first - np.concatenate([[0], np.cumsum(length)[:-1]]), length)
        return self.by_track[np.arange(int(length.sum())) + offset]

    def registered_rows_of_tracks(self, ids: np.ndarray) -> np.ndarray:
        rows = self.rows_of_tracks(ids)
        return rows[self.registered[self.image_of[rows]]]

    def tracks_of_image(self, k: int) -> np.ndarray:
        return self.track_of[self.rows_of_image(k)]

    def rows_with_point(self, k: int) -> np.ndarray:
        """(R,) the rows of image k's observations whose track has a point."""
        rows = self.rows_of_image(k)
        return rows[self.has_point[self.track_of[rows]]]

    def register(self, k: int) -> None:
        self.registered[k] = True
        self.registered_views[self.tracks_of_image(k)] += 1      # one observation per image and track

    def update_points(self, ids: np.ndarray, points: np.ndarray, keep: np.ndarray) -> None:
        """The tracks ``ids`` (distinct) get the points (len(ids), 3) where ``keep``, and lose theirs elsewhere."""
        ids, keep = np.asarray(ids, np.int64), np.asarray(keep, bool)
        self.points[ids[keep]] = points[keep]
        changed = ids[self.has_point[ids] != keep]
        if len(changed):
            rows = self.rows_of_tracks(changed)
            sign = np.where(self.has_point[self.track_of[rows]], -1, 1)
            self.seen += np.bincount(self.image_of[rows], weights=sign, minlength=len(self.seen)).astype(np.int64)
            self.has_point[changed] = ~self.has_point[changed]

    def triangulate(self, ids: np.ndarray, poses: dict[int, Rigid3], cams: Sequence[Camera],
                    min_parallax_deg: float) -> int:
        """Triangulate the tracks ``ids`` that have two registered views, again for those with a point (midpoint on
        the rays of all their registered views, :func:`core.pipeline.multi_view.sequence.triangulate_tracks`; a
        track whose point is no longer in front of its views or without parallax loses it); returns how many got
        a point that had none."""
        ids = np.unique(ids)
        ids = ids[self.registered_views[ids] >= 2]
        if not len(ids):
            return 0
        before = int(self.has_point[ids].sum())
        rows = self.registered_rows_of_tracks(ids)
        obs = self.obs[rows].copy()
        obs[:, 0] = np.searchsorted(ids, self.track_of[rows])
        pose_list = [poses.get(v) for v in range(len(self.registered))]
        points, valid = triangulate_tracks(Tracks(obs), pose_list, cams, min_parallax_deg)
        self.update_points(ids, points, valid)
        return int(valid.sum()) - before


def _cameras_after(ba, cams: Sequence[Camera]) -> list[Camera]:
    """Every image's camera with the adjusted lens parameters (its own view field)."""
    lens = ba.cameras[0]
    return [Camera(lens.model, lens.params, c.view_field) for c in cams]
