"""A short rendered video for the keyframe tests (core, CLI and GUI): 320 x 240, 40 frames of a 190-degree
fish-eye walking through the room, turning on the spot twice, with four blurred frames; and the true
parallax between two of its frames, measured from the ground truth alone (no tracking)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.io.video import write_video
from core.synthetic.scenes import RoomGeometry
from core.synthetic.video import render_room_frames, walk_and_turn_poses
from core.viewfield.precalibration import ViewField

SIZE = (320, 240)
FOV_DEG = 190.0
#: frames blurred (Gaussian sigma, px), far above the optical 0.7 px of every frame
BLURRED = {4: 2.5, 5: 2.5, 14: 2.5, 27: 2.5}


def sample_camera() -> Camera:
    vf = ViewField.circle(161.2, 118.7, 112.0)
    model = make_model("fisheye_linear")
    return Camera(model, model.initial_params(vf.r_max, math.radians(FOV_DEG / 2)), vf)


def sample_poses():
    """40 poses: walk 10 frames at 6 cm per frame, turn 10 frames at 5 degrees per frame, twice."""
    return walk_and_turn_poses(10, 10, 0.06, 5.0, repeats=2)


def write_sample_video(path: Path) -> Path:
    poses, _ = sample_poses()
    write_video(path, render_room_frames(sample_camera(), SIZE, poses, BLURRED), fps=30)
    return path


def _wall_points(centre: np.ndarray, directions: np.ndarray, room: RoomGeometry) -> np.ndarray:
    """Where rays (N, 3) from ``centre`` first meet the box's walls (N, 3)."""
    half = np.array([room.width, room.height, room.depth]) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(directions > 0, (half - centre) / directions,
                     np.where(directions < 0, (-half - centre) / directions, np.inf))
    return centre + t.min(axis=1)[:, None] * directions


def true_parallax_deg(i: int, j: int, n_rays: int = 4000, seed: int = 0) -> float:
    """Median over scene points seen by frames i and j of the angle between their directions from the two
    centres (world frame): the parallax that no rotation of the camera can take away."""
    poses, _ = sample_poses()
    (ci, Ri), (cj, Rj) = poses[i], poses[j]
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_rays, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half_fov = math.radians(FOV_DEG / 2)
    d = d[np.arccos(np.clip(d[:, 2], -1, 1)) < half_fov] @ Ri.T          # seen by i, world frame
    X = _wall_points(np.asarray(ci, float), d, RoomGeometry())
    dj = X - cj
    dj /= np.linalg.norm(dj, axis=1, keepdims=True)
    seen_j = np.arccos(np.clip((dj @ Rj)[:, 2], -1, 1)) < half_fov
    angles = np.degrees(np.arccos(np.clip(np.sum(d[seen_j] * dj[seen_j], axis=1), -1, 1)))
    return float(np.median(angles))
