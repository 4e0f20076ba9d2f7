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
   deviations of the rig's parameters from its covariance (:func:`core.optim.rig_ba.sensor_std`). The points
   without parallax after it (rays meeting at under ``min_parallax_deg``) are dropped.

Inputs are plain: per sensor a :class:`RigSensorInput` (its view field in its own image coordinates, the image
size, a camera family), per sensor the matches {(frame i, frame j): (N, 4) [x_i, y_i, x_j, y_j]}, optionally
{(frame f, sensor a, sensor b): (N, 4) [x_a, y_a, x_b, y_b]} between two sensors of one frame. The rig data model
(``RigSensor(name, region, view_field, sensor_from_rig)``, X_sensor = R X_rig + t, sensor 0 the reference) takes
the result as it is.

The verdict (:mod:`core.pipeline.verdict`) fails when a lens's own calibration failed, and is doubtful when the
frames barely rotate or turn about one axis only (the rig's rotation is then weakly determined) or when the
adjustment's standard deviations leave the rig undetermined; it never reports a confident rig from such frames.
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
from core.optim.rig_ba import RigBundleEvaluator, RigBundleProblem, RigBundleResult, rig_bundle_adjust, sensor_std
from core.pipeline.multi_view.incremental import reconstruct_incremental
from core.pipeline.multi_view.sequence import (SEQUENCE_POINT_ITERATIONS, SequenceOptions, SequenceResult,
                                               consistent_observations, final_points, reconstruct_sequence,
                                               triangulate_tracks)
from core.pipeline.multi_view.tracks import build_tracks
from core.pipeline.rig.transform_averaging import RigTransform, RigTransformError, rig_transform
from core.pipeline.two_view.hierarchy import CAMERA_CHOICES
from core.scene.tracks import Tracks
from core.pipeline.verdict import DOUBTFUL, FAILED, GOOD, Verdict, combine
from core.viewfield.precalibration import ViewField

#: below this largest rotation between two frames (deg) the rig's rotation is weakly determined (doubtful)
MIN_FRAME_ROTATION_DEG = 5.0
#: below this spread of the frames' rotation axes (second over first singular value) the frames turned about one
#: axis only and the rig's rotation about it is weakly determined (doubtful)
MIN_AXIS_SPREAD = 0.05
#: standard deviations above which the adjusted rig is doubtful: rotation (deg), baseline direction (deg)
DOUBTFUL_ROTATION_STD_DEG = 0.5
DOUBTFUL_DIRECTION_STD_DEG = 5.0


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
    of sensor 1's baseline (any unit; None: 1, the rig up to scale)."""

    sequence: SequenceOptions = field(default_factory=lambda: SequenceOptions(structure="incremental"))
    baseline: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.sequence, SequenceOptions):
            raise InputError(f"sequence must be SequenceOptions, got {type(self.sequence).__name__}")
        if self.baseline is not None and not (isinstance(self.baseline, (int, float)) and math.isfinite(self.baseline)
                                              and self.baseline > 0):
            raise InputError(f"baseline must be None or a length > 0, got {self.baseline!r}")


@dataclass(frozen=True, eq=False)
class SensorCalibration:
    """One calibrated sensor: camera (after the rig adjustment), sensor_from_rig (X_sensor = R X_rig + t),
    std: {"rotation_deg", "baseline_direction_deg", "baseline_length", "params": {name: std}} (zero for sensor 0,
    the reference; sensor 1's baseline length is the scale), lens: the lens's own many-view result (its camera
    before the rig adjustment: ``lens.camera``)."""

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


