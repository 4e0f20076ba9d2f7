"""Defects a new user met on a first day with the app on real fish-eye and catadioptric images (the trial of
fisheye190, ocamcalib_fisheye2 and the Kaidan mirror), each reproduced on a small synthetic input (offscreen)."""

from __future__ import annotations

import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest
from PySide6.QtCore import Qt

from core.io.project import load_project, save_project
from tests.gui.editing_helpers import click, drag, empty_spot, open_window, sample_copy
from tests.gui.test_pair_editing import _half_size_sample
from tests.gui.walk_sample import WALK_DIR

pytestmark = pytest.mark.gui


def _textured_border_project(folder):
    """The room sample at half size with no view fields and no matches yet (a new project) and the same dim texture outside the
    lens's circle in both images, as a lens housing or a dark ring shows in every image of a real camera.
    Returns (folder, the true view field)."""
    _half_size_sample(folder)
    project = load_project(folder)
    truth = project.images[0].view_field
    w, h = project.images[0].size
    yy, xx = np.mgrid[0:h, 0:w]
    outside = ~truth.contains(np.stack([xx.ravel(), yy.ravel()], 1)).reshape(h, w)
    texture = np.zeros((h, w), np.uint8)
    rng = np.random.default_rng(0)
    for _ in range(300):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(texture, centre, int(rng.integers(2, 6)), int(rng.integers(25, 60)), -1)
    for k in range(2):
        img = cv2.imread(str(project.image_path(k)))
        img[outside] = texture[outside][:, None]
        cv2.imwrite(str(project.image_path(k)), img)
    save_project(replace(project, images=tuple(replace(im, view_field=None) for im in project.images),
                         points=type(project.points)(np.zeros((0, 4)))), folder)
    return folder, truth


def test_auto_match_before_any_view_field_matches_only_inside_the_lens_circle(qtbot, tmp_path):
    """On a new project of real fish-eye images, Auto-match before "Detect automatically" matched the whole frame:
    the static texture outside the circle (the same in every image) gave matches in the dark border. Now the
    missing view fields are detected for the matching and kept, in the same undoable step."""
    folder, truth = _textured_border_project(tmp_path / "border")
    w = open_window(qtbot, folder)
    pv, doc = w.editing.pair_view, w.document
    w.editing.tabs.setCurrentWidget(pv)
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        pv.automatch_action.trigger()
    ids, xy0, xy1 = doc.project.points.pair(0, 1)
    assert len(ids) > 100
    margin = replace(truth, semi_axes=(truth.semi_axes[0] + 2, truth.semi_axes[1] + 2))
    assert margin.contains(xy0).all() and margin.contains(xy1).all()     # none in the border's texture
    for im in doc.project.images:                                        # the fields shown in the View field tab
        assert im.view_field is not None
        assert np.hypot(*np.subtract(im.view_field.center, truth.center)) < 2.0
        assert abs(im.view_field.semi_axes[0] - truth.semi_axes[0]) < 2.0
    assert "view field detected for view_0.jpg and view_1.jpg" in w.statusBar().currentMessage()
    w.undo_stack.undo()                                                  # one step: matches and fields
    assert len(doc.project.points) == 0
    assert all(im.view_field is None for im in doc.project.images)


def test_the_view_field_row_names_the_images_of_the_pair_as_the_pair_view_does(qtbot, tmp_path):
    """The walkthrough's header names the pair 2–3 but its View field row said "image 1" and "image 2" whatever the
    pair: a user comparing the fields with the View field tab looked at the wrong images. Both name the files."""
    folder = tmp_path / "walk"
    shutil.copytree(WALK_DIR, folder)
    w = open_window(qtbot, folder)
    wt = w.walkthrough
    w.editing.pair_view.set_pair(2, 3)
    assert "view_2.jpg – view_3.jpg" in wt.panel.pair_label.text()
    wt.panel.step_list.setCurrentRow(0)
    qtbot.mouseClick(wt.panel.run_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan and not w.jobs.busy, timeout=60000)
    text = wt.panel.details.text()
    assert "view_2.jpg: centre" in text and "view_3.jpg: centre" in text and "view_1.jpg: centre" not in text, text


def test_the_residual_columns_title_is_shown_whole(qtbot, tmp_path):
    """After the walkthrough the table's last column is titled "residual px (Calibration on the guided matches)";
    it read "ration on the", cut at both ends, in a column of a tenth of the table's width."""
    w = open_window(qtbot, sample_copy(tmp_path))
    table = w.editing.table
    title = "residual px (Calibration on the guided matches)"
    table.set_residual_source(title, "the residual of that step's calibration")
    qtbot.wait(50)
    bar = table.horizontalHeader()
    column = table.model().RESIDUAL
    assert table.model().headerData(column, Qt.Orientation.Horizontal) == title
    assert bar.sectionSize(column) >= bar.fontMetrics().horizontalAdvance(title) + 8


