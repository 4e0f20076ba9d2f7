"""A project's camera rig, end to end: its frames and view fields, the matches per lens and across lenses, the rig
calibration (:func:`core.pipeline.rig.calibrate.calibrate_rig`) and the project updated with it (issue 21).

The one function the command line (``omnisfm reconstruct FOLDER --rig ...``) and the app's background job both
call is :func:`calibrate_project_rig`; the steps it chains are public for the app's walkthrough and for tests:

1. :func:`project_with_rig`: the rig and its frames. A project that holds a rig of the same layout keeps it (its
   sensors' view fields as the user left them in the view-field editor); otherwise the frames are grouped
   (:func:`core.scene.rig.frames_from_files`) and the view fields detected: for a shared frame file by
   :func:`core.viewfield.multi.detect_rig_view_fields` (split at the middle line), for one file per lens by
   :func:`core.viewfield.joint.lens_view_fields` on each lens's files. Every frame file of a shared layout must
   have the size of the first; the error names the file.
2. :func:`match_rig`: each lens's features (STRONG_FEATURES inside its view field) matched between its frames
   (:func:`core.pipeline.multi_view.sequence_project.match_all_pairs`) and, between lens 0 and every other lens
   of one frame, where their view fields overlap (the whole view field for side by side and one file per lens;
   the ring beyond :data:`DUAL_OVERLAP_RADIUS_FRACTION` of r_max for back-to-back lenses).
3. :func:`core.pipeline.rig.calibrate.calibrate_rig`, then :func:`calibrated_project`: the sensors get their
   camera, view field and sensor_from_rig; the reconstruction gets one pose per image (sensor 0's, the rig
   frame, for a shared frame file; each lens's own for one file per lens: sensor_from_rig @ rig_from_world) and
   the rig's points.

:func:`rig_result_json` is RESULT.json of a rig run: ``"rig"`` (:func:`core.pipeline.rig.calibrate.rig_json`), the
frames, the RMS, the steps, the warnings and the verdict.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from core.errors import InputError
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.parallel import Executor
from core.pipeline.rig.calibrate import (RigCalibration, RigCalibrationError, RigOptions, RigSensorInput,
                                         calibrate_rig, rig_json)
from core.scene.project import Project, Reconstruction
from core.scene.rig import SHARED_FILE_LAYOUTS, Rig, RigError, RigFrame, RigSensor, frames_from_files, sensor_images
from core.viewfield.precalibration import ViewField

#: cross-lens matches of back-to-back lenses are sought only beyond this fraction of each lens's r_max: the ring
#: past 90 degrees off-axis where lenses of more than 180 degrees see the same scene (the nominal field of view,
#: not the truth, sets it: 90 / 100 of r_max for an equidistant 200-degree lens, less a margin)
DUAL_OVERLAP_RADIUS_FRACTION = 0.85


def lenses_of_one_make(layout: str) -> bool:
    """Whether the lenses of a rig of ``layout`` are taken to be of one make (``RigOptions.one_make``): those that
    share one frame file ("side-by-side", "dual-fisheye": one product, one sensor behind both lenses) are; one file
    per lens ("files": a multi-camera robot may mix lenses) are not."""
    return layout in SHARED_FILE_LAYOUTS


def image_rig_options(camera: str = "auto", seed: int = 0, baseline: float | None = None,
                      refine_centre: bool = False, sigma_px: float | None = None) -> RigOptions:
    """The options of a rig calibrated from its frame images, as ``omnisfm reconstruct FOLDER --rig`` and the app's
    File > Calibrate the camera rig both run it: each lens's camera family ``camera`` (auto|fisheye|...), the seed,
    the incremental structure, the pixel noise ``sigma_px`` of matches found in images (None:
    :func:`core.pipeline.two_view.context.default_sigma_px` of images, 1 px), the view-field centre freed under its
    prior with ``refine_centre``, and ``baseline`` the distance between lens 0 and lens 1 in metres (None: the rig
    up to scale). ``one_make`` is left to :func:`calibrate_project_rig` (the layout's)."""
    from core.pipeline.multi_view.sequence import SequenceOptions
    from core.pipeline.two_view.context import TwoViewOptions, default_sigma_px

    sigma = default_sigma_px(True) if sigma_px is None else float(sigma_px)
    return RigOptions(SequenceOptions(camera=camera, seed=seed, structure="incremental", refine_centre=refine_centre,
                                      two_view=TwoViewOptions(sigma_px=sigma, seed=seed)), baseline=baseline)


@dataclass(frozen=True, eq=False)
class RigRun:
    """What :func:`calibrate_project_rig` returns: ``calibration`` (:class:`RigCalibration`), ``project`` (the
    project with the calibrated rig and its reconstruction), ``detection`` (one sentence on the view fields: found
    now, or taken from the project)."""

    calibration: RigCalibration
    project: Project
    detection: str


def _read(project: Project, path: str) -> np.ndarray:
    from core.io.images import read_image

    return read_image(Path(project.folder) / path)


def _check_sizes(project: Project, frames, layout: str) -> None:
    """RigError naming the first frame file whose size differs from the first frame's (per sensor for files)."""
    sizes = {im.path: tuple(im.size) for im in project.images}
    for s in range(len(frames[0].files)):
        first = frames[0].files[s]
        for frame in frames[1:]:
            path = frame.files[s]
            if sizes[path] != sizes[first]:
                what = "frame file" if layout in SHARED_FILE_LAYOUTS else f"file of sensor {s}"
                raise RigError(f"{what} {path} is {sizes[path][0]} x {sizes[path][1]} px; the rig's frames are "
                               f"{sizes[first][0]} x {sizes[first][1]} px (as {first})")


def rig_of_layout(project: Project, layout: str, pattern: str | None = None) -> Project:
    """The project with the rig its images are frames of, its view fields not detected yet (None): for a shared
    frame file the two halves (:func:`core.viewfield.multi.halves`, the sensors named as
    :data:`core.viewfield.multi.SENSOR_NAMES`), for "files" one sensor per name the pattern finds, its whole file.
    What File > New project of a camera rig records; :func:`project_with_rig` detects the view fields later.
    RigError naming the file for files the layout cannot group."""
    from core.viewfield.multi import SENSOR_NAMES, halves

    frames, names = frames_from_files([im.path for im in project.images], layout, pattern)
    sizes = {im.path: tuple(im.size) for im in project.images}
    _check_sizes(project, frames, layout)
    if layout in SHARED_FILE_LAYOUTS:
        w, h = sizes[frames[0].files[0]]
        sensors = tuple(RigSensor(n, r) for n, r in zip(SENSOR_NAMES[layout], halves(w, h)))
    else:
        sensors = tuple(RigSensor(n, (0, 0) + sizes[frames[0].files[k]]) for k, n in enumerate(names))
    return replace(project, rig=Rig(layout, sensors), rig_frames=frames)


def project_with_rig(project: Project, layout: str, pattern: str | None = None,
                     reporter: Reporter = NULL_REPORTER) -> tuple[Project, str]:
    """Step 1 (module docstring): the project with its rig and frames, and a sentence on the view fields.

    Parameters
    ----------
    project : Project
        Saved (its folder holds the images), its images the rig's frame files.
    layout : str
        "side-by-side", "dual-fisheye" or "files" (:data:`core.scene.rig.RIG_LAYOUTS`).
    pattern : str, optional
        For "files": the pattern holding ``{sensor}`` (:func:`core.scene.rig.frames_from_files`).

    Raises
    ------
    RigError
        Files the pattern does not group, unequal counts, a frame file of another size (each named), a project
        rig of another layout, a lens without a view field.
    """
    if project.folder is None:
        raise InputError("the project has no folder: save it before calibrating its rig")
    if project.rig is not None and project.rig_frames and project.rig.layout != layout:
        raise RigError(f"the project's rig is {project.rig.layout}, not {layout}: give --rig "
                       f"{project.rig.layout} or a folder without a rig")
    if project.rig is not None and project.rig_frames and all(s.view_field is not None for s in project.rig.sensors):
        rig, frames, words = project.rig, project.rig_frames, "the view fields of the project's rig"
        _check_sizes(project, frames, layout)
    else:
        if project.rig is not None and project.rig_frames and project.rig.layout == layout:
            frames, names = project.rig_frames, tuple(s.name for s in project.rig.sensors)  # as New project made it
        else:
            frames, names = frames_from_files([im.path for im in project.images], layout, pattern)
        if len(frames) < 3:
            raise RigError(f"a rig calibration needs at least 3 frames, the folder holds {len(frames)}")
        _check_sizes(project, frames, layout)
        if layout in SHARED_FILE_LAYOUTS:
            from core.viewfield.multi import detect_rig_view_fields

            images = [_read(project, f.files[0]) for f in frames]
            found = detect_rig_view_fields(images, layout, reporter=reporter)
            rig, words = found.rig, found.message
            _check_lenses_of_their_own(rig, words)
        else:
            from core.viewfield.joint import NO_BOUNDARY, lens_view_fields

            sensors = []
            for s, name in enumerate(names):
                reporter.check_cancelled()
                images = [_read(project, f.files[s]) for f in frames]
                lens = lens_view_fields(images, [f.files[s] for f in frames],
                                        reporter=SubReporter(reporter, s / len(names), (s + 1) / len(names)))
                h, w = images[0].shape[:2]
                sensors.append(RigSensor(name, (0, 0, w, h), None if lens.source == NO_BOUNDARY
                                         else lens.view_fields[0]))
            rig = Rig("files", tuple(sensors))
            words = "; ".join(f"sensor {s.name}: " + ("no view-field boundary" if s.view_field is None else
                              f"centre ({s.view_field.center[0]:.1f}, {s.view_field.center[1]:.1f}), radius "
                              f"{s.view_field.r_max:.1f} px") for s in rig.sensors)
        project = replace(project, rig=rig, rig_frames=frames)
    missing = [s for s in rig.sensors if s.view_field is None]
    if len(missing) == len(rig.sensors):
        raise RigError(f"no lens's view field was found in the {rig.layout} rig's frames ({words}): are they a "
                       f"rig's frames? Set the view fields in the view-field editor, or reconstruct the images "
                       f"without --rig")
    if missing:
        s = missing[0]
        raise RigError(f"sensor {s.name!r} (region {list(s.region)}): no view field was found ({words}); set it in "
                       f"the view-field editor")
    return project, words


def _check_lenses_of_their_own(rig: Rig, words: str) -> None:
    """RigError when a detected view field of a shared frame file is the arc of one circle cut by the middle line
    (its centre closer to the line than :data:`core.viewfield.multi.MIN_CUT_DISTANCE_FRACTION` of its half's width,
    :func:`core.viewfield.multi.detect_rig_view_fields`): the frames are one lens's, not a rig's. ``words``: the
    detection's sentence, quoted in the message."""
    from core.viewfield.multi import MIN_CUT_DISTANCE_FRACTION

    for k, s in enumerate(rig.sensors):
        if s.view_field is None:
            continue
        w = s.region[2]
        cut_distance = s.view_field.center[0] if s.region[0] > 0 else w - s.view_field.center[0]
        if cut_distance < MIN_CUT_DISTANCE_FRACTION * w:
            raise RigError(f"the frames do not look like a {rig.layout} rig's: the view field found in the "
                           f"{s.name} half is centred {cut_distance:.1f} px from the middle line, one lens cut in "
                           f"two ({words}); reconstruct a single lens's images without --rig")


def _frame_images(project: Project) -> list:
    """Per frame its shared image, or its images in sensor order."""
    rig = project.rig
    out = []
    for frame in project.rig_frames:
        images = [_read(project, f) for f in frame.files]
        out.append(images[0] if rig.layout in SHARED_FILE_LAYOUTS else images)
    return out


def _ring(features, vf: ViewField, fraction: float):
    from core.features.points import Features

    keep = vf.precalibrated_radius(features.xy) >= fraction * vf.r_max
    return Features(features.xy[keep], features.descriptors[keep], features.sizes[keep], features.detector,
                    None if features.angles is None else features.angles[keep])


def match_rig(rig: Rig, images, reporter: Reporter = NULL_REPORTER, cross_lens: bool = True,
              executor: Executor | None = None) -> tuple[list[dict], dict]:
    """Step 2 (module docstring) on ``images`` [sensor][frame] (H, W[, 3]) of the rig's sensors: per sensor
    {(i, j): (N, 4) [x_i, y_i, x_j, y_j] px} of frames i < j, and {(frame, 0, k): (N, 4) [x_0, y_0, x_k, y_k]}
    between lens 0 and lens k of a frame (with ``cross_lens``). Tentative: outliers included. Each lens's detection
    and pair matching run on ``executor`` (:mod:`core.parallel`; None: its default, one process per core)."""
    from core.features.guided import STRONG_FEATURES
    from core.features.points import match_features
    from core.pipeline.multi_view.sequence_project import detect_all, match_all_pairs

    K, F = len(rig.sensors), len(images[0])
    lens, feats = [], []
    for k, sensor in enumerate(rig.sensors):
        sub = SubReporter(reporter, 0.9 * k / K, 0.9 * (k + 1) / K)
        vfs = [sensor.view_field] * F
        f = detect_all(images[k], vfs, SubReporter(sub, 0.0, 0.3), executor)
        feats.append(f)
        lens.append(match_all_pairs(images[k], vfs, F, SubReporter(sub, 0.3, 1.0), features=f, executor=executor))
    cross: dict = {}
    if cross_lens:
        fraction = DUAL_OVERLAP_RADIUS_FRACTION if rig.layout == "dual-fisheye" else 0.0
        vf0 = rig.sensors[0].view_field
        for k in range(1, K):
            vfk = rig.sensors[k].view_field
            for f in range(F):
                reporter.check_cancelled()
                m = match_features(_ring(feats[0][f], vf0, fraction), _ring(feats[k][f], vfk, fraction),
                                   STRONG_FEATURES)
                cross[(f, 0, k)] = np.asarray(m.xy, float).reshape(-1, 4)
    reporter.update(1.0, f"{K} lenses of {F} frames matched")
    return lens, cross


def calibrated_project(project: Project, calibration: RigCalibration) -> Project:
    """Step 3's project (module docstring): the rig's sensors calibrated, one pose per image, the rig's points."""
    rig = project.rig
    sensors = tuple(RigSensor(s.name, s.region, c.camera.view_field, c.sensor_from_rig, c.camera)
                    for s, c in zip(rig.sensors, calibration.sensors))
    rig = Rig(rig.layout, sensors)
    index = {im.path: i for i, im in enumerate(project.images)}
    poses = [None] * len(project.images)
    for f, frame in enumerate(project.rig_frames):
        sensors_from_world = rig.sensors_from_world(calibration.rig_from_world[f])
        for k, path in enumerate(frame.files):
            poses[index[path]] = sensors_from_world[k]
    valid = np.array([p is not None for p in poses])
    from core.geometry.transforms import Rigid3

    points = np.asarray(calibration.points3d, float).reshape(-1, 3)
    rec = Reconstruction(tuple(p if p is not None else Rigid3.identity() for p in poses), valid, points,
                         np.full((len(points), 3), 200, np.uint8), np.arange(len(points), dtype=np.int64))
    return replace(project, rig=rig, reconstruction=rec)


def rig_bodies(project: Project) -> list[list]:
    """Per rig frame with a pose, its lenses' cam_from_world (:meth:`core.scene.rig.Rig.sensors_from_world` of its
    rig_from_world, the pose of its sensor-0 image: the rig frame is sensor 0's); [] without a rig or a
    reconstruction. What the 3D pane draws as one body per frame."""
    rec = project.reconstruction
    if project.rig is None or rec is None or len(rec.cams_from_world) != len(project.images):
        return []
    index = {im.path: i for i, im in enumerate(project.images)}
    bodies = []
    for frame in project.rig_frames:
        i = index.get(frame.files[0])
        if i is not None and rec.pose_valid[i]:
            bodies.append(project.rig.sensors_from_world(rec.cams_from_world[i]))
    return bodies


def calibrate_project_rig(project: Project, layout: str, pattern: str | None = None,
                          options: RigOptions | None = None, reporter: Reporter = NULL_REPORTER,
                          executor: Executor | None = None) -> RigRun:
    """Calibrate the rig whose frames are the project's images (module docstring, steps 1-3): view fields (found,
    or the project rig's), matches, :func:`calibrate_rig` with ``options`` (each lens's camera family from its
    ``sequence.camera``; lenses of one make when ``options.one_make`` or :func:`lenses_of_one_make`). Returns a
    :class:`RigRun`; raises RigError / InputError for bad input (naming the file
    or sensor) and RigCalibrationError when the calibration fails. Progress and cancel through ``reporter``; the
    matching on ``executor`` (:func:`match_rig`)."""
    options = options or RigOptions()
    project, words = project_with_rig(project, layout, pattern, SubReporter(reporter, 0.0, 0.25))
    reporter.update(0.25, words)
    rig = project.rig
    images = sensor_images(rig, _frame_images(project))
    lens_matches, cross = match_rig(rig, images, SubReporter(reporter, 0.25, 0.4), executor=executor)
    inputs = [RigSensorInput(s.view_field, s.size, options.sequence.camera, project.fov_deg, s.name)
              for s in rig.sensors]
    options = replace(options, one_make=options.one_make or lenses_of_one_make(layout))
    calibration = calibrate_rig(inputs, lens_matches, len(project.rig_frames), cross, options,
                                SubReporter(reporter, 0.4, 1.0))
    return RigRun(calibration, calibrated_project(project, calibration), words)


def rig_result_json(run: RigRun) -> dict:
    """RESULT.json of a rig run: ``"rig"`` (:func:`rig_json`), ``"layout"``, ``"frames"`` (their files),
    ``"n_frames"``, ``"scale_given"``, ``"rms_reprojection_px"``, ``"points3d"`` (count), ``"view_fields"`` (the
    detection's sentence), ``"steps"``, ``"warnings"``, ``"verdict"``, ``"seconds"``."""
    cal = run.calibration
    return {"layout": run.project.rig.layout, "rig": rig_json(cal), "n_frames": cal.n_frames,
            "frames": [list(f.files) for f in run.project.rig_frames], "scale_given": cal.scale_given,
            "rms_reprojection_px": float(cal.rms_reprojection_px), "points3d": int(len(cal.points3d)),
            "view_fields": run.detection, "steps": [dict(s) for s in cal.steps], "warnings": list(cal.warnings),
            "verdict": cal.verdict.to_dict(), "seconds": float(cal.seconds)}


__all__ = ["RigRun", "RigCalibrationError", "lenses_of_one_make", "image_rig_options", "project_with_rig", "match_rig",
           "calibrated_project",
           "calibrate_project_rig", "rig_result_json", "rig_bodies", "DUAL_OVERLAP_RADIUS_FRACTION"]
