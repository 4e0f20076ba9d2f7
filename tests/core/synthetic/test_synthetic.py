"""Synthetic scenes, poses, noisy matches with outliers, line samples and the contract's JSON files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.transforms import Rigid3
from core.synthetic import (RoomGeometry, SceneError, SyntheticDataError, box_room, make_two_view,
                            observe, observe_segments, sequence, sequence_pairs, tentative_matches, turntable,
                            two_view, visible_polylines, write_matches_json, write_pairs_json)
from core.viewfield.precalibration import ViewField

VF = ViewField((515.3, 508.1), (480.0, 474.0), 15.0)


def camera(name: str, fov_deg: float, vf: ViewField = VF) -> Camera:
    """A registry camera whose view-field rim is at fov_deg / 2 (from the model's own initial_params)."""
    model = make_model(name)
    return Camera(model, model.initial_params(vf.r_max, np.radians(fov_deg / 2)), vf)


WIDE = [("fisheye_asin", 190.0), ("equisolid", 185.0), ("paracatadioptric", 210.0), ("stereographic", 200.0)]


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))


# ---- scenes --------------------------------------------------------------------------------------
def test_box_room_points_lie_on_the_walls_or_inside_and_segments_on_fixtures():
    room = RoomGeometry()
    scene = box_room(3, room, n_surface=800, n_clutter=200)
    h = room.half_extents
    on_wall = scene.point_surface < 6
    dist_to_wall = np.min(np.abs(np.abs(scene.points) - h), axis=1)
    assert np.all(dist_to_wall[on_wall] < 1e-12)
    assert np.all(np.all(np.abs(scene.points[~on_wall]) <= h - 0.5, axis=1))
    assert on_wall.sum() == 800 and (~on_wall).sum() == 200
    assert set(np.unique(scene.point_surface[on_wall])) == set(range(6))
    # 12 room edges + door (3) + window (4) + table slab (12); every endpoint inside or on the box
    assert scene.segments.shape == (31, 6)
    ends = scene.segments.reshape(-1, 3)
    assert np.all(np.abs(ends) <= h + 1e-12)
    lengths = np.linalg.norm(scene.segments[:, 3:] - scene.segments[:, :3], axis=1)
    assert np.isclose(np.sort(lengths)[-1], room.width)
    # same seed, same scene; another seed, another scene
    assert np.array_equal(box_room(3, room, 800, 200).points, scene.points)
    assert not np.allclose(box_room(4, room, 800, 200).points, scene.points)


def test_room_rejects_bad_geometry():
    with pytest.raises(SceneError, match="door"):
        RoomGeometry(height=2.0, door_height=2.1)
    with pytest.raises(ValueError, match="width"):
        RoomGeometry(width=-1.0)


# ---- projections ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name,fov", WIDE)
def test_projections_land_inside_the_view_field_on_the_true_rays(name, fov):
    cam = camera(name, fov)
    scene = box_room(0)
    pose1, pose2 = two_view("general", 0.8, seed=1)
    obs = observe(cam, (pose1, pose2), scene.points, sigma=0.0)
    for k, pose in enumerate((pose1, pose2)):
        vis = obs.visible[k]
        assert vis.mean() > 0.4, "a >180-degree camera in a room sees about half of it"
        assert np.all(cam.view_field.contains(obs.pixels[k, vis]))
        X_cam = scene.points @ pose.R.T + pose.t                      # X_cam = R X_world + t
        err = angle_deg(cam.pixels_to_rays(obs.pixels[k, vis]), X_cam[vis])
        assert err.max() < 1e-6
        # past 90 degrees: points behind the image plane are seen, points far behind are not
        theta = np.degrees(np.arctan2(np.hypot(X_cam[:, 0], X_cam[:, 1]), X_cam[:, 2]))
        assert np.any(vis & (X_cam[:, 2] < 0))
        assert not np.any(vis & (theta > fov / 2 + 1e-6))
        assert np.all(vis[theta < fov / 2 - 2.0])


