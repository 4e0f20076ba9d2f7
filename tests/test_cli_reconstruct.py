"""``omnisfm reconstruct`` end to end: PAIRS.json with outliers and tracks shared by three pairs, a project
folder with point tracks (saved back into the project), and the contract's error handling."""

from __future__ import annotations

import json
from dataclasses import replace
import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import camera_from_dict, make_model
from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import relative_pose
from core.scene.project import ImageInfo, Project
from core.io.project import load_project, save_project
from core.scene.tracks import Tracks
from core.synthetic import box_room, sequence_pairs, turntable, write_pairs_json
from core.viewfield.precalibration import ViewField
from tests.cli_helpers import one_error_line, run_omnisfm

VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)
SIZE = (1000, 940)
KEYS = {"camera", "theta_of_r", "poses", "points3d", "lines3d", "rms_reprojection_px", "steps", "warnings"}


def run(*args, timeout=900):    # a guard against a hang, with room for a machine loaded 8 times over
    return run_omnisfm(*args, timeout=timeout)


def lens() -> Camera:
    """A 183 deg fish-eye, theta = a r / (1 + b r^2) (eq. 15), b r_max^2 = 0.04."""
    b = 0.04 / 450.0 ** 2
    return Camera(make_model("fisheye_rational"), [math.radians(91.5) * 1.04 / 450.0, b], VF)


def check_poses(doc_poses, true_poses, rot_tol_deg: float, dir_tol_deg: float) -> None:
    """Poses relative to the first camera against the truth: rotations and centre directions."""
    for k, (got, truth) in enumerate(zip(doc_poses, true_poses)):
        R = np.array(got["R"])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        true_pose = relative_pose(true_poses[0], truth)
        R_true, t_true = true_pose.R, true_pose.t
        assert math.degrees(angle_between_rotations(R, R_true)) < rot_tol_deg, k
        if k > 0:
            c, c_true = -R.T @ np.array(got["t"]), -R_true.T @ t_true
            cos = c @ c_true / (np.linalg.norm(c) * np.linalg.norm(c_true))
            assert math.degrees(math.acos(np.clip(cos, -1, 1))) < dir_tol_deg, k


@pytest.fixture(scope="module")
def pairs_case(tmp_path_factory):
    """4 views of a turntable (open), 30 % outliers per pair, the pairs (0,1), (1,2), (2,3) and (0,2)."""
    folder = tmp_path_factory.mktemp("pairs")
    poses = turntable(4, 0.3, 30.0)
    _, pairs = sequence_pairs(lens(), poses, box_room(seed=7, n_surface=300, n_clutter=100), sigma=0.5,
                              outlier_fraction=0.3, pairs=[(0, 1), (1, 2), (2, 3), (2, 0)], max_inliers=None, seed=8)
    path = write_pairs_json(folder / "PAIRS.json", 4, [(i, j, m) for i, j, m, _, _ in pairs], SIZE, VF, 183.0)
    out = folder / "RESULT.json"
    proc = run("reconstruct", "--pairs", str(path), "--camera", "fisheye", "--seed", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text()), proc, poses, pairs, path


