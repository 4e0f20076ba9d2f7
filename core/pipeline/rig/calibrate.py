"""Autocalibration of a camera rig from its own frames: K lenses (sensors) fixed to one body, F frames (issue 21).

1. Per lens, the many-view engine (:mod:`core.pipeline.multi_view`: the incremental structure by default, or the
   pairwise one) on that lens's frame-to-frame matches: its camera and a pose per frame, in its own world frame
   and scale.
2. Per sensor k >= 1, the rig transform sensor_from_rig from the two lenses' poses of the same frames: the
   rotation averaged on SO(3), the translation and the ratio of the two reconstructions' scales by linear least
   squares in the hand-eye form (:mod:`core.pipeline.rig.transform_averaging`). The rig's scale: the baseline
   |t_1| of sensor 1 is the length given (``RigOptions.baseline``), else 1 (the rig up to scale).
3. Tracks over every sensor of every frame: each lens's matches and the matches between two sensors of one frame
   (where their view fields overlap), each checked against the epipolar geometry of steps 1-2 (the angle of a ray
   to its epipolar plane within ``inlier_sigmas`` sigma), linked (:func:`core.pipeline.multi_view.tracks.build_tracks`)
   and cleaned per track (:func:`core.pipeline.multi_view.sequence.consistent_observations`), triangulated.
4. One bundle adjustment over all frames with the rig's constraints (:mod:`core.optim.rig_ba`): a rig_from_world
   pose per frame, sensor_from_rig per sensor k >= 1, each lens's parameters (and view-field centre when the
   many-view adjustment frees it), the points; Cauchy loss as the many-view adjustment's; the standard
   deviations of the rig's parameters from its covariance and, as the keypoints' errors are correlated within a
   frame, from the frames' cluster-robust covariance, the larger of the two (:func:`adjustment_std`). Lenses of one
   make (``RigOptions.one_make``) share one theta(r): one set of lens parameters for all of them, each lens keeping
   its own view field and centre (``RigBundleProblem.share_model``), so that lens parameters fitted apart cannot
   trade off against the baseline direction (the rendered 640 x 240 stereo: lenses fitted apart 0.6 deg from each
   other, the direction 12 deg off). That one lens model is chosen for the rig: the adjustment is run on each
   rung of the fish-eye ladder (:data:`core.pipeline.two_view.lens_choice.FISHEYE_LADDER`) that a lens chose
   alone, and on :data:`RIG_EXTRA_RUNGS`, and the lowest BIC over all the rig's observations wins
   (:func:`rig_lens_choice`): two identical lenses calibrated alone can end on different models. Lenses not of
   one make are tried on the same rungs, each with its own parameters, and on the models they chose alone
   (:data:`OWN_MODELS`), by the same BIC: a lens's own choice rests on its frames alone, where the rig adjustment
   also has the other lens's frames through the rig (the rendered 640 x 240 stereo as one file per lens: equisolid
   and fisheye_asin chosen alone for the Kannala-Brandt lenses, theta 2.4-2.7 deg and the direction 5.6 deg off
   at 8-9 of the deviations reported; on Kannala-Brandt (f, k1), chosen by the rig, theta 0.63 / 0.11 deg and the
   direction 11.7 deg off, 11 of its deviations, which exceed the doubtful threshold). The rig transform's and
   theta(r)'s spread over the models the data do not tell apart (BIC within
   :data:`core.pipeline.multi_view.lens_choice.MIN_BIC_GAIN`) is part of their reported standard deviations. The
   points without parallax after it (rays meeting at under ``min_parallax_deg``) are dropped.

Inputs are plain: per sensor a :class:`RigSensorInput` (its view field in its own image coordinates, the image
size, a camera family), per sensor the matches {(frame i, frame j): (N, 4) [x_i, y_i, x_j, y_j]}, optionally
{(frame f, sensor a, sensor b): (N, 4) [x_a, y_a, x_b, y_b]} between two sensors of one frame. The rig data model
(``RigSensor(name, region, view_field, sensor_from_rig)``, X_sensor = R X_rig + t, sensor 0 the reference) takes
the result as it is.

The verdict (:mod:`core.pipeline.verdict`) fails when a lens's own calibration failed, and is doubtful when the
frames barely rotate or turn about one axis only (the rig's rotation is then weakly determined), when the
adjustment's standard deviations leave the rig undetermined, or a lens's theta(r) at its view-field rim; it never
reports a confident rig from such frames.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numpy as np

from core.cameras.base import Camera, CameraModelError
from core.errors import EstimationError, InputError
from core.geometry.errors import GeometryError
from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import Rigid3
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.bundle import BundleError, BundleOptions, CentrePrior
from core.optim.rig_ba import (RigBundleError, RigBundleEvaluator, RigBundleProblem, RigBundleResult, rig_bundle_adjust,
                               sensor_std, shared_model_scales)
from core.pipeline.multi_view.incremental import reconstruct_incremental
from core.pipeline.multi_view.lens_choice import MIN_BIC_GAIN, ladder_rung
from core.pipeline.multi_view.sequence import (SequenceOptions, SequenceResult, consistent_observations, final_points,
                                               reconstruct_sequence, triangulate_tracks)
from core.pipeline.multi_view.tracks import build_tracks
from core.pipeline.rig.transform_averaging import RigTransform, RigTransformError, rig_transform
from core.pipeline.two_view.hierarchy import CAMERA_CHOICES
from core.pipeline.two_view.lens_choice import FISHEYE_LADDER, MAX_START_ERROR_DEG, start_camera
from core.scene.tracks import Tracks
from core.pipeline.verdict import DOUBTFUL, FAILED, GOOD, Verdict, combine
from core.viewfield.precalibration import ViewField

#: below this largest rotation between two frames (deg) the rig's rotation is weakly determined (doubtful)
MIN_FRAME_ROTATION_DEG = 5.0
#: below this spread of the frames' rotation axes (second over first singular value) the frames turned about one
#: axis only and the rig's rotation about it is weakly determined (doubtful)
MIN_AXIS_SPREAD = 0.05
#: standard deviations above which the adjusted rig is doubtful: rotation (deg), baseline direction (deg); three of
#: them reach the accuracy a real stereo module needs (issue 21: rotation 0.5 deg, baseline direction 3 deg)
DOUBTFUL_ROTATION_STD_DEG = 0.5 / 3
DOUBTFUL_DIRECTION_STD_DEG = 3.0 / 3
#: the standard deviation of a lens's theta at its view-field rim (deg, :func:`theta_rim_std_deg`) above which the
#: rig is doubtful: three of them reach issue 21's 1 deg for theta(r) of a real lens (the rim is matched least, and
#: a rich lens model extrapolates there: 5 small frames put it 0.7-2.3 deg off)
DOUBTFUL_THETA_RIM_STD_DEG = 1.0 / 3
#: the rungs of :data:`core.pipeline.two_view.lens_choice.FISHEYE_LADDER` a rig of one make tries besides its
#: lenses' own: the first polynomial, which every smooth lens of the ladder approximates to a fraction of a degree
RIG_EXTRA_RUNGS = ("kannala_brandt(f, k1)",)
#: the label of the rig adjustment whose lenses keep the models they chose alone (lenses not of one make)
OWN_MODELS = "each lens its own model"
#: the tracks are built again from the adjusted rig (and the rig adjusted again, once) when the adjustment turned
#: sensor k's rotation by more than this (deg) from the start of the lenses' poses, or its baseline direction
#: by more than :data:`REROUND_DIRECTION_DEG`: the epipolar check of the tracks (cross-lens matches above all)
#: assumed the start
REROUND_ROTATION_DEG = 0.1
REROUND_DIRECTION_DEG = 1.0
#: points-only LM iterations after each step of the rig adjustment (``BundleOptions.point_iterations``; the
#: many-view adjustment's :data:`core.pipeline.multi_view.sequence.SEQUENCE_POINT_ITERATIONS` is 3): none, as each
#: such iteration evaluates every block's Jacobians for the points alone; the rendered 640 x 240 stereo's six rig
#: adjustments then take 503 evaluations instead of 915 (the rig adjustment's time -45 %) and end on the same rig
RIG_POINT_ITERATIONS = 0


class RigCalibrationError(EstimationError):
    """The rig cannot be calibrated (the message names the sensor, frame or value)."""


@dataclass(frozen=True)
class RigSensorInput:
    """One sensor's input: its view field (:class:`~core.viewfield.precalibration.ViewField`, in the sensor's own
    image coordinates, px), its image size (W, H) px, its camera family (``camera``: auto|fisheye|paracatadioptric|
    hyperbolic, as ``SequenceOptions.camera``), its field of view (deg) if known, a name."""

    view_field: ViewField
    image_size: tuple[int, int]
    camera: str = "auto"
    fov_deg: float | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.view_field, ViewField):
            raise InputError(f"a rig sensor needs a ViewField, got {type(self.view_field).__name__}")
        if self.camera not in CAMERA_CHOICES:
            raise InputError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERA_CHOICES)}")
        size = tuple(self.image_size)
        if len(size) != 2 or not all(isinstance(v, (int, np.integer)) and v > 0 for v in size):
            raise InputError(f"image_size must be (W, H) positive integers, got {self.image_size!r}")


@dataclass(frozen=True)
class RigOptions:
    """sequence: the options of each lens's many-view run (its ``camera`` is replaced by the sensor's, its
    structure "incremental" by default) and of the rig adjustment (sigma_px, loss_scale_sigmas, max_iterations,
    refine_centre, centre_prior_px, min_parallax_deg, inlier_sigmas of its two-view options); baseline: the length
    of sensor 1's baseline (any unit; None: 1, the rig up to scale); one_make: the lenses are of one make (the
    same optics) and get one lens model, chosen for the rig, and the verdict checks that their theta(r) agree;
    else each lens keeps its own model (lenses of the same size and field of view may still differ in theta(r):
    only the user, or the layout, :func:`core.pipeline.rig.rig_project.lenses_of_one_make`, knows)."""

    sequence: SequenceOptions = field(default_factory=lambda: SequenceOptions(structure="incremental"))
    baseline: float | None = None
    one_make: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.sequence, SequenceOptions):
            raise InputError(f"sequence must be SequenceOptions, got {type(self.sequence).__name__}")
        if self.baseline is not None and not (isinstance(self.baseline, (int, float)) and math.isfinite(self.baseline)
                                              and self.baseline > 0):
            raise InputError(f"baseline must be None or a length > 0, got {self.baseline!r}")
        if not isinstance(self.one_make, bool):
            raise InputError(f"one_make must be True or False, got {self.one_make!r}")


@dataclass(frozen=True, eq=False)
class SensorCalibration:
    """One calibrated sensor: camera (after the rig adjustment), sensor_from_rig (X_sensor = R X_rig + t),
    std: {"rotation_deg", "baseline_direction_deg", "baseline_length", "theta_rim_deg", "params": {name: std},
    "adjustment": {the same four}, "covariance": {the same}, "frames": {the same}, "lens_model": {the same but the
    length}} (zero for sensor 0's rig transform, the reference; sensor 1's baseline length is the scale): the
    rotation, direction and rim deviations are those of the adjustment ("adjustment", :func:`adjustment_std`: the
    larger of its covariance's and the frames' cluster-robust ones) and the spread over the lens models the data do
    not tell apart ("lens_model", :func:`model_spread_deg`) added in quadrature; "params" from the covariance
    alone. lens: the lens's own many-view result (its camera before the rig adjustment: ``lens.camera``)."""

    sensor: int
    camera: Camera
    sensor_from_rig: Rigid3
    std: dict
    lens: SequenceResult


