"""A small project with a bright-disk image and a reconstruction of a box room (for the 3D tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.geometry.transforms import Rigid3
from core.scene.project import ImageInfo, Project, Reconstruction
from core.scene.tracks import Tracks
from core.viewfield.precalibration import ViewField
from tests.core.project_samples import write_disk_image


def rotation_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def room_project(folder: Path, n_points: int = 600, seed: int = 3) -> Project:
    rng = np.random.default_rng(seed)
    names = [f"images/view{k}.png" for k in range(3)]
    for n in names:
        write_disk_image(folder / n, size=(320, 240), radius=100)
    vf = ViewField((159.5, 119.5), (100.0, 98.0), 5.0)
    # points on the walls, floor and ceiling of a 4 x 2.5 x 4 box around the cameras
    half = np.array([2.0, 1.25, 2.0])
    pts = rng.uniform(-1, 1, (n_points, 3)) * half
    face = rng.integers(0, 3, n_points)
    rows = np.arange(n_points)
    pts[rows, face] = np.sign(pts[rows, face]) * half[face]
    colors = np.clip(80 + 120 * (pts - pts.min(0)) / np.ptp(pts, 0), 0, 255).astype(np.uint8)
    poses = []
    for yaw, x in [(0, -0.6), (20, 0.0), (40, 0.6)]:
        R = rotation_y(yaw)
        poses.append(Rigid3(R, -R @ np.array([x, 0.0, 0.0])))  # centre at (x, 0, 0)
    rec = Reconstruction(tuple(poses), np.array([True, True, True]), pts, colors,
                         np.arange(n_points, dtype=np.int64))
    obs = np.column_stack([np.arange(10), np.zeros(10), rng.uniform(80, 240, (10, 2))])
    return Project("room3d", tuple(ImageInfo(n, (320, 240), vf) for n in names), 190.0, "fisheye",
                   None, Tracks(obs), reconstruction=rec, folder=folder)
