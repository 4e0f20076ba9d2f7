"""``omnisfm reconstruct FOLDER --rig ...`` and the rig exports (``omnisfm export --colmap-rig / --opencv-stereo``)
through the console script, against the truth of rendered rigs (``core/synthetic/rig_render.py``)."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.geometry.rotations import so3_exp
from core.geometry.transforms import Rigid3
from core.io.project import load_project, new_project, save_project
from core.scene.rig import Rig, RigFrame, RigSensor
from core.viewfield.precalibration import ViewField
from tests.cli_helpers import one_error_line, run_omnisfm


def _rotation_deg(Ra, Rb) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1.0, 1.0))))


def _matrix_of_wxyz(q) -> np.ndarray:
    """The rotation of a unit quaternion [w, x, y, z] (Hamilton), written out here independently of the code."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ---- end to end on a rendered side-by-side rig ----------------------------------------------------------
@pytest.fixture(scope="module")
def stereo_run(tmp_path_factory):
    """5 frames of the rendered 200-degree stereo rig (640 x 240 px, 12 cm) written as PNG files; reconstruct
    --rig side-by-side --baseline-m 0.12 on the plain folder (the view fields detected), saved to a new project."""
    from core.synthetic.rig_render import rendered_rig

    root = tmp_path_factory.mktemp("rig_cli")
    frames = root / "frames"
    frames.mkdir()
    rendered = rendered_rig("stereo", n_frames=5)
    for k, image in enumerate(rendered.frames):
        cv2.imwrite(str(frames / f"frame_{k:02d}.png"), image)
    out = run_omnisfm("reconstruct", frames, "--rig", "side-by-side", "--baseline-m", "0.12", "--camera", "fisheye",
                      "--save-project", root / "project", "--out", root / "RESULT.json", "--quiet", timeout=900)
    return root, rendered, out


@pytest.mark.slow
def test_reconstruct_rig_finds_the_rendered_rig(stereo_run):
    """The rendered rig's truth: right lens 12 cm to the right, turned 1.6 deg; 200-degree Kannala-Brandt lenses.
    Bounds for 5 small frames (320 px per lens; the issue's 0.05 / 0.5 / 0.1 deg are for 10 frames): rotation
    0.1 deg, baseline direction 4 deg, theta(r) 1.5 deg up to 0.95 r_max; the scale is the given baseline."""
    root, rendered, out = stereo_run
    assert out.returncode == 0, out.stderr
    doc = json.loads((root / "RESULT.json").read_text())
    assert doc["layout"] == "side-by-side" and doc["n_frames"] == 5 and doc["verdict"]["status"] != "failed"
    rig = doc["rig"]
    assert [e["sensor"] for e in rig] == [0, 1]
    np.testing.assert_allclose(rig[0]["R"], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rig[0]["t"], 0.0, atol=1e-12)
    truth = rendered.rig.sensors[1].sensor_from_rig
    R, t = np.array(rig[1]["R"]), np.array(rig[1]["t"])
    assert _rotation_deg(R, truth.R) < 0.1
    centre = -R.T @ t                                       # lens 1's centre in the rig frame
    assert np.linalg.norm(centre) == pytest.approx(0.12, rel=1e-6)
    cos = centre @ truth.center / (np.linalg.norm(centre) * np.linalg.norm(truth.center))
    direction_err = math.degrees(math.acos(min(1.0, cos)))
    assert direction_err < 4.0
    # the two lenses of one frame file are of one make: one lens model chosen for the rig, one theta at the same
    # fraction of their view-field radii (their tables sample r from 0 to each lens's r_max)
    choice = next(s for s in doc["steps"] if s["name"].startswith("rig lens model"))
    assert choice["one_make"] is True and rig[0]["camera"]["model"] == rig[1]["camera"]["model"]
    np.testing.assert_allclose(np.array(rig[0]["theta_of_r"])[:, 1], np.array(rig[1]["theta_of_r"])[:, 1], atol=1e-9)
    # an honest verdict: "good" only when the truth lies within three of the reported deviations
    if doc["verdict"]["status"] == "good":
        assert direction_err < 3 * rig[1]["std"]["baseline_direction_deg"], (direction_err, rig[1]["std"])
    for entry, sensor in zip(rig, rendered.rig.sensors):
        table = np.array(entry["theta_of_r"])               # [r, theta] in the lens's own region
        true_theta = sensor.camera.theta_of_r(table[:, 0])
        # up to 0.95 of the detected r_max, as the lens zoo measures: the outer 5 % of 5 small frames is barely
        # matched (there the full Kannala-Brandt model the rig's BIC chose was 0.7-2.3 deg off, measured)
        inside = table[:, 0] <= 0.95 * max(entry["view_field"]["semi_axes"])
        error = np.degrees(np.abs(table[:, 1] - true_theta))
        assert error[inside].max() < 1.5
        # the outer 5 %: a "good" verdict only where the truth lies within three deviations reported at the rim
        if doc["verdict"]["status"] == "good":
            assert error[~inside].max() < 3 * entry["std"]["theta_rim_deg"], (error[~inside].max(), entry["std"])
        vf = entry["view_field"]                              # detected within 2 px of the true circle
        assert math.dist(vf["center"], sensor.view_field.center) < 2.0
        assert entry["std"]["rotation_deg"] >= 0.0
    project = load_project(root / "project")                  # the project with its rig, format 6
    assert project.rig is not None and project.rig.layout == "side-by-side" and len(project.rig_frames) == 5
    assert all(s.camera is not None for s in project.rig.sensors)
    np.testing.assert_allclose(project.rig.sensors[1].sensor_from_rig.R, R, atol=1e-12)


