"""Export files read back with independent readers: plyfile for PLY, small parsers here for OBJ and
the COLMAP text model, OpenCV's own fish-eye projection for the OpenCV JSON."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from plyfile import PlyData

from core.cameras.registry import camera_from_dict
from core.errors import InputError
from core.io import export
from core.io.project import load_project, save_project
from core.viewfield.precalibration import ViewField
from tests.core.export_samples import expected_rgb, export_project, stereographic_camera


@pytest.fixture
def project(tmp_path):
    save_project(export_project(tmp_path / "proj", sigma=0.5))
    return load_project(tmp_path / "proj")


# ---- independent readers --------------------------------------------------------------------------
def parse_obj(path, with_colors=False):
    """A plain OBJ reader: ``v`` (x y z, optionally r g b) and ``l`` records; any other record (an MTL
    reference, a face) fails the test."""
    verts, colors, lines, objects = [], [], [], []
    for raw in path.read_text().splitlines():
        parts = raw.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "v":
            assert len(parts) in (4, 7), raw
            verts.append([float(v) for v in parts[1:4]])
            colors.append([float(v) for v in parts[4:7]] if len(parts) == 7 else [math.nan] * 3)
        elif parts[0] == "l":
            lines.append([int(v) for v in parts[1:]])
        elif parts[0] == "o":
            objects.append(parts[1])
        else:
            raise AssertionError(f"unexpected OBJ record {raw!r}")
    out = np.array(verts), np.array(lines, int).reshape(-1, 2)
    return out + (np.array(colors), objects) if with_colors else out


def _data_lines(path):
    return [line for line in path.read_text().splitlines() if not line.startswith("#")]


def parse_colmap(folder):
    """COLMAP's text format as documented (colmap.github.io/format.html)."""
    cameras = {}
    for line in _data_lines(folder / "cameras.txt"):
        p = line.split()
        cameras[int(p[0])] = (p[1], int(p[2]), int(p[3]), np.array(p[4:], float))
    images = {}
    lines = _data_lines(folder / "images.txt")
    for head, pts in zip(lines[0::2], lines[1::2]):
        p = head.split()
        table = np.array(pts.split(), float).reshape(-1, 3)
        images[int(p[0])] = dict(q=np.array(p[1:5], float), t=np.array(p[5:8], float),
                                 camera=int(p[8]), name=p[9], xy=table[:, :2],
                                 point3d=table[:, 2].astype(int))
    points = {}
    for line in _data_lines(folder / "points3D.txt"):
        p = line.split()
        track = np.array(p[8:], int).reshape(-1, 2)
        points[int(p[0])] = dict(xyz=np.array(p[1:4], float), rgb=np.array(p[4:7], int),
                                 error=float(p[7]), track=track)
    return cameras, images, points


def quat_to_matrix(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def colmap_opencv_fisheye(params, X_cam):
    """COLMAP's OPENCV_FISHEYE projection (sensor/models.h), valid for z > 0."""
    fx, fy, cx, cy, k1, k2, k3, k4 = params
    a, b = X_cam[:, 0] / X_cam[:, 2], X_cam[:, 1] / X_cam[:, 2]
    r = np.hypot(a, b)
    th = np.arctan(r)
    thd = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8)
    s = np.where(r > 0, thd / np.maximum(r, 1e-300), 1.0)
    return np.column_stack([fx * a * s + cx, fy * b * s + cy])


def inlier_links(project):
    """(observation rows, point index) of the inlier observations of reconstructed tracks."""
    rec = project.reconstruction
    index_of = {int(t): j for j, t in enumerate(rec.point_track_ids)}
    rows, pidx = [], []
    for m, (tid, _, _, _) in enumerate(project.points.obs):
        if int(tid) in index_of and project.point_inlier[m]:
            rows.append(m)
            pidx.append(index_of[int(tid)])
    return np.array(rows), np.array(pidx)


