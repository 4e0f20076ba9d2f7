"""A small reconstructed project for the export tests: three 95-deg-half-angle stereographic views.

Image k (64 x 64) has the colour (R, G, B) = (4 x, 4 y, 40 k + 20) at pixel (x, y) ((0, 0) = centre of
the top-left pixel), so the expected colour of a track is a mean the tests compute from the
observations alone. Observations are exact projections plus Gaussian noise ``sigma`` px; every
fifth observation of a reconstructed track is an outlier (displaced, point_inlier False); some
tracks have no 3D point; track ids are not the point indices.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import skew
from core.geometry.transforms import Rigid3
from core.scene.project import ImageInfo, Project, Reconstruction
from core.scene.tracks import LineTracks, Tracks
from core.viewfield.precalibration import ViewField

SIZE = (64, 64)
THETA_MAX_DEG = 95.0


def gradient_image(k: int) -> np.ndarray:
    """(64, 64, 3) BGR uint8: R = 4 x, G = 4 y, B = 40 k + 20."""
    y, x = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    return np.dstack([np.full_like(x, 40 * k + 20), 4 * y, 4 * x]).astype(np.uint8)


def expected_rgb(k: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The colour (N, 3) of image k at pixels xy (N, 2) (bilinear of a linear ramp is exact)."""
    return np.column_stack([4 * xy[:, 0], 4 * xy[:, 1], 40 * k + 20]).astype(float)


def stereographic_camera(view_field: ViewField | None = None) -> Camera:
    """theta = 2 atan(r / 2f) with theta(r_max) = 95 deg."""
    vf = view_field or ViewField.circle(31.5, 31.5, 30.0)
    f = vf.r_max / (2 * math.tan(math.radians(THETA_MAX_DEG) / 2))
    return Camera(make_model("stereographic"), np.array([f]), vf)


def rotation(axis, deg: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = skew(axis)
    a = math.radians(deg)
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def export_project(folder: Path, n_points: int = 80, sigma: float = 0.0, seed: int = 1,
                   camera: Camera | None = None, with_lines: bool = True) -> Project:
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    camera = camera or stereographic_camera()
    names = [f"images/v{k}.png" for k in range(3)]
    for k, n in enumerate(names):
        (folder / n).parent.mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(folder / n), gradient_image(k))
    rotations = [rotation([0, 1, 0], 0), rotation([0.2, 1, 0.1], 25), rotation([1, 0.3, 0], -30)]
    centres = np.array([[0.0, 0, 0], [0.5, 0.1, 0], [1.0, -0.2, 0.3]])
    poses = tuple(Rigid3(R, -R @ c) for R, c in zip(rotations, centres))
    # points in front of and around the cameras, some beyond 90 deg off axis
    dirs = rng.normal(size=(n_points, 3))
    dirs[:, 2] = np.abs(dirs[:, 2]) * 1.5
    points = centres.mean(0) + 4 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    track_ids = 7 + 3 * rng.permutation(n_points)  # not the point index, not sorted
    rows = []
    for k in range(3):
        X_cam = poses[k].apply(points)
        px, vis = camera.rays_to_pixels(X_cam)
        inside = vis & np.all((px >= 0) & (px <= np.array(SIZE) - 1), axis=1)
        for j in np.flatnonzero(inside):
            rows.append([track_ids[j], k, *(px[j] + sigma * rng.normal(size=2))])
    # two tracks seen in images 0 and 1 with no 3D point
    rows += [[1, 0, 10.0, 12.0], [1, 1, 11.0, 13.0], [4, 0, 40.0, 30.0], [4, 2, 41.0, 31.0]]
    obs = np.array(rows, float)
    inlier = np.ones(len(obs), bool)
    reconstructed = np.isin(obs[:, 0], track_ids)
    outliers = np.flatnonzero(reconstructed)[::5]
    inlier[outliers] = False
    obs[outliers, 2:4] = np.clip(obs[outliers, 2:4] + 9.0, 0, SIZE[0] - 1)
    lines3d = rng.normal(size=(4, 6)) if with_lines else np.zeros((0, 6))
    rec = Reconstruction(poses, np.array([True, True, True]), points,
                         np.full((n_points, 3), 7, np.uint8), track_ids.astype(np.int64),
                         lines3d, np.arange(len(lines3d), dtype=np.int64))
    images = tuple(ImageInfo(n, SIZE, camera.view_field) for n in names)
    return Project("export room", images, 2 * THETA_MAX_DEG, "fisheye", camera, Tracks(obs),
                   LineTracks.empty(), inlier, rec, folder=folder.resolve())
