"""A turn about the optical axis cannot calibrate a camera (core.pipeline.two_view.degeneracy.axial_turn_warning):
every ray keeps its angle off the axis, so any θ(r) fits. The omnidir_catadioptric pair 3-4 is such a turn (80 deg
about the mirror's axis); the parallax test did not see it, as the hierarchy fitted a translation to it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import so3_exp
from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_two_view
from core.pipeline.two_view.degeneracy import AXIAL_TURN_DTHETA_DEG, axial_turn_warning, off_axis_change_deg
from core.synthetic import box_room
from core.viewfield.precalibration import ViewField

VF = ViewField.circle(512.0, 512.0, 470.0)
CAMERA = Camera(make_model("equiangular", theta_max=math.radians(95.0), r_max=VF.r_max), [], VF)


def _matches(axis, angle_deg: float, t, sigma: float = 0.5, seed: int = 0) -> np.ndarray:
    """Matches (K, 4) px of the box room's points seen from the room's centre and from the camera turned by
    ``angle_deg`` about ``axis`` (camera frame) and moved by ``t`` (m), with Gaussian noise ``sigma`` px."""
    X = box_room(seed).points
    R = so3_exp(math.radians(angle_deg) * np.asarray(axis, float) / np.linalg.norm(axis))
    p1, v1 = CAMERA.rays_to_pixels(X)
    p2, v2 = CAMERA.rays_to_pixels(X @ R.T + np.asarray(t, float))
    seen = v1 & v2 & VF.contains(p1) & VF.contains(p2)
    m = np.hstack([p1[seen], p2[seen]])[:400]
    return m + np.random.default_rng(seed).normal(0.0, sigma, m.shape)


def test_a_turn_about_the_optical_axis_keeps_the_angles_off_it():
    # the room's points seen 80 deg turned about the axis, the viewpoint 3 cm off the turn's axis: angles kept
    turned = _matches((0, 0, 1), 80.0, (0.03, 0.02, 0.0))
    change = off_axis_change_deg(CAMERA, CAMERA, turned)
    assert change < AXIAL_TURN_DTHETA_DEG / 2
    assert "turned about its optical axis (by 80.0 deg)" in axial_turn_warning(change, 80.0)
    # a turn about an axis across the optical one, and a walk through the room, change them by far more
    for axis, angle, t in (((1, 0, 0), 30.0, (0.0, 0.0, 0.0)), ((0, 1, 0), 10.0, (0.6, 0.0, 0.3))):
        change = off_axis_change_deg(CAMERA, CAMERA, _matches(axis, angle, t))
        assert change > 2 * AXIAL_TURN_DTHETA_DEG and axial_turn_warning(change, angle) is None


@pytest.mark.slow
def test_the_calibration_of_an_axial_turn_fails_and_a_real_motion_does_not():
    options = TwoViewOptions(sigma_px=0.5)
    turned = autocalibrate_two_view(_matches((0, 0, 1), 80.0, (0.03, 0.02, 0.0)), (1024, 1024), VF,
                                    fov_deg=190.0, camera="fisheye", options=options)
    assert turned.verdict.status == "failed"
    assert any("turned about its optical axis" in r for r in turned.verdicts["statistics"].reasons)
    moved = autocalibrate_two_view(_matches((0, 1, 0), 10.0, (0.6, 0.0, 0.3)), (1024, 1024), VF, fov_deg=190.0,
                                   camera="fisheye", options=options)
    assert not any("optical axis" in r and "cannot calibrate" in r for r in moved.verdicts["statistics"].reasons)