@dataclass(frozen=True, eq=False)
class RigCalibration:
    """sensors: K :class:`SensorCalibration`; rig_from_world: F frame poses (world = frame 0's rig frame);
    points3d (P, 3) in the rig's unit, those of determined depth (a point whose inlier rays meet at under
    ``min_parallax_deg`` is dropped, as :func:`core.pipeline.multi_view.sequence.final_points` drops it for one
    lens; the count in the adjustment's step record and a warning); rms_reprojection_px over the adjustment's inliers; start: the sensors'
    sensor_from_rig of step 2 (before the adjustment); transforms: the :class:`RigTransform` of each sensor k >= 1;
    scale_given: the baseline was given (else |t_1| = 1); steps (records: name, seconds, ...), warnings, verdict,
    seconds; adjustment: the :class:`core.optim.rig_ba.RigBundleResult`."""

    sensors: tuple[SensorCalibration, ...]
    rig_from_world: tuple[Rigid3, ...]
    points3d: np.ndarray
    rms_reprojection_px: float
    start: tuple[Rigid3, ...]
    transforms: tuple[RigTransform, ...]
    scale_given: bool
    steps: tuple[dict, ...]
    warnings: tuple[str, ...]
    verdict: Verdict
    seconds: float
    adjustment: RigBundleResult

    @property
    def n_frames(self) -> int:
        return len(self.rig_from_world)


