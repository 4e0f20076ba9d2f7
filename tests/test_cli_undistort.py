"""``omnisfm undistort``: views of calibrated images from a project or a RESULT.json, the maps file, and the
contract's errors (exit 2, one ``error:`` line naming the file or value, nothing half written)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cameras.registry import camera_from_dict
from core.io.project import load_project, save_project
from core.remap import CubemapView, PerspectiveView, remap_image, remap_tables
from tests.cli_helpers import REPO, one_error_line, run_omnisfm

SAMPLE = REPO / "sample_projects" / "fisheye190_room"
TRUTH = SAMPLE / "ground_truth.json"          # holds the true "camera", as a RESULT.json does
IMAGES = [SAMPLE / "images" / "view_0.jpg", SAMPLE / "images" / "view_1.jpg"]


def true_camera():
    return camera_from_dict(json.loads(TRUTH.read_text())["camera"])


def test_perspective_views_and_maps_from_a_result_file(tmp_path):
    out, maps = tmp_path / "out", tmp_path / "maps.npz"
    proc = run_omnisfm("undistort", "--calibration", TRUTH, *IMAGES, "--out", out, "--fov-deg", "70",
                       "--size", "640x480", "--yaw-deg", "20", "--maps", maps, "--quiet")
    assert proc.returncode == 0, proc.stderr
    written = sorted(p.name for p in out.iterdir())
    assert written == ["view_0_perspective.png", "view_1_perspective.png"]
    view = PerspectiveView(fov_deg=70.0, size=(640, 480), yaw_deg=20.0)
    image = cv2.imread(str(IMAGES[0]))
    expected = remap_image(image, remap_tables(true_camera(), view, (1024, 1024)))
    got = cv2.imread(str(out / "view_0_perspective.png"))
    assert got.shape == (480, 640, 3) and np.array_equal(got, expected)
    # the maps applied by plain OpenCV give the same view (a 70 deg view enlarges this image: no pyramid needed)
    m = np.load(maps)
    plain = cv2.remap(image, m["map_x"], m["map_y"], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    plain[~m["mask"]] = 0
    assert np.array_equal(plain, got)


@pytest.mark.parametrize("layout,files", [("faces", 6), ("cross", 1)])
def test_cube_maps(tmp_path, layout, files):
    out = tmp_path / "cube"
    proc = run_omnisfm("undistort", "--calibration", TRUTH, IMAGES[0], "--out", out, "--cubemap", "--size", "128",
                       "--cube-layout", layout, "--quiet")
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name for p in out.iterdir())
    assert len(names) == files
    if layout == "faces":
        assert "view_0_cube_+z.png" in names
        front = cv2.imread(str(out / "view_0_cube_+z.png"))
        assert front.shape == (128, 128, 3) and front.min(axis=2).mean() > 20      # the optical axis is seen
        back = cv2.imread(str(out / "view_0_cube_-z.png"))
        assert (back.max(axis=2) == 0).mean() > 0.9                                # behind a 190 deg lens
    else:
        cross = cv2.imread(str(out / "view_0_cubemap.png"))
        view = CubemapView(face_size=128, layout="cross")
        assert cross.shape == (3 * 128, 4 * 128, 3)
        assert np.all(view.face_images(cross)["-z"].shape == (128, 128, 3))


def test_every_image_of_a_calibrated_project(tmp_path):
    folder = tmp_path / "project"
    shutil.copytree(SAMPLE, folder)
    project = load_project(folder)
    save_project(type(project)(**{**project.__dict__, "calibration": true_camera()}), folder)
    out = tmp_path / "pano"
    proc = run_omnisfm("undistort", folder, "--out", out, "--equirect", "--size", "360x180", "--alpha", "--quiet")
    assert proc.returncode == 0, proc.stderr
    pano = cv2.imread(str(out / "view_1_equirect.png"), cv2.IMREAD_UNCHANGED)
    assert pano.shape == (180, 360, 4)
    seen = pano[..., 3] > 0
    assert 0.5 < seen.mean() < 0.6          # a 190 deg cap is (1 - cos 95 deg) / 2 = 54 % of the sphere
    small = np.zeros((100, 100, 3), np.uint8)
    cv2.imwrite(str(tmp_path / "small.png"), small)
    proc = run_omnisfm("undistort", folder, tmp_path / "small.png", "--out", tmp_path / "o2", "--quiet")
    assert proc.returncode == 2
    assert "small.png: is 100 x 100 px, the calibration is for 1024 x 1024" in one_error_line(proc)


@pytest.mark.parametrize("extra,needle", [
    (["--size", "big"], "--size must be WIDTHxHEIGHT"),
    (["--equirect", "--fov-deg", "90"], "--fov-deg applies to --perspective and --cylindrical"),
    (["--fov-deg", "180"], "fov_deg must be in (0, 180)"),
    (["--cubemap", "--size", "10x10"], "face size N"),
    (["--alpha", "--format", "jpg"], "--alpha needs --format png"),
])
def test_bad_options_are_exit_2_naming_the_value(tmp_path, extra, needle):
    proc = run_omnisfm("undistort", "--calibration", TRUTH, IMAGES[0], "--out", tmp_path / "o", *extra)
    assert proc.returncode == 2
    assert needle in one_error_line(proc)
    assert not (tmp_path / "o").exists()


def test_bad_inputs_are_exit_2_and_leave_nothing(tmp_path):
    proc = run_omnisfm("undistort", "--calibration", tmp_path / "none.json", IMAGES[0], "--out", tmp_path / "o")
    assert proc.returncode == 2 and "none.json: not found" in one_error_line(proc)
    (tmp_path / "no_camera.json").write_text("{}")
    proc = run_omnisfm("undistort", "--calibration", tmp_path / "no_camera.json", IMAGES[0], "--out", tmp_path / "o")
    assert proc.returncode == 2 and "missing 'camera'" in one_error_line(proc)
    proc = run_omnisfm("undistort", SAMPLE, "--out", tmp_path / "o")          # a project without a calibration
    assert proc.returncode == 2 and "has no calibration yet" in one_error_line(proc)
    # the second image is broken: the first one's output is removed again, the new folder too
    (tmp_path / "broken.jpg").write_bytes(b"not an image")
    proc = run_omnisfm("undistort", "--calibration", TRUTH, IMAGES[0], tmp_path / "broken.jpg",
                       "--out", tmp_path / "o", "--size", "64x48")
    assert proc.returncode == 2 and "broken.jpg" in one_error_line(proc)
    assert not (tmp_path / "o").exists()
    # outputs never replace inputs
    proc = run_omnisfm("undistort", "--calibration", TRUTH, IMAGES[0], "--out", tmp_path / "o", "--maps", TRUTH)
    assert proc.returncode == 2 and "refusing to overwrite the input" in one_error_line(proc)
    (tmp_path / "file").write_text("x")
    proc = run_omnisfm("undistort", "--calibration", TRUTH, IMAGES[0], "--out", tmp_path / "file")
    assert proc.returncode == 2 and "is a file, not a folder" in one_error_line(proc)