def expected_colors(project, skip_images=()):
    rec = project.reconstruction
    rows, pidx = inlier_links(project)
    obs = project.points.obs
    total = np.zeros((len(rec.points3d), 3))
    count = np.zeros(len(rec.points3d))
    for m, j in zip(rows, pidx):
        k = int(obs[m, 1])
        if k in skip_images:
            continue
        total[j] += expected_rgb(np.array([k]), obs[m:m + 1, 2:4])[0]
        count[j] += 1
    return total, count


# ---- PLY --------------------------------------------------------------------------------------------
def test_ply_points_coloured_from_the_images_and_camera_centres(project, tmp_path):
    out = tmp_path / "cloud.ply"
    summary = export.write_ply(project, out)
    rec = project.reconstruction
    assert out.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    ply = PlyData.read(str(out))
    v = ply["vertex"]
    n_l = len(rec.lines3d)
    assert n_l > 0 and summary.lines == n_l
    assert v.count == 80 + 3 + 2 * n_l and summary.points == 80 and summary.cameras == 3
    xyz = np.column_stack([v["x"], v["y"], v["z"]])
    is_cam = np.asarray(v["is_camera"]) == 1
    np.testing.assert_array_equal(is_cam, (np.arange(v.count) >= 80) & (np.arange(v.count) < 83))
    # the segments' end points follow the cameras, joined by one edge each
    np.testing.assert_allclose(xyz[83:], rec.lines3d.reshape(-1, 3), rtol=0, atol=1e-12)
    e = ply["edge"]
    np.testing.assert_array_equal(np.column_stack([e["vertex1"], e["vertex2"]]),
                                  83 + np.arange(2 * n_l).reshape(-1, 2))
    np.testing.assert_array_equal(np.asarray(e["track_id"]), rec.line_track_ids)
    np.testing.assert_allclose(xyz[:80], rec.points3d, rtol=0, atol=1e-12)
    centres = np.array([-P.R.T @ P.t for P in rec.cams_from_world])
    np.testing.assert_allclose(xyz[80:83], centres, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(v["track_id"])[:80], rec.point_track_ids)
    np.testing.assert_array_equal(np.asarray(v["image_index"])[80:83], [0, 1, 2])
    rgb = np.column_stack([v["red"], v["green"], v["blue"]]).astype(float)
    np.testing.assert_array_equal(rgb[80:83], np.tile(export.CAMERA_RGB, (3, 1)))
    total, count = expected_colors(project)
    assert np.all(count > 0)
    # a linear ramp is sampled exactly; only the rounding to uint8 remains (a half-pixel shift of
    # the pixel convention would move R or G by 2, an outlier observation by about 36 / n)
    np.testing.assert_allclose(rgb[:80], total / count[:, None], atol=0.5 + 1e-3)
    assert any("camera centres" in c for c in ply.comments)


def test_ply_unreadable_image_keeps_the_stored_colour(project, tmp_path):
    (project.folder / project.images[2].path).unlink()
    export.write_ply(project, tmp_path / "c.ply")
    v = PlyData.read(str(tmp_path / "c.ply"))["vertex"]
    rgb = np.column_stack([v["red"], v["green"], v["blue"]])[:80].astype(float)
    total, count = expected_colors(project, skip_images={2})
    only_in_2 = count == 0
    assert only_in_2.any() and (~only_in_2).any()
    np.testing.assert_array_equal(rgb[only_in_2], 7)  # the stored colour of the sample
    np.testing.assert_allclose(rgb[~only_in_2], total[~only_in_2] / count[~only_in_2, None],
                               atol=0.5 + 1e-3)


