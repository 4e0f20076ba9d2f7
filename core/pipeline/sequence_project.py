"""A sequence reconstruction of a project folder (:mod:`core.io.project`), saved into the project.

Input: the project's images (two or more, in order), their view fields (detected when missing) and point
tracks. Without tracks the consecutive images (k, k+1) and, for four images or more, the closing pair
(n-1, 0) are matched automatically (:func:`core.features.points.match_images`); a closing pair with too few
matches is left out (the sequence is then open). With tracks, the pairs are the consecutive images and the
closing pair, each with the tracks seen in both images as matches.

Output (:func:`reconstruct_project`): the project with the calibration, the reconstruction (poses, points
with the colour of their first image, track ids), the step log and, when the tracks were made here, the
tracks with their inlier flags. Track ids: the project's own when it had tracks (the id of the project track
holding a reconstructed track's first observation), else those of the new tracks.
"""

from __future__ import annotations

from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from core.errors import EstimationError, InputError
from core.io.project import Project, Reconstruction, StepRecord, save_project
from core.io.tracks import Tracks
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.pipeline.sequence import SequenceOptions, SequenceResult, reconstruct_sequence
from core.viewfield.precalibration import ViewField

#: fewest tentative matches of an automatically matched pair
MIN_PAIR_MATCHES = 16


def _read(path: Path):
    from core.io.images import read_image

    return read_image(path)


def _view_fields(project: Project, images, reporter: Reporter) -> list[ViewField]:
    vfs = []
    for k, info in enumerate(project.images):
        if info.view_field is not None:
            vfs.append(info.view_field)
            continue
        from core.viewfield.detect import detect_view_field

        reporter.update(0.0, f"detecting the view field of {info.path}")
        vfs.append(detect_view_field(images[k]).view_field)
    return vfs


def _pairs_from_tracks(tracks: Tracks, n: int) -> list[tuple[int, int, np.ndarray]]:
    keys = [(k, k + 1) for k in range(n - 1)] + ([(n - 1, 0)] if n > 2 else [])
    pairs = []
    for i, j in keys:
        _, ci, cj = tracks.pair(i, j)
        if (i, j) == (n - 1, 0) and len(ci) < MIN_PAIR_MATCHES:
            continue
        pairs.append((i, j, np.concatenate([ci, cj], axis=1)))
    return pairs


def _match_pairs(images, vfs, n: int, reporter: Reporter) -> tuple[list[tuple[int, int, np.ndarray]], list[str]]:
    from core.features.points import FeatureOptions, match_images

    keys = [(k, k + 1) for k in range(n - 1)] + ([(n - 1, 0)] if n >= 4 else [])
    pairs, notes = [], []
    for rank, (i, j) in enumerate(keys):
        reporter.check_cancelled()
        reporter.update(rank / len(keys), f"matching images {i} and {j}")
        found = match_images(images[i], images[j], vfs[i], vfs[j], FeatureOptions())
        if len(found.xy) < MIN_PAIR_MATCHES:
            if (i, j) == (n - 1, 0):
                notes.append(f"the closing pair ({i}, {j}) has only {len(found.xy)} matches: the sequence is open")
                continue
            raise EstimationError(f"only {len(found.xy)} tentative matches between images {i} and {j} "
                                  f"(need {MIN_PAIR_MATCHES})")
        pairs.append((i, j, np.asarray(found.xy, float)))
    return pairs, notes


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


def reconstruct_project(project: Project, options: SequenceOptions | None = None,
                        reporter: Reporter = NULL_REPORTER) -> tuple[SequenceResult, Project]:
    """Reconstruct the project's image sequence; returns (result, the updated project, not yet saved)."""
    n = len(project.images)
    if n < 2:
        raise InputError(f"project {project.folder}: a reconstruction needs at least 2 images, it has {n}")
    options = options or SequenceOptions()
    if options.camera == "auto" and project.camera_type in ("fisheye", "paracatadioptric", "hyperbolic"):
        options = replace(options, camera=project.camera_type)
    images = [_read(project.image_path(k)) for k in range(n)]
    vfs = _view_fields(project, images, reporter)
    notes: list[str] = []
    own_tracks = len(project.points) > 0
    if own_tracks:
        pairs = _pairs_from_tracks(project.points, n)
    else:
        pairs, notes = _match_pairs(images, vfs, n, SubReporter(reporter, 0.0, 0.2))
    size = project.images[0].size
    result = reconstruct_sequence(pairs, n, vfs, size, project.fov_deg, options,
                                  SubReporter(reporter, 0.2 if not own_tracks else 0.0, 1.0))
    if notes:
        result = replace(result, warnings=tuple(notes) + result.warnings)
    poses = np.stack([np.hstack([p.R, p.t[:, None]]) for p in result.poses])
    colours = _colours(images, result.tracks, result.point_track_ids)
    if own_tracks:
        track_ids = _project_ids(project.points, result.tracks)[result.point_track_ids]
        points, point_inlier = project.points, project.point_inlier
    else:
        track_ids = result.point_track_ids.astype(np.int64)
        points, point_inlier = result.tracks, result.observation_inlier
    rec = Reconstruction(poses=poses, pose_valid=np.ones(n, bool), points3d=np.asarray(result.points3d, float),
                         point_colors=colours, point_track_ids=track_ids)
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    log = [StepRecord(s["name"], s["model"], int(s["inliers"]), float(s["seconds"]), s.get("message", ""), stamp,
                      {k: float(v) for k, v in s.get("params", {}).items()}) for s in result.steps]
    log += [StepRecord("warning", result.camera.model.name, 0, 0.0, w, stamp) for w in result.warnings]
    vf_images = tuple(replace(im, view_field=cam.view_field if im.view_field is None else im.view_field)
                      for im, cam in zip(project.images, result.cameras))
    updated = replace(project, images=vf_images, calibration=result.camera, points=points,
                      point_inlier=point_inlier, reconstruction=rec, log=project.log + tuple(log),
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
