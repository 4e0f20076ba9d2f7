"""Many-view sequences (Mičušík–Pajdla §4.1.3 / §4.2.3, the circle sequences of Figs. 9 and 11):
``omnisfm reconstruct``.

1. every given pair (i, j) is autocalibrated with the two-view pipeline (:mod:`core.pipeline.two_view.autocalibrate`);
   with ``camera="auto"`` the family is chosen by GRIC on the first pair and used for all pairs;
2. the pairs' model parameters are averaged (:mod:`core.pipeline.multi_view.averaging`: one model, robust mean, spread);
3. each pair's relative pose is recomputed with the averaged camera (8-point on rays on its inliers, then
   pose refinement; :func:`core.pipeline.multi_view.chaining.pose_with_camera`);
4. tracks are built from the inliers of all pairs (:mod:`core.pipeline.multi_view.tracks`); the poses of the consecutive
   pairs (k, k+1) are chained with scales from the tracks seen in three consecutive views
   (:func:`core.pipeline.multi_view.chaining.relative_scale`);
5. one global bundle adjustment over all views with shared intrinsics (:mod:`core.optim.bundle`, Cauchy
   loss, the view-field centre fixed; with ``refine_centre`` free, with a prior about the view field each
   adjustment starts from of the detection's systematic uncertainty,
   :func:`core.viewfield.joint.centre_std_px`);
6. the lens model chosen again from all views (:func:`core.pipeline.multi_view.lens_choice.choose_lens_model`:
   every rung of the fish-eye ladder adjusted over every view's inlier observations, the lowest BIC among those
   whose added coefficients are determined); when another rung wins, the final global adjustment is run again
   with it (its fixed coefficients held at 0, ``SequenceResult.lens_frozen``).

Closed sequences (the pair (n-1, 0) is given): the chain is unrolled as views 0..n with view n = image 0
again, and the end-point gap |C_n - C_0| is reported three times: chaining the pairs' own estimates
("pairwise"), chaining the poses recomputed with the averaged camera ("averaged"), and after the global
bundle adjustment of the unrolled chain ("bundle"), each also relative to the path length. The final
reconstruction then closes the loop: a second bundle adjustment with the tracks joined through image 0,
started from the unrolled one.

Every sequence needs the pairs (k, k+1) for k = 0..n-2 (in either order); other pairs only add tracks.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.errors import EstimationError, InputError
from core.geometry.errors import GeometryError
from core.geometry.transforms import Rigid3
from core.geometry.triangulation import triangulate_midpoint_n
from core.scene.tracks import Tracks
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.bundle import (NOISE_MODELS, BundleError, BundleOptions, BundleProblem, BundleResult, CentrePrior,
                               bundle_adjust, projectable_observations)
from core.pipeline.multi_view import STRUCTURES
from core.pipeline.multi_view.averaging import AveragedCamera, average_cameras
from core.pipeline.multi_view.lens_choice import choose_lens_model
from core.scene.project import Reconstruction
from core.pipeline.multi_view.chaining import (ChainingError, Gap, PairPose, chain_poses, end_point_gap, pose_with_camera,
                                    relative_scale)
from core.pipeline.two_view.degeneracy import LOW_PARALLAX_DEG, near_rotation_warning
from core.pipeline.verdict import DOUBTFUL, FAILED, GOOD, IMAGES_FAILURE, Verdict, combine, loop_gap
from core.pipeline.two_view.hierarchy import CAMERA_CHOICES
from core.pipeline.multi_view.tracks import PairTracks, build_tracks
from core.pipeline.two_view.autocalibrate import TwoViewOptions, TwoViewResult, autocalibrate_two_view
from core.viewfield.precalibration import ViewField


#: points-only LM iterations after each step of the global adjustments (``BundleOptions.point_iterations``): the
#: low-parallax points of a real sequence otherwise hold the damping up and the adjustment crawls (15 real
#: fish-eye views: 333 iterations without, see bench/fisheye2_sequence.py)
SEQUENCE_POINT_ITERATIONS = 3
#: the global adjustments' squared-loss refits on the inliers stop once a step moves every estimate by less than this
#: many of its standard deviations (``BundleOptions.refit_std_tol``, :func:`core.optim.bundle.refit_on_inliers`). The
#: final adjustment of the 15 fisheye2 images (issue 17, seeds 0 / 1 / 2, the pipeline's own start): 119 / 108 / 78
#: iterations without, 72 / 33 / 33 with it; θ error 0.236/0.798 -> 0.231/0.791 (the inlier set settles elsewhere:
#: cost 3277.2 -> 3225.5, the refit without stopped at once on its step tolerance, which a point run off towards
#: infinity had made meaningless), 0.1586/0.3708 -> 0.1584/0.3706, 0.3147/0.5133 -> 0.3148/0.5134 deg
SEQUENCE_REFIT_STD_TOL = 0.1


class SequenceInputError(InputError):
    """Bad input to the sequence reconstruction (the message names the value or the pair)."""


@dataclass(frozen=True)
class SequenceOptions:
    """camera: auto|fisheye|paracatadioptric|hyperbolic; seed; two_view: options of each pair's two-view run
    (its seed is replaced by ``seed``); closed: None = closed when the pair (n-1, 0) is given, False = never;
    loss_scale_sigmas: the Cauchy scale of the bundle adjustments in units of two_view.sigma_px;
    inlier_sigmas: the global adjustments' squared refit keeps the observations within this many of the pixel
    noise measured after their robust pass (``BundleOptions.inlier_sigmas``; never wider than 3 Cauchy scales,
    never below ``BundleOptions.inlier_floor_px``); None (the default): within 3 Cauchy scales, the noise assumed.
    noise_model: of the global adjustments (``BundleOptions.noise_model``): "assumed" (the default) or "student_t"
    (the residuals' measured heavy-tailed noise, its maximum likelihood instead of the squared refit; the final
    adjustment only, not the incremental structure's intermediate ones). Off until it generalises (docs/noise_model.md):
    theta 0.64/0.80 -> 0.11/0.14 deg on the zoo's clipped top/bottom lens, but 0.08/0.09 -> 0.28/0.30 on its four-sided
    one and, against OCamCalib to 0.85 r_max, fisheye2 15 0.280/0.681 -> 0.475/0.890 (seed 0), 0.023/0.141 ->
    0.609/1.021 (seed 1), verdicts good.
    Off until measured everywhere: with 3.72 the zoo's 480 px lenses (bench/lens_zoo.py, product, 8 views) got theta
    0.72/0.97 -> 0.55/0.68 deg (circle inside), 0.64/0.80 -> 0.05/0.09 (clipped top/bottom), but 0.08/0.09 -> 0.24/0.26
    (clipped on four sides), 0.42/0.98 -> 0.50/0.78 (full frame), 0.05/0.05 -> 0.05/0.06 (para-catadioptric); the 15
    fisheye2 images (theta to 0.95 r_max against OCamCalib) 0.315/1.950 -> 0.186/1.743 (seed 0), 0.025/1.507 ->
    0.143/1.683 (seed 1), images 6, 13, 14, 15 0.276/0.456 -> 0.053/0.268 (doubtful -> good), 6, 7, 8, 15 unchanged;
    the gates were 1.0-1.15 px on the zoo (σ̂ 0.22-0.31 px), 2.4-3.2 px on fisheye2 (σ̂ 0.65-0.87 px). A floor of 2 px
    instead of 1: clipped top/bottom 0.40/0.48, clipped on four sides 0.12/0.13 (the 1 px gate drops 3 % of its
    observations there, the 6 px one 1 %: its errors have heavier tails than a Gaussian of σ̂);
    max_iterations: of each bundle adjustment; min_parallax_deg: triangulation; min_scale_tracks: fewest
    three-view tracks for a scale; n_mad: the averaging window; refine_centre: free view-field centre in the
    global adjustments, held by a prior (step 5 of the module docstring; its shift and standard deviation are in
    the steps' records); centre_prior_px: the standard deviation (px) of that prior, None: the detection's
    systematic uncertainty (:func:`core.viewfield.joint.centre_std_px`), larger for a centre that is a guess;
    lens_choice: step 6 of the module docstring, off by default: it costs about six more global adjustments and
    changed no real set measured so far (fisheye2 images 6, 13, 14, 15 and fisheye_room_walk identical; the rendered
    clipped zoo lens 1.15 -> 1.09 deg); False keeps the averaged model;
    pair_retries: a pair whose two-view run fails is retried this often with the next seeds; densify: after
    the sequence of a project, one more global adjustment over every track (:mod:`core.pipeline.multi_view.densify`): of a
    project matched here, every posed pair matched again through the poses; of a project with tracks of its
    own, all of them (the sequence uses those of its chained pairs only); not after the incremental structure,
    which already links the matches of every verified pair (15 fisheye2 images, θ against OCamCalib as in
    bench/colmap_side_by_side.py: densifying it gave 2.6 times the points, θ error median / max 0.254 / 0.451 deg
    instead of 0.247 / 0.458, no better, for 300 s more of 900 s on a loaded machine); structure: of a project
    matched here, "incremental" (the default: one pair autocalibrated, the other images registered by absolute pose:
    :mod:`core.pipeline.multi_view.incremental`) or "pairwise" (this module: every chained pair autocalibrated,
    averaged, chained); rematch: when every start of the incremental structure stopped with images it cannot register,
    the pairs matched again with the calibrated camera and poses of the start that posed the most images by the points
    they see and the incremental structure run again on them (:mod:`core.pipeline.multi_view.rematch`), before the
    pairwise structure; its run poses every image from the points it sees, never from a pair's own E (session 18: the
    zoo's hyperbolic mirror at 480 px, reconstructed with rotations 23 / 64 deg off and θ 9.3 deg off, doubtful, is
    refused instead, as without the re-match). Off by default (session 18, docs/generalisation.md: on top of the second
    start, on every row where every start stops): fisheye2 in name order 13, 14, 15, 6, seed 0, goes from θ 1.35 / 1.97
    deg, good, to 3.78 / 5.50 deg, good, a worse confident wrong answer (the re-run takes up the lens of the stopped
    start's initial pair (2, 3)); fisheye190, the zoo's circle inside, full frame and hyperbolic mirror at 480 px end as
    without it, at more CPU seconds (the full frame 54 against 31).
    refilter_rounds: the final adjustment is run again from its end without the points the final filter drops, at
    most this many times (:func:`refiltered_bundle`); 0, the default, until it generalises (session 18,
    bench/generalisation.py groups 1 and 4 against 2f4af1d, with 2): θ to 0.95 r_max on the zoo at 480 px, 8 views,
    circle inside 0.73 / 1.00 -> 0.38 / 0.58 deg, clipped top/bottom 0.30 / 0.42 -> 0.09 / 0.18, clipped on four
    sides 0.08 / 0.09 -> 0.04 / 0.07, para-catadioptric unchanged, fisheye2 15 seed 0 (to 0.85 r_max against
    OCamCalib) 0.280 / 0.681 -> 0.038 / 0.205, but the full-frame diagonal (not trustworthy before and after)
    0.42 / 0.98 -> 2.19 / 3.79 deg with its centre 1.5 -> 3.6 px off, and fisheye2 15 seeds 1 / 2 0.023 / 0.141 ->
    0.273 / 0.349 and 0.152 / 0.228 -> 0.214 / 0.272, fisheye2 6, 13, 14, 15 seed 0 rotations 2.66 / 4.69 -> 5.18 /
    8.71 deg (1631 -> 331 points), its saved project good -> not trustworthy; fisheye2 6, 7, 8, 15 not trustworthy
    -> good (θ 5.20 / 6.30 -> 0.89 / 1.55 deg, seed 0)."""

    camera: str = "auto"
    seed: int = 0
    two_view: TwoViewOptions = field(default_factory=TwoViewOptions)
    closed: bool | None = None
    loss_scale_sigmas: float = 2.0
    inlier_sigmas: float | None = None
    noise_model: str = "assumed"
    max_iterations: int = 50
    min_parallax_deg: float = 0.2
    min_scale_tracks: int = 5
    n_mad: float = 3.0
    refine_centre: bool = False
    centre_prior_px: float | None = None
    lens_choice: bool = False
    pair_retries: int = 2
    densify: bool = True
    structure: str = STRUCTURES[0]
    rematch: bool = False
    refilter_rounds: int = 0

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise SequenceInputError(f"unknown structure {self.structure!r}; choose one of {', '.join(STRUCTURES)}")
        if self.camera not in CAMERA_CHOICES:
            raise SequenceInputError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERA_CHOICES)}")
        if not (isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise SequenceInputError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.closed not in (None, True, False):
            raise SequenceInputError(f"closed must be None, True or False, got {self.closed!r}")
        for name in ("loss_scale_sigmas", "n_mad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SequenceInputError(f"{name} must be a number > 0, got {v!r}")
        v = self.inlier_sigmas
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise SequenceInputError(f"inlier_sigmas must be a number > 0 or None, got {v!r}")
        if self.noise_model not in NOISE_MODELS:
            raise SequenceInputError(f"noise_model must be one of {NOISE_MODELS}, got {self.noise_model!r}")
        if self.noise_model == "student_t" and self.inlier_sigmas is not None:
            raise SequenceInputError("noise_model 'student_t' weighs the tails instead of gating them: "
                                     "give no inlier_sigmas")
        for name, lo in (("max_iterations", 1), ("min_scale_tracks", 2), ("pair_retries", 0), ("refilter_rounds", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                raise SequenceInputError(f"{name} must be an integer >= {lo}, got {v!r}")
        if self.centre_prior_px is not None and not (isinstance(self.centre_prior_px, (int, float))
                                                     and math.isfinite(self.centre_prior_px)
                                                     and self.centre_prior_px > 0):
            raise SequenceInputError(f"centre_prior_px must be None or a number > 0, got {self.centre_prior_px!r}")
        if not (0.0 <= self.min_parallax_deg < 45.0):
            raise SequenceInputError(f"min_parallax_deg must be in [0, 45), got {self.min_parallax_deg!r}")


@dataclass(frozen=True, eq=False)
class PairSummary:
    """One pair: images (i, j), matches (N, 4) [xi, yi, xj, yj], the two-view result, and the pose
    recomputed with the averaged camera (None for a pair whose two-view run failed)."""

    i: int
    j: int
    matches: np.ndarray
    two_view: TwoViewResult | None
    averaged: PairPose | None
    error: str = ""


@dataclass(frozen=True, eq=False)
class SequenceResult:
    """camera: the final camera (view field of image 0); cameras: one per image (its own view field);
    averaged: the parameter average; poses: n cam_from_world (world = camera 0, first baseline 1);
    points3d (P, 3) of the tracks ``point_track_ids`` (P,) of ``tracks`` (observations in the real image
    indices; ``observation_inlier`` (M,) marks those the final adjustment kept); rms_reprojection_px;
    pairs; closed; gaps: {"pairwise", "averaged", "bundle"} -> Gap (closed sequences only);
    trajectories: the unrolled centres (n+1, 3) of each chain (closed) or (n, 3) (open);
    steps: records (dicts with name, model, inliers, seconds, ...); warnings; seconds; verdict: the sequence's
    (:func:`sequence_verdict`); lens_frozen: indices of ``camera.params`` held at 0 by the lens model chosen
    (a lower Kannala–Brandt rung), kept so by any later adjustment; structure: how it was reconstructed (one of
    :data:`core.pipeline.multi_view.STRUCTURES`: "incremental" has one pair, the initial one, autocalibrated)."""

    camera: Camera
    cameras: tuple[Camera, ...]
    averaged: AveragedCamera
    poses: tuple[Rigid3, ...]
    points3d: np.ndarray
    point_track_ids: np.ndarray
    tracks: Tracks
    observation_inlier: np.ndarray
    rms_reprojection_px: float
    pairs: tuple[PairSummary, ...]
    closed: bool
    gaps: dict[str, Gap]
    trajectories: dict[str, np.ndarray]
    steps: tuple[dict, ...]
    warnings: tuple[str, ...]
    seconds: float
    verdict: Verdict = field(default_factory=Verdict)
    lens_frozen: tuple[int, ...] = ()
    structure: str = "pairwise"

    @property
    def n_images(self) -> int:
        return len(self.poses)


# ---- input -------------------------------------------------------------------------------------
def _view_fields(view_fields, n_images: int) -> tuple[ViewField, ...]:
    if isinstance(view_fields, ViewField):
        return (view_fields,) * n_images
    vfs = tuple(view_fields)
    if len(vfs) != n_images or not all(isinstance(v, ViewField) for v in vfs):
        raise SequenceInputError(f"view_fields must be one ViewField or {n_images} of them")
    return vfs


def _normalise_pairs(pairs, n_images: int, closed: bool | None):
    """Pairs oriented (k, k+1) for the chain and (n-1, 0) for the loop; returns (pairs, chain index (n-1,),
    closing index or None). Raises SequenceInputError for a missing chain pair or a repeated pair."""
    if not (isinstance(n_images, (int, np.integer)) and n_images >= 2):
        raise SequenceInputError(f"a sequence needs at least 2 images, got {n_images!r}")
    out, seen = [], {}
    for p, item in enumerate(pairs):
        try:
            i, j, m = item
            i, j = int(i), int(j)
        except (TypeError, ValueError):
            raise SequenceInputError(f"pairs[{p}] must be (i, j, matches)") from None
        m = np.asarray(m, float)
        if not (0 <= i < n_images and 0 <= j < n_images and i != j):
            raise SequenceInputError(f"pairs[{p}]: ({i}, {j}) is not a pair of distinct images of {n_images}")
        if m.ndim != 2 or m.shape[1] != 4 or not np.all(np.isfinite(m)):
            raise SequenceInputError(f"pairs[{p}] ({i}, {j}): matches must be finite (N, 4), got {m.shape}")
        key = (min(i, j), max(i, j))
        if key in seen:
            raise SequenceInputError(f"pairs[{p}]: the pair ({i}, {j}) repeats pairs[{seen[key]}]")
        seen[key] = p
        forward = (j == i + 1) or (n_images > 2 and i == n_images - 1 and j == 0)
        backward = (i == j + 1) or (n_images > 2 and j == n_images - 1 and i == 0)
        if backward and not forward:
            i, j, m = j, i, m[:, [2, 3, 0, 1]]
        out.append((i, j, m))
    chain = []
    for k in range(n_images - 1):
        hit = [p for p, (i, j, _) in enumerate(out) if (i, j) == (k, k + 1)]
        if not hit:
            raise SequenceInputError(f"the pair of images ({k}, {k + 1}) is missing: a sequence needs every "
                                     f"consecutive pair")
        chain.append(hit[0])
    closing = None
    if n_images > 2 and closed is not False:
        hit = [p for p, (i, j, _) in enumerate(out) if (i, j) == (n_images - 1, 0)]
        closing = hit[0] if hit else None
        if closed and closing is None:
            raise SequenceInputError(f"closed sequence: the pair ({n_images - 1}, 0) is missing")
    return out, chain, closing


# ---- helpers -----------------------------------------------------------------------------------
def _camera_in(camera: Camera, vf: ViewField) -> Camera:
    return Camera(camera.model, camera.params, vf)


def triangulate_tracks(tracks: Tracks, poses: Sequence[Rigid3], cameras: Sequence[Camera],
                       min_parallax_deg: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Multi-view midpoint of every track (ids 0..T-1) from the poses (cam_from_world) and cameras of its
    images: (points (T, 3), valid (T,) in front of every camera and with parallax)."""
    T = tracks.n_tracks
    centres, dirs, groups = _track_rays(tracks, poses, cameras)
    points = np.zeros((T, 3))
    valid = np.zeros(T, bool)
    for m, sel, rows in groups:
        tri = triangulate_midpoint_n(centres[rows], dirs[rows], min_parallax_deg)
        points[sel] = tri.points
        valid[sel] = tri.valid_mask
    return points, valid


def _track_rays(tracks: Tracks, poses: Sequence[Rigid3], cameras: Sequence[Camera]):
    """(centres (M, 3), world ray directions (M, 3) of the observations ``tracks.obs``, groups): per track length
    m >= 2, (m, the track ids (T_m,), their observation rows (T_m, m) in image order)."""
    obs = tracks.obs
    ids, img = obs[:, 0].astype(np.int64), obs[:, 1].astype(np.int64)
    dirs = np.zeros((len(obs), 3))
    centres = np.zeros((len(obs), 3))
    for k in np.unique(img):
        rows = img == k
        dirs[rows] = cameras[k].pixels_to_rays(obs[rows, 2:]) @ poses[k].R
        centres[rows] = poses[k].center
    order = np.lexsort((img, ids))
    counts = np.bincount(ids, minlength=tracks.n_tracks)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    groups = []
    for m in np.unique(counts[counts >= 2]):
        sel = np.flatnonzero(counts == m)
        groups.append((int(m), sel, order[(start[sel][:, None] + np.arange(m)).reshape(-1)].reshape(-1, m)))
    return centres, dirs, groups


def consistent_observations(tracks: Tracks, poses: Sequence[Rigid3], cameras: Sequence[Camera],
                            threshold_rad: float, min_parallax_deg: float = 0.2) -> np.ndarray:
    """(M,) bool over ``tracks.obs``: the observations of each track that agree with its best two-view point.

    Tracks linked over many pairs can chain a wrong match of one pair to right ones of others. Per track, every
    pair of its observations is triangulated (midpoint, in front of both, with parallax); the point that the
    most observations see within ``threshold_rad`` (angle between the ray and the direction to the point;
    ties: the smaller sum of angles) is the track's, and its observations beyond the threshold are not kept.
    A track with no such point keeps none. Vectorised over the tracks of one length."""
    centres, dirs, groups = _track_rays(tracks, poses, cameras)
    keep = np.zeros(len(tracks.obs), bool)
    cos_thr = math.cos(threshold_rad)
    for m, sel, rows in groups:
        C, D = centres[rows], dirs[rows]                                        # (T, m, 3)
        best_n = np.zeros(len(sel), np.int64)
        best_cost = np.full(len(sel), np.inf)
        best_ok = np.zeros((len(sel), m), bool)
        for a in range(m):
            for b in range(a + 1, m):
                tri = triangulate_midpoint_n(C[:, [a, b]], D[:, [a, b]], min_parallax_deg)
                v = tri.points[:, None, :] - C
                cosang = np.einsum("tmi,tmi->tm", v, D) / np.maximum(np.linalg.norm(v, axis=2), 1e-300)
                ok = (cosang >= cos_thr) & tri.valid_mask[:, None]
                n_ok = ok.sum(axis=1)
                cost = np.where(ok, np.arccos(np.clip(cosang, -1.0, 1.0)), 0.0).sum(axis=1)
                better = (n_ok > best_n) | ((n_ok == best_n) & (n_ok >= 2) & (cost < best_cost))
                best_n, best_cost = np.where(better, n_ok, best_n), np.where(better, cost, best_cost)
                best_ok[better] = ok[better]
        keep[rows[best_n >= 2]] = best_ok[best_n >= 2]
    return keep


def triangulation_angles_deg(points: np.ndarray, point_index: np.ndarray, image_index: np.ndarray,
                             centres: np.ndarray) -> np.ndarray:
    """(P,) the angle (deg) at which the rays of each point (P, 3) meet: observation k sees point
    ``point_index[k]`` from the centre ``centres[image_index[k]]`` (centres (n_images, 3)). Twice the largest
    angle between a ray and the rays' mean direction (exact for two rays); 0 for a point seen by under two."""
    P = len(points)
    u = points[point_index] - centres[image_index]
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    mean = np.zeros((P, 3))
    np.add.at(mean, point_index, u)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", u, mean[point_index]), -1.0, 1.0))
    widest = np.zeros(P)
    np.maximum.at(widest, point_index, angle)
    return np.where(np.bincount(point_index, minlength=P) >= 2, 2.0 * np.degrees(widest), 0.0)


def low_parallax_points(points: np.ndarray, track_ids: np.ndarray, obs: np.ndarray, inlier: np.ndarray,
                        poses: Sequence[Rigid3], min_parallax_deg: float) -> np.ndarray:
    """(P,) bool: the points (P, 3) of the tracks ``track_ids`` (P,, ascending) whose inlier observations (rows
    ``obs`` (M, 4) [track, image, x, y] with ``inlier`` (M,)) see them along rays that meet at under
    ``min_parallax_deg`` (:func:`triangulation_angles_deg`), or that fewer than two inlier observations see:
    their depth is not determined."""
    P = len(points)
    p = np.searchsorted(track_ids, obs[:, 0].astype(np.int64))[inlier]
    img = obs[inlier, 1].astype(np.int64)
    centres = np.array([q.center for q in poses])
    angle = triangulation_angles_deg(points, p, img, centres)
    return (np.bincount(p, minlength=P) < 2) | (angle < min_parallax_deg)


#: a point closer to a camera that sees it than this fraction of the inlier observations' median distance lies at
#: that camera's centre to rounding: its ray there is undefined, its reprojection error says nothing and its
#: Jacobian grows as 1 / distance (fisheye2 images 6, 7, 8, 15: a point 6e-12 from camera 2's centre against a
#: median depth of 4.6 made the final adjustment's covariance singular)
AT_CENTRE_FRACTION = 1e-4


def points_at_centres(points: np.ndarray, track_ids: np.ndarray, obs: np.ndarray, inlier: np.ndarray,
                      poses: Sequence[Rigid3]) -> np.ndarray:
    """(P,) bool: the points (P, 3) of the tracks ``track_ids`` (P,, ascending) that lie at the centre of a camera
    of one of their inlier observations (rows ``obs`` (M, 4) [track, image, x, y] with ``inlier`` (M,)): closer
    to it than :data:`AT_CENTRE_FRACTION` of the median distance of all inlier observations."""
    p = np.searchsorted(track_ids, obs[:, 0].astype(np.int64))[inlier]
    img = obs[inlier, 1].astype(np.int64)
    centres = np.array([q.center for q in poses])
    distance = np.linalg.norm(points[p] - centres[img], axis=1)
    at_centre = np.zeros(len(points), bool)
    if distance.size:
        at_centre[p[distance < AT_CENTRE_FRACTION * float(np.median(distance))]] = True
    return at_centre


def global_bundle(cameras: Sequence[Camera], poses: Sequence[Rigid3], tracks: Tracks, options: SequenceOptions,
            reporter: Reporter, freeze_params: tuple[int, ...] = (),
            refit_std_tol: float = SEQUENCE_REFIT_STD_TOL, left_out: np.ndarray | None = None
            ) -> tuple[BundleResult, np.ndarray, np.ndarray]:
    """Global adjustment with shared intrinsics (``freeze_params``: indices of the lens parameters held fixed;
    ``refit_std_tol``: :attr:`core.optim.bundle.BundleOptions.refit_std_tol`; ``left_out``: track ids not
    adjusted): (result, track id of each point (P,), observation rows used)."""
    points, valid = triangulate_tracks(tracks, poses, cameras, options.min_parallax_deg)
    if left_out is not None:
        valid[np.asarray(left_out, np.int64)] = False
    keep_ids = np.flatnonzero(valid)
    if len(keep_ids) < 8:
        raise EstimationError(f"only {len(keep_ids)} tracks could be triangulated for the bundle adjustment")
    point_of_track = np.full(tracks.n_tracks, -1, np.int64)
    point_of_track[keep_ids] = np.arange(len(keep_ids))
    obs = tracks.obs
    p = point_of_track[obs[:, 0].astype(np.int64)]
    rows = np.flatnonzero(p >= 0)
    ba_obs = np.column_stack([obs[rows, 1], p[rows], obs[rows, 2:]])
    same = all(c.view_field == cameras[0].view_field for c in cameras)
    freeze = () if options.refine_centre else ("centre",)

    prior = None
    if options.refine_centre:
        from core.viewfield.joint import centre_std_px

        used = [cameras[0]] if same else list(cameras)
        stds = [centre_std_px(c.view_field) if options.centre_prior_px is None
                else np.full(2, float(options.centre_prior_px)) for c in used]
        prior = CentrePrior([c.view_field.center for c in used], stds, options.two_view.sigma_px)

    def problem_of(keep_ids, ba_obs):
        if same:
            return BundleProblem(cameras[0], list(poses), points[keep_ids], ba_obs, centre_prior=prior)
        return BundleProblem(list(cameras), list(poses), points[keep_ids], ba_obs, share_model=True,
                             centre_prior=prior)

    problem = problem_of(keep_ids, ba_obs)
    # an observation whose point the start geometry puts outside the lens's domain (a wrong match of a weak
    # pair, a point triangulated behind a view) is an outlier the adjustment cannot even evaluate: dropped,
    # and then the points seen fewer than twice
    ok = projectable_observations(problem)
    if not ok.all():
        seen = np.bincount(ba_obs[ok, 1].astype(np.int64), minlength=len(keep_ids))
        ok &= seen[ba_obs[:, 1].astype(np.int64)] >= 2
        used = np.flatnonzero(seen >= 2)
        if len(used) < 8:
            raise EstimationError(f"only {len(used)} tracks remain inside the lens's domain for the bundle adjustment")
        renumber = np.full(len(keep_ids), -1, np.int64)
        renumber[used] = np.arange(len(used))
        rows, ba_obs = rows[ok], ba_obs[ok]
        ba_obs[:, 1] = renumber[ba_obs[:, 1].astype(np.int64)]
        keep_ids = keep_ids[used]
        problem = problem_of(keep_ids, ba_obs)
    ba_options = BundleOptions(loss="cauchy", loss_scale_px=options.loss_scale_sigmas * options.two_view.sigma_px,
                               freeze_intrinsics=freeze, freeze_params=freeze_params,
                               max_iterations=options.max_iterations, pose_std=False,
                               point_iterations=SEQUENCE_POINT_ITERATIONS, refit_std_tol=refit_std_tol,
                               inlier_sigmas=options.inlier_sigmas, noise_model=options.noise_model)
    try:
        result = bundle_adjust(problem, ba_options, reporter)
    except (BundleError, CameraModelError, GeometryError, np.linalg.LinAlgError) as exc:
        raise EstimationError(f"global bundle adjustment failed: {exc}") from None
    return result, keep_ids, rows


def final_points(ba: BundleResult, keep_ids: np.ndarray, rows: np.ndarray, tracks: Tracks, poses: Sequence[Rigid3],
                 options: SequenceOptions, warnings: list[str], label: str = ""
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (P, 3), their track ids (P,), inlier flag of every row of ``tracks.obs``) after the global
    adjustment ``ba`` of :func:`global_bundle` (``keep_ids``, ``rows``): the points whose inlier rays meet at
    under ``options.min_parallax_deg`` are dropped, with a warning (:func:`low_parallax_points`; ``label``
    before it), and those at the centre of a camera that sees them (:func:`points_at_centres`), with a warning.
    Raises EstimationError when no observation is an inlier."""
    if not math.isfinite(float(ba.rms_px)):
        raise EstimationError("the global bundle adjustment left no inlier observation")
    inlier = np.zeros(len(tracks.obs), bool)
    inlier[rows] = ba.inlier_mask
    points3d = ba.points3d
    far = low_parallax_points(points3d, keep_ids, tracks.obs[rows], ba.inlier_mask, poses, options.min_parallax_deg)
    at_centre = points_at_centres(points3d, keep_ids, tracks.obs[rows], ba.inlier_mask, poses) & ~far
    if far.any():
        centres = np.array([q.center for q in poses])
        spread = max(float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).max()), 1e-12)
        reach = float(np.linalg.norm(points3d[far] - centres.mean(axis=0), axis=1).max()) / spread
        warnings.append(f"{label}{int(far.sum())} of {len(points3d)} points were dropped: after the adjustment "
                        f"their inlier rays meet at under {options.min_parallax_deg:g} deg, so their depth is not determined "
                        f"(the farthest lay {reach:.3g} times the cameras' spread away)")
    if at_centre.any():
        warnings.append(f"{label}{int(at_centre.sum())} of {len(points3d)} points were dropped: after the adjustment "
                        f"each lay at the centre of a camera that sees it (closer than {AT_CENTRE_FRACTION:g} of the "
                        f"median depth), where its ray is undefined")
    drop = far | at_centre
    if drop.any():
        inlier[np.isin(tracks.obs[:, 0].astype(np.int64), keep_ids[drop])] = False
        points3d, keep_ids = points3d[~drop], keep_ids[~drop]
    return points3d, keep_ids, inlier


#: the iteration cap of each re-adjustment after the final points' filter (:func:`refiltered_bundle`; they start
#: from the adjustment before, at its minimum but for the dropped points)
REFILTER_ITERATIONS = 20


def refiltered_bundle(ba: BundleResult, keep_ids: np.ndarray, rows: np.ndarray, tracks: Tracks,
                      options: SequenceOptions, warnings: list[str], reporter: Reporter,
                      freeze_params: tuple[int, ...] = (), label: str = ""
                      ) -> tuple[BundleResult, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
    """The final filter of :func:`final_points` alternated with the global adjustment until the filter drops
    nothing (COLMAP's mapper adjusts and filters in rounds): the points whose rays meet at too small an angle or that
    lie at a camera's centre pull the lens and the poses in ``ba`` (of :func:`global_bundle` on ``tracks``:
    ``keep_ids``, ``rows``) as long as they are in the adjustment, so once they are dropped the rest is adjusted
    again from ``ba``'s cameras and poses, without them (at most ``options.refilter_rounds`` times, each capped at
    :data:`REFILTER_ITERATIONS` iterations; ``freeze_params`` as in :func:`global_bundle`). Returns the last
    adjustment, its points' track ids, its rows, the points (P, 3) kept, the inlier flag of every row of
    ``tracks.obs`` (as :func:`final_points`) and one step record per re-adjustment."""
    left_out = np.zeros(0, np.int64)
    records: list[dict] = []
    for round_ in range(options.refilter_rounds + 1):
        points3d, kept, inlier = final_points(ba, keep_ids, rows, tracks, list(ba.poses), options, warnings, label)
        dropped = np.setdiff1d(keep_ids, kept)
        if not len(dropped) or round_ == options.refilter_rounds:
            return ba, kept, rows, points3d, inlier, records
        t0 = time.perf_counter()
        left_out = np.union1d(left_out, dropped)
        cams = cameras_of(ba, [ba.cameras[0].view_field] * len(ba.poses))
        try:
            again = global_bundle(list(cams), list(ba.poses), tracks,
                                  replace(options, max_iterations=min(options.max_iterations, REFILTER_ITERATIONS)),
                                  reporter, freeze_params, left_out=left_out)
        except EstimationError as exc:
            warnings.append(f"{label}the global bundle adjustment after dropping {len(dropped)} points failed "
                            f"({exc}); the adjustment before it is kept")
            return ba, kept, rows, points3d, inlier, records
        ba, keep_ids, rows = again
        records.append({**step_record(f"{label}global bundle adjustment without the {len(dropped)} points dropped",
                                      ba.cameras[0], int(ba.inlier_mask.sum()), time.perf_counter() - t0),
                        "rms_reprojection_px": float(ba.rms_px), "points3d": int(len(keep_ids)),
                        "iterations": int(ba.iterations), "termination": ba.termination, **gate_record(ba)})
    raise AssertionError("unreachable")


def cameras_of(result: BundleResult, view_fields: Sequence[ViewField]) -> tuple[Camera, ...]:
    """One camera per image: the shared one, or the per-image cameras of a shared-model adjustment."""
    if len(result.cameras) == 1:
        return (result.cameras[0],) * len(view_fields)
    return tuple(result.cameras)


def _scales_and_chain(pair_poses: Sequence[Rigid3], chain_cams: Sequence[tuple[Camera, Camera]],
                      tracks: PairTracks, n_views: int, options: SequenceOptions, warnings: list[str],
                      label: str) -> tuple[list[Rigid3], list[dict]]:
    """Scale ratios from three-view tracks, then the chained poses of views 0..n_views-1."""
    table = tracks.table(n_views)
    obs = tracks.tracks.obs
    ratios, stats = [], []
    for k in range(1, len(pair_poses)):
        a, b, c = k - 1, k, k + 1
        sel = np.flatnonzero((table[:, a] >= 0) & (table[:, b] >= 0) & (table[:, c] >= 0))
        cam_ab, cam_bc = chain_cams[k - 1], chain_cams[k]
        px_a, px_b, px_c = obs[table[sel, a], 2:], obs[table[sel, b], 2:], obs[table[sel, c], 2:]
        try:
            s = relative_scale(cam_ab[0].pixels_to_rays(px_a), cam_ab[1].pixels_to_rays(px_b),
                               cam_bc[0].pixels_to_rays(px_b), cam_bc[1].pixels_to_rays(px_c),
                               pair_poses[k - 1], pair_poses[k], options.min_parallax_deg,
                               options.min_scale_tracks)
            ratios.append(s.ratio)
            stats.append({"views": [a, b, c], "ratio": s.ratio, "tracks": s.n_tracks, "spread": s.spread})
        except ChainingError as exc:
            ratios.append(1.0)
            warnings.append(f"{label} chaining: the scale of views ({a}, {b}, {c}) is unknown ({exc}); "
                            f"the baselines are taken as equal")
            # unknown scale: no spread (null in RESULT.json, which holds finite numbers only)
            stats.append({"views": [a, b, c], "ratio": 1.0, "tracks": 0, "spread": None})
    return chain_poses(pair_poses, ratios), stats


def _two_view_with_retries(m, image_size, vf1, vf2, fov_deg, family, tv: TwoViewOptions, retries: int,
                           reporter: Reporter, executor=None) -> TwoViewResult:
    """The two-view run of one pair; an estimation failure is retried with the next seeds (RANSAC draws). A run
    whose verdict failed because its matches look random or its camera did not move
    (:mod:`core.pipeline.two_view.judges`) is an EstimationError with the verdict's reason; it is retried only in
    the first case (another draw may find the geometry). A pair that only rotated is kept: the other pairs of
    a sequence may give the translation (:func:`sequence_verdict` fails when none does). ``executor``: where the
    lens ladder's rungs are adjusted (:func:`core.pipeline.two_view.autocalibrate.autocalibrate_two_view`)."""
    for attempt in range(retries + 1):
        try:
            res = autocalibrate_two_view(m, image_size, vf1, vf2, fov_deg, family, tv.seed + attempt, reporter,
                                         options=replace(tv, seed=tv.seed + attempt), executor=executor)
        except EstimationError:
            if attempt == retries:
                raise
            continue
        reason = res.verdict.reasons[0] if res.verdict is not None and res.verdict.failed else ""
        chance = reason.startswith("the inliers are not more than chance")
        if not (chance or "it did not move" in reason):
            return res
        if attempt == retries or not chance:
            raise EstimationError(reason)
    raise EstimationError("no two-view attempt was made")


def step_record(name: str, camera: Camera, inliers: int, seconds: float, **extra) -> dict:
    rec = {"name": name, "model": camera.model.name, "inliers": int(inliers), "seconds": float(seconds),
           "params": {k: float(v) for k, v in zip(camera.model.param_names, camera.params)}}
    rec.update(extra)
    return rec


def centre_record(ba: BundleResult, start: Sequence[Camera]) -> dict:
    """How far a global adjustment with a free centre moved the first camera's view-field centre from ``start``
    (px) and its standard deviations (x, y) px; empty when the centre stayed fixed."""
    std = ba.intrinsics_std[0][-2:]
    if not np.any(std > 0):
        return {}
    shift = np.subtract(ba.cameras[0].view_field.center, start[0].view_field.center)
    return {"centre_shift_px": float(np.hypot(*shift)), "centre_std_px": [float(v) for v in std]}


def gate_record(ba: BundleResult) -> dict:
    """The inlier gate (px) of a global adjustment's squared refit and the pixel noise it was measured from
    (``SequenceOptions.inlier_sigmas``), or the Student-t's scale and degrees of freedom ``noise_dof``
    (``SequenceOptions.noise_model``); absent when the noise was the assumed one."""
    rec = {"inlier_gate_px": float(ba.inlier_gate_px)}
    if ba.measured_noise_px is not None:
        rec["measured_noise_px"] = float(ba.measured_noise_px)
    if ba.noise_dof is not None:
        rec["noise_dof"] = float(ba.noise_dof)
    return rec


def _gap_dict(g: Gap) -> dict:
    return {"distance": g.distance, "relative": g.relative, "rotation_deg": g.rotation_deg,
            "path_length": g.path_length}


# ---- the driver --------------------------------------------------------------------------------
def reconstruct_sequence(pairs, n_images: int, view_fields, image_size, fov_deg: float | None = None,
                         options: SequenceOptions | None = None,
                         reporter: Reporter = NULL_REPORTER) -> SequenceResult:
    """Reconstruct a sequence of ``n_images`` images of one camera from tentative matches of image pairs
    [(i, j, matches (N, 4) [xi, yi, xj, yj]), ...] (outliers allowed). view_fields: one ViewField or one per
    image; image_size (W, H). Raises SequenceInputError (InputError) for bad input and EstimationError when a
    consecutive pair or the global adjustment fails."""
    t_start = time.perf_counter()
    options = options or SequenceOptions()
    vfs = _view_fields(view_fields, int(n_images))
    n = int(n_images)
    pairs_n, chain, closing = _normalise_pairs(pairs, n, options.closed)
    tv = replace(options.two_view, seed=int(options.seed))
    steps: list[dict] = []
    warnings: list[str] = []

    # 1. two-view autocalibration of every pair
    family = options.camera
    order = chain + [p for p in range(len(pairs_n)) if p not in chain]
    results: dict[int, TwoViewResult] = {}
    errors: dict[int, str] = {}
    for rank, p in enumerate(order):
        reporter.check_cancelled()
        i, j, m = pairs_n[p]
        sub = SubReporter(reporter, 0.6 * rank / len(order), 0.6 * (rank + 1) / len(order))
        reporter.update(0.6 * rank / len(order), f"pair ({i}, {j}): two-view autocalibration")
        try:
            res = _two_view_with_retries(m, image_size, vfs[i], vfs[j], fov_deg, family, tv, options.pair_retries,
                                         sub)
        except (EstimationError, InputError) as exc:
            if p in chain:
                kind = EstimationError if isinstance(exc, EstimationError) else SequenceInputError
                raise kind(f"pair ({i}, {j}): {exc}") from None
            errors[p] = str(exc)
            warnings.append(f"pair ({i}, {j}) is left out: {exc}")
            continue
        results[p] = res
        if family == "auto":
            family = res.family
            if res.choice:
                steps.append({"name": "model selection (GRIC, first pair)", "model": res.camera.model.name,
                              "inliers": int(res.inlier_mask.sum()), "seconds": 0.0, "message": res.choice})
        steps.append(step_record(f"pair ({i}, {j}) two-view autocalibration", res.camera, int(res.inlier_mask.sum()),
                             res.seconds, rms_reprojection_px=float(res.rms_reprojection_px), pair=[i, j]))
    if closing is not None and closing not in results:
        closing = None
        warnings.append("the closing pair failed: the sequence is treated as open")
    closed = closing is not None
    used = [p for p in order if p in results]
    rotation_warning = near_rotation_warning({pairs_n[p][:2]: results[p].median_parallax_deg for p in used})
    if rotation_warning is not None:
        warnings.append(rotation_warning)

    # 2. pairwise chaining (each pair's own camera), for the gap
    n_unrolled = n + 1 if closed else n
    chain_ids = chain + ([closing] if closed else [])

    def unrolled(j_img: int, p: int) -> int:
        return n if (closed and p == closing and j_img == 0) else j_img

    def unrolled_pairs(masks: dict[int, np.ndarray]):
        return ([(pairs_n[p][0], unrolled(pairs_n[p][1], p), pairs_n[p][2]) for p in used],
                [masks[p] for p in used])

    t0 = time.perf_counter()
    own_pairs, own_masks = unrolled_pairs({p: results[p].inlier_mask for p in used})
    tracks_own = build_tracks(own_pairs, n_unrolled, masks=own_masks)
    own_poses = [Rigid3(results[p].R, results[p].t) for p in chain_ids]
    own_cams = [(results[p].camera, results[p].camera2()) for p in chain_ids]
    pairwise_chain, _ = _scales_and_chain(own_poses, own_cams, tracks_own, n_unrolled, options, warnings,
                                          "pairwise")
    gaps: dict[str, Gap] = {}
    trajectories: dict[str, np.ndarray] = {"pairwise": np.array([q.center for q in pairwise_chain])}
    if closed:
        gaps["pairwise"] = end_point_gap(pairwise_chain)
    steps.append({"name": "pairwise chaining", "model": family, "inliers": int(tracks_own.n_tracks),
                  "seconds": time.perf_counter() - t0,
                  **({"gap": _gap_dict(gaps["pairwise"])} if closed else {})})

    # 3. averaging the parameters
    t0 = time.perf_counter()
    reporter.update(0.62, "averaging the camera parameters over the pairs")
    avg = average_cameras([results[p].camera for p in used], [int(results[p].inlier_mask.sum()) for p in used],
                          vfs[0], options.n_mad)
    steps.append({**step_record("parameter averaging (robust mean)", avg.camera, int(avg.used_mask.sum()),
                            time.perf_counter() - t0), **avg.summary()})
    if avg.used_mask.sum() < len(avg.used_mask):
        left = ", ".join(f"({a}, {b})" for a, b in (pairs_n[used[k]][:2] for k in avg.pair_index[~avg.used_mask]))
        warnings.append(f"parameter averaging left out the pairs {left} (outside {options.n_mad:g} robust "
                        f"standard deviations)")

    # 4. poses recomputed with the averaged camera, tracks, chaining
    t0 = time.perf_counter()
    cams = tuple(_camera_in(avg.camera, vf) for vf in vfs)
    avg_pose: dict[int, PairPose] = {}
    for p in used:
        reporter.check_cancelled()
        i, j, m = pairs_n[p]
        try:
            avg_pose[p] = pose_with_camera(cams[i], cams[j], m, results[p].inlier_mask, tv.sigma_px,
                                           tv.steps.inlier_sigmas, start=(results[p].R, results[p].t),
                                           seed=int(options.seed))
        except (ChainingError, GeometryError) as exc:
            if p in chain_ids:
                raise EstimationError(f"pair ({i}, {j}) with the averaged camera: {exc}") from None
            warnings.append(f"pair ({i}, {j}) is left out: no pose with the averaged camera ({exc})")
    used = [p for p in used if p in avg_pose]
    avg_masks = {p: avg_pose[p].inlier_mask for p in used}
    up, um = unrolled_pairs(avg_masks)
    tracks_avg = build_tracks(up, n_unrolled, masks=um)
    ucams = cams + ((cams[0],) if closed else ())
    avg_poses = [Rigid3(avg_pose[p].R, avg_pose[p].t) for p in chain_ids]
    avg_chain, scale_stats = _scales_and_chain(avg_poses, [(ucams[pairs_n[p][0]], ucams[unrolled(pairs_n[p][1], p)])
                                                            for p in chain_ids], tracks_avg, n_unrolled, options,
                                               warnings, "averaged")
    trajectories["averaged"] = np.array([q.center for q in avg_chain])
    if closed:
        gaps["averaged"] = end_point_gap(avg_chain)
    steps.append({**step_record("poses with the averaged camera, chaining (three-view scales)", avg.camera,
                            int(tracks_avg.n_tracks), time.perf_counter() - t0),
                  "conflicting_tracks": tracks_avg.n_conflicting, "scales": scale_stats,
                  **({"gap": _gap_dict(gaps["averaged"])} if closed else {})})
    if tracks_avg.n_conflicting:
        warnings.append(f"{tracks_avg.n_conflicting} tracks were dropped: they held two different pixels in "
                        f"one image")

    # 5. global bundle adjustment (unrolled for a closed sequence, then closed)
    t0 = time.perf_counter()
    reporter.update(0.7, "global bundle adjustment")
    ba, keep_ids, rows = global_bundle(ucams, avg_chain, tracks_avg.tracks, options, SubReporter(reporter, 0.7, 0.85))
    ba_cams = cameras_of(ba, [c.view_field for c in ucams])
    final_poses = list(ba.poses)
    final_tracks, final_ba, final_keep, final_rows = tracks_avg.tracks, ba, keep_ids, rows
    trajectories["bundle"] = np.array([q.center for q in final_poses])
    steps.append({**step_record("global bundle adjustment" + (" (unrolled loop)" if closed else ""), ba_cams[0],
                            int(ba.inlier_mask.sum()), time.perf_counter() - t0),
                  "rms_reprojection_px": float(ba.rms_px), "points3d": int(len(keep_ids)),
                  "iterations": int(ba.iterations), "termination": ba.termination, **centre_record(ba, cams),
                  **gate_record(ba)})
    if closed:
        gaps["bundle"] = end_point_gap(final_poses)
        steps[-1]["gap"] = _gap_dict(gaps["bundle"])
        t0 = time.perf_counter()
        reporter.update(0.85, "bundle adjustment of the closed loop")
        tracks_closed = build_tracks([pairs_n[p] for p in used], n, masks=[avg_masks[p] for p in used])
        final_tracks = tracks_closed.tracks
        final_ba, final_keep, final_rows = global_bundle(ba_cams[:n], final_poses[:n], final_tracks, options,
                                                   SubReporter(reporter, 0.85, 0.98))
        ba_cams = cameras_of(final_ba, [c.view_field for c in cams])
        final_poses = list(final_ba.poses)
        steps.append({**step_record("global bundle adjustment (closed loop)", ba_cams[0],
                                int(final_ba.inlier_mask.sum()), time.perf_counter() - t0),
                      "rms_reprojection_px": float(final_ba.rms_px), "points3d": int(len(final_keep)),
                      "iterations": int(final_ba.iterations), "termination": final_ba.termination,
                      **centre_record(final_ba, cams), **gate_record(final_ba)})
    lens_frozen: tuple[int, ...] = ()
    if options.lens_choice:
        final_ba, final_keep, final_rows, ba_cams, lens_frozen = _choose_lens(
            final_ba, final_keep, final_rows, final_tracks, ba_cams[:n], options, steps,
            SubReporter(reporter, 0.985 if closed else 0.85, 0.995))
        final_poses = list(final_ba.poses)
    final_ba, final_keep, final_rows, points3d, inlier, readjusted = refiltered_bundle(
        final_ba, final_keep, final_rows, final_tracks, options, warnings, SubReporter(reporter, 0.995, 1.0),
        freeze_params=lens_frozen)
    steps.extend(readjusted)
    ba_cams = cameras_of(final_ba, [c.view_field for c in cams])
    final_poses = list(final_ba.poses)
    rms = float(final_ba.rms_px)
    summaries = tuple(PairSummary(pairs_n[p][0], pairs_n[p][1], pairs_n[p][2], results.get(p), avg_pose.get(p),
                                  errors.get(p, "")) for p in range(len(pairs_n)))
    reporter.update(1.0, f"done: {n} views, {len(points3d)} points, RMS {rms:.3f} px")
    verdict = sequence_verdict({pairs_n[p][:2]: results[p] for p in used}, gaps.get("bundle"))
    return SequenceResult(
        camera=ba_cams[0], cameras=tuple(ba_cams[:n]), averaged=avg, poses=tuple(final_poses[:n]),
        points3d=points3d, point_track_ids=final_keep, tracks=final_tracks, observation_inlier=inlier,
        rms_reprojection_px=rms, pairs=summaries, closed=closed, gaps=gaps, trajectories=trajectories,
        steps=tuple(steps), warnings=tuple(warnings), seconds=time.perf_counter() - t_start, verdict=verdict,
        lens_frozen=lens_frozen)


def _choose_lens(ba: BundleResult, keep_ids: np.ndarray, rows: np.ndarray, tracks: Tracks, cameras: Sequence[Camera],
                 options: SequenceOptions, steps: list[dict], reporter: Reporter):
    """Step 6 of the module docstring after the final global adjustment ``ba`` of :func:`global_bundle` (its
    ``keep_ids``, ``rows`` of ``tracks.obs``, the cameras of its images): (ba, keep_ids, rows, cameras, frozen
    lens parameters), the input itself when the adjusted model is confirmed, else the global adjustment again
    from the chosen rung's adjustment. Appends the choice's record to ``steps``."""
    obs = tracks.obs[rows]
    observations = np.column_stack([obs[:, 1], np.searchsorted(keep_ids, obs[:, 0].astype(np.int64)), obs[:, 2:]])
    choice = choose_lens_model(Reconstruction(ba.poses, np.ones(len(ba.poses), bool), ba.points3d),
                               observations[ba.inlier_mask], cameras, options.loss_scale_sigmas * options.two_view.sigma_px,
                               max_iterations=options.max_iterations, point_iterations=SEQUENCE_POINT_ITERATIONS,
                               reporter=SubReporter(reporter, 0.0, 0.8))
    steps.append(choice.record)
    if not choice.changed:
        return ba, keep_ids, rows, tuple(cameras), choice.frozen
    t0 = time.perf_counter()
    again, keep_ids, rows = global_bundle(choice.cameras, choice.poses, tracks, options, SubReporter(reporter, 0.8, 1.0),
                                          choice.frozen)
    cams = cameras_of(again, [c.view_field for c in cameras])
    steps.append({**step_record(f"global bundle adjustment ({choice.label})", cams[0], int(again.inlier_mask.sum()),
                                time.perf_counter() - t0),
                  "rms_reprojection_px": float(again.rms_px), "points3d": int(len(keep_ids)),
                  "iterations": int(again.iterations), "termination": again.termination, **gate_record(again)})
    return again, keep_ids, rows, cams, choice.frozen


def sequence_verdict(pairs: dict, gap: Gap | None, parallax_deg: dict | None = None) -> Verdict:
    """The verdict of a sequence (``pairs`` (i, j) -> TwoViewResult of the pairs used): the pairs doubtful on
    their own are named, not inherited (a pair whose camera did not move has already failed, see
    :func:`_two_view_with_retries`), a sequence whose every pair is under
    :data:`core.pipeline.two_view.degeneracy.LOW_PARALLAX_DEG` fails when one of them only rotated, the parallax of the pairs (every pair under
    :data:`core.pipeline.two_view.degeneracy.LOW_PARALLAX_DEG` is doubtful: the positions and the points are
    weakly determined) and the end-point gap after the global adjustment of a closed sequence
    (:func:`core.pipeline.verdict.loop_gap`). ``parallax_deg``: (i, j) -> the median parallax (deg) of the inliers
    of every pair the reconstruction linked, judged instead of the two-view runs' own (None: theirs)."""
    verdicts = []
    rotated = {ij: res.verdict.reasons[0] for ij, res in pairs.items() if res.verdict is not None
               and res.verdict.failed and "it only rotated" in res.verdict.reasons[0]}
    parallax = ({ij: res.median_parallax_deg for ij, res in pairs.items()} if parallax_deg is None
                else dict(parallax_deg))
    all_low = bool(parallax) and all(v < LOW_PARALLAX_DEG for v in parallax.values())
    if rotated and all_low:
        (i, j), reason = next(iter(rotated.items()))
        verdicts.append(Verdict(FAILED, (f"{IMAGES_FAILURE}: it only rotated (every pair's "
                                         f"median parallax is under {LOW_PARALLAX_DEG:g} deg; pair ({i}, {j}): "
                                         f"{reason})",)))
    doubtful = [ij for ij, res in pairs.items() if res.verdict is not None and res.verdict.status != GOOD]
    if doubtful:     # a pair's doubt (its coverage, say) is its own: the global adjustment holds all pairs
        verdicts.append(Verdict(GOOD, ("doubtful on their own (see their verdicts): the pairs "
                                       + ", ".join(f"({i}, {j})" for i, j in doubtful),)))
    if all_low:
        verdicts.append(Verdict(DOUBTFUL, (near_rotation_warning(parallax),)))
    elif parallax:
        verdicts.append(Verdict(GOOD, (f"the pairs' median parallax is {min(parallax.values()):.2f} deg or more",)))
    if gap is not None:
        verdicts.append(loop_gap(gap.relative, gap.distance))
    return combine(*verdicts)


def sequence_verdict_json(result: SequenceResult) -> dict:
    """RESULT.json's ``"verdict"`` of a sequence: the overall {"status", "reasons"} with "pairs": one
    {"pair": [i, j], "status", "reasons"} per pair that was autocalibrated (its two-view verdict)."""
    pairs = [dict(pair=[int(p.i), int(p.j)], **p.two_view.verdict.to_dict()) for p in result.pairs
             if p.two_view is not None and p.two_view.verdict is not None]
    return dict(result.verdict.to_dict(), pairs=pairs)


def sequence_result_to_json(result: SequenceResult, image_names: Sequence[str] | None = None) -> dict:
    """The RESULT.json object of ``omnisfm reconstruct`` (``docs/conventions.md``) plus closed, gaps, n_tracks,
    seconds."""
    names = [str(k) for k in range(result.n_images)] if image_names is None else [str(s) for s in image_names]
    cam = result.camera
    return {
        "camera": cam.to_dict(),
        "theta_of_r": [[float(r), float(th)] for r, th in cam.theta_of_r_table(64)],
        "poses": [{"image": name, "R": [[float(v) for v in row] for row in pose.R],
                   "t": [float(v) for v in pose.t]} for name, pose in zip(names, result.poses)],
        "points3d": int(len(result.points3d)),
        "lines3d": 0,
        "rms_reprojection_px": float(result.rms_reprojection_px),
        "steps": [dict(s) for s in result.steps],
        "warnings": list(result.warnings),
        "verdict": sequence_verdict_json(result),
        "closed": bool(result.closed),
        "gaps": {k: _gap_dict(g) for k, g in result.gaps.items()},
        "averaging": result.averaged.summary(),
        "n_tracks": int(result.tracks.n_tracks),
        "seconds": float(result.seconds),
    }
