"""The reconstruction of the data model: one Rigid3 cam_from_world per image, with pose_valid."""

import numpy as np
import pytest

from core.errors import InputError
from core.geometry.rotations import so3_exp
from core.geometry.transforms import Rigid3
from core.scene.project import Reconstruction


def _placed(centres):
    """Cameras turned about the vertical by 30 deg per image, at the given centres (world)."""
    return tuple(Rigid3.from_axes_and_center(so3_exp([0.0, np.radians(30.0 * k), 0.0]), c)
                 for k, c in enumerate(centres))


def test_stacked_rotations_translations_and_centres_are_those_of_the_poses():
    centres = np.array([[0.0, 0, 0], [1.0, 0.2, 0], [2.0, -0.1, 0.5]])
    rec = Reconstruction(_placed(centres), np.array([True, False, True]))
    assert rec.rotations().shape == (3, 3, 3) and rec.translations().shape == (3, 3)
    for k, pose in enumerate(rec.cams_from_world):
        np.testing.assert_array_equal(rec.rotations()[k], pose.R)
        np.testing.assert_array_equal(rec.translations()[k], pose.t)
    np.testing.assert_allclose(rec.camera_centres(), centres, atol=1e-12)
    empty = Reconstruction((), np.zeros(0, bool))
    assert empty.rotations().shape == (0, 3, 3) and empty.camera_centres().shape == (0, 3)


def test_the_pose_of_an_image_needs_it_placed_and_in_the_reconstruction():
    rec = Reconstruction(_placed(np.eye(3)), np.array([True, False, True]))
    assert rec.cam_from_world(2) is rec.cams_from_world[2]
    with pytest.raises(InputError, match="image 1 has no pose"):
        rec.cam_from_world(1)
    with pytest.raises(InputError, match="image 7 is not in the reconstruction"):
        rec.cam_from_world(7)


def test_poses_must_be_rigid_transforms_one_per_image():
    with pytest.raises(InputError, match=r"cams_from_world\[1\] must be a Rigid3, got ndarray"):
        Reconstruction((Rigid3.identity(), np.hstack([np.eye(3), np.zeros((3, 1))])), np.ones(2, bool))
    with pytest.raises(InputError, match=r"pose_valid must have shape \(2,\)"):
        Reconstruction((Rigid3.identity(), Rigid3.identity()), np.ones(3, bool))
