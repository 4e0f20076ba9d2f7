"""A project folder of a synthetic turntable sequence (Mičušík–Pajdla §4.1.3): a 183° fish-eye (eq. 15
lens) in a box room, point tracks of every scene point in every view that sees it (sigma = 0.5 px), plain
grey JPEGs as images (the multi-view step reads them only for the point colours)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.scene.project import ImageInfo, Project
from core.io.project import save_project
from core.scene.tracks import Tracks
from core.synthetic import box_room, turntable
from core.synthetic.matches import observe
from core.viewfield.precalibration import ViewField

VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)
SIZE = (1000, 940)
SIGMA_PX = 0.5


def lens() -> Camera:
    return Camera(make_model("fisheye_rational"), [math.radians(91.5) * 1.04 / 450.0, 0.04 / 450.0 ** 2], VF)


def write_sequence(folder: Path, n_views: int = 4, step_deg: float = 90.0, radius: float = 0.3,
                   seed: int = 1, n_points: int = 400):
    """Write the project; returns (folder, true poses (cam_from_world Rigid3 list), the lens)."""
    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    poses = turntable(n_views, radius, step_deg)
    scene = box_room(seed=seed, n_surface=3 * n_points // 4, n_clutter=n_points // 4)
    obs = observe(lens(), poses, scene.points, SIGMA_PX, np.random.default_rng(seed + 1))
    grey = np.full((SIZE[1], SIZE[0], 3), 128, np.uint8)
    images = []
    for k in range(n_views):
        rel = f"images/view_{k}.jpg"
        if not cv2.imwrite(str(folder / rel), grey):
            raise OSError(f"cannot write {folder / rel}")
        images.append(ImageInfo(rel, SIZE, VF))
    view, point = np.nonzero(obs.visible)
    rows = np.column_stack([point, view, obs.pixels[view, point]]).astype(float)
    rows = rows[np.lexsort((rows[:, 1], rows[:, 0]))]
    seen = np.bincount(point, minlength=obs.visible.shape[1]) >= 2
    rows = rows[seen[rows[:, 0].astype(int)]]
    project = Project(name=folder.name, images=tuple(images), fov_deg=183.0, camera_type="fisheye",
                      points=Tracks(rows))
    save_project(project, folder)
    return folder, poses, lens()
