"""A new user's folder (session 13's trial): a text file named .jpg and an image of another camera's size are
left out of a project made from a folder, each named, instead of refusing the folder or taking the odd image in
silently; a project made from chosen files refuses images of two sizes, naming both."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from PySide6.QtWidgets import QFileDialog, QMessageBox

from app.actions_file import create_project, screen_images
from core.io.project import ProjectError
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
    assert [p.name for p in usable] == ["a0.png", "a1.png", "a2.png"]
    assert len(left_out) == 2
    assert any("notes.jpg" in s for s in left_out)
    assert any(s.startswith("b.png: 80 x 64 px") and "80 x 60 px" in s for s in left_out)


def test_chosen_images_of_two_sizes_are_refused_naming_them(tmp_path):
    src = _folder(tmp_path)
    with pytest.raises(ProjectError, match=r"b.png: 80 x 64 px, but a0.png is 80 x 60 px"):
        create_project(tmp_path / "P", [src / "a0.png", src / "a1.png", src / "b.png"])
    assert not (tmp_path / "P").exists() or list((tmp_path / "P").iterdir()) == []


def test_new_project_from_folder_leaves_out_the_odd_files(qtbot, tmp_path, monkeypatch):
    src = _folder(tmp_path)
    asked = []
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", lambda *a, **k: str(src))
    monkeypatch.setattr(QMessageBox, "warning", lambda *a, **k: asked.append(a[2]) or QMessageBox.StandardButton.Ok)
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)
    w = open_window(qtbot)
    monkeypatch.setattr(w.file_features, "ask_project_folder", lambda: str(tmp_path / "P"))
    assert w.file_features.new_project_from_folder_dialog()
    assert len(asked) == 1 and "notes.jpg" in asked[0] and "b.png" in asked[0]
    assert len(w.document.project.images) == 3


def test_opening_a_folder_of_photographs_says_how_to_make_a_project(qtbot, tmp_path, monkeypatch):
    src = _folder(tmp_path)
    shown = []
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)
    w = open_window(qtbot)
    monkeypatch.setattr(w, "show_error", lambda title, text: shown.append((title, text)))
    assert not w.open_project(src)
    assert len(shown) == 1 and "is not a project" in shown[0][1] and "New project from folder" in shown[0][1]
