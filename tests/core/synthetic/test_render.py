"""Cube-map resampling through registry cameras and the sample projects (the VTK renderer:
tests/gui/test_render_cubemap_vtk.py)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import camera_from_dict, make_model
from core.geometry.transforms import Rigid3
from core.io.project import load_project
from core.synthetic import FACE_FROM_CUBE, RoomGeometry, random_rotation, resample_cubemap, two_view
from core.synthetic.lens_zoo import room_cubemap
from core.synthetic.render import subpixel_offsets
from core.viewfield.precalibration import ViewField

REPO = Path(__file__).resolve().parents[3]
SAMPLES = REPO / "sample_projects"


def camera(name: str, fov_deg: float, vf: ViewField) -> Camera:
    model = make_model(name)
    return Camera(model, model.initial_params(vf.r_max, np.radians(fov_deg / 2)), vf)


def face_directions(S: int) -> np.ndarray:
    """(6, S, S, 3) unit directions (cube frame) of the face pixel centres, from the documented convention."""
    c, f = (S - 1) / 2, S / 2
    ys, xs = np.mgrid[0:S, 0:S].astype(float)
    q = np.stack([(xs - c) / f, (ys - c) / f, np.ones_like(xs)], axis=-1)
    d = np.einsum("kji,yxj->kyxi", FACE_FROM_CUBE, q)          # FACE_FROM_CUBE^T q
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def random_inside(vf: ViewField, n: int, rng) -> np.ndarray:
    r = vf.r_max * np.sqrt(rng.uniform(0, 0.98, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    return vf.from_precalibrated(np.stack([r * np.cos(phi), r * np.sin(phi)], 1))


def sample(image: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) of an image at pixels (N, 2)."""
    m = px.astype(np.float32).reshape(-1, 1, 2)
    out = cv2.remap(image.astype(np.float32), m[..., 0], m[..., 1], cv2.INTER_LINEAR)
    return out.reshape(len(px), -1)


VF = ViewField((258.3, 253.9), (240.0, 236.0), 25.0)
CAMERAS = [("fisheye_asin", 190.0), ("paracatadioptric", 210.0), ("equisolid", 185.0)]


@pytest.mark.parametrize("name,fov", CAMERAS)
def test_resample_puts_the_colour_of_each_direction_at_its_pixel(name, fov):
    cam = camera(name, fov, VF)
    dirs = face_directions(192)
    faces = (127.5 * (1.0 + dirs)).astype(np.float32)           # colour = direction, a smooth cube map
    R = random_rotation(np.random.default_rng(1), 60.0)
    out = resample_cubemap(faces, cam, (512, 512), cube_from_cam=R)
    px = random_inside(VF, 3000, np.random.default_rng(2))
    expected = 127.5 * (1.0 + cam.pixels_to_rays(px) @ R.T)
    # the image pixel's colour is the direction seen at its centre: compare at integer pixels
    ij = np.rint(px).astype(int)
    got = out.image[ij[:, 1], ij[:, 0]]
    expected_at = 127.5 * (1.0 + cam.pixels_to_rays(ij.astype(float)) @ R.T)
    assert np.max(np.abs(got - expected_at)) < 0.05          # a half-pixel slip would be ~0.5
    assert np.max(np.abs(sample(out.image, px) - expected)) < 0.5      # bilinear between pixel centres


@pytest.mark.parametrize("name,fov", CAMERAS)
def test_resample_direction_checkerboard_and_black_outside(name, fov):
    cam = camera(name, fov, VF)
    d = face_directions(256)
    lon = np.arctan2(d[..., 0], d[..., 2])
    lat = np.arcsin(np.clip(d[..., 1], -1, 1))
    board = np.sin(6 * lon) * np.sin(6 * lat)
    faces = np.where(board[..., None] > 0, [255, 40, 0], [0, 90, 255]).astype(np.uint8)
    out = resample_cubemap(faces, cam, (512, 512))
    assert out.image.dtype == np.uint8 and out.image.shape == (512, 512, 3)
    ys, xs = np.mgrid[0:512, 0:512]
    centres = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)
    assert np.array_equal(out.mask.ravel(), VF.contains(centres))
    assert np.all(out.image[~out.mask] == 0)
    rays = cam.pixels_to_rays(centres[out.mask.ravel()])
    rlon = np.arctan2(rays[:, 0], rays[:, 2])
    rlat = np.arcsin(np.clip(rays[:, 1], -1, 1))
    value = np.sin(6 * rlon) * np.sin(6 * rlat)
    clear = np.abs(value) > 0.2                            # away from the checker edges
    red = out.image[out.mask][:, 0] > 128
    assert clear.sum() > 50000
    assert np.array_equal(red[clear], value[clear] > 0)
    # the pixels past 90 degrees (looking backwards) are there and right, too
    back = clear & (rays[:, 2] < -0.01)
    assert back.sum() > 200 and np.array_equal(red[back], value[back] > 0)