# ---- input -------------------------------------------------------------------------------------------------
def _checked_matches(lens_matches, cross_matches, K: int, F: int):
    if len(lens_matches) != K:
        raise InputError(f"{K} sensors need {K} dicts of frame-to-frame matches, got {len(lens_matches)}")
    lens = []
    for k, d in enumerate(lens_matches):
        out = {}
        for key, m in dict(d).items():
            i, j = (int(v) for v in key)
            m = np.asarray(m, float)
            if not (0 <= i < F and 0 <= j < F and i != j):
                raise InputError(f"sensor {k}: the frame pair {key!r} is not two distinct frames of {F}")
            if m.ndim != 2 or m.shape[1] != 4 or not np.all(np.isfinite(m)):
                raise InputError(f"sensor {k}, frames ({i}, {j}): matches must be finite (N, 4), got {m.shape}")
            if i > j:                                           # the engines take (i, j) with i < j
                i, j, m = j, i, m[:, [2, 3, 0, 1]]
            if (i, j) in out:
                raise InputError(f"sensor {k}: the frame pair ({i}, {j}) is given twice")
            out[(i, j)] = m
        lens.append(out)
    cross = {}
    for key, m in dict(cross_matches or {}).items():
        try:
            f, a, b = (int(v) for v in key)
        except (TypeError, ValueError):
            raise InputError(f"cross-sensor matches are keyed (frame, sensor a, sensor b), got {key!r}") from None
        m = np.asarray(m, float)
        if not (0 <= f < F and 0 <= a < K and 0 <= b < K and a != b):
            raise InputError(f"cross-sensor matches {key!r}: not a frame of {F} and two sensors of {K}")
        if m.ndim != 2 or m.shape[1] != 4 or not np.all(np.isfinite(m)):
            raise InputError(f"cross-sensor matches {key!r}: matches must be finite (N, 4), got {m.shape}")
        cross[(f, a, b)] = m
    return lens, cross


# ---- steps -------------------------------------------------------------------------------------------------
def _lens_reconstruction(sensor: RigSensorInput, matches: dict, F: int, options: SequenceOptions,
                         reporter: Reporter) -> SequenceResult:
    """Step 1 for one lens: the many-view engine on its frame-to-frame matches."""
    opts = replace(options, camera=sensor.camera)
    if opts.structure == "incremental":
        return reconstruct_incremental(matches, F, [sensor.view_field] * F, sensor.image_size, sensor.fov_deg, opts,
                                       reporter)
    return reconstruct_sequence([(i, j, m) for (i, j), m in sorted(matches.items())], F, sensor.view_field,
                                sensor.image_size, sensor.fov_deg, opts, reporter)


def _epipolar_inliers(cam_a: Camera, cam_b: Camera, b_from_a: Rigid3, m: np.ndarray, threshold_rad: float) -> np.ndarray:
    """(N,) matches (N, 4) whose ray in b lies within ``threshold_rad`` of the epipolar plane of its ray in a
    (cameras a, b related by b_from_a), and whose rays are not parallel to the baseline."""
    ra, rb = cam_a.pixels_to_rays(m[:, :2]), cam_b.pixels_to_rays(m[:, 2:])
    n = np.cross(b_from_a.t, ra @ b_from_a.R.T)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9 * max(float(np.linalg.norm(b_from_a.t)), 1e-300)
    sin_angle = np.abs(np.einsum("ni,ni->n", rb, n)) / np.where(ok, norm, 1.0)
    return ok & (sin_angle <= math.sin(threshold_rad))


def _threshold_rad(camera: Camera, options: SequenceOptions) -> float:
    tv = options.two_view
    return tv.steps.inlier_sigmas * tv.sigma_px * float(camera.theta_of_r(np.array([camera.r_max]))[0]) / camera.r_max


