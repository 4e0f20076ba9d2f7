"""A complete synthetic project folder for the project-file tests (every field filled)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cameras import registry
from core.cameras.base import Camera, RadialModel
from core.geometry.transforms import Rigid3
from core.scene.project import ImageInfo, Project, Reconstruction, StepRecord
from core.scene.tracks import LineTracks, Tracks
from core.viewfield.precalibration import ViewField


class EquidistantTestModel(RadialModel):
    """theta = r / f: the simplest radial model, registered only for the duration of a test."""

    name = "test_equidistant"
    family = "fisheye"
    param_names = ("f",)
    groups = {"scale": (0,)}

    def theta_derivatives(self, r, params):
        r = np.asarray(r, float)
        f = float(params[0])
        return r / f, np.full_like(r, 1.0 / f), (-r / f**2)[:, None]

    def r_limit(self, params):
        return float("inf")

    def initial_params(self, r_max, theta_max):
        return np.array([r_max / theta_max])


@pytest.fixture
def test_model(monkeypatch):
    """Registers :class:`EquidistantTestModel` for one test (the registry is restored after)."""
    monkeypatch.setitem(registry._REGISTRY, EquidistantTestModel.name, EquidistantTestModel)
    monkeypatch.setattr(registry, "_load_all", lambda: None)
    return EquidistantTestModel


def write_disk_image(path: Path, size=(64, 48), radius=20) -> None:
    """A dark image with a bright disk in the middle (a tiny fish-eye view field)."""
    w, h = size
    img = np.full((h, w, 3), 20, np.uint8)
    cv2.circle(img, (w // 2, h // 2), radius, (200, 220, 240), -1)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def full_project(folder: Path, seed: int = 0) -> Project:
    """Three images, a calibration, point and line tracks, a reconstruction and a log."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    names = ["images/a.png", "images/b.png", "images/sub/c.png"]
    for n in names:
        write_disk_image(folder / n)
    vf = ViewField((31.5, 23.5), (20.0, 18.5), 12.5)
    images = (ImageInfo(names[0], (64, 48), vf), ImageInfo(names[1], (64, 48), None),
              ImageInfo(names[2], (64, 48), ViewField.circle(32.0, 24.0, 19.0)))
    calib = Camera(EquidistantTestModel(), np.array([12.345678901234]), vf)
    ids = np.repeat(np.arange(10), 3)
    img = np.tile(np.arange(3), 10)
    point_obs = np.column_stack([ids, img, rng.uniform(0, 63, (30, 2))])
    line_obs = np.column_stack([np.repeat(np.arange(4), 2), np.tile([0, 2], 4),
                                rng.uniform(0, 47, (8, 4))])
    angles = rng.normal(size=(3, 3))
    poses = []
    for k in range(3):
        q, _ = np.linalg.qr(angles[k].reshape(3, 1) @ angles[k].reshape(1, 3) + np.eye(3))
        poses.append(Rigid3(q * np.sign(np.linalg.det(q)), rng.normal(size=3)))
    rec = Reconstruction(tuple(poses), np.array([True, True, False]), rng.normal(size=(10, 3)),
                         rng.integers(0, 256, (10, 3)).astype(np.uint8), np.arange(10, dtype=np.int64),
                         rng.normal(size=(4, 6)), np.arange(4, dtype=np.int64))
    log = (StepRecord("view field", "ellipse", 0, 0.25, "fitted", "2026-01-02T03:04:05+00:00", {}),
           StepRecord("2-view", "test_equidistant", 27, 1.5, "", "2026-01-02T03:04:07",
                      {"f": 12.3, "rms_deg": 0.05}))
    inlier = np.ones(30, bool)
    inlier[[3, 7]] = False
    return Project("room", images, 190.0, "fisheye", calib, Tracks(point_obs), LineTracks(line_obs),
                   inlier, rec, log, folder)