# ---- OBJ --------------------------------------------------------------------------------------------
def test_obj_points_with_colours_line_segments_and_camera_frusta(project, tmp_path):
    out = tmp_path / "scene.obj"
    summary = export.write_obj(project, out, cameras=True)
    rec = project.reconstruction
    verts, lines, colors, objects = parse_obj(out, with_colors=True)
    assert objects == ["points", "lines", "cameras"] and "mtllib" not in out.read_text()
    assert len(verts) == 80 + 2 * 4 + 5 * 3 and len(lines) == 4 + 8 * 3
    assert (summary.points, summary.lines, summary.cameras) == (80, 4, 3)
    np.testing.assert_allclose(verts[:80], rec.points3d, atol=1e-12)
    # the colours are those sampled from the images (the same ramp as the PLY test), written in [0, 1]
    total, count = expected_colors(project)
    np.testing.assert_allclose(255 * colors[:80], total / count[:, None], atol=0.5 + 1e-3)
    ends = np.hstack([verts[lines[:4, 0] - 1], verts[lines[:4, 1] - 1]])  # OBJ indices are 1-based
    np.testing.assert_allclose(ends, rec.lines3d, atol=1e-12)
    # each camera: a frustum whose apex is the camera centre, four edges from it, the far rectangle
    # a plane perpendicular to the optical axis (the third row of R) in front of the camera
    for k, pose in enumerate(rec.cams_from_world):
        cam_lines = lines[4 + 8 * k:4 + 8 * (k + 1)] - 1
        apex = np.bincount(cam_lines.ravel()).argmax()
        np.testing.assert_allclose(verts[apex], -pose.R.T @ pose.t, atol=1e-9)
        corners = verts[np.setdiff1d(cam_lines.ravel(), [apex])]
        depth = (corners - verts[apex]) @ pose.R[2]
        assert len(corners) == 4 and np.all(depth > 0) and np.ptp(depth) < 1e-9


def test_obj_and_ply_follow_a_point_filter(project, tmp_path):
    """Exports with a filter keep exactly the points the filter passes: with a minimum track length of 3 the
    points seen in only two of the three images are left out (counted from the observations here)."""
    rec = project.reconstruction
    rows, pidx = inlier_links(project)
    seen = np.bincount(pidx, minlength=len(rec.points3d))
    assert (seen == 2).any() and (seen == 3).any()
    flt = export.PointFilter(min_track_length=3)
    export.write_obj(project, tmp_path / "f.obj", point_filter=flt)
    verts, _ = parse_obj(tmp_path / "f.obj")
    np.testing.assert_allclose(verts[:int((seen >= 3).sum())], rec.points3d[seen >= 3], atol=1e-12)
    assert len(verts) == (seen >= 3).sum() + 2 * 4
    export.write_ply(project, tmp_path / "f.ply", point_filter=flt)
    v = PlyData.read(str(tmp_path / "f.ply"))["vertex"]
    ids = np.asarray(v["track_id"])[np.asarray(v["is_camera"]) == 0][:int((seen >= 3).sum())]
    np.testing.assert_array_equal(ids, rec.point_track_ids[seen >= 3])
    with pytest.raises(InputError, match="distance_percentile"):
        export.PointFilter(distance_percentile=0)


def test_ply_holds_the_line_segments_as_edges(project, tmp_path):
    export.write_ply(project, tmp_path / "l.ply")
    ply = PlyData.read(str(tmp_path / "l.ply"))
    v, e = ply["vertex"], ply["edge"]
    xyz = np.column_stack([v["x"], v["y"], v["z"]])
    ends = np.hstack([xyz[np.asarray(e["vertex1"])], xyz[np.asarray(e["vertex2"])]])
    np.testing.assert_allclose(ends, project.reconstruction.lines3d, atol=1e-12)
    assert np.all(np.asarray(v["is_camera"])[np.asarray(e["vertex1"])] == 0)