@pytest.mark.slow
def test_colmap_rig_export_of_the_calibrated_project(stereo_run, tmp_path):
    root, rendered, out = stereo_run
    assert out.returncode == 0, out.stderr
    done = run_omnisfm("export", root / "project", "--colmap-rig", tmp_path / "colmap")
    assert done.returncode == 0, done.stderr
    config = json.loads((tmp_path / "colmap" / "rig_config.json").read_text())
    cams = config[0]["cameras"]
    assert [c["image_prefix"] for c in cams] == ["left/", "right/"]
    assert cams[0]["ref_sensor"] is True and "cam_from_rig_rotation" not in cams[0]
    truth = rendered.rig.sensors[1].sensor_from_rig
    assert _rotation_deg(_matrix_of_wxyz(cams[1]["cam_from_rig_rotation"]), truth.R) < 0.1
    assert np.linalg.norm(cams[1]["cam_from_rig_translation"]) == pytest.approx(0.12, rel=1e-6)
    assert all(c["camera_model_name"] == "OPENCV_FISHEYE" and len(c["camera_params"]) == 8 for c in cams)
    crop = cv2.imread(str(tmp_path / "colmap" / "right" / "frame_03.png"))
    np.testing.assert_array_equal(crop, rendered.frames[3][:, 320:])       # the right half, lossless
    refused = run_omnisfm("export", root / "project", "--opencv-stereo", tmp_path / "stereo.yaml")
    assert refused.returncode == 2
    line = one_error_line(refused)
    assert "'left'" in line and "deg" in line and "180" in line
    assert not (tmp_path / "stereo.yaml").exists()


# ---- bad input, named --------------------------------------------------------------------------------
def _write(path, width, height, seed=0):
    rng = np.random.default_rng(seed)
    cv2.imwrite(str(path), rng.integers(0, 255, (height, width, 3), dtype=np.uint8))


def test_a_frame_of_another_size_is_named(tmp_path):
    for k in range(3):
        _write(tmp_path / f"frame_{k}.png", 320, 120, k)
    _write(tmp_path / "frame_3.png", 322, 120, 3)
    out = run_omnisfm("reconstruct", tmp_path, "--rig", "side-by-side", "--quiet")
    assert out.returncode == 2
    line = one_error_line(out)
    assert "frame_3.png" in line and "322 x 120" in line and "320 x 120" in line
    assert not (tmp_path / "project.json").exists()


def test_a_pattern_of_unequal_counts_is_named(tmp_path):
    for name in ("camleft_0.png", "camleft_1.png", "camleft_2.png", "camright_0.png", "camright_1.png"):
        _write(tmp_path / name, 160, 120)
    out = run_omnisfm("reconstruct", tmp_path, "--rig", "files:cam{sensor}_*.png", "--quiet")
    assert out.returncode == 2
    line = one_error_line(out)
    assert "left: 3, right: 2" in line and "camleft_2.png" in line


def test_rig_options_are_checked_before_the_work(tmp_path):
    _write(tmp_path / "a.png", 320, 120)
    for args, words in ((("--rig", "stacked"), "side-by-side, dual-fisheye or files:PATTERN"),
                        (("--baseline-m", "0.1"), "--baseline-m applies to --rig only"),
                        (("--rig", "side-by-side", "--jobs", "0"), "--jobs must be an integer >= 1, got 0"),
                        (("--rig", "side-by-side", "--baseline-m", "-0.1"), "--baseline-m must be a length > 0")):
        out = run_omnisfm("reconstruct", tmp_path, *args, "--quiet")
        assert out.returncode == 2, (args, out.stderr)
        assert words in one_error_line(out)
        assert not (tmp_path / "project.json").exists()              # refused before the folder became a project


