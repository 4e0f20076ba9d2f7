"""Remap tables through calibrated cameras: the pixels are the camera's own projections, the mask is the sphere
cap the camera sees, straight lines come out straight, and the view matches a pinhole rendering of the scene."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.noncentral import NoncentralCatadioptric
from core.cameras.registry import make_model, model_names
from core.remap import (CubemapView, CylindricalView, EquirectangularView, NoncentralCamera, PerspectiveView,
                        remap_image, remap_tables)
from core.synthetic import random_rotation, resample_cubemap
from core.viewfield.precalibration import ViewField
from tests.core.cameras.test_camera_models import VF as MODEL_VF
from tests.core.cameras.test_camera_models import case

IMAGE = (1280, 960)


def fisheye190(r_max: float, centre) -> Camera:
    """fisheye_asin (eq. 15) with b = 0.25 and theta(r_max) = 95 deg, the sample project's lens."""
    b, theta_max = 0.25, math.radians(95.0)
    return Camera(make_model("fisheye_asin"), [b * r_max / math.sin(b * theta_max), b],
                  ViewField(centre, (r_max, r_max - 2.0), 20.0))


@pytest.mark.parametrize("name", model_names())
@pytest.mark.parametrize("view", [EquirectangularView(size=(240, 120)), CubemapView(face_size=24, layout="cross"),
                                  PerspectiveView(fov_deg=120.0, size=(64, 48), yaw_deg=40.0, pitch_deg=-20.0),
                                  CylindricalView(size=(120, 40))], ids=lambda v: v.kind)
def test_tables_are_the_camera_projection_of_every_ray(name, view):
    constants, params = case(name)
    camera = Camera(make_model(name, **constants), params, MODEL_VF)
    tables = remap_tables(camera, view, IMAGE)
    rays = view.rays().reshape(-1, 3)
    finite = np.all(np.isfinite(rays), axis=1)
    pixels, visible = np.zeros((len(rays), 2)), np.zeros(len(rays), bool)
    pixels[finite], visible[finite] = camera.rays_to_pixels(rays[finite])
    visible &= np.all((pixels >= -0.5) & (pixels <= np.array(IMAGE) - 0.5), axis=1)
    mask = tables.mask.ravel()
    assert np.array_equal(mask, visible)
    assert mask.any()
    got = np.stack([tables.map_x.ravel(), tables.map_y.ravel()], axis=1)[mask]
    assert np.abs(got - pixels[mask]).max() < 2e-4             # float32 rounding of pixels up to 1280
    assert np.all(got[:, 0] <= IMAGE[0] - 0.5) and np.all(tables.map_x.ravel()[~mask] == -1)


@pytest.mark.parametrize("pitch_deg", [0.0, 90.0])
def test_panorama_mask_is_the_sphere_cap_the_camera_sees(pitch_deg):
    camera = fisheye190(300.0, (640.0, 480.0))       # the whole view field inside the image
    W, H = 720, 360
    tables = remap_tables(camera, EquirectangularView(size=(W, H), pitch_deg=pitch_deg), IMAGE)
    cap = math.radians(95.0)                         # theta(r_max) by construction of the lens
    lon = -math.pi + (np.arange(W) + 0.5) * 2 * math.pi / W
    lat = math.pi / 2 - (np.arange(H) + 0.5) * math.pi / H
    lon, lat = np.meshgrid(lon, lat, indexing="xy")
    if pitch_deg == 0.0:                             # the optical axis at lon = lat = 0
        cos_off_axis = np.cos(lat) * np.cos(lon)
    else:                                            # looking up: the optical axis at the bottom pole
        cos_off_axis = -np.sin(lat)
    seen = cos_off_axis >= math.cos(cap)
    rows_seen, rows_masked = seen.sum(axis=0), tables.mask.sum(axis=0)
    assert np.abs(rows_masked - rows_seen).max() <= 1
    assert rows_seen.sum() == pytest.approx(tables.mask.sum(), rel=1e-3)


def test_a_clipped_view_field_masks_what_the_image_does_not_hold():
    camera = fisheye190(560.0, (640.0, 480.0))       # the circle is cut by the image's top and bottom
    tables = remap_tables(camera, EquirectangularView(size=(360, 180)), IMAGE)
    rays = EquirectangularView(size=(360, 180)).rays().reshape(-1, 3)
    _, in_view_field = camera.rays_to_pixels(rays)
    assert tables.mask.sum() < 0.95 * in_view_field.sum()
    m = tables.mask
    assert tables.map_y[m].min() >= -0.5 and tables.map_y[m].max() <= 959.5


def smooth_cubemap(face_size: int, seed: int) -> np.ndarray:
    """Six faces (6, S, S, 3) uint8 of blurred noise (no sharp texture edges anywhere), seamless enough."""
    rng = np.random.default_rng(seed)
    faces = rng.uniform(0, 255, (6, face_size // 8, face_size // 8, 3)).astype(np.float32)
    return np.stack([cv2.GaussianBlur(cv2.resize(f, (face_size, face_size), interpolation=cv2.INTER_CUBIC),
                                      (0, 0), 6.0) for f in faces]).clip(0, 255).astype(np.uint8)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(float) - b.astype(float)) ** 2))
    return 10 * math.log10(255.0 ** 2 / mse)


def pinhole_of(view: PerspectiveView) -> Camera:
    """The registry's perspective model with the view's K: theta = atan(r / f) about the principal point."""
    W, H = view.size
    K = view.K
    return Camera(make_model("perspective"), [K[0, 0]], ViewField.circle(K[0, 2], K[1, 2], math.hypot(W, H)))


