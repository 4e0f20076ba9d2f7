"""Test data for the walkthrough: the fish-eye sample project with noisy matches and outliers, and its
ground truth (sample_projects/fisheye190_room/ground_truth.json, made by make_samples.py)."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import skew
from core.io.project import load_project, save_project
from core.scene.tracks import Tracks
from core.viewfield.precalibration import ViewField

SAMPLE = Path(__file__).resolve().parents[2] / "sample_projects" / "fisheye190_room"
NOISE_PX = 0.5
OUTLIER_FRACTION = 0.2
#: how long a walkthrough test waits for its steps before it fails as hung (ms): a guard, not a timing (a run of
#: every step took 75-80 s at a load average of 20 on 2 cores, beyond the 60 s some tests waited)
IDLE_GUARD_MS = 300_000


def wait_idle(qtbot, wt, timeout: int = IDLE_GUARD_MS) -> None:
    """Wait until the walkthrough ``wt`` runs no step and has none planned."""
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=timeout)


@dataclass(frozen=True, eq=False)
class Truth:
    """camera (both images), R, t cam2_from_cam1 (|t| = 1), E = [t]x R; clean matches (N, 4) by track id;
    outlier (N,) the rows whose image-2 point was replaced."""

    camera: Camera
    R: np.ndarray
    t: np.ndarray
    clean: np.ndarray
    outlier: np.ndarray

    @property
    def E(self) -> np.ndarray:
        return skew(self.t) @ self.R


def ground_truth(clean: np.ndarray, outlier: np.ndarray) -> Truth:
    gt = json.loads((SAMPLE / "ground_truth.json").read_text())
    cam = gt["camera"]
    model = make_model(cam["model"], **cam["constants"])
    camera = Camera(model, np.array([cam["params"][k] for k in model.param_names]),
                    ViewField.from_dict(cam["view_field"]))
    R = np.array(gt["relative"]["R"])
    t = np.array(gt["relative"]["t"])
    return Truth(camera, R, t / np.linalg.norm(t), clean, outlier)


def pair_matches(project) -> np.ndarray:
    """The sample's matches (N, 4) ordered by track id (every track is seen in images 0 and 1)."""
    ids0, xy0 = project.points.in_image(0)
    ids1, xy1 = project.points.in_image(1)
    assert np.array_equal(np.sort(ids0), np.sort(ids1))
    return np.hstack([xy0[np.argsort(ids0)], xy1[np.argsort(ids1)]])


def copy_sample(folder: Path, noise_px: float = NOISE_PX, outlier_fraction: float = OUTLIER_FRACTION,
                seed: int = 5) -> tuple[Path, Truth]:
    """The sample project copied to ``folder`` with Gaussian noise on every match and a fraction of
    outliers (image-2 points of other tracks); returns (folder, truth)."""
    shutil.copytree(SAMPLE, folder)
    project = load_project(folder)
    clean = pair_matches(project)
    n = len(clean)
    rng = np.random.default_rng(seed)
    noisy = clean + rng.normal(0.0, noise_px, clean.shape) if noise_px > 0 else clean.copy()
    outlier = np.zeros(n, bool)
    bad = rng.choice(n, int(round(outlier_fraction * n)), replace=False)
    outlier[bad] = True
    noisy[bad, 2:] = clean[rng.permutation(bad), 2:] + rng.normal(0.0, 40.0, (len(bad), 2))
    ids = np.arange(n, dtype=float)
    obs = np.concatenate([np.column_stack([ids, np.zeros(n), noisy[:, :2]]),
                          np.column_stack([ids, np.ones(n), noisy[:, 2:]])])
    save_project(replace(project, points=Tracks(obs), point_inlier=None, calibration=None, reconstruction=None),
                 folder)
    return folder, ground_truth(clean, outlier)
