"""A camera that did not move calibrates nothing (the epipolar constraint of identical rays holds for any
translation): the two-view verdict must say so, "it did not move", at the pixel noise of real images too.

The scene: a static camera before a room (its matches move by their noise alone) and a board moved between the
shots (a rigid motion of its own), plus random false matches; a moving camera of the same noise is the control."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_two_view
from core.pipeline.verdict import FAILED
from core.synthetic import box_room, make_two_view
from core.viewfield.precalibration import ViewField

VF = ViewField((520.0, 500.0), (460.0, 460.0), 0.0)
SIZE = (1040, 1000)
ROOM = box_room(seed=1, n_surface=3000, n_clutter=600)


def equisolid(fov_deg: float = 200.0) -> Camera:
    model = make_model("equisolid")
    return Camera(model, model.initial_params(VF.r_max, math.radians(fov_deg / 2)), VF)


def static_camera_matches(camera: Camera, sigma_px: float, rng: np.random.Generator, n_room: int = 250,
                          n_false: int = 150) -> np.ndarray:
    """Matches (N, 4) px of one camera pose twice: ``n_room`` room points (the same pixel in both images, each
    measured with Gaussian noise ``sigma_px``), the points of a 0.8 x 0.6 m board 0.8 m ahead turned by 25 deg and
    shifted by 19 cm between the shots, and ``n_false`` random pairs of view-field pixels."""
    room = ROOM.points[rng.choice(len(ROOM.points), 3 * n_room, replace=False)]
    px, ok = camera.rays_to_pixels(room)
    still = np.hstack([px, px])[ok][:n_room]
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, 12), np.linspace(-0.3, 0.3, 9))
    board = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 0.8)])
    turn = cv2.Rodrigues(np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]) * math.radians(25.0))[0]
    moved = (board - [0, 0, 0.8]) @ turn.T + [0.15, -0.05, 0.9]
    b1, ok1 = camera.rays_to_pixels(board)
    b2, ok2 = camera.rays_to_pixels(moved)
    m = np.vstack([still, np.hstack([b1, b2])[ok1 & ok2]])
    m = m + rng.normal(0.0, sigma_px, m.shape)
    m = m[VF.contains(m[:, :2]) & VF.contains(m[:, 2:])]
    angle = rng.uniform(0.0, 2 * np.pi, (n_false, 2))
    radius = VF.r_max * np.sqrt(rng.uniform(0.0, 1.0, (n_false, 2)))
    false = np.column_stack([VF.center[0] + radius[:, 0] * np.cos(angle[:, 0]),
                             VF.center[1] + radius[:, 0] * np.sin(angle[:, 0]),
                             VF.center[0] + radius[:, 1] * np.cos(angle[:, 1]),
                             VF.center[1] + radius[:, 1] * np.sin(angle[:, 1])])
    return np.vstack([m, false])


@pytest.mark.parametrize("sigma_px", [0.5, 1.0])
def test_a_static_camera_fails_as_a_camera_that_did_not_move(sigma_px):
    camera = equisolid()
    matches = static_camera_matches(camera, sigma_px, np.random.default_rng(0))
    result = autocalibrate_two_view(matches, SIZE, VF, fov_deg=200.0, camera="auto", seed=0,
                                    options=TwoViewOptions(sigma_px=sigma_px))
    assert result.verdict.status == FAILED
    assert any("it did not move" in reason for reason in result.verdict.reasons), result.verdict.reasons


def test_a_moving_camera_at_the_same_noise_is_not_taken_for_a_static_one():
    camera = equisolid()
    data = make_two_view(camera, ROOM, kind="general", sigma=1.0, outlier_fraction=0.3, n_inliers=300, seed=3)
    result = autocalibrate_two_view(data.matches, SIZE, VF, fov_deg=200.0, camera="auto", seed=0,
                                    options=TwoViewOptions(sigma_px=1.0))
    assert not any("did not move" in reason for v in result.verdicts.values() for reason in v.reasons)