# ---- COLMAP -----------------------------------------------------------------------------------------
def test_colmap_model_counts_ids_and_tracks(project, tmp_path):
    export.write_colmap(project, tmp_path / "sparse")
    cameras, images, points = parse_colmap(tmp_path / "sparse")
    rec, obs = project.reconstruction, project.points.obs
    assert list(cameras) == [1]
    model, w, h, params = cameras[1]
    assert (model, w, h, len(params)) == ("OPENCV_FISHEYE", 64, 64, 8)
    # COLMAP puts the centre of the top-left pixel at (0.5, 0.5)
    np.testing.assert_allclose(params[2:4], np.array(project.calibration.view_field.center) + 0.5)
    comments = (tmp_path / "sparse" / "cameras.txt").read_text()
    assert "90 DEG" in comments and "rms" in comments

    assert sorted(images) == [1, 2, 3]
    rows, pidx = inlier_links(project)
    point_of_row = dict(zip(rows.tolist(), pidx.tolist()))
    for image_id, im in images.items():
        k = image_id - 1
        assert im["name"] == project.images[k].path and im["camera"] == 1
        R, t = rec.cams_from_world[k].R, rec.cams_from_world[k].t
        np.testing.assert_allclose(quat_to_matrix(im["q"]), R, atol=1e-12)  # world-to-camera
        assert im["q"][0] >= 0
        np.testing.assert_allclose(im["t"], t, atol=1e-12)
        mine = np.flatnonzero(obs[:, 1] == k)
        assert len(im["xy"]) == len(mine)
        for m in mine:  # every observation of the image, linked to its 3D point or -1
            hit = np.flatnonzero(np.all(np.abs(im["xy"] - (obs[m, 2:4] + 0.5)) < 1e-9, axis=1))
            assert len(hit) == 1
            want = point_of_row[m] + 1 if m in point_of_row else -1
            assert im["point3d"][hit[0]] == want
    assert len(points) == 80
    n_links = 0
    for pid, pt in points.items():
        np.testing.assert_allclose(pt["xyz"], rec.points3d[pid - 1], atol=1e-12)
        for image_id, idx in pt["track"]:  # the track points back at 2D points naming this point
            assert images[image_id]["point3d"][idx] == pid
        n_links += len(pt["track"])
    assert n_links == len(rows)


def test_colmap_error_is_the_reprojection_error_of_the_noise(tmp_path):
    sigma = 0.5
    save_project(export_project(tmp_path / "p", n_points=300, sigma=sigma, seed=4))
    export.write_colmap(load_project(tmp_path / "p"), tmp_path / "m")
    _, _, points = parse_colmap(tmp_path / "m")
    errors = np.array([p["error"] for p in points.values() if len(p["track"])])
    # |e| of 2D Gaussian noise is Rayleigh: mean sigma sqrt(pi/2) = 0.627, sd 0.33 / sqrt(n) per mean
    assert abs(errors.mean() - sigma * math.sqrt(math.pi / 2)) < 0.1


@pytest.mark.parametrize("view_field", [None, ViewField((31.5, 30.0), (30.0, 26.0), 30.0)],
                         ids=["circle", "rotated-ellipse"])
def test_colmap_camera_reprojects_below_90_degrees(tmp_path, view_field):
    camera = stereographic_camera(view_field)
    project = export_project(tmp_path / "p", n_points=200, sigma=0.0, camera=camera)
    export.write_colmap(project, tmp_path / "m")
    cameras, images, points = parse_colmap(tmp_path / "m")
    params = cameras[1][3]
    comment = (tmp_path / "m" / "cameras.txt").read_text()
    skew = float(comment.split("skew ")[1].split()[0])
    checked = 0
    for pid, pt in points.items():
        for image_id, idx in pt["track"]:
            im = images[image_id]
            R = quat_to_matrix(im["q"])
            X_cam = R @ pt["xyz"] + im["t"]
            if math.degrees(math.atan2(np.hypot(*X_cam[:2]), X_cam[2])) > 80:
                continue
            pixel = colmap_opencv_fisheye(params, X_cam[None])[0]
            # the stated dropped skew adds skew * y_d to x (y_d = (v - cy) / fy); what remains is
            # the fit error, ~1e-4 deg (~1e-5 px)
            pixel[0] += skew * (pixel[1] - params[3]) / params[1]
            assert np.linalg.norm(pixel - im["xy"][idx]) < 0.01
            checked += 1
    assert checked > 100
    if view_field is not None:  # the OpenCV frame is ours turned about the optical axis
        R_rel = quat_to_matrix(images[1]["q"]) @ project.reconstruction.cams_from_world[0].R.T
        assert abs(R_rel[2, 2] - 1) < 1e-12 and abs(R_rel[0, 0] - 1) > 1e-3
        assert abs(skew) > 0.1