def test_noise_rms_matches_sigma():
    sigma = 0.7
    data = make_two_view(camera("fisheye_asin", 190.0), box_room(5, n_surface=4000, n_clutter=0),
                         kind="sideways", sigma=sigma, outlier_fraction=0.0, n_inliers=None, seed=2)
    residual = (data.matches - data.matches_true)[data.inlier_mask].ravel()
    n = residual.size
    assert n > 4000
    rms = np.sqrt(np.mean(residual ** 2))
    # the RMS of n Gaussian samples has a standard deviation of sigma / sqrt(2 n)
    assert abs(rms - sigma) < 5 * sigma / np.sqrt(2 * n)
    assert abs(residual.mean()) < 5 * sigma / np.sqrt(n)


@pytest.mark.parametrize("kind", ["random", "swap", "mixed"])
@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.6])
def test_outlier_fraction_and_inlier_mask(kind, fraction):
    cam = camera("equisolid", 185.0)
    data = make_two_view(cam, box_room(7), kind="general", sigma=0.3, outlier_fraction=fraction,
                         outlier_kind=kind, n_inliers=200, seed=11)
    n = len(data.matches)
    assert data.inlier_mask.sum() == 200
    assert abs(data.outlier_fraction - fraction) <= 1.0 / n
    assert np.all(cam.view_field.contains(data.matches[:, :2]))
    assert np.all(cam.view_field.contains(data.matches[:, 2:]))
    # the mask is right: inliers satisfy the true epipolar constraint (eq. 9) up to the noise, outliers do not
    E = np.cross(np.eye(3), data.t) @ data.R            # [t]_x R
    rays1 = cam.pixels_to_rays(data.matches[:, :2])
    rays2 = cam.pixels_to_rays(data.matches[:, 2:])
    n_epi = rays2 @ E
    n_epi /= np.linalg.norm(n_epi, axis=1, keepdims=True)
    err_deg = np.degrees(np.abs(np.arcsin(np.clip(np.sum(n_epi * rays1, axis=1), -1, 1))))
    pixel_deg = np.degrees(np.radians(92.5) / cam.r_max) * 3   # ~3 px of angle at the rim
    assert np.all(err_deg[data.inlier_mask] < 3 * 0.3 * pixel_deg)
    if fraction > 0:
        assert np.mean(err_deg[~data.inlier_mask] > 0.5) > 0.85


def test_two_view_ground_truth_is_consistent():
    cam = camera("fisheye_asin", 190.0)
    for kind, direction in (("sideways", [1, 0, 0]), ("forward", [0, 0, 1]), ("general", None)):
        data = make_two_view(cam, box_room(1), kind=kind, baseline=0.5, sigma=0.0, outlier_fraction=0.0, seed=4)
        assert np.isclose(np.linalg.norm(data.t), 1.0)
        assert np.allclose(data.R @ data.R.T, np.eye(3)) and np.isclose(np.linalg.det(data.R), 1.0)
        X2 = data.points3d @ data.R.T + data.t
        p1, v1 = cam.rays_to_pixels(data.points3d)
        p2, v2 = cam.rays_to_pixels(X2)
        assert np.all(v1 & v2)
        assert np.allclose(np.hstack([p1, p2]), data.matches[data.inlier_mask], atol=1e-6)
        centre2_in_cam1 = -data.R.T @ data.t
        if direction is not None:
            assert np.allclose(centre2_in_cam1, direction, atol=1e-9)
    rot = make_two_view(cam, box_room(1), kind="rotation", sigma=0.0, outlier_fraction=0.0, seed=4)
    assert np.allclose(rot.t, 0.0) and np.degrees(np.arccos((np.trace(rot.R) - 1) / 2)) >= 5.0
    assert np.allclose(cam.rays_to_pixels(rot.points3d @ rot.R.T)[0], rot.matches[:, 2:], atol=1e-6)


def test_too_few_points_and_bad_fraction_are_clear_errors():
    cam = camera("equisolid", 185.0)
    with pytest.raises(SyntheticDataError, match="outlier_fraction"):
        make_two_view(cam, box_room(0), outlier_fraction=1.0)
    with pytest.raises(SyntheticDataError, match="visible"):
        make_two_view(cam, box_room(0, n_surface=5, n_clutter=0), outlier_fraction=0.2)
    with pytest.raises(ValueError, match="sigma"):
        observe(cam, [Rigid3(np.eye(3), np.zeros(3))], np.ones((3, 3)), sigma=-1.0)


