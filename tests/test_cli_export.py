"""``omnisfm export PROJECT_DIR [--ply] [--obj] [--colmap]`` through the console script."""

from __future__ import annotations

import json

import numpy as np
import pytest
from plyfile import PlyData

from core.io.project import save_project
from tests.core.export_samples import export_project
from tests.core.io.test_export import parse_colmap, parse_obj
from tests.cli_helpers import run_omnisfm
from tests.cli_helpers import one_error_line as shared_one_error_line


def omnisfm(*args):
    return run_omnisfm(*args)


def one_error_line(out) -> str:
    return shared_one_error_line(out, alone=True)


@pytest.fixture
def project_dir(tmp_path):
    folder = tmp_path / "room"
    save_project(export_project(folder, n_points=60))
    return folder


def test_export_all_three_formats(project_dir, tmp_path):
    out = omnisfm("export", project_dir, "--ply", tmp_path / "a.ply", "--obj", tmp_path / "a.obj",
                  "--colmap", tmp_path / "sparse")
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""
    ply = PlyData.read(str(tmp_path / "a.ply"))
    v = ply["vertex"]
    assert v.count == 60 + 3 + 2 * 4 and int(np.sum(v["is_camera"])) == 3   # 4 segments: 8 end points
    assert ply["edge"].count == 4
    verts, lines = parse_obj(tmp_path / "a.obj")
    assert (len(verts), len(lines)) == (60 + 8, 4)
    cameras, images, points = parse_colmap(tmp_path / "sparse")
    assert (len(cameras), len(images), len(points)) == (1, 3, 60)
    # the same colours in PLY and COLMAP (both sampled from the images)
    rgb_ply = np.column_stack([v["red"], v["green"], v["blue"]])[:60]
    rgb_colmap = np.array([points[j + 1]["rgb"] for j in range(60)])
    np.testing.assert_array_equal(rgb_ply, rgb_colmap)
    rgb_obj = parse_obj(tmp_path / "a.obj", with_colors=True)[2][:60]  # and in the OBJ, written in [0, 1]
    np.testing.assert_allclose(255 * rgb_obj, rgb_ply, atol=1e-3)
    assert "PLY:" in out.stdout and "COLMAP:" in out.stdout
    # the header says how many colours came from the images (it said 0 when the command shared them)
    head = (tmp_path / "a.ply").read_bytes().split(b"end_header")[0].decode("ascii")
    assert "colour sampled from the images for 60 of them" in head


def test_export_calibration_and_opencv_json(project_dir, tmp_path):
    out = omnisfm("export", project_dir, "--calibration", tmp_path / "c.json",
                  "--opencv", tmp_path / "cv.json")
    assert out.returncode == 0, out.stderr
    assert len(json.loads((tmp_path / "c.json").read_text())["theta_of_r"]) == 64
    assert np.array(json.loads((tmp_path / "cv.json").read_text())["K"]).shape == (3, 3)


def test_project_without_reconstruction_exits_2_naming_the_file(tmp_path):
    folder = tmp_path / "bare"
    p = export_project(folder)
    save_project(type(p)(p.name, p.images, p.fov_deg, p.camera_type, p.calibration, p.points,
                         folder=p.folder))
    out = omnisfm("export", folder, "--ply", tmp_path / "a.ply")
    assert out.returncode == 2
    line = one_error_line(out)
    assert str(folder / "project.json") in line and "no reconstruction" in line
    assert not (tmp_path / "a.ply").exists()


@pytest.mark.parametrize("case", ["missing", "broken"])
def test_unreadable_project_exits_2(tmp_path, case):
    folder = tmp_path / "p"
    if case == "broken":
        folder.mkdir()
        (folder / "project.json").write_text("{not json")
    out = omnisfm("export", folder, "--obj", tmp_path / "a.obj")
    assert out.returncode == 2
    line = one_error_line(out)
    assert (str(folder) if case == "missing" else "project.json") in line
    assert not (tmp_path / "a.obj").exists()


def test_never_overwrites_the_project_files(project_dir):
    before = (project_dir / "project.json").read_bytes()
    out = omnisfm("export", project_dir, "--ply", project_dir / "project.json")
    assert out.returncode == 2 and "refusing to overwrite" in one_error_line(out)
    assert (project_dir / "project.json").read_bytes() == before
    image = project_dir / "images" / "v0.png"
    image_bytes = image.read_bytes()
    out = omnisfm("export", project_dir, "--obj", image)
    assert out.returncode == 2 and image.read_bytes() == image_bytes


def test_no_output_option_and_missing_output_folder_exit_2(project_dir, tmp_path):
    out = omnisfm("export", project_dir)
    assert out.returncode == 2 and "--ply" in one_error_line(out)
    out = omnisfm("export", project_dir, "--ply", tmp_path / "nowhere" / "a.ply")
    assert out.returncode == 2 and str(tmp_path / "nowhere") in one_error_line(out)
