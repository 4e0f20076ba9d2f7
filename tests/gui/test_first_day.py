"""The defects a new user met on a first day (issue 19), outside the walkthrough and the 3D pane (offscreen):
each test fails on the code before the fix (commit b324a92) and passes after."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QApplication, QFileDialog, QLineEdit, QTableWidget

from app import edits
from app.actions_file import RECENT_KEY
from core.io.project import load_project, save_project
from tests.gui.editing_helpers import SAMPLE, open_window, sample_copy
from tests.gui.test_guided_matching import _true_camera

pytestmark = pytest.mark.gui


# ---- the pair selectors -------------------------------------------------------------------------------
def test_pair_selectors_tell_images_with_a_common_prefix_apart(qtbot, tmp_path):
    """Two images named Fisheye2_13.jpg and Fisheye2_14.jpg: in a narrow selector both used to read
    "Fisheye2…" (the right end cut); the drawn selectors now differ, and the tooltips give the full names."""
    folder = sample_copy(tmp_path)
    project = load_project(folder)
    renamed = []
    for k, name in enumerate(("Fisheye2_13_a_long_descriptive_name.jpg", "Fisheye2_14_a_long_descriptive_name.jpg")):
        shutil.copy(folder / project.images[k].path, folder / "images" / name)
        renamed.append(replace(project.images[k], path=f"images/{name}"))
    save_project(replace(project, images=renamed), folder)
    w = open_window(qtbot, folder)
    pv = w.editing.pair_view
    for combo in (pv.combo_i, pv.combo_j):
        combo.setFixedWidth(150)
    qtbot.wait(50)
    shot_i, shot_j = pv.combo_i.grab().toImage(), pv.combo_j.grab().toImage()
    assert shot_i != shot_j  # what the user sees differs
    for k, combo in enumerate((pv.combo_i, pv.combo_j)):
        assert f"Fisheye2_1{3 + k}_a_long_descriptive_name.jpg" in combo.toolTip()
        assert combo.itemData(k, 3) == f"Fisheye2_1{3 + k}_a_long_descriptive_name.jpg"  # ToolTipRole
        shown = combo.displayed_text()
        assert f"1{3 + k}_" in shown and combo.fontMetrics().horizontalAdvance(shown) <= combo.width()


# ---- status texts ---------------------------------------------------------------------------------------
def _slow_job(reporter, steps: int = 5):
    for k in range(steps):
        reporter.update(k / steps, f"refining equiangular on {60 + k} inliers")
    return steps


def test_a_jobs_progress_text_ends_with_the_job_and_fits_its_bar(qtbot, tmp_path):
    w = open_window(qtbot, sample_copy(tmp_path))
    name = "Matching images 0 and 1 with a very long descriptive job name"
    values = []
    w.jobs.progress.connect(lambda f, m: values.append(w.progress.value()))
    with qtbot.waitSignal(w.jobs.idle, timeout=10000):
        w.jobs.start(_slow_job, name=name)
        bar = w.progress
        assert bar.fontMetrics().horizontalAdvance(bar.text()) <= bar.width()  # the text fits its bar
        assert name in bar.toolTip()
    assert values == sorted(values)
    assert "refining equiangular" not in w.statusBar().currentMessage()  # gone with its job
    assert not w.progress.isVisible()


def test_a_detection_report_goes_after_a_manual_edit(qtbot, tmp_path):
    w = open_window(qtbot, sample_copy(tmp_path))
    editor = w.editing.viewfield_editor
    w.editing.tabs.setCurrentWidget(editor)
    with qtbot.waitSignal(w.jobs.idle, timeout=60000):
        editor.detect_action.trigger()
    qtbot.waitUntil(lambda: "confidence" in editor.message.text(), timeout=5000)
    spin = editor.fields["cx"]
    spin.setValue(spin.value() + 3.0)
    spin.editingFinished.emit()
    assert w.project.images[0].view_field.center[0] == pytest.approx(spin.value())
    assert "confidence" not in editor.message.text()


def test_a_new_projects_view_field_fields_show_no_numbers_of_another_image(qtbot, tmp_path, monkeypatch):
    """Open the sample (its view field: centre 511.5, ...), then make a new project of images without a view
    field: the greyed fields are empty, not the sample's numbers."""
    w = open_window(qtbot, sample_copy(tmp_path))
    editor = w.editing.viewfield_editor
    old = w.project.images[0].view_field
    assert f"{old.center[0]:.2f}" in editor.fields["cx"].text()
    src = [SAMPLE / "images" / "view_0.jpg", SAMPLE / "images" / "view_1.jpg"]
    assert w.file_features.new_project(tmp_path / "fresh", src)
    assert w.project.images[0].view_field is None
    for key in ("cx", "cy", "a", "b", "r_max"):
        assert not editor.fields[key].isEnabled() and editor.fields[key].text().strip() == "", key


