"""Rigid transforms: composition order, inverse, camera centre, relative pose."""

import numpy as np
import pytest

from core.geometry import GeometryError, Rigid3, camera_center, random_rotations, relative_pose


def _random_pose(rng):
    return Rigid3(random_rotations(1, rng)[0], rng.standard_normal(3))


def test_composition_inverse_and_center():
    rng = np.random.default_rng(0)
    cam2_from_cam1, cam3_from_cam2 = _random_pose(rng), _random_pose(rng)
    X1 = rng.standard_normal((30, 3))
    cam3_from_cam1 = cam3_from_cam2 @ cam2_from_cam1
    assert np.allclose(cam3_from_cam1.apply(X1), cam3_from_cam2.apply(cam2_from_cam1.apply(X1)))
    assert np.allclose(cam2_from_cam1.inverse().apply(cam2_from_cam1.apply(X1)), X1)
    # the centre of camera 2 in camera-1 coordinates maps to the origin of camera 2
    assert np.allclose(cam2_from_cam1.apply(cam2_from_cam1.center), 0)
    assert np.allclose(camera_center(cam2_from_cam1.R, cam2_from_cam1.t), cam2_from_cam1.center)
    assert np.allclose(Rigid3.from_matrix(cam2_from_cam1.matrix()).matrix(), cam2_from_cam1.matrix())


def test_relative_pose_of_two_world_poses():
    rng = np.random.default_rng(1)
    cam1_from_world, cam2_from_world = _random_pose(rng), _random_pose(rng)
    Xw = rng.standard_normal((10, 3))
    cam2_from_cam1 = relative_pose(cam1_from_world, cam2_from_world)
    assert np.allclose(cam2_from_cam1.apply(cam1_from_world.apply(Xw)), cam2_from_world.apply(Xw))
    unit = cam2_from_cam1.with_unit_translation()
    assert np.isclose(np.linalg.norm(unit.t), 1) and np.allclose(unit.R, cam2_from_cam1.R)


def test_a_camera_placed_by_its_axes_and_centre():
    """A camera at C whose axes are the columns of A (world coordinates): its centre is C, a point one metre
    along its third axis lies on its optical axis at depth 1, and a point along its first axis on +x."""
    rng = np.random.default_rng(2)
    axes, C = random_rotations(1, rng)[0], rng.standard_normal(3)
    cam_from_world = Rigid3.from_axes_and_center(axes, C)
    assert np.allclose(cam_from_world.center, C)
    assert np.allclose(cam_from_world.apply(C + axes[:, 2]), [0, 0, 1])
    assert np.allclose(cam_from_world.apply(C + 2 * axes[:, 0]), [2, 0, 0])
    with pytest.raises(GeometryError):
        Rigid3.from_axes_and_center(np.diag([1.0, 1.0, -1.0]), C)  # left-handed axes are no rotation


def test_invalid_transforms_raise():
    with pytest.raises(GeometryError):
        Rigid3(np.diag([1.0, 1.0, -1.0]), np.zeros(3))  # a reflection
    with pytest.raises(GeometryError):
        Rigid3(np.eye(3), [0.0, np.nan, 0.0])
    with pytest.raises(GeometryError):
        Rigid3(np.eye(3), np.zeros(3)).with_unit_translation()