def test_the_walkthroughs_camera_chooser_shows_the_whole_family_name(qtbot, tmp_path):
    """On the Kaidan mirror pair the chooser beside "images 0–1, 754 matches" read "paracatadiop": the pair's text
    took the row's width from the camera's name."""
    w = open_window(qtbot, sample_copy(tmp_path), size=(1400, 900))
    panel = w.walkthrough.panel
    panel.family_combo.setCurrentText("paracatadioptric")      # as a user picks it
    panel.set_pair_text("images 0–1, 754 matches")
    w.resizeDocks([w.walkthrough.dock], [310], Qt.Orientation.Horizontal)   # the dock's width in the app at 1600 px
    qtbot.wait(50)
    combo, label = panel.family_combo, panel.pair_label
    assert combo.currentText() == "paracatadioptric"
    assert combo.width() >= combo.fontMetrics().horizontalAdvance("paracatadioptric") + 20
    assert label.width() >= label.fontMetrics().horizontalAdvance(label.text())


def test_undoing_an_edit_gives_back_the_walkthroughs_results(qtbot, tmp_path):
    """A point dragged by mistake in the pair view and put back with Ctrl+Z left every step "stale": on the
    fisheye2 project that was minutes of Run all to redo for a project just as it was. Now the steps are as fresh
    as before the edit, and the next step runs without rerunning them."""
    w = open_window(qtbot, sample_copy(tmp_path))
    wt, pv = w.walkthrough, w.editing.pair_view
    w.editing.tabs.setCurrentWidget(pv)
    wt.panel.step_list.setCurrentRow(1)                                  # View field and Matching
    qtbot.mouseClick(wt.panel.run_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan and not w.jobs.busy, timeout=60000)
    assert wt.statuses()[:2] == ["done", "done"]
    start = w.project.points.observation(7, 0)
    drag(qtbot, pv.views[0], start, start + np.array([25.0, -15.0]))
    assert wt.statuses()[:2] == ["done", "stale"]                        # the matches changed: Matching is stale
    w.undo_stack.undo()
    assert wt.statuses()[:2] == ["done", "done"]
    assert wt.walk.plan_to(2) == [2]                                     # the next step alone, on the same matches
    pv.set_pair(1, 0)                                                    # another pair shown, then this one again
    assert wt.statuses()[:2] == ["stale", "stale"]
    pv.set_pair(0, 1)
    assert wt.statuses()[:2] == ["done", "done"]


def mirror_project(folder):
    """The room sample at half size with the camera's dark reflection drawn in the centre of both images (as a
    mirror camera shows it), saved with camera type "auto" and no walkthrough run (its family unknown)."""
    _half_size_sample(folder)
    project = load_project(folder)
    vf = project.images[0].view_field
    for k in range(2):
        img = cv2.imread(str(project.image_path(k)))
        cv2.circle(img, (round(vf.center[0]), round(vf.center[1])), round(0.3 * vf.semi_axes[0]), (8, 8, 8), -1)
        cv2.imwrite(str(project.image_path(k)), img)
    save_project(replace(project, camera_type="auto"), folder)
    return folder


def test_a_reopened_mirror_project_starts_the_walkthrough_on_the_mirror(qtbot, tmp_path):
    """File > New project on the Kaidan mirror pair chose "paracatadioptric" from the camera's dark reflection; the
    project closed before any step ran and opened again started on "fisheye", and Run all calibrated the mirror as
    a fish-eye. Opening a project whose family nothing records now looks at its images as New project does."""
    folder = mirror_project(tmp_path / "mirror")
    w = open_window(qtbot)
    assert w.open_project(folder)
    qtbot.waitUntil(lambda: w.walkthrough.walk.family == "paracatadioptric", timeout=30000)
    assert w.walkthrough.panel.family_combo.currentText() == "paracatadioptric"
    assert "Walkthrough camera: paracatadioptric" in w.statusBar().currentMessage()


def test_the_match_of_a_clicked_point_can_be_placed_among_dense_markers(qtbot, tmp_path):
    """On the reconstructed fisheye2 project (1492 tracks) a point clicked in the left image could not get its match
    in the right one: nearly every click there landed within a marker's reach and selected that marker instead.
    While a point waits for its match, the click in the other view is the match."""
    w = open_window(qtbot, sample_copy(tmp_path))
    pv, doc = w.editing.pair_view, w.document
    w.editing.tabs.setCurrentWidget(pv)
    qtbot.wait(20)
    pv.mode_actions["points"].trigger()
    left, right = pv.views
    n = doc.project.points.n_tracks
    click(qtbot, left, *empty_spot(left, doc.project, 0, (300, 700)))
    near = doc.project.points.observation(7, 1) + 3.0 / right.zoom        # 3 screen px off an existing marker
    at = click(qtbot, right, *near)
    assert doc.project.points.n_tracks == n + 1 and 7 not in pv.selected_points
    tid = int(doc.project.points.track_ids.max())
    np.testing.assert_allclose(doc.project.points.observation(tid, 1), at, atol=1.0 / right.zoom)
    click(qtbot, right, *doc.project.points.observation(7, 1))            # nothing waits: a press selects again
    assert pv.selected_points == {7} and doc.project.points.n_tracks == n + 1