def _rig_tracks(cameras, poses_of, lens_matches, cross, K: int, F: int, options: SequenceOptions):
    """Step 3: tracks over the images v = f K + k (every match checked by epipolar geometry), cleaned per track;
    returns (tracks (ids 0..T-1), points (T, 3), valid (T,), {"lens", "cross"}: [matches kept, given], the number of
    conflicting tracks dropped)."""
    pairs, masks = [], []
    counts = {"lens": [0, 0], "cross": [0, 0]}
    for k in range(K):
        thr = _threshold_rad(cameras[k], options)
        for (i, j), m in sorted(lens_matches[k].items()):
            rel = poses_of(j, k) @ poses_of(i, k).inverse()
            ok = _epipolar_inliers(cameras[k], cameras[k], rel, m, thr)
            pairs.append((i * K + k, j * K + k, m))
            masks.append(ok)
            counts["lens"][0] += int(ok.sum())
            counts["lens"][1] += len(m)
    for (f, a, b), m in sorted(cross.items()):
        rel = poses_of(f, b) @ poses_of(f, a).inverse()
        ok = _epipolar_inliers(cameras[a], cameras[b], rel, m, max(_threshold_rad(cameras[a], options),
                                                                    _threshold_rad(cameras[b], options)))
        pairs.append((f * K + a, f * K + b, m))
        masks.append(ok)
        counts["cross"][0] += int(ok.sum())
        counts["cross"][1] += len(m)
    built = build_tracks(pairs, F * K, masks=masks)
    tracks = built.tracks
    image_cams = [cameras[v % K] for v in range(F * K)]
    image_poses = [poses_of(v // K, v % K) for v in range(F * K)]
    keep = consistent_observations(tracks, image_poses, image_cams, _threshold_rad(cameras[0], options),
                                   options.min_parallax_deg)
    obs = tracks.obs[keep].copy()
    _, obs[:, 0] = np.unique(obs[:, 0], return_inverse=True)          # track ids 0..T-1 again
    tracks = Tracks(obs)
    points, valid = triangulate_tracks(tracks, image_poses, image_cams, options.min_parallax_deg)
    return tracks, points, valid, counts, built.n_conflicting


def _rig_problem(cameras, sensors, frames, tracks, points, valid, K: int, prior, share_model: bool):
    """(the :class:`RigBundleProblem` (lens parameters shared when ``share_model``) of the kept observations of the valid tracks, without the observations whose
    point projects outside its lens's domain at the start (and then the points seen fewer than twice); the track id
    of each of its points (P,), ascending; the row of ``tracks.obs`` of each of its observations (M,))."""
    obs = tracks.obs
    use = valid[obs[:, 0].astype(np.int64)].copy()
    for _ in range(2):
        ids = np.unique(obs[use, 0].astype(np.int64))
        seen = np.bincount(obs[use, 0].astype(np.int64), minlength=len(points))
        ids = ids[seen[ids] >= 2]
        use &= np.isin(obs[:, 0].astype(np.int64), ids)
        rows = np.flatnonzero(use)
        image = obs[rows, 1].astype(np.int64)
        ba_obs = np.column_stack([image // K, image % K, np.searchsorted(ids, obs[rows, 0].astype(np.int64)),
                                  obs[rows, 2:]])
        if len(ids) < 8:
            raise RigCalibrationError(f"only {len(ids)} tracks of the rig could be triangulated for its adjustment")
        problem = RigBundleProblem(cameras, sensors, frames, points[ids], ba_obs, prior, share_model)
        evaluator = RigBundleEvaluator(problem)
        r0, _ = evaluator(evaluator.initial_values())
        inside = np.isfinite(r0[:2 * len(rows)].reshape(-1, 2)).all(axis=1)
        if inside.all():
            return problem, ids, rows
        use[rows[~inside]] = False
    raise RigCalibrationError("the rig's tracks keep projecting outside the lenses' domains at the start")


def rig_verdict(transforms: Sequence[RigTransform], stds: Sequence[dict] | None = None) -> Verdict:
    """The verdict on each sensor k >= 1's rig transform from its :class:`RigTransform` (the frames' motion) and,
    after the adjustment, its standard deviations ``stds[k]`` (:class:`SensorCalibration`'s ``std``: the
    adjustment's covariance and the spread over the lens models the data do not tell apart): doubtful when
    the largest rotation between two frames is under :data:`MIN_FRAME_ROTATION_DEG`, when the rotation axes'
    spread is under :data:`MIN_AXIS_SPREAD` (the rig's rotation is then weakly determined), or when the deviations
    exceed :data:`DOUBTFUL_ROTATION_STD_DEG` / :data:`DOUBTFUL_DIRECTION_STD_DEG`, or when a lens's theta at its
    view-field rim (``stds[k]["theta_rim_deg"]``, every sensor k) deviates by more than
    :data:`DOUBTFUL_THETA_RIM_STD_DEG`; else good."""
    verdicts = []
    for k, tr in enumerate(transforms, start=1):
        turn, spread = tr.max_relative_rotation_deg, tr.axis_spread
        if turn < MIN_FRAME_ROTATION_DEG:
            reason = (f"the frames barely rotate (at most {turn:.2f} deg between two frames, under "
                      f"{MIN_FRAME_ROTATION_DEG:g}): the rig transform of sensor {k} is weakly determined")
        elif spread < MIN_AXIS_SPREAD:
            reason = (f"the frames turn about one axis only (axis spread {spread:.3f}, under {MIN_AXIS_SPREAD:g}): the "
                      f"rotation of sensor {k} about it is weakly determined")
        else:
            reason = ""
        verdicts.append(Verdict(DOUBTFUL, (reason,)) if reason else
                        Verdict(GOOD, (f"the frames rotate by up to {turn:.1f} deg about axes of spread {spread:.2f}",)))
        if stds is None:
            continue
        rot, direction = stds[k]["rotation_deg"], stds[k]["baseline_direction_deg"]
        words = (f"sensor {k}'s rig transform: standard deviations {rot:.3g} deg (rotation), {direction:.3g} deg "
                 f"(baseline direction)")
        model = stds[k].get("lens_model", {})
        if model.get("rotation_deg", 0.0) > 0 or model.get("baseline_direction_deg", 0.0) > 0:
            words += (f", of which the lens models the data do not tell apart differ by {model['rotation_deg']:.3g} "
                      f"and {model['baseline_direction_deg']:.3g} deg")
        weak = not (rot <= DOUBTFUL_ROTATION_STD_DEG and direction <= DOUBTFUL_DIRECTION_STD_DEG)
        verdicts.append(Verdict(DOUBTFUL, (f"{words}, above {DOUBTFUL_ROTATION_STD_DEG:.3g} and "
                                           f"{DOUBTFUL_DIRECTION_STD_DEG:.3g}: weakly determined",)) if weak
                        else Verdict(GOOD, (words,)))
    for k, s in enumerate(stds or ()):
        rim = s.get("theta_rim_deg")
        if rim is None:
            continue
        words = f"lens {k}'s theta at its view-field rim: standard deviation {rim:.2g} deg"
        verdicts.append(Verdict(DOUBTFUL, (f"{words}, above {DOUBTFUL_THETA_RIM_STD_DEG:.2g}: theta(r) is weakly "
                                           f"determined near the rim (few matches there), it may be off by degrees",))
                        if not rim <= DOUBTFUL_THETA_RIM_STD_DEG else Verdict(GOOD, (words,)))
    return combine(*verdicts)


@dataclass(frozen=True, eq=False)
class RigLensCandidate:
    """One lens model tried for the whole rig (:func:`rig_lens_choice`): ``label`` its rung of
    :data:`core.pipeline.two_view.lens_choice.FISHEYE_LADDER` (or "each lens its own" for lenses of different
    makes), ``zero`` the indices of the lens parameters it holds at 0, ``adjustment`` the rig adjustment with
    every lens on it (one set of lens parameters for all when ``problem.share_model``), its ``problem``, the track
    id of each of its points (``track_ids``, (P,)) and the row of the
    tracks' observations of each of its observations (``rows``, (M,)), ``bic`` (:func:`rig_bic`; inf when not
    compared)."""

    label: str
    zero: tuple[int, ...]
    adjustment: RigBundleResult
    problem: RigBundleProblem
    track_ids: np.ndarray
    rows: np.ndarray
    bic: float = math.inf

    @property
    def n_lens_params(self) -> int:
        """The free lens parameters of all lenses (shared ones once; the view-field centres not counted)."""
        cameras = self.adjustment.cameras[:1] if self.problem.share_model else self.adjustment.cameras
        return sum(len(c.params) - len(self.zero) for c in cameras)


def rig_bic(adjustment: RigBundleResult, loss_scale_px: float, sigma_px: float, n_lens_params: int) -> float:
    """BIC = Σ_o c² ln(1 + e_o² / c²) / σ² + k ln(n) of a rig adjustment over ALL its observations (so that models
    whose inlier sets differ are compared on the same residuals): e_o the reprojection error (px) of observation
    o (one outside the lens's domain counts as an error of 100 c), c the Cauchy scale ``loss_scale_px``, σ
    ``sigma_px``, k ``n_lens_params`` (the free lens parameters of all lenses, shared ones once), n the residual
    count (2 per observation). As :func:`core.pipeline.two_view.lens_choice.bic_scores` (Schwarz 1978), lower is better."""
    c = float(loss_scale_px)
    e = np.where(np.isfinite(adjustment.reprojection_px), adjustment.reprojection_px, 100.0 * c)
    n = 2 * len(e)
    return float(np.sum(c * c * np.log1p((e / c) ** 2)) / sigma_px ** 2 + n_lens_params * math.log(n))


def rig_lens_choice(candidates: Sequence[RigLensCandidate], loss_scale_px: float
                    ) -> tuple[RigLensCandidate, list[RigLensCandidate], dict]:
    """The rig's lens model among ``candidates`` (each a rig adjustment with every lens on one ladder rung): the
    lowest :func:`rig_bic` (σ the richest candidate's σ̂); returns (the chosen, the candidates the data do not tell
    apart from it: BIC within :data:`core.pipeline.multi_view.lens_choice.MIN_BIC_GAIN`, the chosen included, each
    with its BIC, the record {label: BIC}). One candidate is returned as it is."""
    if len(candidates) == 1:
        return candidates[0], [candidates[0]], {candidates[0].label: None}
    richest = max(candidates, key=lambda c: (c.n_lens_params, -c.adjustment.sigma))
    sigma = richest.adjustment.sigma if math.isfinite(richest.adjustment.sigma) and richest.adjustment.sigma > 0 else 1.0
    scored = [replace(c, bic=rig_bic(c.adjustment, loss_scale_px, sigma, c.n_lens_params)) for c in candidates]
    best = min(scored, key=lambda c: c.bic)
    close = [c for c in scored if c.bic - best.bic <= MIN_BIC_GAIN]
    return best, close, {c.label: c.bic for c in scored}


def theta_rim_std_deg(camera: Camera, covariance: np.ndarray) -> float:
    """The deviation of ``camera``'s theta at its view-field rim (r = r_max, where the fewest matches lie and a rich
    model extrapolates), sqrt(∂θ/∂q Σ_q ∂θ/∂qᵀ) in degrees, from a covariance over its ``full_params`` (the lens
    parameters q first: :class:`core.optim.rig_ba.RigBundleResult`'s ``intrinsics_covariance`` or
    ``frames_intrinsics_covariance``); inf when the covariance is not finite."""
    r = np.array([camera.r_max])
    _, _, d_theta = camera.model.theta_derivatives(r, camera.params)
    P = len(camera.params)
    cov = np.asarray(covariance, float)[:P, :P]
    variance = float(d_theta[0] @ cov @ d_theta[0]) if np.all(np.isfinite(cov)) else math.inf
    return math.degrees(math.sqrt(max(variance, 0.0)))


def theta_rim_spread_deg(chosen: RigBundleResult, others: Sequence[RigBundleResult], k: int) -> float:
    """The largest |θ(r_max)| difference (deg) of lens k between ``chosen`` and ``others``, the adjustments of the
    lens models the data do not tell apart."""
    r = np.array([chosen.cameras[k].r_max])
    theta = chosen.cameras[k].theta_of_r(r)[0]
    return math.degrees(max((abs(float(o.cameras[k].theta_of_r(r)[0] - theta)) for o in others), default=0.0))


def adjustment_std(adjustment: RigBundleResult, k: int) -> tuple[dict, dict, dict]:
    """The standard deviations of sensor k's rig transform and lens from the rig adjustment alone, each {"rotation_deg",
    "baseline_direction_deg", "baseline_length" (:func:`core.optim.rig_ba.sensor_std`), "theta_rim_deg"
    (:func:`theta_rim_std_deg`)}: (the reported ones, each the larger of the two others, the covariance's (σ̂² (JᵀJ)⁻¹:
    independent residuals), the frames' (the cluster-robust covariance, :func:`core.optim.cluster_covariance.frames_covariance`:
    residuals correlated within a frame, as the keypoints' are)), so that a deviation never falls below the
    covariance's (``bench/rig_floor.py --jackknife`` sets both beside the refitted delete-one-frame jackknife)."""
    parts = {}
    for name, sensor_cov, lens_cov in (
            ("covariance", adjustment.sensor_covariance[k], adjustment.intrinsics_covariance[k]),
            ("frames", adjustment.frames_sensor_covariance[k], adjustment.frames_intrinsics_covariance[k])):
        parts[name] = sensor_std(adjustment.sensor_from_rig[k], sensor_cov)
        parts[name]["theta_rim_deg"] = theta_rim_std_deg(adjustment.cameras[k], lens_cov)
    return ({q: max(v, parts["frames"][q]) for q, v in parts["covariance"].items()}, parts["covariance"],
            parts["frames"])


def shared_start(cameras: Sequence[Camera]) -> list[Camera]:
    """The cameras (one model, lenses of one make) with the mean of their model parameters as one theta(r / r_max)
    (each lens's divided by its :func:`core.optim.rig_ba.shared_model_scales` row, averaged, scaled back), each
    keeping its view field: the start of an adjustment whose lenses share theta(r / r_max)
    (``RigBundleProblem.share_model``). Raises RigBundleError for lenses that cannot share one."""
    factors = shared_model_scales(cameras)
    params = np.mean([c.params / f for c, f in zip(cameras, factors)], axis=0)
    return [c.with_params(params * f) for c, f in zip(cameras, factors)]


def rig_errors_deg(found: Rigid3, other: Rigid3) -> tuple[float, float]:
    """(rotation angle, angle between the baseline directions) in degrees between two sensor_from_rig."""
    rot = math.degrees(float(angle_between_rotations(found.R, other.R)))
    ca, cb = found.center, other.center
    norm = float(np.linalg.norm(ca) * np.linalg.norm(cb))
    if not norm > 0:
        return rot, 0.0
    return rot, math.degrees(math.acos(max(-1.0, min(1.0, float(ca @ cb) / norm))))


def model_spread_deg(chosen: RigBundleResult, others: Sequence[RigBundleResult], k: int) -> tuple[float, float]:
    """(rotation, baseline direction) in degrees: the largest difference of sensor k's sensor_from_rig between the
    chosen rig adjustment and ``others`` (lens models the data do not tell apart): what the data cannot fix."""
    rot, direction = 0.0, 0.0
    for other in others:
        r, d = rig_errors_deg(chosen.sensor_from_rig[k], other.sensor_from_rig[k])
        rot, direction = max(rot, r), max(direction, d)
    return rot, direction


# ---- the driver --------------------------------------------------------------------------------------------
def calibrate_rig(sensors: Sequence[RigSensorInput], lens_matches: Sequence[Mapping[tuple[int, int], np.ndarray]],
                  n_frames: int, cross_matches: Mapping[tuple[int, int, int], np.ndarray] | None = None,
                  options: RigOptions | None = None, reporter: Reporter = NULL_REPORTER) -> RigCalibration:
    """Calibrate a rig of K >= 2 sensors from ``n_frames`` frames (module docstring): ``sensors`` K
    :class:`RigSensorInput`, ``lens_matches`` per sensor {(frame i, frame j): (N, 4) [x_i, y_i, x_j, y_j] px}
    (outliers allowed), ``cross_matches`` {(frame, sensor a, sensor b): (N, 4) [x_a, y_a, x_b, y_b]} (optional). Returns a
    :class:`RigCalibration`; raises InputError for bad input and RigCalibrationError when a lens's own calibration,
    the rig transform or the adjustment fails (the message names the sensor)."""
    t_start = time.perf_counter()
    options = options or RigOptions()
    seq = options.sequence
    sensors = tuple(sensors)
    K, F = len(sensors), int(n_frames)
    if K < 2 or not all(isinstance(s, RigSensorInput) for s in sensors):
        raise InputError(f"a rig needs at least 2 RigSensorInput, got {K}")
    if F < 3:
        raise InputError(f"a rig calibration needs at least 3 frames, got {n_frames!r}")
    lens_matches, cross = _checked_matches(lens_matches, cross_matches, K, F)
    steps: list[dict] = []
    warnings: list[str] = []

    # 1. every lens alone
    lenses: list[SequenceResult] = []
    for k, sensor in enumerate(sensors):
        reporter.check_cancelled()
        reporter.update(0.6 * k / K, f"sensor {k}: many-view calibration of its own frames")
        t0 = time.perf_counter()
        try:
            res = _lens_reconstruction(sensor, lens_matches[k], F, seq, SubReporter(reporter, 0.6 * k / K,
                                                                                     0.6 * (k + 1) / K))
        except EstimationError as exc:
            raise RigCalibrationError(f"sensor {k}{' (' + sensor.name + ')' if sensor.name else ''}: its own "
                                      f"calibration failed: {exc}") from None
        lenses.append(res)
        steps.append({"name": f"sensor {k}: many-view calibration ({seq.structure})", "model": res.camera.model.name,
                      "seconds": time.perf_counter() - t0, "rms_reprojection_px": float(res.rms_reprojection_px),
                      "verdict": res.verdict.to_dict()})
        warnings += [f"sensor {k}: {w}" for w in res.warnings]
    lens_verdicts = [Verdict(FAILED, tuple(f"sensor {k}'s own calibration failed: {r}" for r in res.verdict.reasons[:1]))
                     if res.verdict.failed else
                     Verdict(res.verdict.status, tuple(f"sensor {k}: {r}" for r in res.verdict.reasons[:1]))
                     for k, res in enumerate(lenses)]

    # 2. the rig transforms from the lenses' poses, the scale
    t0 = time.perf_counter()
    reporter.update(0.6, "the rig transform from the lenses' poses (rotation averaging, hand-eye translation)")
    transforms = []
    for k in range(1, K):
        try:
            transforms.append(rig_transform(lenses[0].poses, lenses[k].poses))
        except RigTransformError as exc:
            raise RigCalibrationError(f"sensor {k}: {exc}") from None
    unit = (options.baseline or 1.0) / float(np.linalg.norm(transforms[0].t))
    start = (Rigid3.identity(),) + tuple(Rigid3(tr.R, unit * tr.t) for tr in transforms)
    frames = tuple(Rigid3(p.R, unit * p.t) for p in lenses[0].poses)
    steps.append({"name": "rig transform (rotation averaging, hand-eye translation and scale)",
                  "seconds": time.perf_counter() - t0,
                  "sensors": [{"sensor": k, "rotation_residual_deg": float(np.max(tr.rotation_residual_deg)),
                               "scale_ratio": tr.mu, "axis_spread": tr.axis_spread,
                               "translation_condition": tr.translation_condition}
                              for k, tr in enumerate(transforms, start=1)]})

    # 3.-4. tracks checked against the rig, the rig adjustment per lens model; again once from the adjusted rig when
    # the adjustment moved it beyond what the tracks' epipolar check assumed (with the models the first round could
    # not tell apart from the chosen one, the chosen included)
    cams = [res.camera for res in lenses]
    on_ladder = all(ladder_rung(c) is not None for c in cams)
    same_make = options.one_make and on_ladder
    rungs = {label: zero for label, _, zero in FISHEYE_LADDER}
    models = {label: name for label, name, _ in FISHEYE_LADDER}
    own_rungs = [ladder_rung(c)[0] for c in cams] if on_ladder else []
    labels = list(dict.fromkeys(own_rungs + list(RIG_EXTRA_RUNGS))) if on_ladder else []
    # lenses not of one make on different rungs also keep their own models (one candidate more); only when none of
    # those rungs holds parameters at 0, as the adjustment fixes the same indices of every lens
    own_mixture = (not same_make and len(set(own_rungs)) > 1 and not any(rungs[label] for label in own_rungs))
    loss_scale = seq.loss_scale_sigmas * seq.two_view.sigma_px

    def ba_options(zero: tuple[int, ...]) -> BundleOptions:
        return BundleOptions(loss="cauchy", loss_scale_px=loss_scale,
                             freeze_intrinsics=() if seq.refine_centre else ("centre",), freeze_params=zero,
                             max_iterations=seq.max_iterations, pose_std=False,
                             point_iterations=RIG_POINT_ITERATIONS)

    def moved_onto(cameras, targets) -> list[Camera] | None:
        """The cameras, camera k moved onto the ladder rung ``targets[k]`` (least squares on theta(r)); None when
        one of them cannot reach it within :data:`MAX_START_ERROR_DEG`."""
        moved = []
        for c, label in zip(cameras, targets):
            if ladder_rung(c) is not None and ladder_rung(c)[0] == label:
                moved.append(c)
                continue
            try:
                cam, err = start_camera(c, models[label], rungs[label])
            except (CameraModelError, ValueError, np.linalg.LinAlgError):
                return None
            if not err <= MAX_START_ERROR_DEG:
                return None
            moved.append(cam)
        return moved

    def on_rungs(cameras, only) -> list[tuple[str, list[Camera], tuple[int, ...]]]:
        """(label, the cameras moved onto the rung (for lenses of one make with the mean of their parameters:
        the shared start; else each its own parameters), its fixed indices) of every rung of ``only`` (None: of
        ``labels``) all lenses reach, and for lenses not of one make on different rungs their own rungs
        (:data:`OWN_MODELS`)."""
        choices = [(label, [label] * K) for label in labels] + ([(OWN_MODELS, own_rungs)] if own_mixture else [])
        tried = []
        for label, targets in choices:
            if only is not None and label not in only:
                continue
            moved = moved_onto(cameras, targets)
            if moved is None:
                continue
            zero = () if label == OWN_MODELS else rungs[label]
            if same_make:
                try:
                    tried.append((label, shared_start(moved), zero))
                except RigBundleError:                 # a model without one scale parameter: not shared
                    continue
            else:
                tried.append((label, moved, zero))
        return tried or [(OWN_MODELS, list(cameras), ())]

    def one_round(cameras, start_, frames_, share: tuple[float, float], only=None):
        t0 = time.perf_counter()
        reporter.update(share[0], "tracks over the rig's sensors and frames")

        def poses_of(f: int, k: int) -> Rigid3:
            return start_[k] @ frames_[f]

        tracks, points, valid, counts, conflicting = _rig_tracks(cameras, poses_of, lens_matches, cross, K, F, seq)
        steps.append({"name": "rig tracks (epipolar check, per-track consistency)",
                      "seconds": time.perf_counter() - t0, "tracks": int(tracks.n_tracks),
                      "triangulated": int(valid.sum()), "conflicting_tracks": conflicting,
                      "lens_matches_kept": counts["lens"], "cross_matches_kept": counts["cross"]})
        prior = None
        if seq.refine_centre:
            from core.viewfield.joint import centre_std_px

            prior = CentrePrior([c.view_field.center for c in cameras],
                                [centre_std_px(c.view_field) if seq.centre_prior_px is None
                                 else np.full(2, float(seq.centre_prior_px)) for c in cameras], seq.two_view.sigma_px)
        tried = on_rungs(cameras, only)
        candidates, failures = [], []
        for n, (label, cams_n, zero) in enumerate(tried):
            reporter.check_cancelled()
            sub = SubReporter(reporter, share[0] + (share[1] - share[0]) * n / len(tried),
                              share[0] + (share[1] - share[0]) * (n + 1) / len(tried))
            try:
                problem, track_ids, rows = _rig_problem(cams_n, start_, frames_, tracks, points, valid, K, prior,
                                                        same_make and label != OWN_MODELS)
                ba = rig_bundle_adjust(problem, ba_options(zero), sub)
                candidates.append(RigLensCandidate(label, zero, ba, problem, track_ids, rows))
            except (BundleError, CameraModelError, GeometryError, np.linalg.LinAlgError, RigCalibrationError) as exc:
                failures.append(f"{label}: {exc}")
        if not candidates:
            raise RigCalibrationError("the rig bundle adjustment failed: " + "; ".join(failures))
        chosen, close, scores = rig_lens_choice(candidates, loss_scale)
        steps.append({"name": "rig lens model (one for lenses of one make: rig adjustment per model, BIC)",
                      "one_make": bool(same_make), "model": chosen.label, "bic": scores,
                      "not_told_apart": [c.label for c in close if c is not chosen], "failed": failures,
                      "min_bic_gain": MIN_BIC_GAIN})
        return tracks, counts, chosen, close

    t0 = time.perf_counter()
    tracks, counts, chosen, close = one_round(cams, start, frames, (0.65, 0.8))
    moved = [rig_errors_deg(chosen.adjustment.sensor_from_rig[k], start[k]) for k in range(1, K)]
    rounds = 1
    if max(max(r / REROUND_ROTATION_DEG, d / REROUND_DIRECTION_DEG) for r, d in moved) > 1.0:
        ba0, rounds = chosen.adjustment, 2
        tracks, counts, chosen, close = one_round(list(ba0.cameras), ba0.sensor_from_rig, ba0.rig_from_world,
                                                  (0.8, 0.95), {c.label for c in close})
    if cross and counts["cross"][0] == 0:
        warnings.append("no match between the sensors agrees with the rig transform of the lenses' poses")
    ba, track_ids, rows = chosen.adjustment, chosen.track_ids, chosen.rows
    # points whose inlier rays meet at under min_parallax_deg have no determined depth (far, or a baseline of
    # a few cm): dropped as the single-lens path drops them, else they frame the 3D pane millions of metres away;
    # their singular blocks also leave the covariance undetermined, so the rig is adjusted once more without them
    images_from_world = [s @ p for p in ba.rig_from_world for s in ba.sensor_from_rig]
    n_adjusted = len(ba.points3d)
    try:
        points3d, kept_ids, _ = final_points(ba, track_ids, rows, tracks, images_from_world, seq, warnings, "rig: ")
    except EstimationError as exc:
        raise RigCalibrationError(f"the rig bundle adjustment: {exc}") from None
    if len(kept_ids) < len(track_ids):
        keep_point = np.isin(track_ids, kept_ids)
        obs = chosen.problem.observations
        keep_obs = keep_point[obs[:, 2].astype(np.int64)]
        renumber = np.cumsum(keep_point) - 1
        again = RigBundleProblem(ba.cameras, ba.sensor_from_rig, ba.rig_from_world, ba.points3d[keep_point],
                                 np.column_stack([obs[keep_obs, :2], renumber[obs[keep_obs, 2].astype(np.int64)],
                                                  obs[keep_obs, 3:]]), chosen.problem.centre_prior,
                                 chosen.problem.share_model)
        try:
            ba = rig_bundle_adjust(again, ba_options(chosen.zero), SubReporter(reporter, 0.95, 1.0))
        except (BundleError, CameraModelError, GeometryError, np.linalg.LinAlgError) as exc:
            raise RigCalibrationError(f"the rig bundle adjustment without the points of no parallax failed: "
                                      f"{exc}") from None
        points3d = ba.points3d
    stds = []
    others = [c.adjustment for c in close if c is not chosen]
    for k in range(K):
        adjustment, covariance, frames = adjustment_std(ba, k)
        model_rot, model_dir = model_spread_deg(ba, others, k) if k else (0.0, 0.0)
        model_rim = theta_rim_spread_deg(ba, others, k)
        s = {"rotation_deg": math.hypot(adjustment["rotation_deg"], model_rot),
             "baseline_direction_deg": math.hypot(adjustment["baseline_direction_deg"], model_dir),
             "baseline_length": adjustment["baseline_length"],
             "theta_rim_deg": math.hypot(adjustment["theta_rim_deg"], model_rim),
             "adjustment": adjustment, "covariance": covariance, "frames": frames,
             "lens_model": {"rotation_deg": model_rot, "baseline_direction_deg": model_dir, "theta_rim_deg": model_rim}}
        s["params"] = {n: float(v) for n, v in zip(ba.cameras[k].model.param_names, ba.intrinsics_std[k])}
        stds.append(s)
    turned = [math.degrees(float(angle_between_rotations(a.R, b.R))) for a, b in zip(start, ba.sensor_from_rig)]
    steps.append({"name": "rig bundle adjustment", "seconds": time.perf_counter() - t0,
                  "rms_reprojection_px": float(ba.rms_px), "observations": int(len(ba.inlier_mask)),
                  "inliers": int(ba.inlier_mask.sum()), "points3d": int(len(points3d)),
                  "points_dropped_low_parallax": int(n_adjusted - len(points3d)),
                  "iterations": ba.iterations, "termination": ba.termination,
                  "rotation_change_deg": [float(v) for v in turned[1:]], "rounds": rounds,
                  "shared_lens": bool(chosen.problem.share_model)})
    verdict = combine(*lens_verdicts, rig_verdict(transforms, stds))
    sensors_out = tuple(SensorCalibration(k, ba.cameras[k], ba.sensor_from_rig[k], stds[k], lenses[k])
                        for k in range(K))
    reporter.update(1.0, f"rig calibrated: {K} sensors, {F} frames, RMS {ba.rms_px:.3f} px")
    return RigCalibration(sensors_out, ba.rig_from_world, points3d, float(ba.rms_px), start, tuple(transforms),
                          options.baseline is not None, tuple(steps), tuple(warnings), verdict,
                          time.perf_counter() - t_start, ba)


def rig_json(calibration: RigCalibration) -> list[dict]:
    """The ``"rig"`` list of RESULT.json: per sensor {"sensor": k, "R": 3x3, "t": [3] (sensor_from_rig, X_sensor =
    R X_rig + t; sensor 0 the identity), "view_field": the sensor's view field (its own image coordinates, after
    the adjustment), "camera": the camera dict of RESULT.json (with that view field),
    "theta_of_r": [[r, theta], ...] (64 samples, px and rad, as RESULT.json's), "std": {"rotation_deg",
    "baseline_direction_deg", "baseline_length", "params"}} (null where the adjustment left a deviation
    undetermined: an infinite or NaN one from a singular covariance, as JSON holds no such number)."""

    def finite_or_none(v) -> float | None:
        return float(v) if math.isfinite(float(v)) else None

    out = []
    for s in calibration.sensors:
        out.append({"sensor": int(s.sensor), "R": [[float(v) for v in row] for row in s.sensor_from_rig.R],
                    "t": [float(v) for v in s.sensor_from_rig.t], "view_field": s.camera.view_field.to_dict(),
                    "camera": s.camera.to_dict(),
                    "theta_of_r": [[float(r), float(th)] for r, th in s.camera.theta_of_r_table(64)],
                    "std": {k: ({n: finite_or_none(x) for n, x in v.items()} if isinstance(v, dict)
                                else finite_or_none(v)) for k, v in s.std.items()}})
    return out
