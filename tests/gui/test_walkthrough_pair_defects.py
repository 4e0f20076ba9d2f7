"""Defects of the walkthrough left by the last trial on real images, each reproduced on a sample project: a warning
about the pair's images named "image 1" / "image 2" whatever the pair; a static camera (the Kaidan mirror pair
does not move) said good until Triangulation; a failed bundle adjustment shown as a bare "Singular matrix"."""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest

from app.walkthrough import Walkthrough, pair_input
from core.io.project import load_project, save_project
from core.scene.tracks import Tracks
from tests.gui.editing_helpers import open_window, sample_copy
from tests.gui.walk_sample import WALK_DIR

pytestmark = pytest.mark.gui


class _Quiet:
    def update(self, fraction, message=""):
        pass

    def check_cancelled(self):
        pass


def _run(walk: Walkthrough, key: str):
    """Run the rows up to ``key`` as the panel's Run does; the outcome of ``key``."""
    for k in walk.plan_to(walk.index(key)):
        walk.accept(k, walk.job(k)(reporter=_Quiet()))
    return walk.outcomes[walk.index(key)]


def test_a_view_field_warning_names_the_projects_image_not_the_pairs_second(tmp_path):
    """The walk sample's image 3 replaced by a blown-up crop of its interior (no lens circle in view) and no view
    field in the project: the View field row of the pair 2-3 detects the lens's view field over its six images (as
    the multi-view step does) and warns that the crop's own fit disagrees with it. The warning said "image 2" (the
    second of the pair), which is the project's image 2, whose field is fine; it names the crop's file."""
    folder = tmp_path / "walk"
    shutil.copytree(WALK_DIR, folder)
    doc = json.loads((folder / "project.json").read_text())
    for im in doc["images"]:
        im["view_field"] = None
    (folder / "project.json").write_text(json.dumps(doc))
    path = folder / doc["images"][3]["path"]
    img = cv2.imread(str(path))
    h, w = img.shape[:2]
    cv2.imwrite(str(path), cv2.resize(img[h // 2 - 200:h // 2 + 200, w // 2 - 200:w // 2 + 200], (w, h)))
    walk = Walkthrough("fisheye")
    walk.set_input(pair_input(load_project(folder), 2, 3))
    result = _run(walk, "view_field").result
    texts = result.warnings + result.verdict_reasons
    lens = load_project(WALK_DIR).images[3].view_field      # the sample's true field, the same for every image
    for name in ("view_2.jpg", "view_3.jpg"):                # the crop gets the lens's field, not a fit of its own
        centre = re.search(rf"{name}: centre \(([\d.]+), ([\d.]+)\)", result.message)
        assert centre and np.hypot(float(centre[1]) - lens.center[0], float(centre[2]) - lens.center[1]) < 5.0
    assert any("view_3.jpg" in t and "disagree" in t for t in texts), texts
    assert not any("view_2.jpg" in t or "image 2 " in t or "image 1 " in t for t in texts), texts


def _static_copy(tmp_path):
    """The fish-eye room sample with the image-1 point of every track put at its image-0 point (+ 0.3 px noise):
    two images from a camera that did not move."""
    folder = sample_copy(tmp_path)
    project = load_project(folder)
    ids, xy = project.points.in_image(0)
    rng = np.random.default_rng(3)
    n = len(ids)
    obs = np.concatenate([np.column_stack([ids, np.zeros(n), xy]),
                          np.column_stack([ids, np.ones(n), xy + rng.normal(0.0, 0.3, xy.shape)])])
    save_project(replace(project, points=Tracks(obs), point_inlier=None, calibration=None, reconstruction=None),
                 folder)
    return folder


def test_a_static_camera_fails_at_the_first_calibration_row(qtbot, tmp_path):
    """Every match a static camera gives fits any model (the Kaidan pair: 420 of 421 inliers at the zero-parameter
    step), so its rows said good until Triangulation found the camera had not moved. The first row that classifies
    the matches says it now, in the row's mark and its first reason."""
    w = open_window(qtbot, _static_copy(tmp_path), size=(1500, 950))
    wt = w.walkthrough
    walk = wt.walk
    k = walk.index("zero")
    panel = wt.panel
    panel.step_list.setCurrentRow(k)
    panel.run_button.click()
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan and not w.jobs.busy, timeout=60000)
    out = walk.outcomes[k].result
    assert out.verdict == "failed", (out.verdict, out.verdict_reasons)
    assert "did not move" in out.verdict_reasons[0], out.verdict_reasons
    assert "✖ failed" in panel.step_list.item(k).text()
    assert "did not move" in panel.details.text()


def test_a_failed_adjustment_says_what_failed_on_which_images_and_what_to_do(tmp_path, monkeypatch):
    """The adjustment of the lens-model choice raising numpy's error of a singular system: the row showed
    "bundle adjustment failed, the result is the estimate before it: Singular matrix" and nothing else."""
    import core.pipeline.two_view.hierarchy as hierarchy

    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(hierarchy, "select_lens_model", singular)
    walk = Walkthrough("fisheye")
    walk.set_input(pair_input(load_project(sample_copy(tmp_path)), 0, 1))
    result = _run(walk, "lens_choice").result
    assert result.verdict == "doubtful", result
    text = result.message
    assert "Singular matrix" in text and text in result.warnings
    assert "lens-model choice" in text and "view_0.jpg and view_1.jpg" in text, text
    assert "camera that hardly moved" in text and "take the images from places farther apart" in text, text
    assert "the hierarchy's estimate" in text, text


def test_matches_added_before_any_step_ran_are_the_pairs_not_matched_again(tmp_path):
    """A new project has no matches, so the walkthrough planned to match the images itself; the user then ran
    Auto-match (381 matches on Fisheye2_6/7) and the Matching row matched the images again and added its own 381:
    762 tracks, every match twice. Matches the project has when the first step runs are the pair's own."""
    folder = sample_copy(tmp_path)
    project = load_project(folder)
    empty = replace(project, points=Tracks(np.zeros((0, 4))), point_inlier=None)
    walk = Walkthrough("fisheye")
    walk.set_input(pair_input(empty, 0, 1))          # the new project, before Auto-match
    walk.set_input(pair_input(project, 0, 1))        # after it: the project's 600 tracks of the pair
    result = _run(walk, "matching").result
    n = len(project.points.pair(0, 1)[0])
    assert not result.added_tracks, result.message
    assert result.message.startswith(f"{n} correspondences from the project"), result.message
    assert walk.unavailable(walk.index("guided")) is not None      # as omnisfm autocalibrate --matches