def test_one_lens_frames_given_as_side_by_side_are_refused_as_not_a_rig(tmp_path):
    """Three frames of ONE 200-degree lens, its circle in the middle of the frame, given as --rig side-by-side:
    the middle line cuts the circle in two, and the error says the frames are not a rig's (before this, the
    left half's missing view field was named, as if one lens of a rig had to be set by hand)."""
    from core.synthetic.rig_render import rig_poses
    from core.synthetic.video import render_room_frames

    camera = _lens(200.0, ViewField.circle(199.5, 149.5, 135.0))
    poses = [(p.center, p.R.T) for p in rig_poses(3)]
    for k, image in enumerate(render_room_frames(camera, (400, 300), poses)):
        cv2.imwrite(str(tmp_path / f"frame_{k}.png"), image)
    out = run_omnisfm("reconstruct", tmp_path, "--rig", "side-by-side", "--jobs", "1", "--quiet")
    assert out.returncode == 2
    line = one_error_line(out)
    assert "do not look like a side-by-side rig's" in line and "one lens cut in two" in line
    assert "without --rig" in line and not (tmp_path / "project.json").exists()


def test_a_lens_missing_from_every_frame_is_named(tmp_path):
    """The rendered stereo's right half black in every frame (a covered lens): the error names the right lens and
    its region, and what was found in the other half."""
    from core.synthetic.rig_render import rendered_rig

    for k, frame in enumerate(rendered_rig("stereo", 3).frames):
        frame = frame.copy()
        frame[:, 320:] = 0
        cv2.imwrite(str(tmp_path / f"frame_{k}.png"), frame)
    out = run_omnisfm("reconstruct", tmp_path, "--rig", "side-by-side", "--jobs", "1", "--quiet")
    assert out.returncode == 2
    line = one_error_line(out)
    assert "sensor 'right' (region [320, 0, 320, 240]): no view field was found" in line
    assert "left lens in region [0, 0, 320, 240]: centre" in line and "view-field editor" in line


# ---- exports of a rig of lenses under 180 degrees ----------------------------------------------------------
def _lens(fov_deg: float, vf: ViewField) -> Camera:
    theta_max = math.radians(fov_deg / 2)
    return Camera(make_model("kannala_brandt"), np.array([vf.r_max / theta_max, 0.0, 0.0, 0.0, 0.0]), vf)


@pytest.fixture
def narrow_rig_project(tmp_path):
    """A saved project of three side-by-side frames whose rig (two 150-degree lenses, 10 cm, turned 2 deg) is
    given, not estimated: what the exports must write."""
    folder = tmp_path / "narrow"
    folder.mkdir()
    for k in range(3):
        _write(folder / f"f{k}.png", 400, 150, k)
    left, right = ViewField.circle(100.0, 74.0, 70.0), ViewField.circle(98.0, 76.0, 69.0)
    R = so3_exp(np.radians([0.5, -1.8, 0.7]))
    rig = Rig("side-by-side", (RigSensor("left", (0, 0, 200, 150), left, Rigid3.identity(), _lens(150.0, left)),
                               RigSensor("right", (200, 0, 200, 150), right, Rigid3(R, -R @ np.array([0.1, 0, 0])),
                                         _lens(150.0, right))))
    from dataclasses import replace

    project = new_project(folder, [f"f{k}.png" for k in range(3)])
    save_project(replace(project, rig=rig, rig_frames=tuple(RigFrame((f"f{k}.png",)) for k in range(3))))
    return folder, rig


def test_opencv_stereo_yaml_reads_back_with_filestorage(narrow_rig_project, tmp_path):
    folder, rig = narrow_rig_project
    out = run_omnisfm("export", folder, "--opencv-stereo", tmp_path / "stereo.yaml")
    assert out.returncode == 0, out.stderr
    fs = cv2.FileStorage(str(tmp_path / "stereo.yaml"), cv2.FILE_STORAGE_READ)
    K1, D1, K2, D2 = (fs.getNode(n).mat() for n in ("K1", "D1", "K2", "D2"))
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat()
    size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    fs.release()
    assert size == (200, 150) and D1.shape == (4, 1) and D2.shape == (4, 1)
    truth = rig.sensors[1].sensor_from_rig                       # circles: the OpenCV frames are ours
    np.testing.assert_allclose(R, truth.R, atol=1e-12)
    np.testing.assert_allclose(T.ravel(), truth.t, atol=1e-12)
    np.testing.assert_allclose(K1[:2, 2], rig.sensors[0].view_field.center, atol=1e-9)
    np.testing.assert_allclose(K2[:2, 2], rig.sensors[1].view_field.center, atol=1e-9)
    # an equidistant lens (theta = r / f): cv2.fisheye's focal length is that f, its D near 0
    f = rig.sensors[1].camera.params[0]
    assert K2[0, 0] == pytest.approx(f, rel=1e-3) and np.abs(D2).max() < 1e-3
    # cv2.fisheye projects a ray of lens 1 through K2, D2 where our camera does (below 90 deg)
    ray = np.array([[0.3, -0.2, 1.0]]) / np.linalg.norm([0.3, -0.2, 1.0])
    px, _ = cv2.fisheye.projectPoints(ray.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K2, D2)
    np.testing.assert_allclose(px.reshape(2), np.reshape(rig.sensors[1].camera.rays_to_pixels(ray)[0], 2), atol=0.05)


