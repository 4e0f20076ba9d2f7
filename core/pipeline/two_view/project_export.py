"""Save a two-view autocalibration result as a project folder (:mod:`core.io.project`) the GUI opens.

Contents: the two images (copied into ``images/``), every tentative match as a point track with two
observations (track id = match index) and its inlier flag, the calibration (camera type = the chosen
family), the reconstruction (pose 0 = identity, pose 1 = (R, t), the triangulated inliers with the
colour of image 1) and the step log. A project needs image files: when the result came from a
MATCHES.json without images, two stand-in images of the given size are written (mid grey with the
view-field ellipse drawn), named ``matches_view1.png`` / ``matches_view2.png``, so that the tracks and
the calibration can still be inspected.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from core.geometry.transforms import Rigid3
from core.io.atomic import atomic_write
from core.scene.project import ImageInfo, Project, Reconstruction, StepRecord
from core.io.project import import_images, new_project, save_project
from core.scene.tracks import Tracks
from core.pipeline.two_view.autocalibrate import TwoViewResult


def _stand_in_images(folder: Path, result: TwoViewResult) -> list[Path]:
    import cv2

    w, h = result.image_size
    out = []
    vfs = (result.camera.view_field, result.camera2().view_field)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    for k, vf in enumerate(vfs, start=1):
        img = np.full((h, w, 3), 128, np.uint8)
        pts = np.round(vf.boundary(720)).astype(np.int32)
        cv2.polylines(img, [pts], True, (0, 200, 0), 1, cv2.LINE_AA)
        path = folder / "images" / f"matches_view{k}.png"
        ok, png = cv2.imencode(".png", img)
        if not ok:
            raise OSError(f"{path}: cannot be encoded as PNG")
        atomic_write(path, lambda f, data=png: f.write(data), binary=True)  # complete or absent, no copy
        out.append(path)
    return out


def _colours(image_path: Path, pixels: np.ndarray) -> np.ndarray:
    from core.io.images import read_image_or_none

    img = read_image_or_none(image_path)
    if img is None or len(pixels) == 0:
        return np.zeros((len(pixels), 3), np.uint8)
    x = np.clip(np.round(pixels[:, 0]).astype(int), 0, img.shape[1] - 1)
    y = np.clip(np.round(pixels[:, 1]).astype(int), 0, img.shape[0] - 1)
    return img[y, x, ::-1].astype(np.uint8)  # BGR -> RGB


def two_view_project(result: TwoViewResult, folder: str | Path, image_paths=None, name: str | None = None
                     ) -> Project:
    """Build (not save) the project of ``result`` in ``folder`` (images are copied in now)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = import_images(folder, image_paths) if image_paths else _stand_in_images(folder, result)
    base = new_project(folder, paths, name)
    vfs = (result.camera.view_field, result.camera2().view_field)
    images = tuple(ImageInfo(im.path, im.size, vf) for im, vf in zip(base.images, vfs))
    n = len(result.matches)
    ids = np.arange(n, dtype=float)
    obs = np.concatenate([np.column_stack([ids, np.zeros(n), result.matches[:, :2]]),
                          np.column_stack([ids, np.ones(n), result.matches[:, 2:]])])
    inlier = np.concatenate([result.inlier_mask, result.inlier_mask])
    idx = result.point_match_index
    rec = Reconstruction(cams_from_world=(Rigid3.identity(), Rigid3(result.R, result.t)),
                         pose_valid=np.ones(2, bool), points3d=np.asarray(result.points3d, float),
                         point_colors=_colours(folder / images[0].path, result.matches[idx, :2]),
                         point_track_ids=idx.astype(np.int64))
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    log = [StepRecord(s["name"], s["model"], int(s["inliers"]), float(s["seconds"]),
                      f"threshold {s.get('threshold_px', 0.0):.3g} px", stamp,
                      {k: float(v) for k, v in s.get("params", {}).items()})
           for s in result.steps]
    if result.choice:
        log.append(StepRecord("model selection (GRIC)", result.camera.model.name, int(result.inlier_mask.sum()),
                              0.0, result.choice, stamp))
    for w in result.warnings:
        log.append(StepRecord("warning", result.camera.model.name, int(result.inlier_mask.sum()), 0.0, w, stamp))
    return Project(name=base.name, images=images, fov_deg=float(result.fov_deg), camera_type=result.family
                   if result.family in ("fisheye", "paracatadioptric", "hyperbolic") else "auto",
                   calibration=result.camera, points=Tracks(obs), point_inlier=inlier, reconstruction=rec,
                   log=tuple(log), folder=base.folder)


def save_two_view_project(result: TwoViewResult, folder: str | Path, image_paths=None,
                          name: str | None = None) -> Project:
    """Build and save the project (atomically per file); returns the saved project."""
    return save_project(two_view_project(result, folder, image_paths, name), folder)
