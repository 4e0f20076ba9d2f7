"""Project files in the desktop app: new project, recent and sample projects, the unsaved-changes
prompt, autosave and recovery, and screenshots of the editors."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QSettings
from PySide6.QtWidgets import QFileDialog, QMessageBox

from app import recovery
from app.actions_file import AUTOSAVE_KEY, RECENT_KEY
from core.io.project import load_project
from tests.conftest import screenshot_folder
from tests.gui.editing_helpers import SAMPLE, click, open_window, sample_copy

pytestmark = pytest.mark.gui
SCREENSHOTS = screenshot_folder()


@pytest.fixture
def settings(tmp_path):
    return QSettings(str(tmp_path / "prefs.ini"), QSettings.Format.IniFormat)


def _menu_texts(menu):
    menu.aboutToShow.emit()
    return [a.text() for a in menu.actions() if a.text()]


def _edit(w):
    """One undoable edit (what a drag of track 0 in image 0 pushes); returns the new position."""
    from app import edits
    from app.commands_undo import push_edit

    xy = w.project.points.observation(0, 0) + [5.0, 0.0]
    push_edit(w.undo_stack, w.document, edits.move_point(w.project, 0, 0, xy), "points", "Move point 0")
    return xy


def test_new_project_copies_the_images(qtbot, tmp_path, settings, monkeypatch):
    w = open_window(qtbot, settings=settings)
    src = [SAMPLE / "images" / "view_0.jpg", SAMPLE / "images" / "view_1.jpg"]
    target = tmp_path / "new"
    target.mkdir()
    monkeypatch.setattr(QFileDialog, "getOpenFileNames", lambda *a, **k: ([str(p) for p in src], ""))
    monkeypatch.setattr(type(w.file_features), "ask_project_folder", lambda self: str(target))
    w.file_features.new_action.trigger()
    assert w.project is not None and w.project.folder == target.resolve()
    assert [im.path for im in w.project.images] == ["images/view_0.jpg", "images/view_1.jpg"]
    assert w.project.images[0].size == (1024, 1024)
    assert (target / "images" / "view_1.jpg").read_bytes() == src[1].read_bytes()
    assert load_project(target).name == "new" and w.windowTitle() == "OmniSfM — new[*]"
    assert w.thumbnails.count() == 2 and w.editing.pair_view.pair == (0, 1)
    errors = []
    monkeypatch.setattr(QMessageBox, "critical", lambda parent, title, text, *a: errors.append(text))
    w.file_features.new_action.trigger()  # the folder now holds a project: refused, stays open
    assert "already holds a project" in errors[0] and w.project.folder == target.resolve()


def test_recent_and_sample_projects(qtbot, tmp_path, settings):
    a, b = sample_copy(tmp_path, "a"), sample_copy(tmp_path, "b")
    w = open_window(qtbot, a, settings=settings)
    assert w.open_project(b)
    assert settings.value(RECENT_KEY)[:2] == [str(b.resolve()), str(a.resolve())]
    recent = w.file_features.recent_menu
    assert _menu_texts(recent)[:2] == ["b", "a"]
    next(act for act in recent.actions() if act.text() == "a").trigger()
    assert w.project.folder == a.resolve()
    # per user: a new window with the same settings lists them too, most recent first
    w2 = open_window(qtbot, settings=settings)
    assert _menu_texts(w2.file_features.recent_menu)[:2] == ["a", "b"]
    samples = _menu_texts(w.file_features.samples_menu)
    assert samples == ["fisheye190_room", "fisheye_room_walk", "paracatadioptric_room", "stereo_rig_room"]
    next(act for act in w.file_features.samples_menu.actions() if act.text() == "paracatadioptric_room").trigger()
    assert w.project.name == "paracatadioptric_room"


def test_unsaved_changes_prompt_on_open_and_close(qtbot, tmp_path, settings, monkeypatch):
    a, b = sample_copy(tmp_path, "a"), sample_copy(tmp_path, "b")
    w = open_window(qtbot, a, settings=settings)
    moved = _edit(w)
    assert w.isWindowModified() and w.windowTitle().endswith("[*]")
    asked = []

    def answer(button):
        def question(*args):
            asked.append(args[2])
            return button
        return question

    monkeypatch.setattr(QMessageBox, "question", answer(QMessageBox.StandardButton.Cancel))
    assert w.open_project(b) is False and w.project.folder == a.resolve() and w.isWindowModified()
    monkeypatch.setattr(QMessageBox, "question", answer(QMessageBox.StandardButton.Save))
    assert w.open_project(b) is True and w.project.folder == b.resolve()
    np.testing.assert_allclose(load_project(a).points.observation(0, 0), moved)  # saved first
    _edit(w)
    monkeypatch.setattr(QMessageBox, "question", answer(QMessageBox.StandardButton.Discard))
    assert w.close() is True
    assert len(asked) == 3 and all("Save the changes" in q for q in asked)
    np.testing.assert_allclose(load_project(b).points.observation(0, 0),
                               load_project(SAMPLE).points.observation(0, 0))  # discarded


def test_autosave_and_recovery(qtbot, tmp_path, settings, monkeypatch):
    folder = sample_copy(tmp_path)
    settings.setValue(AUTOSAVE_KEY, 2)
    w = open_window(qtbot, folder, settings=settings)
    assert w.file_features.timer.interval() == 2000 and w.file_features.timer.isActive()
    assert not w.file_features.autosave()  # nothing to save while unmodified
    pv = w.editing.pair_view
    w.editing.tabs.setCurrentWidget(pv)
    pv.mode_actions["lines"].trigger()
    ends = [(200.0, 850.0), (240.0, 860.0), (300.0, 870.0), (330.0, 880.0)]
    got = [click(qtbot, pv.views[k % 2], *ends[k]) for k in range(4)]
    moved = _edit(w)
    qtbot.waitUntil(lambda: (folder / ".autosave" / "project.json").is_file(), timeout=5000)
    assert recovery.recovery_is_newer(folder)
    # the app "crashes": the window goes away without saving or cleaning up
    w.undo_stack.setClean()
    w.file_features.timer.stop()
    w.file_features._folder = None
    w.document.project = None
    os.utime(folder / ".autosave" / "project.json", (time.time() + 5, time.time() + 5))
    monkeypatch.setattr(QMessageBox, "question", lambda *a: QMessageBox.StandardButton.Yes)
    w2 = open_window(qtbot, folder, settings=settings)
    assert w2.isWindowModified() and w2.undo_stack.undoText() == "Restore autosaved changes"
    np.testing.assert_allclose(w2.project.points.observation(0, 0), moved)
    np.testing.assert_allclose(w2.project.lines.observation(0, 0), np.r_[got[0], got[2]])
    assert w2.save() and not (folder / ".autosave").exists()
    np.testing.assert_allclose(load_project(folder).points.observation(0, 0), moved)
    # declining a restore removes the recovery copy, the saved project stays as it is
    _edit(w2)
    assert w2.file_features.autosave()
    w2.undo_stack.setClean()
    w2.file_features._folder = None
    os.utime(folder / ".autosave" / "project.json", (time.time() + 5, time.time() + 5))
    monkeypatch.setattr(QMessageBox, "question", lambda *a: QMessageBox.StandardButton.No)
    w3 = open_window(qtbot, folder, settings=settings)
    assert not w3.isWindowModified() and not (folder / ".autosave").exists()
    np.testing.assert_allclose(w3.project.points.observation(0, 0), moved)


def test_screenshots_of_the_editors(qtbot, tmp_path, settings):
    """Screenshots for the docs (docs/screenshots/); the pair view shows both kinds of marker."""
    from dataclasses import replace

    from core.io.project import save_project
    folder = sample_copy(tmp_path)
    project = load_project(folder)
    inlier = np.ones(len(project.points), bool)
    inlier[project.points.track_column % 7 == 0] = False
    save_project(replace(project, point_inlier=inlier))
    w = open_window(qtbot, folder, size=(1400, 900), settings=settings)
    pv = w.editing.pair_view
    w.editing.tabs.setCurrentWidget(pv)
    x, y = w.project.points.observation(14, 0)
    click(qtbot, pv.views[0], x, y)
    qtbot.wait(50)
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    shot = w.grab()
    assert shot.save(str(SCREENSHOTS / "pair_view.png"))
    w.editing.tabs.setCurrentWidget(w.editing.viewfield_editor)
    qtbot.wait(50)
    assert w.grab().save(str(SCREENSHOTS / "viewfield_editor.png"))
    assert shot.width() >= 1400 and (SCREENSHOTS / "viewfield_editor.png").stat().st_size > 10000