def _rig_problem(cameras, sensors, frames, tracks, points, valid, K: int, prior):
    """(the :class:`RigBundleProblem` of the kept observations of the valid tracks, without the observations whose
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
        problem = RigBundleProblem(cameras, sensors, frames, points[ids], ba_obs, prior)
        evaluator = RigBundleEvaluator(problem)
        r0, _ = evaluator(evaluator.initial_values())
        inside = np.isfinite(r0[:2 * len(rows)].reshape(-1, 2)).all(axis=1)
        if inside.all():
            return problem, ids, rows
        use[rows[~inside]] = False
    raise RigCalibrationError("the rig's tracks keep projecting outside the lenses' domains at the start")


def rig_verdict(transforms: Sequence[RigTransform], stds: Sequence[dict] | None = None) -> Verdict:
    """The verdict on each sensor k >= 1's rig transform from its :class:`RigTransform` (the frames' motion) and,
    after the adjustment, its standard deviations ``stds[k]`` (:func:`core.optim.rig_ba.sensor_std`): doubtful when
    the largest rotation between two frames is under :data:`MIN_FRAME_ROTATION_DEG`, when the rotation axes'
    spread is under :data:`MIN_AXIS_SPREAD` (the rig's rotation is then weakly determined), or when the deviations
    exceed :data:`DOUBTFUL_ROTATION_STD_DEG` / :data:`DOUBTFUL_DIRECTION_STD_DEG`; else good."""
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
        weak = not (rot <= DOUBTFUL_ROTATION_STD_DEG and direction <= DOUBTFUL_DIRECTION_STD_DEG)
        verdicts.append(Verdict(DOUBTFUL, (f"{words}, above {DOUBTFUL_ROTATION_STD_DEG:g} and "
                                           f"{DOUBTFUL_DIRECTION_STD_DEG:g}: weakly determined",)) if weak
                        else Verdict(GOOD, (words,)))
    return combine(*verdicts)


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

    # 3. tracks over every sensor of every frame
    t0 = time.perf_counter()
    reporter.update(0.65, "tracks over the rig's sensors and frames")
    cams = [res.camera for res in lenses]

    def poses_of(f: int, k: int) -> Rigid3:
        return start[k] @ frames[f]

    tracks, points, valid, counts, conflicting = _rig_tracks(cams, poses_of, lens_matches, cross, K, F, seq)
    steps.append({"name": "rig tracks (epipolar check, per-track consistency)", "seconds": time.perf_counter() - t0,
                  "tracks": int(tracks.n_tracks), "triangulated": int(valid.sum()), "conflicting_tracks": conflicting,
                  "lens_matches_kept": counts["lens"], "cross_matches_kept": counts["cross"]})
    if cross and counts["cross"][0] == 0:
        warnings.append("no match between the sensors agrees with the rig transform of the lenses' poses")

    # 4. the rig adjustment
    t0 = time.perf_counter()
    reporter.update(0.7, "rig bundle adjustment")
    prior = None
    if seq.refine_centre:
        from core.viewfield.joint import centre_std_px

        prior = CentrePrior([c.view_field.center for c in cams],
                            [centre_std_px(c.view_field) if seq.centre_prior_px is None
                             else np.full(2, float(seq.centre_prior_px)) for c in cams], seq.two_view.sigma_px)
    try:
        problem, track_ids, rows = _rig_problem(cams, start, frames, tracks, points, valid, K, prior)
        ba = rig_bundle_adjust(problem, BundleOptions(
            loss="cauchy", loss_scale_px=seq.loss_scale_sigmas * seq.two_view.sigma_px,
            freeze_intrinsics=() if seq.refine_centre else ("centre",), max_iterations=seq.max_iterations,
            pose_std=False, point_iterations=SEQUENCE_POINT_ITERATIONS), SubReporter(reporter, 0.7, 1.0))
    except (BundleError, CameraModelError, GeometryError, np.linalg.LinAlgError) as exc:
        raise RigCalibrationError(f"the rig bundle adjustment failed: {exc}") from None
    # points whose inlier rays meet at under min_parallax_deg have no determined depth (far, or a baseline of
    # a few cm): dropped as the single-lens path drops them, else they frame the 3D pane millions of metres away
    images_from_world = [s @ p for p in ba.rig_from_world for s in ba.sensor_from_rig]
    try:
        points3d, _, _ = final_points(ba, track_ids, rows, tracks, images_from_world, seq, warnings, "rig: ")
    except EstimationError as exc:
        raise RigCalibrationError(f"the rig bundle adjustment: {exc}") from None
    stds = []
    for k in range(K):
        s = sensor_std(ba.sensor_from_rig[k], ba.sensor_covariance[k])
        s["params"] = {n: float(v) for n, v in zip(ba.cameras[k].model.param_names, ba.intrinsics_std[k])}
        stds.append(s)
    turned = [math.degrees(float(angle_between_rotations(a.R, b.R))) for a, b in zip(start, ba.sensor_from_rig)]
    steps.append({"name": "rig bundle adjustment", "seconds": time.perf_counter() - t0,
                  "rms_reprojection_px": float(ba.rms_px), "observations": int(len(ba.inlier_mask)),
                  "inliers": int(ba.inlier_mask.sum()), "points3d": int(len(points3d)),
                  "points_dropped_low_parallax": int(len(ba.points3d) - len(points3d)),
                  "iterations": ba.iterations, "termination": ba.termination,
                  "rotation_change_deg": [float(v) for v in turned[1:]]})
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