# ---- guided matching ----------------------------------------------------------------------------------
def test_guided_matching_keeps_the_inlier_colours_and_its_result_message(qtbot, tmp_path, monkeypatch):
    folder = sample_copy(tmp_path)
    project = load_project(folder)
    n_obs = len(project.points.obs)
    inlier = (project.points.track_column % 3 != 0)  # every third track an outlier, in both images
    save_project(replace(project, calibration=_true_camera(), point_inlier=inlier), folder)
    w = open_window(qtbot, folder)
    pv = w.editing.pair_view
    before = edits.pair_rows(w.project, 0, 1)
    assert before.inlier is not None and (~before.inlier).any()
    rng = np.random.default_rng(1)
    found = np.column_stack([rng.uniform(300, 700, (40, 2)), rng.uniform(300, 700, (40, 2))])
    monkeypatch.setattr(edits, "guided_match", lambda *a, reporter, pose=None: found)
    with qtbot.waitSignal(w.jobs.finished, timeout=10000):
        pv.guided_action.trigger()
    after = edits.pair_rows(w.project, 0, 1)
    old = np.isin(after.ids, before.ids)
    assert after.inlier is not None  # the colours are not wiped
    np.testing.assert_array_equal(after.inlier[old], before.inlier)
    assert after.inlier[~old].all() and (~old).sum() > 0  # the guided matches are inliers of the calibration
    assert len(w.project.point_inlier) == len(w.project.points.obs) > n_obs
    assert f"{int(after.inlier.sum())} inliers" in pv.status.text()
    w.statusBar().clearMessage()  # what hovering over a toolbar button does to the status bar
    assert "Guided matching added" in pv.result_label.text()
    pv.combo_j.setCurrentIndex(0)  # another pair: the message was about the old one
    assert pv.result_label.text() == ""


# ---- getting started ------------------------------------------------------------------------------------
def test_the_start_page_offers_new_project_and_the_recent_projects(qtbot, tmp_path, monkeypatch):
    a = sample_copy(tmp_path, "alpha")
    w = open_window(qtbot, a)
    w.document.replace(None)
    page = w.start_page
    assert w.stack.currentWidget() is page
    recent = [page.recent.item(k).text() for k in range(page.recent.count())]
    assert page.recent.isVisibleTo(page) and recent and "alpha" in recent[0]
    page.recent.itemActivated.emit(page.recent.item(0))
    assert w.project is not None and w.project.folder == a.resolve()
    w.document.replace(None)
    asked = []
    monkeypatch.setattr(QFileDialog, "getOpenFileNames", lambda *a, **k: (asked.append("images"), ([], ""))[1])
    page.new_button.click()
    assert asked == ["images"]
    assert w.settings.value(RECENT_KEY)


def test_a_new_projects_folder_can_be_typed(qtbot, tmp_path, monkeypatch):
    """In the folder dialog the user types a path that does not exist yet: it is created with the project
    (Qt's folder dialog used to answer "Directory not found")."""
    w = open_window(qtbot)
    src = [SAMPLE / "images" / "view_0.jpg", SAMPLE / "images" / "view_1.jpg"]
    monkeypatch.setattr(QFileDialog, "getOpenFileNames", lambda *a, **k: ([str(p) for p in src], ""))
    target = tmp_path / "projects" / "typed"
    outcome = []

    def type_the_path():
        dialogs = [d for d in QApplication.topLevelWidgets() if isinstance(d, QFileDialog) and d.isVisible()]
        if not dialogs:
            QTimer.singleShot(50, type_the_path)
            return
        dialog = dialogs[0]
        edit = dialog.findChild(QLineEdit, "fileNameEdit")
        edit.setText(str(target))
        dialog.accept()
        outcome.append(dialog.result())
        if dialog.isVisible():  # refused: do not leave the test waiting on it
            QTimer.singleShot(200, lambda: [b.close() for b in QApplication.topLevelWidgets()
                                            if b.isVisible() and b is not w])
            QTimer.singleShot(400, dialog.reject)

    QTimer.singleShot(50, type_the_path)
    assert w.file_features.new_project_dialog()
    assert w.project.folder == target.resolve() and (target / "project.json").is_file()


