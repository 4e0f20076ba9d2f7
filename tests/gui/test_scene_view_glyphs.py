"""The camera axes and field-of-view glyphs of the 3D pane (pyvista meshes, no rendering)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.gui.scene_samples import room_project
from core.io.export import glyph_scale
from widgets.scene_view import ACTOR_BUILDERS, AXIS_RGB, field_glyph

pytestmark = pytest.mark.gui


def _angles_off_axis(points: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.hypot(points[:, 0], points[:, 1]), points[:, 2]))


@pytest.mark.parametrize("theta_deg, drawn_deg", [(30.0, 30.0), (89.5, 89.0), (95.0, 95.0),
                                                  (120.0, 120.0)])
def test_field_glyph_rim_at_the_half_angle(theta_deg, drawn_deg):
    starts, ends = field_glyph(math.radians(theta_deg), 2.0)
    pts = np.vstack([starts, ends])
    radius = np.linalg.norm(pts, axis=1)
    far = radius > 1e-9
    np.testing.assert_allclose(radius[far], 2.0)  # every non-apex vertex on the sphere of the glyph
    angles = _angles_off_axis(pts[far])
    assert angles.max() == pytest.approx(drawn_deg, abs=1e-9)  # the rim
    if theta_deg > 90:  # a cap: its meridians start on the optical axis, no vertex at the apex
        assert not np.any(~far) and angles.min() == pytest.approx(0, abs=1e-9)
    else:  # a cone: spokes from the apex to the rim
        assert np.sum(~far) == 8 and np.all(np.abs(angles - drawn_deg) < 1e-9)


def test_axes_and_cones_follow_the_poses(tmp_path):
    rec = room_project(tmp_path).reconstruction
    rec.pose_valid[1] = False
    scale = glyph_scale(rec)
    axes, opts = ACTOR_BUILDERS["camera_axes"](rec, scale)
    assert opts["rgb"] is True
    pts = axes.points.reshape(2, 3, 2, 3)  # two cameras, three axes, start/end
    for cam, k in zip(pts, [0, 2]):
        R, t = rec.cams_from_world[k].R, rec.cams_from_world[k].t
        for axis in range(3):
            start, end = cam[axis]
            np.testing.assert_allclose(start, -R.T @ t, atol=1e-12)
            d = end - start
            np.testing.assert_allclose(d / np.linalg.norm(d), R[axis], atol=1e-12)  # x, y, z rows
    np.testing.assert_array_equal(axes.cell_data["rgb"], np.tile(AXIS_RGB, (2, 1)))
    assert AXIS_RGB[0].argmax() == 0 and AXIS_RGB[1].argmax() == 1 and AXIS_RGB[2].argmax() == 2

    assert ACTOR_BUILDERS["view_cones"](rec, scale, None) is None  # no field of view known
    cones, _ = ACTOR_BUILDERS["view_cones"](rec, scale, math.radians(95.0))
    per_camera = cones.points.reshape(2, -1, 3)
    for cam, k in zip(per_camera, [0, 2]):
        R, t = rec.cams_from_world[k].R, rec.cams_from_world[k].t
        local = (cam + R.T @ t) @ R.T  # back into the camera frame: R (X - C)
        assert _angles_off_axis(local).max() == pytest.approx(95.0, abs=1e-9)


def test_points_of_black_image_regions_stand_out_of_the_background(tmp_path):
    """On the grey ocamcalib_fisheye2 images a third of the reconstructed points took the colour of a black chessboard
    square or a dark corner and vanished on the 3D pane's dark background; now every point is at least a visible
    grey, brighter image colours stay brighter, and the exported colours are still the images'."""
    from dataclasses import replace

    from PySide6.QtGui import QColor

    from widgets.scene_view import BACKGROUND_COLOR, points_mesh

    rec = room_project(tmp_path).reconstruction
    n = len(rec.points3d)
    levels = np.linspace(0, 255, n).round().astype(np.uint8)
    colours = np.stack([levels, levels, levels], axis=1)
    colours[0] = (0, 0, 0)
    colours[1] = (200, 0, 0)
    rec = replace(rec, point_colors=colours)
    cloud, opts = points_mesh(rec, np.arange(n))
    shown = np.asarray(cloud.point_data["rgb"], int)
    background = QColor(BACKGROUND_COLOR)
    assert shown[0].min() >= background.red() + 40, shown[0]          # black: a grey well above the background
    assert np.all(np.diff(shown[2:, 0]) >= 0) and shown[-1, 0] == 255   # brightness order kept, white stays white
    assert shown[1, 0] > shown[1, 1] == shown[1, 2]                   # a red stays red
    np.testing.assert_array_equal(rec.point_colors, colours)          # what the exports write is unchanged


def _floor_room(roll_deg: float):
    """A 4 x 4 x 2.5 m room (45 % of its 1000 points on the floor z = 0) and five fish-eyes 1.2 m above the floor
    walking along x, their optical axes 40 deg from straight down and rolled by ``roll_deg`` about it, as a
    hand-held fish-eye looking at a chessboard on the floor (ocamcalib_fisheye2)."""
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-2, 2, 450), rng.uniform(-2, 2, 450), np.zeros(450)])
    u, z, side = rng.uniform(-2, 2, 550), rng.uniform(0, 2.5, 550), rng.integers(0, 4, 550)
    walls = np.where(side[:, None] < 2, np.column_stack([np.where(side == 0, -2.0, 2.0), u, z]),
                     np.column_stack([u, np.where(side == 2, -2.0, 2.0), z]))
    t, r = np.radians(40.0), np.radians(roll_deg)
    forward = np.array([0.0, np.sin(t), -np.cos(t)])
    down0 = np.array([0.0, -np.cos(t), -np.sin(t)])
    down = np.cos(r) * down0 + np.sin(r) * np.cross(down0, forward)
    R = np.vstack([np.cross(down, forward), down, forward])
    poses = [(R, -R @ np.array([x, 0.0, 1.2])) for x in (-0.9, -0.5, -0.1, 0.3, 0.7)]
    return np.vstack([floor, walls]), poses


@pytest.mark.parametrize("roll_deg", [30.0, 60.0, 90.0])
def test_the_default_view_does_not_look_along_the_floor(roll_deg):
    """On the fisheye2 room the default view (the one spreading the cameras most) looked 8 deg from the floor, and
    0.1 deg on this synthetic room at a roll of 60 deg: the floor's points and the ground grid were one band across
    the pane. It now sees the dominant plane from at least 20 deg, from the cameras' side (above the floor)."""
    from widgets.scene_view import default_view, dominant_plane

    points, poses = _floor_room(roll_deg)
    normal, d, _ = dominant_plane(points, 0.01 * float(np.linalg.norm(np.ptp(points, axis=0))))
    assert abs(normal[2]) > 0.99                             # the floor is the plane the grid is drawn in
    position, focal, _ = default_view(points, poses, 0.45, 30.0, True, (normal, d))
    view_dir = (focal - position) / np.linalg.norm(focal - position)
    assert math.degrees(math.asin(abs(view_dir[2]))) >= 20.0, view_dir
    assert position[2] > 0.0                                   # from above the floor, where the cameras are