# ---- motion --------------------------------------------------------------------------------------
@pytest.mark.parametrize("axis", ["horizontal", "vertical"])
def test_turntable_poses_lie_on_a_circle_with_the_given_step(axis):
    centre = np.array([0.2, 0.4, -0.1])
    radius, step = 0.35, 10.0
    poses = turntable(36, radius, step, axis=axis, centre=centre)
    C = np.array([p.center for p in poses])
    assert len(poses) == 36
    assert np.allclose(np.linalg.norm(C - centre, axis=1), radius)
    assert np.allclose(C[:, 1], centre[1])                        # a horizontal circle (Y is vertical)
    # the angle about the vertical axis between consecutive centres is the step
    ang = np.degrees(np.arctan2(C[:, 0] - centre[0], C[:, 2] - centre[2]))
    assert np.allclose(np.diff(np.unwrap(ang, period=360)), step)
    for a, b in zip(poses[:-1], poses[1:]):
        R_rel = b.R @ a.R.T
        assert np.isclose(np.degrees(np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1))), step)
        w = np.array([R_rel[2, 1] - R_rel[1, 2], R_rel[0, 2] - R_rel[2, 0], R_rel[1, 0] - R_rel[0, 1]])
        axis_world = a.R.T @ (w / np.linalg.norm(w))              # the table axis, in world coordinates
        assert np.allclose(np.abs(axis_world), [0, 1, 0], atol=1e-9)
    optical_axes = np.array([p.R[2] for p in poses])              # camera z axis in world coordinates
    if axis == "horizontal":
        radial = (C - centre) / radius
        assert np.allclose(optical_axes, radial)
    else:
        assert np.allclose(optical_axes, [0, -1, 0])
    # 36 x 10 degrees closes the circle: one more step returns to the start
    assert np.allclose(turntable(37, radius, step, axis=axis, centre=centre)[-1].R, poses[0].R)


def test_sequence_line_has_equal_steps_and_the_given_length():
    poses = sequence(6, "line", length=2.5, seed=0, max_rotation_deg=0.0)
    C = np.array([p.center for p in poses])
    steps = np.linalg.norm(np.diff(C, axis=0), axis=1)
    assert np.allclose(steps, 0.5) and np.allclose(C[-1] - C[0], [2.5, 0, 0])
    arc = sequence(5, "arc", length=2.0, seed=0, max_rotation_deg=0.0)
    Ca = np.array([p.center for p in arc])
    # each camera looks along the path's tangent
    tangent = np.gradient(Ca, axis=0)
    assert np.all(angle_deg(np.array([p.R[2] for p in arc])[1:-1], tangent[1:-1]) < 1.0)


# ---- lines ---------------------------------------------------------------------------------------
def test_straight_segments_are_curves_in_a_fisheye_and_lines_in_a_perspective_camera():
    # the room's segments plus two whose planes contain the optical axis (their images are straight)
    segments = np.vstack([box_room(0).segments, [[0, -1, 2, 0, 1, 2], [-1, -1, 2, 1, 1, 2]]])
    pose = Rigid3(np.eye(3), np.zeros(3))
    fish = observe_segments(camera("fisheye_asin", 190.0), pose, segments, n_samples=80)
    persp = observe_segments(camera("perspective", 100.0), pose, segments, n_samples=80)

    def max_deviation(poly: np.ndarray) -> float:
        a, b = poly[0], poly[-1]
        d = (b - a) / np.linalg.norm(b - a)
        rel = poly - a
        return float(np.max(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])))

    persp_dev = [max_deviation(p) for p in visible_polylines(persp, min_points=10)]
    assert len(persp_dev) >= 3 and max(persp_dev) < 1e-6
    # a fish-eye bends every segment whose plane through the centre misses the optical axis
    full = np.all(fish.visible, axis=1)
    normal = np.cross(segments[:, :3], segments[:, 3:])
    tilt = np.abs(normal[:, 2]) / np.linalg.norm(normal, axis=1)
    bent = [max_deviation(p) for p, f, t in zip(fish.pixels, full, tilt) if f and t > 0.2]
    straight = [max_deviation(p) for p, f, t in zip(fish.pixels, full, tilt) if f and t < 1e-9]
    assert len(bent) >= 5 and min(bent) > 0.1 and max(bent) > 20.0
    assert len(straight) == 2 and max(straight) < 1e-6
    assert len(visible_polylines(fish, min_points=40)) >= 10
    assert np.all(fish.visible <= camera("fisheye_asin", 190.0).view_field.contains(
        fish.pixels.reshape(-1, 2)).reshape(fish.visible.shape))


