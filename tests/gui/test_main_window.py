"""The main window without the 3D pane (offscreen): title, thumbnails, view field, open/save, close."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PySide6.QtGui import QUndoCommand
from PySide6.QtWidgets import QMessageBox

from app.document import Document
from app.main_window import MainWindow, sample_projects
from core.io.project import load_project, save_project
from tests.core.project_samples import full_project, test_model  # noqa: F401

pytestmark = pytest.mark.gui


@pytest.fixture
def project_dir(tmp_path, test_model):
    folder = tmp_path / "room"
    save_project(full_project(folder))
    return folder


@pytest.fixture
def errors(monkeypatch):
    """Message boxes recorded instead of shown."""
    shown = []
    monkeypatch.setattr(QMessageBox, "critical",
                        lambda parent, title, text, *a: shown.append((title, text)))
    return shown


def make_window(qtbot, document, **kw):
    w = MainWindow(document, show_3d=False, **kw)
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    return w


def test_title_and_modified_mark(qtbot, project_dir):
    w = make_window(qtbot, Document(load_project(project_dir)))
    assert w.windowTitle() == "OmniSfM — room[*]" and not w.isWindowModified()
    w.undo_stack.push(QUndoCommand("an edit"))
    assert w.isWindowModified()
    w.undo_stack.undo()
    assert not w.isWindowModified()
    w.undo_stack.redo()
    w.save()
    assert not w.isWindowModified()  # saving marks the stack clean


def test_thumbnails_and_view_fields(qtbot, project_dir):
    project = load_project(project_dir)
    w = make_window(qtbot, Document(project))
    assert w.thumbnails.count() == 3
    assert [w.thumbnails.item(i).text() for i in range(3)] == ["a.png", "b.png", "c.png"]
    assert not w.thumbnails.item(0).icon().isNull()
    assert w.image_view.has_image and w.image_view.view_field == project.images[0].view_field
    rect = w.image_view.ellipse_item.rect()
    assert (rect.width() / 2, rect.height() / 2) == pytest.approx(project.images[0].view_field.semi_axes)
    w.thumbnails.setCurrentRow(1)  # no view field fitted yet
    assert w.image_view.has_image and w.image_view.ellipse_item is None
    w.thumbnails.setCurrentRow(2)
    assert w.image_view.ellipse_item.pos().x() == pytest.approx(32.0)


def test_open_error_shows_message_and_window_stays_usable(qtbot, project_dir, tmp_path, errors):
    w = make_window(qtbot, Document(load_project(project_dir)))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "project.json").write_text(json.dumps({"format_version": 8, "name": "x", "images": []}))
    assert w.open_project(bad) is False
    assert len(errors) == 1 and "project.json: format_version: 8 is newer" in errors[0][1]
    assert w.windowTitle() == "OmniSfM — room[*]" and w.thumbnails.count() == 3
    assert w.open_project(tmp_path / "missing") is False and "not found" in errors[1][1]
    assert w.open_project(project_dir) is True and w.thumbnails.count() == 3


def test_start_page_lists_sample_projects(qtbot, tmp_path, test_model, errors):
    samples = tmp_path / "samples"
    save_project(full_project(samples / "fisheye_b"))
    save_project(full_project(samples / "cata_a", seed=1))
    (samples / "notes").mkdir()
    w = make_window(qtbot, Document(), samples_dir=samples)
    assert w.windowTitle() == "OmniSfM[*]"
    assert w.stack.currentWidget() is w.start_page and not w.save_action.isEnabled()
    docks = [w.walkthrough.dock, w.editing.table_dock]
    assert all(d.isHidden() for d in docks)  # the start page stands alone: no empty walkthrough or table
    lst = w.start_page.samples
    assert [lst.item(i).text() for i in range(lst.count())] == ["cata_a", "fisheye_b"]
    assert [p.name for p in sample_projects(samples)] == ["cata_a", "fisheye_b"]
    assert not lst.item(0).icon().isNull()  # a picture of the first image
    lst.itemActivated.emit(lst.item(1))
    assert errors == []
    assert w.stack.currentWidget() is w.project_page and w.project.folder == (samples / "fisheye_b").resolve()
    assert w.windowTitle() == "OmniSfM — room[*]" and w.save_action.isEnabled()
    assert not any(d.isHidden() for d in docks)


def test_save_as_round_trip(qtbot, project_dir, tmp_path, errors):
    w = make_window(qtbot, Document(load_project(project_dir)))
    target = tmp_path / "copy"
    assert w.save_to(target) and errors == []
    copy = load_project(target)
    original = load_project(project_dir)
    assert copy.images == original.images and copy.calibration.to_dict() == original.calibration.to_dict()
    np.testing.assert_array_equal(copy.points.obs, original.points.obs)
    np.testing.assert_array_equal(copy.reconstruction.points3d, original.reconstruction.points3d)
    assert w.project.folder == target.resolve()


def test_save_error_is_shown(qtbot, project_dir, errors):
    w = make_window(qtbot, Document(load_project(project_dir)))
    (project_dir / "images" / "b.png").unlink()
    (project_dir / "images" / "b.png").mkdir()  # the image became a folder: cannot save
    assert w.save() is False and "images[1].path" in errors[0][1]


def test_close_disconnects_from_the_document(qtbot, project_dir):
    doc = Document(load_project(project_dir))
    w = make_window(qtbot, doc)
    assert all(len(e) >= 1 for e in doc.events)
    w.close()
    assert all(len(e) == 0 for e in doc.events)


def test_close_with_unsaved_changes_asks(qtbot, project_dir, monkeypatch):
    w = make_window(qtbot, Document(load_project(project_dir)))
    w.undo_stack.push(QUndoCommand("an edit"))
    monkeypatch.setattr(QMessageBox, "question", lambda *a: QMessageBox.StandardButton.Cancel)
    assert w.close() is False and w.isVisible()
    monkeypatch.setattr(QMessageBox, "question", lambda *a: QMessageBox.StandardButton.Discard)
    assert w.close() is True


def test_menus(qtbot, monkeypatch):
    w = make_window(qtbot, Document())
    menus = {m.title().replace("&", ""): [a.text().replace("&", "") for a in m.actions() if a.text()]
             for m in (a.menu() for a in w.menuBar().actions())}
    assert menus["File"] == ["New project...", "New project from folder...", "New project from video...",
                             "New project of a camera rig...", "Calibrate the camera rig", "Open project...", "Save",
                             "Save as...", "Import matches...", "Recent projects", "Sample projects", "Export", "Quit"]
    assert menus["Help"] == ["Documentation", "Keyboard shortcuts", "About"]
    shown = []
    monkeypatch.setattr(QMessageBox, "about", lambda parent, title, text: shown.append(text))
    w.about_action.trigger()
    assert "0.1.0" in shown[0] and "Pajdla" in shown[0]