@pytest.mark.slow
def test_pairs_result_follows_the_contract(pairs_case):
    doc, proc, poses, _, _ = pairs_case
    assert KEYS <= set(doc)
    assert doc["camera"]["type"] == "fisheye" and doc["camera"]["view_field"] == VF.to_dict()
    table = np.array(doc["theta_of_r"])
    assert table.shape == (64, 2) and table[0, 0] == 0 and table[-1, 0] == pytest.approx(VF.r_max)
    assert [p["image"] for p in doc["poses"]] == ["0", "1", "2", "3"]
    np.testing.assert_allclose(np.array(doc["poses"][0]["R"]), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(doc["poses"][0]["t"], 0.0, atol=1e-12)
    assert doc["lines3d"] == 0 and doc["closed"] is False
    assert all({"name", "model", "inliers", "seconds"} <= set(s) for s in doc["steps"])
    assert "[" in proc.stderr


@pytest.mark.slow
def test_pairs_result_is_accurate_and_tracks_are_merged(pairs_case):
    doc, _, poses, pairs, _ = pairs_case
    check_poses(doc["poses"], poses, rot_tol_deg=1.0, dir_tol_deg=5.0)
    # theta(r) against the lens (r <= 0.95 r_max)
    table = np.array(doc["theta_of_r"])
    keep = table[:, 0] <= 0.95 * VF.r_max
    assert np.degrees(np.abs(table[keep, 1] - lens().theta_of_r(table[keep, 0])).max()) < 2.0
    # one 3D point per scene point: tracks joined through the three pairs, not one point per match
    distinct = {int(p) for *_, mask, idx in pairs for p in idx[mask]}
    per_pair = [int(mask.sum()) for *_, mask, _ in pairs]
    # (a wrong match consistent with its pair's geometry may add a point, a missed link may split one)
    assert max(per_pair) <= doc["points3d"] <= 1.03 * len(distinct)
    assert doc["points3d"] >= 0.9 * len(distinct)
    assert doc["n_tracks"] < sum(per_pair)
    # 0.5 px noise: per-coordinate RMS of an ML fit is below sigma and not far below it
    assert 0.3 < doc["rms_reprojection_px"] < 0.55


def cli(capsys, *args) -> tuple[int, str]:
    """The command line in-process (no interpreter start-up): (exit code, the one error line)."""
    from app.cli import main

    code = main(list(args))
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and lines[-1] == errors[0] and "Traceback" not in err, err
    return code, errors[0]


@pytest.mark.slow
def test_pairs_errors_exit_2(tmp_path, pairs_case, capsys):
    _, _, _, pairs, path = pairs_case
    missing = write_pairs_json(tmp_path / "missing.json", 4, [(i, j, m) for i, j, m, _, _ in pairs if (i, j) != (1, 2)],
                               SIZE, VF, 183.0)
    code, line = cli(capsys, "reconstruct", "--pairs", str(missing), "--out", str(tmp_path / "r.json"))
    assert code == 2 and "(1, 2)" in line
    assert not (tmp_path / "r.json").exists()
    bad = tmp_path / "bad.json"
    bad.write_text('{"n_images": 2, "image_size": [10, 10], "view_field": ')
    code, line = cli(capsys, "reconstruct", "--pairs", str(bad))
    assert code == 2 and "bad.json" in line
    doc = json.loads(path.read_text())
    doc["pairs"][1]["matches"][3] = [1.0, 2.0, "x", 4.0]
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(doc))
    code, line = cli(capsys, "reconstruct", "--pairs", str(wrong))
    assert code == 2 and "pairs[1].matches[3]" in line
    before = path.read_bytes()
    code, line = cli(capsys, "reconstruct", "--pairs", str(path), "--out", str(path))
    assert code == 2 and "overwrite" in line
    assert path.read_bytes() == before
    code, line = cli(capsys, "reconstruct")
    assert code == 2 and "PROJECT_DIR" in line
    code, line = cli(capsys, "reconstruct", str(tmp_path / "nowhere"))
    assert code == 2 and "nowhere" in line
    code, line = cli(capsys, "reconstruct", "--pairs", str(path), "--jobs", "2")   # nothing to match here
    assert code == 2 and "--jobs and --scheduler apply to a PROJECT_DIR" in line
    code, line = cli(capsys, "reconstruct", str(tmp_path), "--jobs", "0")
    assert code == 2 and "--jobs must be an integer >= 1, got 0" in line


@pytest.mark.slow
def test_hopeless_pairs_exit_3(tmp_path):
    rng = np.random.default_rng(0)
    noise = [(0, 1, np.tile(VF.center, 2) + rng.uniform(-300, 300, size=(40, 4)))]
    path = write_pairs_json(tmp_path / "noise.json", 2, noise, SIZE, VF, 183.0)
    proc = run("reconstruct", "--pairs", str(path), "--camera", "fisheye", "--out", str(tmp_path / "r.json"))
    assert proc.returncode == 3, proc.stderr
    assert "(0, 1)" in one_error_line(proc)
    assert not (tmp_path / "r.json").exists()


