"""The virtual views: their rays follow from the documented geometry (field of view, angles, face layout)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.errors import InputError
from core.remap import CubemapView, CylindricalView, EquirectangularView, PerspectiveView, ViewError, view_from_dict
from core.synthetic.render import CUBE_FACES, face_coordinates


def angle_deg(a, b) -> float:
    return math.degrees(math.acos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_perspective_edges_are_half_the_field_of_view_off_the_axis():
    view = PerspectiveView(fov_deg=100.0, size=(201, 101))
    rays = view.rays()
    np.testing.assert_allclose(rays[50, 100], [0, 0, 1], atol=1e-12)          # the centre pixel looks ahead
    f = view.K[0, 0]
    # the left edge of the image (x = -0.5) is at fov / 2: the centre of column 0 is half a pixel inside it
    edge = math.degrees(math.atan((100.5 - 0.5) / f))
    assert angle_deg(rays[50, 0], [0, 0, 1]) == pytest.approx(edge, abs=1e-9)
    assert math.degrees(math.atan(100.5 / f)) == pytest.approx(50.0, abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)


@pytest.mark.parametrize("angles,axis", [
    (dict(yaw_deg=90.0), [1, 0, 0]),        # yaw to the right: +x
    (dict(pitch_deg=90.0), [0, -1, 0]),     # pitch up: -y (y is down)
    (dict(yaw_deg=180.0), [0, 0, -1]),      # behind the camera
])
def test_orientation_turns_the_view_axis(angles, axis):
    view = PerspectiveView(fov_deg=60.0, size=(3, 3), **angles)
    np.testing.assert_allclose(view.rays()[1, 1], axis, atol=1e-12)


def test_roll_turns_the_picture():
    """Roll 90 deg: the view's right (+x) becomes the camera's down (+y)."""
    view = PerspectiveView(fov_deg=60.0, size=(3, 3), roll_deg=90.0)
    right = view.rays()[1, 2]
    assert right[1] > 0.3 and abs(right[0]) < 1e-12


def test_equirect_covers_the_sphere_and_a_band():
    view = EquirectangularView(size=(36, 18))
    rays = view.rays()
    lat = np.degrees(np.arcsin(-rays[..., 1]))
    assert lat[0].min() == pytest.approx(85.0) and lat[-1].max() == pytest.approx(-85.0)   # 10 deg rows
    np.testing.assert_allclose(rays[9, 18], [math.sin(math.radians(5)) * math.cos(math.radians(-5)),
                                             -math.sin(math.radians(-5)),
                                             math.cos(math.radians(5)) * math.cos(math.radians(-5))], atol=1e-12)
    band = EquirectangularView(size=(36, 10), lat_min_deg=-20.0, lat_max_deg=30.0)
    lat = np.degrees(np.arcsin(-band.rays()[..., 1]))
    assert lat.max() == pytest.approx(27.5) and lat.min() == pytest.approx(-17.5)


def test_cylindrical_keeps_vertical_lines_vertical():
    view = CylindricalView(size=(72, 40), hfov_deg=360.0, vfov_deg=90.0)
    rays = view.rays()
    column = rays[:, 10]
    azimuth = np.arctan2(column[:, 0], column[:, 2])          # one column: one azimuth
    np.testing.assert_allclose(azimuth, azimuth[0], atol=1e-12)
    height = -column[:, 1] / np.hypot(column[:, 0], column[:, 2])
    np.testing.assert_allclose(np.diff(height), np.diff(height)[0], atol=1e-12)   # linear in height
    assert height[0] == pytest.approx(math.tan(math.radians(45)) * (1 - 1 / 40))


@pytest.mark.parametrize("layout", ["faces", "cross"])
def test_cube_faces_follow_the_renderer_convention(layout):
    S = 8
    view = CubemapView(face_size=S, layout=layout)
    rays = view.rays()
    faces = view.face_images(rays)
    for k, name in enumerate(CUBE_FACES):
        d = faces[name].reshape(-1, 3)
        face, xy, _ = face_coordinates(d, S)
        assert np.all(face == k), name
        grid = np.stack(np.meshgrid(np.arange(S), np.arange(S), indexing="xy"), -1).reshape(-1, 2)
        np.testing.assert_allclose(xy, grid, atol=1e-9)
    if layout == "cross":
        assert np.isnan(rays).any(axis=-1).sum() == 6 * S * S     # six empty cells
        assert rays.shape[:2] == (3 * S, 4 * S)


def test_bad_views_are_refused_naming_the_value():
    with pytest.raises(ViewError, match="fov_deg"):
        PerspectiveView(fov_deg=180.0)
    with pytest.raises(ViewError, match="size"):
        PerspectiveView(size=(0, 10))
    with pytest.raises(ViewError, match="lat_min_deg"):
        EquirectangularView(lat_min_deg=10.0, lat_max_deg=5.0)
    with pytest.raises(ViewError, match="layout"):
        CubemapView(layout="star")
    with pytest.raises(ViewError, match="yaw_deg"):
        PerspectiveView(yaw_deg=float("nan"))
    with pytest.raises(InputError, match="limit"):
        EquirectangularView(size=(60000, 30000))


def test_views_round_trip_through_json():
    for view in (PerspectiveView(fov_deg=75.0, size=(640, 480), yaw_deg=10.0), EquirectangularView(size=(720, 360)),
                 CylindricalView(hfov_deg=180.0), CubemapView(face_size=64, layout="cross", pitch_deg=-90.0)):
        assert view_from_dict(view.to_dict()) == view
