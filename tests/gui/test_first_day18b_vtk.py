"""The 3D pane's defects a first day on the real mirror sets left (session 18b; needs a real X display: run under
xvfb-run -a -s "-screen 0 1920x1080x24"). Each test fails on the code of commit f1a2ae4 and passes after."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from app.document import Document
from app.main_window import MainWindow
from core.io.project import load_project, save_project
from core.scene.project import StepResult
from tests.gui.scene_samples import room_project
from widgets.scene_view import CAMERA_COLOR, SceneView

pytestmark = pytest.mark.vtk


def _window(qtbot, project):
    window = MainWindow(Document(project), show_3d=True)
    qtbot.addWidget(window, before_close_func=lambda win: win.undo_stack.setClean())
    window.resize(1600, 900)
    window.show()
    qtbot.waitExposed(window)
    return window


def test_the_empty_3d_pane_says_what_fills_it(qtbot, tmp_path):
    """Before any reconstruction the pane showed big world axes and nothing else; now it names the walkthrough's
    run that fills it, and the hint goes once there is a reconstruction."""
    folder = tmp_path / "room3d"
    save_project(room_project(folder))
    project = load_project(folder)
    window = _window(qtbot, replace(project, reconstruction=None))
    hint = window.scene_view.findChild(type(window.scene_view.count_label), "scene_note")
    assert hint is not None and hint.isVisible(), "no hint in the empty 3D pane"
    assert "Run all" in hint.text() and "Triangulation" in hint.text() and "Multi-view" in hint.text()
    assert hint.visibleRegion().boundingRect().height() >= hint.fontMetrics().height()   # on screen, not clipped
    window.document.set_project(project, "reconstruction")      # what a walkthrough row that triangulates does
    qtbot.wait(50)
    assert window.scene_view.actors.get("cameras") is not None and not hint.isVisible()
    window.close()


def _orange_pixels(img: np.ndarray) -> int:
    r, g, b = img[..., 0].astype(int), img[..., 1].astype(int), img[..., 2].astype(int)
    return int(np.sum((r > 200) & (g > 120) & (g < 200) & (b < 60)))


def test_the_cameras_stay_visible_among_many_3d_lines(qtbot, tmp_path):
    """On line-heavy real scenes the segments hid the cameras: three frusta in a cage of 400 segments around them
    kept 17 % of their pixels (f1a2ae4); they are drawn in front of the lines now."""
    rec = room_project(tmp_path / "room").reconstruction
    rng = np.random.default_rng(5)
    starts = rng.uniform(-1, 1, (400, 3)) * np.array([1.0, 0.4, 0.6])     # the cameras are at x = -0.6, 0, 0.6
    directions = rng.normal(size=(400, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    ends = starts + rng.uniform(0.3, 1.2, (400, 1)) * directions
    rec = replace(rec, lines3d=np.hstack([starts, ends]), line_track_ids=np.arange(400))
    view = SceneView()
    qtbot.addWidget(view)
    view.resize(700, 600)
    view.show()
    qtbot.waitExposed(view)
    view.show_reconstruction(rec)
    qtbot.wait(50)
    with_lines = _orange_pixels(view.plotter.screenshot(return_img=True))
    view.set_kind_visible("lines", False)
    without_lines = _orange_pixels(view.plotter.screenshot(return_img=True))
    assert CAMERA_COLOR == "orange" and without_lines > 300               # the frusta are drawn at all
    assert with_lines >= 0.9 * without_lines, (with_lines, without_lines)
    view.close()


def test_the_3d_pane_names_the_pair_the_model_started_from(qtbot, tmp_path):
    """After the Multi-view row the Pair tab stayed on the walkthrough's pair while the model started from another
    one, and nothing said so; the pane now names the initial pair and its link shows it in the Pair tab."""
    folder = tmp_path / "room3d"
    save_project(room_project(folder))
    multi_view = StepResult(key="multi_view", title="Multi-view with densification (all images)", status="done",
                            message="3 views", numbers={"initial_image_i": 1, "initial_image_j": 2})
    window = _window(qtbot, replace(load_project(folder), walkthrough=(multi_view,)))
    pair_view, note = window.editing.pair_view, window.scene_view.note_label
    pair_view.set_pair(0, 1)
    assert note.isVisible() and "started from the pair view1.png–view2.png" in note.text(), note.text()
    assert "the Pair tab shows view0.png–view1.png" in note.text()
    href = re.search(r"href='([^']+)'", note.text()).group(1)
    note.linkActivated.emit(href)                                          # what a click on the link does
    assert tuple(pair_view.pair) == (1, 2) and window.editing.tabs.currentWidget() is pair_view
    assert "started from the pair view1.png–view2.png" in note.text() and "href" not in note.text()
    window.close()


def test_the_3d_pane_says_a_failed_model_is_not_a_reconstruction(qtbot, tmp_path):
    """kaidan's static pair: the 3D pane showed the failed rows' points and cameras without a word."""
    folder = tmp_path / "room3d"
    save_project(room_project(folder))
    static = StepResult(key="zero", title="Zero-parameter (equi-angular, 8-point)", status="done", verdict="failed",
                        verdict_reasons=("these images cannot calibrate this camera: it did not move (78 % of the "
                                         "inliers stayed within 2 px between the images)",))
    window = _window(qtbot, replace(load_project(folder), walkthrough=(static,)))
    note = window.scene_view.note_label
    assert note.isVisible() and "Not a reconstruction" in note.text() and "it did not move" in note.text()
    window.document.set_project(replace(window.document.project, walkthrough=()), "log")
    assert not note.isVisible()                     # without the failure: no note (and no pair note: no multi-view)
    window.close()