def test_colmap_rig_config_of_given_rig(narrow_rig_project, tmp_path):
    folder, rig = narrow_rig_project
    out = run_omnisfm("export", folder, "--colmap-rig", tmp_path / "c")
    assert out.returncode == 0, out.stderr
    cams = json.loads((tmp_path / "c" / "rig_config.json").read_text())[0]["cameras"]
    truth = rig.sensors[1].sensor_from_rig
    np.testing.assert_allclose(_matrix_of_wxyz(cams[1]["cam_from_rig_rotation"]), truth.R, atol=1e-12)
    np.testing.assert_allclose(cams[1]["cam_from_rig_translation"], truth.t, atol=1e-12)
    # COLMAP puts the top-left pixel's centre at (0.5, 0.5): the principal point moves by +0.5
    np.testing.assert_allclose(cams[0]["camera_params"][2:4], np.array(rig.sensors[0].view_field.center) + 0.5,
                               atol=1e-9)
    assert sorted(p.name for p in (tmp_path / "c" / "left").iterdir()) == ["f0.png", "f1.png", "f2.png"]


def test_rig_exports_need_a_calibrated_rig(tmp_path):
    folder = tmp_path / "plain"
    folder.mkdir()
    _write(folder / "a.png", 200, 150)
    save_project(new_project(folder, ["a.png"]))
    out = run_omnisfm("export", folder, "--colmap-rig", tmp_path / "c")
    assert out.returncode == 2
    assert "has no camera rig" in one_error_line(out, alone=True)


def test_the_rig_sample_project_loads_and_round_trips(tmp_path):
    """sample_projects/stereo_rig_room: the rig's layout, regions and ten frames, as its ground truth says."""
    from core.io.project import PROJECT_FILE
    from tests.cli_helpers import REPO

    folder = REPO / "sample_projects" / "stereo_rig_room"
    project = load_project(folder)
    truth = json.loads((folder / "ground_truth.json").read_text())
    assert project.rig.layout == truth["layout"] == "side-by-side"
    assert [list(s.region) for s in project.rig.sensors] == [s["region"] for s in truth["sensors"]]
    assert len(project.rig_frames) == len(truth["rigs_from_world"]) == 10
    assert math.dist(np.array(truth["sensors"][1]["sensor_from_rig"]["R"]).T
                     @ -np.array(truth["sensors"][1]["sensor_from_rig"]["t"]), [0, 0, 0]) == pytest.approx(0.12)
    save_project(project, tmp_path / "copy")
    again = load_project(tmp_path / "copy")
    assert (tmp_path / "copy" / PROJECT_FILE).is_file()
    assert [f.files for f in again.rig_frames] == [f.files for f in project.rig_frames]
    assert [s.region for s in again.rig.sensors] == [s.region for s in project.rig.sensors]


def test_a_refused_opencv_stereo_export_writes_no_other_output(narrow_rig_project, tmp_path):
    """The README's ``export --colmap-rig DIR --opencv-stereo stereo.yaml`` on a rig of a 200-degree lens: the
    stereo file is refused (cv2.fisheye holds rays under 90 deg), and so nothing is written, not half the outputs."""
    from dataclasses import replace

    folder, rig = narrow_rig_project
    left = rig.sensors[0]
    project = load_project(folder)
    save_project(replace(project, rig=rig.with_sensor(0, replace(left, camera=_lens(200.0, left.view_field)))))
    out = run_omnisfm("export", folder, "--colmap-rig", tmp_path / "c", "--opencv-stereo", tmp_path / "stereo.yaml")
    assert out.returncode == 2
    assert "'left'" in one_error_line(out) and "200.0 deg" in one_error_line(out)
    assert not (tmp_path / "c").exists() and not (tmp_path / "stereo.yaml").exists()
