"""``omnisfm reconstruct`` reconstructs 3D line segments after the points (``--no-lines`` skips them) and
``omnisfm export`` writes them (OBJ ``l`` records, PLY edges, the plain-text segment list)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.cli_helpers import reconstructed_copies, run_omnisfm

SAMPLE = Path(__file__).resolve().parents[1] / "sample_projects" / "paracatadioptric_room"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return reconstructed_copies(tmp_path_factory, SAMPLE, {"lines": [], "no_lines": ["--no-lines"]})


def test_lines_are_reconstructed_by_default_and_adjusted_with_the_points_under_a_guard(runs):
    _, with_lines = runs["lines"]
    _, without = runs["no_lines"]
    assert with_lines["lines3d"] >= 10
    assert with_lines["lines3d"] == len(with_lines["lines"]["segments"])
    assert 0 < with_lines["line_rms_px"] < 1.0
    assert set(with_lines["lines"]["rejected"]) == {"residual", "weak_geometry", "behind_camera", "contradicted"}
    assert without["lines3d"] == 0 and "lines" not in without
    # the joint adjustment ran on the sample's points: their RMS before it is the points-only reconstruction's.
    # The sample's point tracks are noise-free (RMS ~1e-12 px), so any pull of the lines worsens them: the guard
    # keeps the points-only result, says so in RESULT.json and in the verdict, and the points, lens and poses are
    # exactly those of --no-lines
    joint = with_lines["lines"]["joint"]
    assert joint["points_rms_px_before"] == pytest.approx(without["rms_reprojection_px"], abs=1e-9)
    assert joint["points_rms_px_after"] > 1e3 * max(joint["points_rms_px_before"], 1e-12)
    assert joint["kept"] is False and "the points-only result is kept" in joint["reason"]
    assert joint["line_rms_px_before"] == pytest.approx(with_lines["line_rms_px"], rel=1e-12)
    verdict = with_lines["lines"]["verdict"]
    assert verdict["status"] == "doubtful" and any("disagree with the points" in r for r in verdict["reasons"])
    for key in ("points3d", "rms_reprojection_px", "theta_of_r", "poses", "camera"):
        assert with_lines[key] == without[key], key


def test_export_writes_the_segments(runs, tmp_path):
    folder, result = runs["lines"]
    n = result["lines3d"]
    proc = run_omnisfm("export", str(folder), "--obj", str(tmp_path / "m.obj"), "--ply", str(tmp_path / "m.ply"),
                       "--segments", str(tmp_path / "m.txt"))
    assert proc.returncode == 0, proc.stderr
    obj = (tmp_path / "m.obj").read_text().splitlines()
    assert sum(line.startswith("l ") for line in obj) == n
    header = (tmp_path / "m.ply").read_bytes().split(b"end_header")[0].decode()
    assert f"element edge {n}" in header
    rows = np.loadtxt(tmp_path / "m.txt", comments="#").reshape(-1, 7)
    np.testing.assert_allclose(rows[:, 1:], np.array(result["lines"]["segments"]), rtol=0, atol=1e-12)
    assert sorted(rows[:, 0].astype(int)) == sorted(result["lines"]["track_ids"])


def test_no_lines_project_exports_no_edges(runs, tmp_path):
    folder, _ = runs["no_lines"]
    proc = run_omnisfm("export", str(folder), "--ply", str(tmp_path / "m.ply"), "--obj", str(tmp_path / "m.obj"))
    assert proc.returncode == 0, proc.stderr
    assert b"element edge" not in (tmp_path / "m.ply").read_bytes().split(b"end_header")[0]
    assert not any(line.startswith("l ") for line in (tmp_path / "m.obj").read_text().splitlines())


def test_the_arcs_are_kept_in_the_project_and_a_later_line_stage_reads_them(runs):
    """``omnisfm reconstruct`` keeps each posed image's arcs in the project's cache (core/io/image_cache.py), keyed by
    the calibration the line stage ran with; the joint adjustment was refused on the sample (see above), so the
    saved calibration is that one, and the line stage run again on the saved project (as the walkthrough's Lines
    step runs it) reads every image's arcs from the cache and gives the command line's segments."""
    from core.io.image_cache import CACHE_DIR, ImageCache
    from core.io.project import load_project
    from core.pipeline.lines.multi_view_lines import add_project_lines

    folder, result = runs["lines"]
    project = load_project(folder)
    posed = int(np.sum(project.reconstruction.pose_valid))
    assert len(list((folder / CACHE_DIR).glob("arcs-*.npz"))) == posed
    assert not list((runs["no_lines"][0] / CACHE_DIR).glob("arcs-*.npz"))
    cache = ImageCache(folder)
    _, again = add_project_lines(project, cache=cache)
    assert (cache.hits, cache.misses, cache.warnings) == (posed, 0, [])
    assert again["lines3d"] == result["lines3d"]
    np.testing.assert_allclose(np.array(again["lines"]["segments"]), np.array(result["lines"]["segments"]),
                               rtol=0, atol=1e-9)
