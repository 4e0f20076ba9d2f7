"""A new user's folder (session 13's trial): a text file named .jpg is left out of a project made from a folder,
named, instead of refusing the folder; an image of another size is taken (tests/gui/test_reliability_app.py: images
of different sizes make a project) but not silently: the status bar names it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from PySide6.QtWidgets import QFileDialog, QMessageBox

from app.actions_file import screen_images
from tests.gui.editing_helpers import open_window

pytestmark = pytest.mark.gui


def _folder(tmp_path):
    src = tmp_path / "photos"
    src.mkdir()
    rng = np.random.default_rng(0)
    for k in range(3):
        cv2.imwrite(str(src / f"a{k}.png"), rng.integers(0, 255, (60, 80, 3), np.uint8))
    cv2.imwrite(str(src / "b.png"), rng.integers(0, 255, (64, 80, 3), np.uint8))
    (src / "notes.jpg").write_text("not an image")
    return src


def test_screening_names_each_file_left_out(tmp_path):
    src = _folder(tmp_path)
    usable, left_out = screen_images(sorted(src.iterdir()))
    assert [p.name for p in usable] == ["a0.png", "a1.png", "a2.png", "b.png"]
    assert len(left_out) == 1 and "notes.jpg" in left_out[0]


def test_new_project_from_folder_leaves_out_the_odd_files(qtbot, tmp_path, monkeypatch):
    src = _folder(tmp_path)
    asked = []
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", lambda *a, **k: str(src))
    monkeypatch.setattr(QMessageBox, "warning", lambda *a, **k: asked.append(a[2]) or QMessageBox.StandardButton.Ok)
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)
    w = open_window(qtbot)
    monkeypatch.setattr(w.file_features, "ask_project_folder", lambda: str(tmp_path / "P"))
    assert w.file_features.new_project_from_folder_dialog()
    assert len(asked) == 1 and "notes.jpg" in asked[0] and "b.png" not in asked[0]
    assert len(w.document.project.images) == 4
    message = w.statusBar().currentMessage()
    assert "b.png is 80 x 64 px" in message and "the other 3 80 x 60 px" in message


def test_opening_a_folder_of_photographs_says_how_to_make_a_project(qtbot, tmp_path, monkeypatch):
    src = _folder(tmp_path)
    shown = []
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)
    w = open_window(qtbot)
    monkeypatch.setattr(w, "show_error", lambda title, text: shown.append((title, text)))
    assert not w.open_project(src)
    assert len(shown) == 1 and "is not a project" in shown[0][1] and "New project from folder" in shown[0][1]


def test_the_note_on_an_image_of_another_size_outlasts_the_camera_familys_message(qtbot, tmp_path, monkeypatch):
    """A folder of the fisheye2 camera with one image of the fisheye190 camera (752 x 480 among 748 x 480): the
    status bar named the odd image for a second, then the walkthrough's camera-family message replaced it and the
    user never read it. The family's message now carries the note."""
    from tests.gui.editing_helpers import SAMPLE

    src = tmp_path / "photos"
    src.mkdir()
    view = cv2.imread(str(SAMPLE / "images" / "view_0.jpg"))                 # a lens's circle: a family to find
    small = cv2.resize(view, (400, 400), interpolation=cv2.INTER_AREA)
    for k in range(3):
        cv2.imwrite(str(src / f"a{k}.jpg"), small)
    cv2.imwrite(str(src / "b.jpg"), cv2.copyMakeBorder(small, 0, 0, 2, 2, cv2.BORDER_CONSTANT))
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", lambda *a, **k: str(src))
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)
    w = open_window(qtbot)
    monkeypatch.setattr(w.file_features, "ask_project_folder", lambda: str(tmp_path / "P"))
    assert w.file_features.new_project_from_folder_dialog()
    qtbot.waitUntil(lambda: "Walkthrough camera" in w.statusBar().currentMessage(), timeout=30000)
    message = w.statusBar().currentMessage()
    assert "b.jpg is 404 x 400 px" in message and "the other 3 400 x 400 px" in message, message