@pytest.mark.slow
def test_project_folder(tmp_path):
    """A project of 3 images with point tracks (some wrong observations): the reconstruction is saved
    into the project and the project still loads."""
    import cv2

    cam = lens()
    poses = turntable(3, 0.3, 30.0)
    scene = box_room(seed=9, n_surface=300, n_clutter=100)
    obs, _ = sequence_pairs(cam, poses, scene, sigma=0.5, outlier_fraction=0.0, seed=10)
    rng = np.random.default_rng(11)
    rows, wrong_rows = [], []
    for p in range(len(scene.points)):
        for k in range(3):
            if obs.visible[k, p]:
                xy = obs.pixels[k, p]
                if rng.uniform() < 0.1:                                   # a wrong observation
                    xy = VF.from_precalibrated(rng.uniform(-300, 300, size=(1, 2)))[0]
                    wrong_rows.append(len(rows))
                rows.append([p, k, *xy])
    tracks = Tracks(np.array(rows))
    folder = tmp_path / "project"
    (folder / "images").mkdir(parents=True)
    images = []
    for k in range(3):
        img = np.full((SIZE[1], SIZE[0], 3), (40 * k, 120, 200), np.uint8)
        cv2.imwrite(str(folder / "images" / f"view{k}.png"), img)
        images.append(ImageInfo(f"images/view{k}.png", SIZE, VF))
    save_project(Project(name="turntable", images=tuple(images), fov_deg=183.0, camera_type="fisheye",
                         points=tracks), folder)
    out = tmp_path / "RESULT.json"
    proc = run("reconstruct", str(folder), "--seed", "2", "--open", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert [p["image"] for p in doc["poses"]] == [f"images/view{k}.png" for k in range(3)]
    check_poses(doc["poses"], poses, rot_tol_deg=1.0, dir_tol_deg=5.0)
    project = load_project(folder)
    rec = project.reconstruction
    assert rec is not None and rec.pose_valid.all() and len(rec.points3d) == doc["points3d"] > 50
    np.testing.assert_allclose(rec.cams_from_world[1].R, np.array(doc["poses"][1]["R"]), atol=1e-9)
    assert set(rec.point_track_ids.tolist()) <= set(tracks.track_ids.tolist())
    # each point has the colour of an image that observes its track (image k is BGR (40 k, 120, 200))
    assert np.all(rec.point_colors[:, :2] == [200, 120]) and np.all(rec.point_colors[:, 2] % 40 == 0)
    seen = {(int(t), int(k)) for t, k in tracks.obs[:, :2]}
    assert all((int(t), int(c) // 40) in seen for t, c in zip(rec.point_track_ids, rec.point_colors[:, 2]))
    assert project.calibration is not None and project.calibration.model.name == doc["camera"]["model"]
    assert len(project.points) == len(tracks)                              # the project's tracks are kept
    assert any("bundle adjustment" in s.name for s in project.log)
    # the project's own tracks are what it reconstructs from: nothing is matched again, but the last adjustment
    # runs over all of them and leaves out at least the planted wrong observations (58 of 514; measured: 146
    # left out, as a two-view track with a wrong observation, or without parallax, keeps none)
    assert not any(s["name"].startswith("densified") for s in doc["steps"])
    last = doc["steps"][-1]
    assert last["name"] == "global bundle adjustment over all the project's tracks"
    assert len(wrong_rows) <= last["inconsistent_observations"] < 0.4 * len(tracks.obs)


REAL_IMAGES = (6, 13, 14, 15)


def reconstruct_real_folder(tmp_path_factory, shared_data, *structure_args):
    """(folder, stderr, RESULT.json) of ``omnisfm reconstruct FOLDER [structure_args]`` on a folder of four real
    ocamcalib_fisheye2 photographs, named so that plain sorting would put 13 before 6."""
    import shutil

    src = shared_data / "omni" / "ocamcalib_fisheye2"
    folder = tmp_path_factory.mktemp("real") / "photos"
    folder.mkdir()
    for k in REAL_IMAGES:
        shutil.copy(src / f"Fisheye2_{k}.jpg", folder / f"Fisheye2_{k}.jpg")
    out = folder.parent / "RESULT.json"
    proc = run("reconstruct", str(folder), "--out", str(out), "--camera", "fisheye", "--fov-deg", "180",
               *structure_args)
    assert proc.returncode == 0, proc.stderr
    return folder, proc.stderr, json.loads(out.read_text())


@pytest.fixture(scope="module")
def real_folder(tmp_path_factory, shared_data):
    """The four real images reconstructed with ``--structure pairwise`` (pinned: its tests check the pairwise
    path's densified last step)."""
    return reconstruct_real_folder(tmp_path_factory, shared_data, "--structure", "pairwise")


def theta_error_on_a_row(cam: Camera, calib_path) -> np.ndarray:
    """|theta(r) - OCamCalib's| (deg) along a row through the centre of ``cam``, within the board's radius (254 px)."""
    from tests.core.pipeline.two_view.test_real_pairs import ocamcalib_theta

    cx, cy = cam.view_field.center
    px = np.column_stack([cx + np.linspace(10, 250, 25), np.full(25, cy)])
    theta = np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1, 1))
    return np.degrees(np.abs(theta - ocamcalib_theta(px, calib_path)))


@pytest.mark.slow
def test_a_folder_of_real_images_becomes_a_project(tmp_path, shared_data, real_folder):
    """``omnisfm reconstruct FOLDER --structure pairwise`` (pinned: the densified last step is the pairwise
    path's) on a folder holding only images: a project of them is created there, in natural name order, and
    reconstructed; the camera agrees with OCamCalib's calibration where it has data. A folder with one image is
    refused with one error line naming it."""
    import shutil

    src = shared_data / "omni" / "ocamcalib_fisheye2"
    folder, stderr, doc = real_folder
    assert "a new project of its 4 images" in stderr
    # 4 images: every pair matched, as before pair selection, and said so in the last lines and in the view graph
    assert any(line.startswith("view graph: pairs matched: 6 of 6 (exhaustive 6); ") for line in stderr.splitlines())
    step = next(s for s in doc["steps"] if s["name"] == "view graph (pairs matched)")
    graph = step["pair_selection"]
    assert graph["reasons"] == {"exhaustive": 6} and [[p["i"], p["j"]] for p in graph["pairs"]] == [
        [0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert len(step["chained_pairs"]) >= 3 and all(sorted(p) in [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
                                                   for p in step["chained_pairs"])
    assert [p["image"] for p in doc["poses"]] == [f"Fisheye2_{k}.jpg" for k in REAL_IMAGES]
    project = load_project(folder)
    assert [im.path for im in project.images] == [f"Fisheye2_{k}.jpg" for k in REAL_IMAGES]
    assert project.reconstruction is not None and project.calibration is not None
    # matched here, so densified: every pair matched again through the poses adds points seen in more views
    chained = next(s for s in doc["steps"] if s["name"].startswith("global bundle adjustment"))
    dense = doc["steps"][-1]
    assert dense["name"].startswith("densified") and dense["pairs"] == 6
    assert dense["points3d"] > 1.5 * chained["points3d"] and doc["points3d"] == len(project.reconstruction.points3d)
    seen = np.bincount(project.points.obs[:, 0].astype(int))
    assert np.mean(seen[project.reconstruction.point_track_ids] >= 3) > 0.1  # measured 0.17
    err = theta_error_on_a_row(project.calibration, src / "calib_results.txt")
    assert np.median(err) < 1.0 and err.max() < 2.0, err
    # the four images' own view fields agree with the one of all of them: their mean is kept, as before the joint
    # detection, and a right result carries no not-trustworthy warning (its pairs' own two-view verdicts may say
    # that two views alone do not determine the lens: that is about each pair, not about the result)
    assert next(s for s in doc["steps"] if s["name"] == "view field (all images)")["source"] == "per-image merge"
    assert not any("not trustworthy" in w for w in doc["warnings"])
    assert not any("not trustworthy" in r for r in doc["verdict"]["reasons"])
    lonely = tmp_path / "one"
    lonely.mkdir()
    shutil.copy(src / "Fisheye2_2.jpg", lonely / "a.jpg")
    proc = run("reconstruct", str(lonely))
    assert proc.returncode == 2 and "one" in one_error_line(proc) and not (lonely / "project.json").exists()


@pytest.mark.slow
def test_a_folder_of_real_images_is_reconstructed_incrementally_by_default(tmp_path_factory, shared_data):
    """``omnisfm reconstruct FOLDER`` without ``--structure``: one pair autocalibrated, the other two images
    registered (no fall-back to the pairwise structure), and the camera agrees with OCamCalib's calibration where
    it has data within the bounds the pairwise structure meets on these images."""
    folder, stderr, doc = reconstruct_real_folder(tmp_path_factory, shared_data)
    names = [s["name"] for s in doc["steps"]]
    assert sum("two-view autocalibration" in s for s in names) == 1 and any("(initial pair)" in s for s in names)
    assert sum(" registered (" in s for s in names) == len(REAL_IMAGES) - 2, names
    assert not any("pairwise one was run instead" in w for w in doc["warnings"]), doc["warnings"]
    assert [p["image"] for p in doc["poses"]] == [f"Fisheye2_{k}.jpg" for k in REAL_IMAGES]
    camera = camera_from_dict(doc["camera"])
    err = theta_error_on_a_row(camera, shared_data / "omni" / "ocamcalib_fisheye2" / "calib_results.txt")
    assert np.median(err) < 1.0 and err.max() < 2.0, err
    # run again on the project it made: from the project's own tracks (nothing detected or matched again), the
    # camera still within the bounds above (measured: the pairwise structure on those tracks, 0.64 / 1.54 deg off
    # OCamCalib over the board, doubtful: their consecutive pairs hold 38-55 tracks)
    out = folder.parent / "AGAIN.json"
    proc = run("reconstruct", str(folder), "--out", str(out), "--camera", "fisheye", "--fov-deg", "180", "--no-lines")
    assert proc.returncode == 0, proc.stderr
    again = json.loads(out.read_text())
    names = [s["name"] for s in again["steps"]]
    assert not any(s.startswith("view graph") for s in names), names
    assert names[-1] == "global bundle adjustment over all the project's tracks", names
    err = theta_error_on_a_row(camera_from_dict(again["camera"]),
                               shared_data / "omni" / "ocamcalib_fisheye2" / "calib_results.txt")
    assert np.median(err) < 1.0 and err.max() < 2.0, err


@pytest.mark.slow
def test_the_real_folder_keeps_each_image_s_view_field_and_features_for_the_next_run(real_folder):
    """``omnisfm reconstruct`` leaves the project's cache (core/io/image_cache.py): for each of the four images its
    own view-field detection, near the view field the project holds (the images' fits agree within a few px), and
    its features inside that view field, which a run on the same pixels and options reads instead of detecting."""
    from core.features.guided import STRONG_FEATURES
    from core.io.image_cache import CACHE_DIR, ImageCache, image_digest
    from core.io.images import read_image
    from core.viewfield.detect import DetectOptions

    folder, _, _ = real_folder
    project = load_project(folder)
    assert len(list((folder / CACHE_DIR).glob("viewfield-*.npz"))) == len(REAL_IMAGES)
    assert len(list((folder / CACHE_DIR).glob("features-*.npz"))) == len(REAL_IMAGES)
    cache = ImageCache(folder)
    for k, info in enumerate(project.images):
        digest = image_digest(read_image(project.image_path(k)))
        own = cache.detection(digest, DetectOptions())
        assert np.hypot(*np.subtract(own.view_field.center, info.view_field.center)) < 5.0
        assert abs(own.view_field.r_max - info.view_field.r_max) < 5.0
        features = cache.features(digest, info.view_field, STRONG_FEATURES)
        assert features is not None and len(features.xy) > 500
        assert np.all(info.view_field.contains(features.xy))
    assert (cache.hits, cache.warnings) == (2 * len(REAL_IMAGES), [])


@pytest.mark.slow
def test_every_pair_of_the_real_reconstruction_is_matched_through_its_poses(shared_data, real_folder):
    """Guided by the reconstruction's poses (core.pipeline.multi_view.posed_matching), each of the six pairs of the four
    real images gets issue 6's counts under OCamCalib's calibration (>= 300 matches, >= 50 % inliers of the E
    on its rays, every bucketing ring), with a rotation within 3 deg of the checkerboard's, which is
    independent of every match (bench/board_reference.py). Alone, 6-14 finds no first E it can trust and
    13-15 ends 7 deg off the board (docs/matching.md)."""
    from bench.board_reference import rotation_error_deg
    from core.features.diagnostics import match_diagnostics
    from core.features.guided import STRONG_FEATURES
    from core.features.points import detect_features
    from core.geometry.essential import pose_from_essential
    from core.io.images import read_image
    from core.io.ocamcalib import read_ocamcalib
    from core.pipeline.multi_view.posed_matching import match_posed_pairs

    folder, _, _ = real_folder
    project = load_project(folder)
    ocam = read_ocamcalib(shared_data / "omni" / "ocamcalib_fisheye2" / "calib_results.txt")
    cal = project.calibration
    cams = [Camera(cal.model, cal.params, im.view_field) for im in project.images]
    feats = [detect_features(read_image(project.image_path(k)), im.view_field, STRONG_FEATURES)
             for k, im in enumerate(project.images)]
    found = match_posed_pairs(feats, cams, project.reconstruction)
    assert sorted(found) == [(a, b) for a in range(4) for b in range(a + 1, 4)]
    for (a, b), res in found.items():
        xy = res.matches.xy
        d = match_diagnostics(xy, ocam, project.images[a].view_field, project.images[a].size, scores=res.matches.scores)
        pair = (REAL_IMAGES[a], REAL_IMAGES[b])
        assert d.n_tentative >= 300 and d.inlier_ratio >= 0.5 and d.all_rings_covered, (pair, d)
        inl = xy[d.inlier_mask]
        R = pose_from_essential(d.E, ocam.pixels_to_rays(inl[:, :2]), ocam.pixels_to_rays(inl[:, 2:]))[0]
        assert rotation_error_deg(R, *pair) < 3.0, pair


@pytest.mark.slow
def test_a_set_taken_from_one_place_is_said_to_be_rotations(tmp_path, shared_data):
    """The omnidir_catadioptric shots turn the camera in place (its README: rotation only; shots 1-2 are 0.1 deg
    apart). They cannot calibrate the camera (issue 23): exit 3, the error line names the cause, and the folder
    gets no project."""
    import shutil

    folder = tmp_path / "turning"
    folder.mkdir()
    for k in (1, 2, 3):
        shutil.copy(shared_data / "omni" / "omnidir_catadioptric" / f"{k}.jpg", folder / f"{k}.jpg")
    out = tmp_path / "RESULT.json"
    proc = run("reconstruct", str(folder), "--out", str(out))
    assert proc.returncode == 3, proc.stderr
    line = one_error_line(proc)
    assert "these images cannot calibrate this camera" in line and ("did not move" in line or "only rotated" in line)
    assert not (folder / "project.json").exists()


@pytest.mark.slow
def test_tracks_that_link_only_two_of_the_images_are_kept_and_every_pair_is_matched(tmp_path, real_folder):
    """The walkthrough's two-view steps leave tracks between images 0 and 1 only; the multi-view reconstruction
    used to fail on them ("pair (1, 2): too few matches: 0"). Now every pair is matched, the warning says why,
    and the project keeps those tracks beside the new ones."""
    import shutil

    folder = tmp_path / "walked"
    src, _, _ = real_folder
    folder.mkdir()
    for k in REAL_IMAGES:
        shutil.copy(src / f"Fisheye2_{k}.jpg", folder / f"Fisheye2_{k}.jpg")
    from core.io.project import images_in_folder, new_project

    first = load_project(src).points
    ids, xy0, xy1 = first.pair(0, 1)
    rows = np.concatenate([np.column_stack([np.arange(len(ids)), np.zeros(len(ids)), xy0]),
                           np.column_stack([np.arange(len(ids)), np.ones(len(ids)), xy1])])
    save_project(replace(new_project(folder, images_in_folder(folder)), points=Tracks(rows)), folder)
    proc = run("reconstruct", str(folder), "--camera", "fisheye", "--fov-deg", "180")
    assert proc.returncode == 0, proc.stderr
    assert f"the project's {len(ids)} tracks do not link images 1 and 2" in proc.stderr
    project = load_project(folder)
    # hundreds of points from four images (the incremental structure, the default, does not densify: the pairwise
    # one's densification gave more than 500 here)
    assert project.reconstruction is not None and len(project.reconstruction.points3d) > 300
    # the old tracks are still there, with ids past the new ones
    kept = project.points.obs[np.isin(project.points.obs[:, 0], project.points.obs[:, 0].max() - np.arange(len(ids)))]
    np.testing.assert_allclose(np.sort(kept[kept[:, 1] == 0, 2]), np.sort(xy0[:, 0]))