def test_perspective_view_matches_a_pinhole_rendering_of_the_scene():
    faces = smooth_cubemap(512, seed=3)
    camera = fisheye190(300.0, (320.0, 320.0))
    cube_from_cam = random_rotation(np.random.default_rng(4), 50.0)
    fisheye = resample_cubemap(faces, camera, (640, 640), cube_from_cam=cube_from_cam, supersample=2).image
    view = PerspectiveView(fov_deg=80.0, size=(400, 300), yaw_deg=35.0, pitch_deg=-15.0, roll_deg=10.0)
    undistorted = remap_image(fisheye, remap_tables(camera, view, (640, 640)), method="lanczos")
    reference = resample_cubemap(faces, pinhole_of(view), view.size,
                                 cube_from_cam=cube_from_cam @ view.cam_from_view, supersample=2).image
    assert psnr(undistorted, reference) >= 30.0
    shifted = np.roll(reference, 3, axis=1)          # a view 3 px off is visibly worse: the check can fail
    assert psnr(shifted, reference) < psnr(undistorted, reference) - 3.0


def checkerboard_cubemap(face_size: int, squares=(10, 8), square_px: int = 48) -> np.ndarray:
    """Grey faces with a checkerboard on the +z face (a plane: its lines are straight in 3D), anti-aliased."""
    k = 4
    big = np.full((face_size * k, face_size * k), 150, np.uint8)
    nx, ny = squares
    x0 = (face_size - nx * square_px) // 2 * k
    y0 = (face_size - ny * square_px) // 2 * k
    s = square_px * k
    cv2.rectangle(big, (x0 - s // 2, y0 - s // 2), (x0 + nx * s + s // 2, y0 + ny * s + s // 2), 255, -1)
    for j in range(ny):
        for i in range(nx):
            if (i + j) % 2 == 0:
                big[y0 + j * s:y0 + (j + 1) * s, x0 + i * s:x0 + (i + 1) * s] = 0
    face = cv2.resize(big, (face_size, face_size), interpolation=cv2.INTER_AREA)
    faces = np.full((6, face_size, face_size), 150, np.uint8)
    faces[4] = face                                   # +z
    return faces


def line_rms(corners: np.ndarray, pattern: tuple[int, int]) -> float:
    """RMS distance (px) of the inner corners (N, 2) to a straight line fitted per row and per column."""
    grid = corners.reshape(pattern[1], pattern[0], 2)
    residuals = []
    for line in [*grid, *grid.transpose(1, 0, 2)]:
        centred = line - line.mean(axis=0)
        normal = np.linalg.svd(centred)[2][1]
        residuals.append(centred @ normal)
    return float(np.sqrt(np.mean(np.concatenate(residuals) ** 2)))


def board_view_rms(camera_true: Camera, camera_used: Camera) -> float:
    faces = checkerboard_cubemap(1024)
    cube_from_cam = random_rotation(np.random.default_rng(7), 55.0)
    fisheye = resample_cubemap(faces, camera_true, (640, 640), cube_from_cam=cube_from_cam, supersample=2).image
    board = cube_from_cam.T @ [0.0, 0.0, 1.0]         # the board's direction in the camera frame
    view = PerspectiveView(fov_deg=75.0, size=(640, 480), yaw_deg=math.degrees(math.atan2(board[0], board[2])),
                           pitch_deg=math.degrees(math.atan2(-board[1], math.hypot(board[0], board[2]))))
    image = remap_image(fisheye, remap_tables(camera_used, view, (640, 640)))
    found, corners = cv2.findChessboardCornersSB(image, (9, 7), flags=cv2.CALIB_CB_ACCURACY)
    assert found
    return line_rms(corners.reshape(-1, 2), (9, 7))


def test_checkerboard_lines_are_straight_through_the_true_camera():
    camera = fisheye190(300.0, (320.0, 320.0))
    assert board_view_rms(camera, camera) <= 0.3
    # through a stereographic lens of the same field of view they bend (0.50 px): the measure sees a wrong lens
    model = make_model("stereographic")
    wrong = Camera(model, model.initial_params(300.0, math.radians(95.0)), camera.view_field)
    assert board_view_rms(camera, wrong) > 0.3


def test_noncentral_view_is_for_points_at_infinity():
    """The pixel of each output ray reflects exactly that direction (its point on the mirror aside)."""
    rim = 0.016 * math.tan(math.radians(52.5))
    model = NoncentralCatadioptric("parabolic", "perspective", rim)
    tilt = math.radians(2.0)
    params = model.make_params(700.0 * 0.1 / rim, (760.0, 750.0), (0.016,), lens_rotvec=(0.8 * tilt, 0.6 * tilt, 0),
                               lens_centre=(0.005, -0.005, 0.1))
    view = EquirectangularView(size=(96, 48))
    tables = remap_tables(NoncentralCamera(model, params), view, (1520, 1500))
    assert 0.5 < tables.mask.mean() < 0.95
    rays = view.rays().reshape(-1, 3)[tables.mask.ravel()]
    pixels = np.stack([tables.map_x[tables.mask], tables.map_y[tables.mask]], axis=1).astype(float)
    back = model.backproject(pixels, params)
    assert back.valid.all()
    off = np.degrees(np.arccos(np.clip(np.sum(back.directions * rays, axis=1), -1, 1)))
    assert off.max() < 1e-3
    # directions the mirror does not reflect into the lens are masked: straight up the lens's own axis
    up = np.degrees(np.arccos(np.clip(view.rays().reshape(-1, 3)[:, 2], -1, 1)))
    assert not tables.mask.ravel()[up > 125].any()
