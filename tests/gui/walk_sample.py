"""The multi-view sample project (sample_projects/fisheye_room_walk, made by make_samples.py): opening it
from File > Sample projects, its ground truth, and the multi-view result compared with it after the
similarity gauge (a reconstruction is known up to rotation, translation and scale)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np

from app.main_window import SAMPLES_DIR
from core.geometry.rotations import angle_between_rotations

WALK = "fisheye_room_walk"
WALK_DIR = SAMPLES_DIR / WALK


def ground_truth(folder: Path = WALK_DIR) -> dict:
    return json.loads((Path(folder) / "ground_truth.json").read_text())


def samples_copy(tmp_path: Path) -> Path:
    """A samples folder holding a copy of the walk sample (the app's autosave never touches the repo)."""
    samples = Path(tmp_path) / "samples"
    shutil.copytree(WALK_DIR, samples / WALK)
    return samples


def open_from_samples_menu(window, name: str = WALK) -> None:
    """File > Sample projects > name, as a user clicks it."""
    menu = window.file_features.samples_menu
    menu.aboutToShow.emit()
    action = next((a for a in menu.actions() if a.text() == name), None)
    assert action is not None, [a.text() for a in menu.actions()]
    action.trigger()


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares s, R, t with dst ≈ s R src + t for points (N, 3) (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    U, S, Vt = np.linalg.svd((dst - mu_d).T @ (src - mu_s))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.sum((src - mu_s) ** 2))
    return s, R, mu_d - s * R @ mu_s


def pose_errors(poses, truth: dict) -> tuple[np.ndarray, np.ndarray]:
    """Centre errors (V,) in metres and rotation errors (V,) in degrees of the V cam_from_world Rigid3 poses
    against the ground truth, after the similarity that best maps the estimated centres onto the true ones."""
    centres = np.array([-p.R.T @ p.t for p in poses])
    true_centres = np.array([p["centre"] for p in truth["poses"]])
    s, R, t = similarity(centres, true_centres)
    centre_err = np.linalg.norm(s * centres @ R.T + t - true_centres, axis=1)
    # X_est = R^T (X_true - t) / s, so cam_from_true = R_est R^T
    rot_err = np.array([np.degrees(angle_between_rotations(p.R @ R.T, np.array(g["R"])))
                        for p, g in zip(poses, truth["poses"])])
    return centre_err, rot_err


GAP = re.compile(r"loop gap (?P<label>[^:]+): (?P<baselines>[\d.]+) baselines = (?P<percent>[\d.]+) % of the path")


def loop_gaps(text: str) -> dict[str, float]:
    """The loop gaps (% of the path) the multi-view step shows: {label: percent}."""
    return {m["label"]: float(m["percent"]) for m in GAP.finditer(text)}
