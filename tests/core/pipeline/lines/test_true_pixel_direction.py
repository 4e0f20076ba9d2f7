"""bench/lines_reconstruct.py's share of the poses and the lens in a line's direction error
(:func:`true_pixel_direction_error`): the rooms' true edges' exact pixels triangulated with the project's lens and
poses give the true directions when those are the renderer's, and turn when one pose is off."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.lines_reconstruct import true_pixel_direction_error
from core.cameras.registry import camera_from_dict
from core.geometry.transforms import Rigid3
from core.io.project import load_project
from core.scene.project import Reconstruction
from core.synthetic import rotation_about

SAMPLES = Path(__file__).resolve().parents[4] / "sample_projects"


def _posed(folder: Path, turn_deg: float = 0.0):
    """The sample posed with the renderer's camera and poses (the second pose turned by ``turn_deg`` about its
    camera's x axis) and the true 3D points."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    poses = [Rigid3(np.array(p["R"]), np.array(p["t"])) for p in gt["poses"]]
    turn = rotation_about([1.0, 0.0, 0.0], np.radians(turn_deg))
    poses[1] = Rigid3(turn @ poses[1].R, turn @ poses[1].t)
    points = np.array(gt["points3d"])
    return replace(load_project(folder), calibration=camera_from_dict(gt["camera"]),
                   reconstruction=Reconstruction(tuple(poses), np.ones(len(poses), bool), points3d=points,
                                                 point_colors=np.full((len(points), 3), 200, np.uint8),
                                                 point_track_ids=np.array(gt["track_ids"])))


def test_exact_pixels_through_the_true_poses_give_the_true_directions_and_a_turned_pose_does_not():
    folder = SAMPLES / "fisheye190_room"
    exact = true_pixel_direction_error(_posed(folder), np.arange(2))
    seen = np.isfinite(exact)
    assert seen.sum() >= 9                      # the room's edges that both views see (bench: 11 over 40 px)
    assert np.all(exact[seen] < 0.01)           # noise-free pixels, exact poses: the line is the edge
    turned = true_pixel_direction_error(_posed(folder, 0.3), np.arange(2))
    # a plane turned by up to 0.3 deg against planes 2-15 deg apart turns the line by degrees on some edges
    assert np.array_equal(np.isfinite(turned), seen) and turned[seen].max() > 0.3