# ---- files ---------------------------------------------------------------------------------------
def test_matches_json_follows_the_contract(tmp_path):
    cam = camera("paracatadioptric", 210.0)
    data = make_two_view(cam, box_room(2), sigma=0.5, outlier_fraction=0.3, seed=3)
    path = write_matches_json(tmp_path / "MATCHES.json", data.matches, (1024, 1024), cam.view_field, 210)
    doc = json.loads(path.read_text())
    assert set(doc) == {"image_size", "view_field", "fov_deg", "matches"}
    assert doc["image_size"] == [1024, 1024] and doc["fov_deg"] == 210
    assert ViewField.from_dict(doc["view_field"]) == cam.view_field
    assert np.array_equal(np.array(doc["matches"]), data.matches)
    assert all(len(m) == 4 for m in doc["matches"])
    with pytest.raises(ValueError, match="matches"):
        write_matches_json(tmp_path / "bad.json", np.zeros((3, 3)), (10, 10), None)
    assert not (tmp_path / "bad.json").exists()


def test_pairs_json_shares_scene_points_across_pairs(tmp_path):
    cam = camera("fisheye_asin", 190.0)
    poses = turntable(5, 0.3, 10.0)
    obs, pairs = sequence_pairs(cam, poses, box_room(6), sigma=0.4, outlier_fraction=0.2, seed=1)
    assert [(i, j) for i, j, *_ in pairs] == [(0, 1), (1, 2), (2, 3), (3, 4)]
    shared = set(pairs[0][4][pairs[0][3]]) & set(pairs[1][4][pairs[1][3]])
    assert len(shared) > 50
    # a point shared by pairs (0,1) and (1,2) has the same pixel in image 1 in both
    p = next(iter(shared))
    row01 = pairs[0][2][np.flatnonzero(pairs[0][4] == p)[0]]
    row12 = pairs[1][2][np.flatnonzero(pairs[1][4] == p)[0]]
    assert np.array_equal(row01[2:], row12[:2])
    path = write_pairs_json(tmp_path / "PAIRS.json", 5, [(i, j, m) for i, j, m, *_ in pairs], (1024, 1024),
                            cam.view_field, 190)
    doc = json.loads(path.read_text())
    assert doc["n_images"] == 5 and doc["image_size"] == [1024, 1024] and doc["fov_deg"] == 190
    assert ViewField.from_dict(doc["view_field"]) == cam.view_field
    assert [(e["i"], e["j"]) for e in doc["pairs"]] == [(0, 1), (1, 2), (2, 3), (3, 4)]
    assert np.array_equal(np.array(doc["pairs"][2]["matches"]), pairs[2][2])
    with pytest.raises(ValueError, match="pair"):
        write_pairs_json(tmp_path / "P2.json", 2, [(0, 2, pairs[0][2])], (10, 10), cam.view_field)


def test_tentative_matches_swap_outliers_are_wrong_pairings_of_real_observations():
    cam = camera("equisolid", 185.0)
    pose1, pose2 = two_view("sideways", 0.5, seed=0)
    obs = observe(cam, (pose1, pose2), box_room(0).points, sigma=0.0)
    m, mask, idx = tentative_matches(obs, cam.view_field, 0, 1, 0.5, "swap", seed=0)
    out = m[~mask]
    # both halves of a wrong pairing are genuine observations, of different points
    vis1 = obs.pixels[0][obs.visible[0]]
    vis2 = obs.pixels[1][obs.visible[1]]
    d1 = np.min(np.linalg.norm(out[:, None, :2] - vis1[None], axis=2), axis=1)
    d2 = np.min(np.linalg.norm(out[:, None, 2:] - vis2[None], axis=2), axis=1)
    assert np.all(d1 < 1e-9) and np.all(d2 < 1e-9)
    assert np.all(idx[~mask] == -1) and np.all(idx[mask] >= 0)
