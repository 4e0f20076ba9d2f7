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
