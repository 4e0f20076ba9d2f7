"""A project folder of many synthetic fish-eye-like JPEGs with random multi-view point tracks
(used by the pick-highlight and project-opening tests and by bench/app_open.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.scene.project import ImageInfo, Project

from core.io.project import save_project
from core.scene.tracks import Tracks
from core.viewfield.precalibration import ViewField


def _image(rng: np.random.Generator, size: int) -> np.ndarray:
    """A textured (size, size, 3) uint8 picture inside a dark circle (no pure white pixels)."""
    small = rng.integers(30, 220, (size // 16, size // 16, 3), dtype=np.uint8)
    img = cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[:size, :size]
    r = size / 2 - 8
    img[(xx - (size - 1) / 2) ** 2 + (yy - (size - 1) / 2) ** 2 > r * r] = 0
    return np.minimum(img, 230)


def write_project(folder: Path, n_images: int = 10, n_tracks: int = 3000, size: int = 1024,
                  seed: int = 0) -> Project:
    """Write ``n_images`` JPEGs (size x size) and a project with ``n_tracks`` point tracks, each seen
    in 2..4 random images at random pixels inside the view field; returns the saved project."""
    rng = np.random.default_rng(seed)
    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    vf = ViewField(center=((size - 1) / 2, (size - 1) / 2), semi_axes=(size / 2 - 8, size / 2 - 8),
                   angle_deg=0.0)
    images = []
    for k in range(n_images):
        rel = f"images/view_{k:02d}.jpg"
        if not cv2.imwrite(str(folder / rel), _image(rng, size), [cv2.IMWRITE_JPEG_QUALITY, 90]):
            raise OSError(f"cannot write {folder / rel}")
        images.append(ImageInfo(rel, (size, size), vf))
    views_per_track = rng.integers(2, min(4, n_images) + 1, n_tracks)
    order = np.argsort(rng.random((n_tracks, n_images)), axis=1)  # random distinct images per track
    take = np.arange(n_images)[None, :] < views_per_track[:, None]
    track = np.repeat(np.arange(n_tracks), views_per_track)
    image = order[take]
    radius = 0.9 * vf.semi_axes[1] * np.sqrt(rng.random(len(track)))
    phi = rng.uniform(0, 2 * np.pi, len(track))
    xy = np.column_stack([vf.center[0] + radius * np.cos(phi), vf.center[1] + radius * np.sin(phi)])
    obs = np.column_stack([track, image, xy]).astype(float)
    project = Project(name=folder.name, images=tuple(images), points=Tracks(obs))
    return save_project(project, folder)