# ---- calibration JSON ---------------------------------------------------------------------------------
def test_calibration_json_round_trips_the_camera(project, tmp_path):
    export.write_calibration_json(project, tmp_path / "calib.json")
    doc = json.loads((tmp_path / "calib.json").read_text())
    camera = camera_from_dict(doc["camera"])
    table = np.array(doc["theta_of_r"])
    assert table.shape == (64, 2)
    np.testing.assert_allclose(table[[0, -1], 0], [0, 30.0])
    f = project.calibration.params[0]
    np.testing.assert_allclose(table[:, 1], 2 * np.arctan(table[:, 0] / (2 * f)), atol=1e-12)
    assert table[-1, 1] == pytest.approx(math.radians(95.0))
    np.testing.assert_allclose(camera.theta_of_r(table[:, 0]), table[:, 1], atol=1e-12)
    assert doc["image_size"] == [64, 64]


def test_opencv_fisheye_json_agrees_with_cv2_below_90_degrees(project, tmp_path):
    export.write_opencv_fisheye_json(project, tmp_path / "cv.json")
    doc = json.loads((tmp_path / "cv.json").read_text())
    K, D = np.array(doc["K"]), np.array(doc["D"])
    assert K.shape == (3, 3) and D.shape == (4,) and doc["image_size"] == [64, 64]
    assert doc["valid_below_deg"] == 90 and 0 <= doc["rms_deg"] < 0.01
    rng = np.random.default_rng(0)
    theta = np.radians(rng.uniform(0, 85, 200))
    phi = rng.uniform(0, 2 * np.pi, 200)
    rays = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    ours, _ = project.calibration.rays_to_pixels(rays)
    theirs, _ = cv2.fisheye.projectPoints(rays[:, None, :], np.zeros(3), np.zeros(3), K, D)
    assert np.abs(theirs[:, 0] - ours).max() < 0.01  # the fit error, ~1e-5 px


# ---- errors -----------------------------------------------------------------------------------------
def test_no_reconstruction_is_a_clear_input_error(project, tmp_path):
    bare = type(project)(project.name, project.images, project.fov_deg, project.camera_type,
                         project.calibration, project.points, folder=project.folder)
    for write, target in ((export.write_ply, "a.ply"), (export.write_obj, "a.obj"),
                          (export.write_colmap, "sparse")):
        with pytest.raises(InputError, match=r"project\.json: the project has no reconstruction"):
            write(bare, tmp_path / target)
        assert not (tmp_path / target).exists()


def test_no_calibration_and_bad_output_folder(project, tmp_path):
    uncalibrated = type(project)(project.name, project.images, reconstruction=project.reconstruction,
                                 points=project.points, point_inlier=project.point_inlier,
                                 folder=project.folder)
    with pytest.raises(InputError, match="calibration"):
        export.write_colmap(uncalibrated, tmp_path / "sparse")
    with pytest.raises(InputError, match="calibration"):
        export.write_opencv_fisheye_json(uncalibrated, tmp_path / "cv.json")
    assert not (tmp_path / "sparse").exists() and not (tmp_path / "cv.json").exists()
    export.write_ply(uncalibrated, tmp_path / "ok.ply")  # PLY needs no camera model
    with pytest.raises(InputError, match="does not exist"):
        export.write_obj(project, tmp_path / "missing" / "a.obj")