def test_supersampling_antialiases_the_rim_and_keeps_its_area():
    cam = camera("fisheye_asin", 190.0, VF)
    white = np.full((6, 32, 32), 255, np.uint8)
    out = resample_cubemap(white, cam, (512, 512), supersample=4)
    a, b = VF.semi_axes
    area = out.image.astype(float).sum() / 255.0
    assert abs(area - np.pi * a * b) < 0.002 * np.pi * a * b   # the image's "ink" is the ellipse area
    grey = (out.image > 10) & (out.image < 245)
    assert grey.sum() > 500                                     # a soft rim, not a staircase
    assert np.all(out.image[VF.contains(np.stack(np.mgrid[0:512, 0:512][::-1], -1).reshape(-1, 2).astype(float),
                                        margin=2.0).reshape(512, 512)] == 255)


def box_depth_faces(S: int, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(6, S, S) exact z-buffer depths of the inside of the box [-half, half] seen from ``centre``."""
    d = face_directions(S)
    with np.errstate(divide="ignore"):
        s = np.where(d != 0, (np.sign(d) * half - centre) / d, np.inf)
    dist = np.min(np.where(s > 0, s, np.inf), axis=-1)
    axis_dir = FACE_FROM_CUBE[:, 2, :]                         # each face's optical axis (cube frame)
    return dist * np.einsum("kyxi,ki->kyx", d, axis_dir)


def test_depth_gives_true_correspondences_between_two_renders():
    cam = camera("fisheye_asin", 190.0, VF)
    half = RoomGeometry().half_extents
    pose1, pose2 = two_view("general", 0.8, seed=5, centre=(0.3, 0.2, -0.4))
    flat = np.zeros((6, 384, 384), np.uint8)
    renders = [resample_cubemap(flat, cam, (512, 512), cube_from_cam=p.R.T,
                                depth=box_depth_faces(384, p.center, half)) for p in (pose1, pose2)]
    X1 = renders[0].points[renders[0].mask] + pose1.center
    # every point is on the box surface and seen along its pixel's ray (within a face pixel)
    assert np.all(np.min(np.abs(np.abs(X1) - half), axis=1) < 1e-9)
    ys, xs = np.nonzero(renders[0].mask)
    rays = cam.pixels_to_rays(np.stack([xs, ys], 1).astype(float))
    seen = pose1.apply(X1)
    cosang = np.sum(rays * seen, 1) / np.linalg.norm(seen, axis=1)
    assert np.degrees(np.arccos(np.clip(cosang.min(), -1, 1))) < np.degrees(1.0 / 192)
    # transfer to view 2 through the point, look up view 2's point there, reproject: back within a pixel
    p2, vis = cam.rays_to_pixels(pose2.apply(X1))
    vis &= VF.contains(p2, margin=1.0)
    assert vis.mean() > 0.6
    q = np.rint(p2[vis]).astype(int)
    X2 = renders[1].points[q[:, 1], q[:, 0]] + pose2.center
    back, _ = cam.rays_to_pixels(pose2.apply(X2))
    assert np.max(np.linalg.norm(back - p2[vis], axis=1)) < 1.5


def test_resample_rejects_bad_faces():
    cam = camera("equisolid", 185.0, VF)
    with pytest.raises(ValueError, match="faces"):
        resample_cubemap(np.zeros((5, 8, 8)), cam, (64, 64))
    with pytest.raises(ValueError, match="supersample"):
        resample_cubemap(np.zeros((6, 8, 8)), cam, (64, 64), supersample=0)


def test_subpixel_offsets_are_an_n_rooks_pattern_centred_on_the_pixel():
    for n in (1, 2, 5, 8, 16):
        off = subpixel_offsets(n)
        assert off.shape == (n, 2) and np.allclose(off.mean(axis=0), 0.0)
        for column in off.T:                                   # every 1/n bin of x and of y holds one offset
            assert np.array_equal(np.sort(np.floor((column + 0.5) * n).astype(int)), np.arange(n))
    with pytest.raises(ValueError, match="supersample"):
        subpixel_offsets(0)


def test_zoo_cubemap_supersampled_puts_the_room_corner_on_its_true_column():
    """The zoo's ray-cast cube map of two walls in two greys: the vertical corner X = -w/2, Z = +d/2 is a vertical
    line of the -x face; per row the step's coverage gives its column. One ray per pixel rounds it to a pixel
    boundary (here 0.3 px off); 8 sub-pixel rays place it to 1/16 px."""
    room = RoomGeometry()
    textures = [np.full((8, 8, 3), g, np.uint8) for g in (40, 60, 90, 120, 150, 200)]
    centre, S = np.array([0.3, 0.2, 0.1]), 64
    h = room.half_extents
    q = FACE_FROM_CUBE[1] @ (np.array([-h[0], 0.0, h[2]]) - centre)
    x_true = S / 2 * q[0] / q[2] + (S - 1) / 2
    a = int(np.floor(x_true)) - 3

    def measured(supersample: int) -> float:
        grey = room_cubemap(room, textures, centre, S, supersample)[1, 28:36, a:a + 8].astype(float).mean(axis=2)
        left, right = grey[:, 0:1], grey[:, -1:]
        return float(np.mean(a - 0.5 + np.sum((grey - right) / (left - right), axis=1)))

    assert abs(measured(1) - x_true) > 0.2                  # the rounding this guards against is there
    assert abs(measured(8) - x_true) < 0.07


# ---- the sample projects --------------------------------------------------------------------------------
@pytest.mark.parametrize("name,fov,model", [("fisheye190_room", 190.0, "fisheye_asin"),
                                            ("paracatadioptric_room", 210.0, "paracatadioptric")])
def test_sample_project_ground_truth_tracks_are_photo_consistent(name, fov, model):
    folder = SAMPLES / name
    size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    assert size < 3e6
    project = load_project(folder)
    truth = json.loads((folder / "ground_truth.json").read_text())
    cam = camera_from_dict(truth["camera"])
    assert cam.model.name == model and abs(cam.fov_deg() - fov) < 0.01 and project.fov_deg == fov
    assert len(project.images) == 2 and all(im.size == (1024, 1024) for im in project.images)
    assert all(im.view_field == cam.view_field for im in project.images)
    images = [cv2.cvtColor(cv2.imread(str(project.image_path(k))), cv2.COLOR_BGR2RGB) for k in range(2)]
    # the stored view field is the image's: black outside, lit inside
    vf = cam.view_field
    ys, xs = np.mgrid[0:1024, 0:1024]
    r = vf.precalibrated_radius(np.stack([xs.ravel(), ys.ravel()], 1).astype(float)).reshape(1024, 1024)
    for img in images:
        assert img[(r > vf.r_max + 4) & (r < vf.r_max + 30)].mean() < 4
        assert img[(r > vf.r_max - 30) & (r < vf.r_max - 4)].mean() > 50
    poses = [Rigid3(np.array(p["R"]), np.array(p["t"])) for p in truth["poses"]]
    X = np.array(truth["points3d"])
    assert len(X) >= 300
    ids1, px1 = project.points.in_image(0)
    ids2, px2 = project.points.in_image(1)
    assert np.array_equal(ids1, truth["track_ids"]) and np.array_equal(ids2, truth["track_ids"])
    for pose, px in zip(poses, (px1, px2)):
        proj, vis = cam.rays_to_pixels(pose.apply(X))
        assert np.all(vis) and np.allclose(proj, px, atol=1e-6)
    # the two images show the same surface at corresponding pixels (and not at shuffled ones)
    blurred = [cv2.GaussianBlur(im.astype(np.float32), (0, 0), 1.5) for im in images]
    c1, c2 = sample(blurred[0], px1), sample(blurred[1], px2)
    err = np.mean(np.abs(c1 - c2))
    shuffled = np.mean(np.abs(c1 - c2[np.random.default_rng(0).permutation(len(c2))]))
    assert err < 0.3 * shuffled
    # real features: SIFT matches of the two renders agree with the true epipolar geometry (eq. 9)
    sift = cv2.SIFT_create(nfeatures=3000)
    k1, d1 = sift.detectAndCompute(cv2.cvtColor(images[0], cv2.COLOR_RGB2GRAY), None)
    k2, d2 = sift.detectAndCompute(cv2.cvtColor(images[1], cv2.COLOR_RGB2GRAY), None)
    pairs = [m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance]
    m1 = np.array([k1[m.queryIdx].pt for m in pairs])
    m2 = np.array([k2[m.trainIdx].pt for m in pairs])
    R, t = np.array(truth["relative"]["R"]), np.array(truth["relative"]["t"])
    assert np.isclose(np.linalg.norm(t), 1.0)
    n_epi = cam.pixels_to_rays(m2) @ (np.cross(np.eye(3), t) @ R)
    n_epi /= np.linalg.norm(n_epi, axis=1, keepdims=True)
    err_deg = np.degrees(np.abs(np.arcsin(np.clip(np.sum(n_epi * cam.pixels_to_rays(m1), 1), -1, 1))))
    good = err_deg < 0.3
    assert good.sum() > 300 and good.mean() > 0.5
