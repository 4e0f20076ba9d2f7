"""Issue 18, defects 8 and 11: hostile paths and values give one ``error:`` line (exit 2) that names the file
or the value -- never a traceback. Each case was a traceback, or an error line naming neither, before."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from core.io.project import load_project
from tests.reliability.conftest import refused, run_cli


def test_symbolic_link_loops_as_inputs(tmp_path, matches_doc):
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    path, _ = matches_doc
    assert "symbolic link" in refused(run_cli("autocalibrate", loop, loop, "--quiet"), loop)
    assert "symbolic link" in refused(run_cli("autocalibrate", "--matches", loop, "--quiet"), loop)
    assert "symbolic link" in refused(run_cli("reconstruct", "--pairs", loop, "--quiet"), loop)
    assert "symbolic link loop" in refused(run_cli("autocalibrate", "--matches", path, "--save-project", loop,
                                                   "--quiet"), loop)


def test_a_symbolic_link_loop_inside_a_project(project):
    image = project / load_project(project).images[0].path
    image.unlink()
    image.symlink_to(image.name)  # the image is a link to itself
    for args in (("reconstruct", project, "--quiet"), ("export", project, "--ply", project.parent / "o.ply")):
        line = refused(run_cli(*args), "images[0].path")
        assert "symbolic link loop" in line


def test_an_npy_file_as_the_side_file(project):
    side = project / json.loads((project / "project.json").read_text())["arrays"]
    np.save(side.with_suffix(".tmp.npy"), np.zeros((5, 4)))
    os.replace(side.with_suffix(".tmp.npy"), side)
    line = refused(run_cli("export", project, "--ply", project.parent / "o.ply"), side.name)
    assert "not a zip archive" in line


def test_a_300_character_file_name(tmp_path, matches_doc):
    path, _ = matches_doc
    long = tmp_path / ("b" * 300)
    for args in (("autocalibrate", f"{long}.jpg", f"{long}.jpg"), ("reconstruct", long),
                 ("autocalibrate", "--matches", path, "--save-project", long),
                 ("autocalibrate", "--matches", f"{long}.json")):
        line = refused(run_cli(*args, "--quiet"), "b" * 300)
        assert "too long" in line, line


def test_a_huge_sigma_is_refused_naming_the_option(matches_doc):
    path, _ = matches_doc
    line = refused(run_cli("autocalibrate", "--matches", path, "--sigma-px", "1e154", "--quiet"), "--sigma-px")
    assert "1e+154" in line


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_endless_json_inputs_are_refused_by_size(device):
    for args in (("autocalibrate", "--matches", device), ("reconstruct", "--pairs", device)):
        assert "larger than the limit" in refused(run_cli(*args, "--quiet"), device)


def test_coordinates_far_outside_the_image_are_named(tmp_path, matches_doc):
    _, doc = matches_doc
    bad = json.loads(json.dumps(doc))
    bad["matches"][7][2] = -1e299
    path = tmp_path / "far.json"
    path.write_text(json.dumps(bad))
    line = refused(run_cli("autocalibrate", "--matches", path, "--quiet"), path, "matches[7][2]")
    assert "-1e+299" in line and "outside" in line
    pairs = tmp_path / "PAIRS.json"
    pairs.write_text(json.dumps({"n_images": 2, "image_size": doc["image_size"], "view_field": doc["view_field"],
                                 "pairs": [{"i": 0, "j": 1, "matches": bad["matches"]}]}))
    refused(run_cli("reconstruct", "--pairs", pairs, "--quiet"), pairs, "pairs[0].matches[7][2]")


def test_absurd_view_field_axes_are_named(tmp_path, matches_doc):
    _, doc = matches_doc
    path = tmp_path / "axes.json"
    path.write_text(json.dumps(dict(doc, view_field=dict(doc["view_field"], semi_axes=[1e200, 1e-200]))))
    line = refused(run_cli("autocalibrate", "--matches", path, "--quiet"), path, "view_field.semi_axes")
    assert "1e+200" in line


def test_a_black_image_is_named(tmp_path):
    from pathlib import Path
    sample = Path(__file__).resolve().parents[2] / "sample_projects" / "fisheye190_room" / "images" / "view_0.jpg"
    black = tmp_path / "black.png"
    cv2.imwrite(str(black), np.zeros((300, 300, 3), np.uint8))
    run = run_cli("autocalibrate", sample, black, "--quiet")
    assert run.code == 3 and str(black) in run.error_line() and "no contrast" in run.error_line()


def test_track_ids_too_big_for_a_ply_name_the_file(project):
    arrays_path = project / json.loads((project / "project.json").read_text())["arrays"]
    with np.load(arrays_path) as npz:
        arrays = dict(npz)
    arrays["point_track_ids"] = arrays["point_track_ids"].astype(np.int64) + 2**40
    np.savez(arrays_path, **arrays)
    out = project.parent / "o.ply"
    line = refused(run_cli("export", project, "--ply", out), out, "point_track_ids")
    assert "PLY int" in line and not out.exists()


def test_colmap_export_of_non_utf8_names_is_whole(project):
    """A file name of bytes that are not UTF-8 (held as surrogate escapes) wrote cameras.txt and then a
    traceback; now all three files are written and the name is the file's own bytes."""
    doc = json.loads((project / "project.json").read_text())
    old = project / doc["images"][0]["path"]
    new_name = os.fsdecode(os.fsencode(old.parent) + b"/view_\xff.png")
    os.rename(old, new_name)
    doc["images"][0]["path"] = os.path.relpath(new_name, project)
    (project / "project.json").write_text(json.dumps(doc))
    out = project.parent / "colmap"
    run = run_cli("export", project, "--colmap", out)
    assert run.code == 0, run.stderr
    assert sorted(p.name for p in out.iterdir()) == ["cameras.txt", "images.txt", "points3D.txt"]
    assert b"view_\xff.png" in (out / "images.txt").read_bytes()
    assert not [p for p in project.parent.iterdir() if p.name.endswith(".tmp")]