def test_imported_images_are_in_natural_order(qtbot, tmp_path, monkeypatch):
    src = tmp_path / "photos"
    src.mkdir()
    for k in (13, 14, 15, 6):  # what a file dialog returns: text order
        shutil.copy(SAMPLE / "images" / "view_0.jpg", src / f"Fisheye2_{k}.jpg")
    w = open_window(qtbot)
    monkeypatch.setattr(QFileDialog, "getOpenFileNames",
                        lambda *a, **k: ([str(src / f"Fisheye2_{k}.jpg") for k in (13, 14, 15, 6)], ""))
    monkeypatch.setattr(type(w.file_features), "ask_project_folder", lambda self: str(tmp_path / "new"))
    assert w.file_features.new_project_dialog()
    assert [im.path.split("/")[-1] for im in w.project.images] == [f"Fisheye2_{k}.jpg" for k in (6, 13, 14, 15)]


def test_help_has_the_documentation_and_the_shortcuts(qtbot, monkeypatch):
    from PySide6.QtGui import QDesktopServices

    w = open_window(qtbot)
    opened = []
    monkeypatch.setattr(QDesktopServices, "openUrl", lambda url: opened.append(url.toLocalFile()) or True)
    docs = w.docs_menu.actions()
    assert [a.text() for a in docs][0].startswith("README") and len(docs) >= 5
    for action in docs:
        action.trigger()
    assert opened[0].endswith("README.md") and all(p.endswith(".md") for p in opened)
    assert any(p.endswith("docs/matching.md") for p in opened)
    rows = dict(w.shortcut_rows())
    assert rows["Save"] == "Ctrl+S" and rows["Undo"] == "Ctrl+Z" and rows["Open project"] == "Ctrl+O"
    assert rows["Add points"] == "P" and rows["Delete selected"] == "Del"
    w.shortcuts_action.trigger()
    table = w.shortcuts_dialog.findChild(QTableWidget, "shortcuts")
    assert table.rowCount() == len(rows) and w.shortcuts_dialog.isVisible()
    w.shortcuts_dialog.reject()


def test_editing_actions_wait_for_a_project(qtbot, tmp_path):
    w = open_window(qtbot)
    pv, vfe = w.editing.pair_view, w.editing.viewfield_editor
    actions = [pv.mode_actions["select"], pv.mode_actions["points"], pv.mode_actions["lines"], vfe.collect_action]
    assert not any(a.isEnabled() for a in actions)
    assert w.open_project(sample_copy(tmp_path))
    assert all(a.isEnabled() for a in actions)


# ---- the pair's images ----------------------------------------------------------------------------------
def test_the_pair_images_stack_in_a_tall_pane_and_sit_side_by_side_in_a_wide_one(qtbot, shared_data):
    """Two 748 x 480 fisheye2 photographs in a pane as tall as it is wide (the pair column beside the 3D pane at
    1920x1080) used to be drawn side by side at under half their size; one above the other they are drawn larger.
    A wide pane keeps them side by side."""
    from widgets.pair_view import PairView

    paths = [shared_data / "omni" / "ocamcalib_fisheye2" / f"Fisheye2_{k}.jpg" for k in (6, 13)]
    pv = PairView()
    qtbot.addWidget(pv)
    pv.set_images(paths, [p.name for p in paths])
    for size, above in (((720, 760), True), ((1400, 520), False), ((720, 760), True)):
        pv.resize(*size)
        pv.show()
        qtbot.waitExposed(pv)
        qtbot.wait(50)
        v0, v1 = (v.mapTo(pv, v.rect().topLeft()) for v in pv.views)
        assert (v1.y() > v0.y() and v1.x() == v0.x()) if above else (v1.x() > v0.x() and v1.y() == v0.y()), size
        area = pv.splitter.size()
        # each image drawn as large as its half of the pane allows, within the handle's few pixels
        best = max(min(area.width() / (2 * 748), area.height() / 480), min(area.width() / 748, area.height() / 960))
        for view in pv.views:
            assert view.zoom == pytest.approx(best, rel=0.04), (size, view.zoom, best)
