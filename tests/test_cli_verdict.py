"""The verdicts on the command line (issue 23, issue 18 defect 6): RESULT.json's ``"verdict"`` per step and overall,
exit 3 with the reason for a failed one (random matches, a static camera), ``--strict`` for a doubtful one."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.cli_helpers import REPO, one_error_line, run_omnisfm

SAMPLE = REPO / "sample_projects" / "fisheye190_room" / "MATCHES.json"


def _matches_file(folder: Path, matches: np.ndarray, name: str = "MATCHES.json") -> Path:
    """A MATCHES.json of ``matches`` (N, 4) with the view field, image size and field of view of the sample."""
    doc = json.loads(SAMPLE.read_text())
    doc["matches"] = np.asarray(matches, float).tolist()
    path = folder / name
    path.write_text(json.dumps(doc))
    return path


def _random_matches(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """1000 matches uniform over the 1024 x 1024 image, then 1000 uniform inside the view field of the sample
    (independent points in the two images: no geometry at all)."""
    doc = json.loads(SAMPLE.read_text())
    rng = np.random.default_rng(seed)
    uniform = rng.uniform(0, 1024, (1000, 4))
    angle = rng.uniform(0, 2 * np.pi, (1000, 2))
    radius = 470 * np.sqrt(rng.uniform(0, 1, (1000, 2)))
    c = np.asarray(doc["view_field"]["center"])
    inside = np.hstack([c + np.stack([radius[:, k] * np.cos(angle[:, k]), radius[:, k] * np.sin(angle[:, k])], 1)
                        for k in (0, 1)])
    return uniform, inside


@pytest.mark.slow
@pytest.mark.parametrize("which", ["uniform", "inside"])
def test_random_matches_exit_3_not_more_than_chance(tmp_path, which):
    """Seed 1 of each kind gave a calibration with exit 0 before (23 inliers of 1000 at 0.30 px RMS, uniform;
    102 of 1000, inside the view field): now exit 3, the reason in the error line and in RESULT.json, and no
    project saved."""
    uniform, inside = _random_matches(1)
    path = _matches_file(tmp_path, uniform if which == "uniform" else inside)
    out = tmp_path / "RESULT.json"
    proc = run_omnisfm("autocalibrate", "--matches", path, "--out", out, "--save-project", tmp_path / "project",
                       timeout=600)
    assert proc.returncode == 3, proc.stderr
    assert "the inliers are not more than chance" in one_error_line(proc)
    doc = json.loads(out.read_text())
    assert doc["verdict"]["status"] == "failed"
    assert doc["verdict"]["reasons"][0].startswith("the inliers are not more than chance")
    result_row = next(s for s in doc["verdict"]["steps"] if s["key"] == "statistics")
    assert result_row["status"] == "failed"
    assert not (tmp_path / "project" / "project.json").exists()


@pytest.mark.slow
def test_a_good_result_is_good_in_every_step_and_strict_refuses_a_doubtful_one(tmp_path):
    """The sample's matches: exit 0 and a good verdict, every row of the chosen family good. Its matches of one
    quadrant of the view field only: doubtful (poor coverage), exit 0, and exit 3 with --strict."""
    out = tmp_path / "RESULT.json"
    proc = run_omnisfm("autocalibrate", "--matches", SAMPLE, "--out", out, timeout=600)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["verdict"]["status"] == "good" and doc["verdict"]["reasons"]
    rows = {s["key"]: s for s in doc["verdict"]["steps"]}
    assert {"zero", "linear", "nonlinear", "two_param", "triangulation", "statistics"} <= set(rows)
    assert all(rows[k]["status"] == "good" for k in ("zero", "linear", "nonlinear", "two_param", "family_choice",
                                                       "triangulation", "lens_choice", "influence", "statistics"))

    m = np.asarray(json.loads(SAMPLE.read_text())["matches"])[:, :4]
    c = json.loads(SAMPLE.read_text())["view_field"]["center"]
    quadrant = _matches_file(tmp_path, m[(m[:, 0] > c[0]) & (m[:, 1] > c[1])], "QUADRANT.json")
    plain = run_omnisfm("autocalibrate", "--matches", quadrant, "--out", tmp_path / "q.json", timeout=600)
    assert plain.returncode == 0, plain.stderr
    verdict = json.loads((tmp_path / "q.json").read_text())["verdict"]
    assert verdict["status"] == "doubtful" and verdict["reasons"][0].startswith("poor coverage")
    strict = run_omnisfm("autocalibrate", "--matches", quadrant, "--strict", "--out", tmp_path / "s.json", timeout=600)
    assert strict.returncode == 3
    assert "doubtful (--strict): poor coverage" in one_error_line(strict)


@pytest.mark.slow
def test_the_static_kaidan_camera_cannot_be_reconstructed(tmp_path, shared_data):
    """A static camera watching a moving chessboard (the Kaidan images): reconstruct exits 3 and says why; the
    folder gets no project (the refused result is not saved)."""
    kaidan = shared_data / "omni" / "ocamcalib_kaidan_catadioptric"
    folder = tmp_path / "kaidan"
    folder.mkdir()
    for k in (1, 2, 3):
        shutil.copy(kaidan / f"KaidanOmni{k}.jpg", folder)
    proc = run_omnisfm("reconstruct", folder, "--quiet", timeout=600)
    assert proc.returncode == 3, proc.stderr
    line = one_error_line(proc)
    assert "these images cannot calibrate this camera: it did not move" in line or "it only rotated" in line, line
    assert not (folder / "project.json").exists()


@pytest.mark.slow
def test_a_turn_about_the_mirror_axis_fails_and_the_fisheye_pairs_are_not_refused(tmp_path, shared_data):
    """The omnidir_catadioptric pair 3-4 (the camera turned 80 deg about its mirror's axis between the shots, README
    of the data): exit 3, the reason names the turn about the optical axis. The fish-eye pairs of a moving camera
    (ocamcalib_fisheye2 8-15, 0.13 / 0.38 deg off OCamCalib to 0.85 r_max) and of a board moved before a static one
    (ocamcalib_fisheye190 1-2, 5-6): exit 0, not failed; 8-15 good (3 of θ(r)'s deviations 0.54 deg at most to 0.85
    r_max), the fisheye190 pairs at most not trustworthy for their lens's deviation (1-2: 3 of it 2.3 deg at the rim)."""
    omni = shared_data / "omni"
    out = tmp_path / "RESULT.json"
    proc = run_omnisfm("autocalibrate", omni / "omnidir_catadioptric" / "3.jpg", omni / "omnidir_catadioptric" / "4.jpg",
                       "--out", out, "--quiet", timeout=600)
    assert proc.returncode == 3, proc.stderr
    assert "turned about its optical axis" in one_error_line(proc)
    assert json.loads(out.read_text())["verdict"]["status"] == "failed"
    for folder, a, b in (("ocamcalib_fisheye2", "Fisheye2_8", "Fisheye2_15"),
                         ("ocamcalib_fisheye190", "Fisheye190deg1", "Fisheye190deg2"),
                         ("ocamcalib_fisheye190", "Fisheye190deg5", "Fisheye190deg6")):
        proc = run_omnisfm("autocalibrate", omni / folder / f"{a}.jpg", omni / folder / f"{b}.jpg", "--out", out,
                           "--quiet", timeout=600)
        assert proc.returncode == 0, proc.stderr
        doc = json.loads(out.read_text())
        status, reasons = doc["verdict"]["status"], doc["verdict"]["reasons"]
        if b == "Fisheye2_15":
            assert status == "good", (a, b, reasons)
        else:
            assert status == "good" or (status == "doubtful" and reasons[0].startswith(
                "the calibration is not trustworthy: the views do not determine the lens")), (a, b, reasons)
        assert doc["model_used"] == "central"
