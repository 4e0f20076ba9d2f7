"""``omnisfm autocalibrate --matches`` end to end on a synthetic fish-eye pair, and the contract's
error handling (exit codes 2 and 3, one ``error:`` line, inputs never overwritten, output complete or
absent, ``--save-project`` opens with the project loader)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.io.project import load_project
from core.synthetic import box_room, make_two_view, write_matches_json
from core.viewfield.precalibration import ViewField
from tests.cli_helpers import one_error_line, run_omnisfm

KEYS = {"camera", "theta_of_r", "R", "t", "matches", "inliers", "rms_angular_deg", "rms_reprojection_px",
        "points3d", "steps", "warnings"}
VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)


def run(*args, timeout=180):
    return run_omnisfm(*args, timeout=timeout)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """An equisolid 200 deg lens (theta = 2 asin(r / 2f): eq. 15 with b = 1/2), 0.5 px noise, 40 % outliers."""
    folder = tmp_path_factory.mktemp("autocal")
    model = make_model("equisolid")
    cam = Camera(model, model.initial_params(VF.r_max, math.radians(100.0)), VF)
    data = make_two_view(cam, box_room(seed=2, n_surface=2500, n_clutter=500), kind="general", sigma=0.5,
                         outlier_fraction=0.4, n_inliers=300, seed=5)
    path = write_matches_json(folder / "MATCHES.json", data.matches, (1000, 940), VF, 200.0)
    return folder, path, data, cam


@pytest.fixture(scope="module")
def result(synthetic):
    folder, path, data, cam = synthetic
    out = folder / "RESULT.json"
    proc = run("autocalibrate", "--matches", str(path), "--camera", "fisheye", "--seed", "3", "--out", str(out),
               "--save-project", str(folder / "project"))
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text()), proc


def test_result_follows_the_contract(result, synthetic):
    doc, proc = result
    _, _, data, _ = synthetic
    assert KEYS <= set(doc)
    assert doc["camera"]["type"] == "fisheye" and doc["camera"]["view_field"] == VF.to_dict()
    table = np.array(doc["theta_of_r"])
    assert table.shape == (64, 2) and table[0, 0] == 0 and table[-1, 0] == pytest.approx(VF.r_max)
    assert np.all(np.diff(table[:, 1]) > 0)
    R, t = np.array(doc["R"]), np.array(doc["t"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.norm(t) == pytest.approx(1.0)
    np.testing.assert_allclose(np.array(doc["matches"]), data.matches)
    inl = np.array(doc["inliers"])
    assert inl.min() >= 0 and inl.max() < len(data.matches) and len(set(inl)) == len(inl)
    assert 0 < doc["points3d"] <= len(inl)
    assert [s["name"] for s in doc["steps"]][:4] == [
        "zero-parameter (equiangular, 8-point on rays)", "one-parameter linear (eq. 16)",
        "one-parameter nonlinear (eq. 17)", "two-parameter (eq. 15)"]
    assert all({"name", "model", "inliers", "seconds"} <= set(s) for s in doc["steps"])
    assert "[" in proc.stderr  # progress lines on stderr


def test_result_is_accurate(result, synthetic):
    """Against the ground truth: the outliers are rejected, the pose and theta(r) are recovered."""
    doc, _ = result
    _, _, data, cam = synthetic
    mask = np.zeros(len(data.matches), bool)
    mask[doc["inliers"]] = True
    tp = np.sum(mask & data.inlier_mask)
    assert 2 * tp / (mask.sum() + data.inlier_mask.sum()) >= 0.97
    R = np.array(doc["R"])
    rot = math.degrees(math.acos(np.clip((np.trace(R @ data.R.T) - 1) / 2, -1, 1)))
    assert rot < 0.5
    assert math.degrees(math.acos(np.clip(np.dot(doc["t"], data.t), -1, 1))) < 1.0
    table = np.array(doc["theta_of_r"])
    keep = table[:, 0] <= 0.95 * VF.r_max
    assert np.degrees(np.abs(table[keep, 1] - cam.theta_of_r(table[keep, 0])).max()) < 1.5
    # the residual RMS cannot be much below the noise bound sigma sqrt((4 - 3) / 4) = 0.25 px per coordinate
    assert 0.15 < doc["rms_reprojection_px"] < 0.6


def test_saved_project_opens(result, synthetic):
    folder = synthetic[0] / "project"
    project = load_project(folder)
    doc, _ = result
    assert len(project.images) == 2 and project.calibration.model.name == doc["camera"]["model"]
    assert len(project.points) == 2 * len(doc["matches"])
    assert int(project.point_inlier.sum()) == 2 * len(doc["inliers"])
    assert project.reconstruction.points3d.shape == (doc["points3d"], 3)
    assert len(project.log) >= 4


def test_the_camera_can_be_named_a_spherical_mirror(synthetic, tmp_path):
    """``--camera spherical``: the spherical mirror's central approximation theta = 2 asin(r / R) is the equisolid
    theta(r) with R = 2 f, so these matches calibrate as a spherical mirror of R near 2 f with the same theta(r)."""
    _, path, data, cam = synthetic
    out = tmp_path / "RESULT.json"
    proc = run("autocalibrate", "--matches", str(path), "--camera", "spherical", "--no-noncentral", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["camera"]["model"] == "spherical" and doc["camera"]["type"] == "spherical"
    assert abs(doc["camera"]["params"]["R"] / (2 * cam.params[0]) - 1) < 0.02
    table = np.array(doc["theta_of_r"])
    keep = table[:, 0] <= 0.95 * VF.r_max
    assert np.degrees(np.abs(table[keep, 1] - cam.theta_of_r(table[keep, 0])).max()) < 0.5


def _write(path: Path, doc) -> Path:
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


def test_bad_inputs_exit_2(tmp_path, synthetic):
    _, good, data, _ = synthetic
    doc = json.loads(good.read_text())
    few = _write(tmp_path / "few.json", dict(doc, matches=doc["matches"][:10]))
    proc = run("autocalibrate", "--matches", str(few))
    assert proc.returncode == 2 and "too few matches" in one_error_line(proc)
    nan = _write(tmp_path / "nan.json", good.read_text().replace(str(doc["matches"][3][1]), "NaN", 1))
    proc = run("autocalibrate", "--matches", str(nan))
    assert proc.returncode == 2 and "nan.json" in one_error_line(proc)
    novf = _write(tmp_path / "novf.json", {k: v for k, v in doc.items() if k != "view_field"})
    proc = run("autocalibrate", "--matches", str(novf))
    assert proc.returncode == 2 and "view_field" in one_error_line(proc)
    proc = run("autocalibrate", "--matches", str(tmp_path / "missing.json"))
    assert proc.returncode == 2 and "missing.json" in one_error_line(proc)
    proc = run("autocalibrate", "--matches", str(good), "--camera", "pinhole")
    assert proc.returncode == 2 and "pinhole" in one_error_line(proc)
    proc = run("autocalibrate", "only_one.png")
    assert proc.returncode == 2 and "two images" in one_error_line(proc)


def test_never_overwrites_the_input(tmp_path, synthetic):
    _, good, _, _ = synthetic
    copy = tmp_path / "M.json"
    copy.write_text(good.read_text())
    before = copy.read_bytes()
    proc = run("autocalibrate", "--matches", str(copy), "--out", str(copy))
    assert proc.returncode == 2 and "overwrite" in one_error_line(proc)
    assert copy.read_bytes() == before


def test_failed_estimation_exits_3_without_output(tmp_path):
    """Matches without any common geometry (uniform random pixel pairs): no model, exit 3, no file."""
    rng = np.random.default_rng(7)
    r = VF.r_max * np.sqrt(rng.uniform(0, 1, (40, 2)))
    phi = rng.uniform(0, 2 * np.pi, (40, 2))
    m = np.column_stack([VF.center[0] + r[:, 0] * np.cos(phi[:, 0]), VF.center[1] + r[:, 0] * np.sin(phi[:, 0]),
                         VF.center[0] + r[:, 1] * np.cos(phi[:, 1]), VF.center[1] + r[:, 1] * np.sin(phi[:, 1])])
    path = write_matches_json(tmp_path / "random.json", m, (1000, 940), VF, 200.0)
    out = tmp_path / "R.json"
    proc = run("autocalibrate", "--matches", str(path), "--camera", "fisheye", "--max-iterations", "3000",
               "--out", str(out))
    assert proc.returncode == 3, proc.stderr
    one_error_line(proc)
    assert not out.exists()


@pytest.mark.slow
def test_real_images_quiet_run_prints_nothing(tmp_path, shared_data):
    """``--quiet`` on two real fish-eye images (ocamcalib_fisheye190: a board moved before a static camera,
    where the lens-model choice tries models far outside their domain) writes the result and nothing else:
    no numpy floating-point warnings from rejected trial steps (there were dozens)."""
    folder = shared_data / "omni" / "ocamcalib_fisheye190"
    out = tmp_path / "result.json"
    proc = run("autocalibrate", folder / "Fisheye190deg1.jpg", folder / "Fisheye190deg2.jpg", "--out", out,
               "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == "" and proc.stdout.strip() == ""
    doc = json.loads(out.read_text())
    assert len(doc["inliers"]) >= 50 and math.isfinite(doc["rms_reprojection_px"])


@pytest.mark.slow
def test_images_without_a_view_field_boundary_are_refused(tmp_path, shared_data):
    """Two cut-outs of the inside of real fish-eye photographs (no view-field boundary in view): the view-field
    detection is doubtful there and the best two-view model explains nothing (168 px RMS). The command exits 3
    with one error line and writes no result, rather than a calibration that only looks like one."""
    import cv2

    from core.viewfield.detect import detect_view_field, low_confidence_warning

    src = shared_data / "omni" / "ocamcalib_fisheye2"
    paths = []
    for k in (3, 9):
        img = cv2.imread(str(src / f"Fisheye2_{k}.jpg"))
        assert low_confidence_warning(detect_view_field(img), "it") is None       # the whole photograph
        crop = cv2.resize(img[140:340, 250:520], (748, 480))
        assert "low confidence" in low_confidence_warning(detect_view_field(crop), f"crop {k}")
        paths.append(tmp_path / f"crop{k}.png")
        cv2.imwrite(str(paths[-1]), crop)
    out = tmp_path / "result.json"
    proc = run("autocalibrate", *paths, "--out", out)
    assert proc.returncode == 3
    assert "no consistent two-view geometry" in one_error_line(proc) and not out.exists()
