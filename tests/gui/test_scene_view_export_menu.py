"""File > Export of the main window (offscreen, no VTK pane): dialogs, files, errors, status bar."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData
from PySide6.QtWidgets import QFileDialog, QMessageBox

from app.document import Document
from app.main_window import MainWindow
from core.io.project import load_project, save_project
from tests.core.export_samples import export_project
from tests.core.io.test_export import parse_colmap, parse_obj

pytestmark = pytest.mark.gui


@pytest.fixture
def errors(monkeypatch):
    shown = []
    monkeypatch.setattr(QMessageBox, "critical",
                        lambda parent, title, text, *a: shown.append((title, text)))
    return shown


@pytest.fixture
def answer(monkeypatch):
    """What the next file or folder dialog returns: ``answer["path"] = ...``."""
    chosen = {"path": ""}
    monkeypatch.setattr(QFileDialog, "getSaveFileName",
                        lambda *a, **k: (str(chosen["path"]), "filter"))
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", lambda *a, **k: str(chosen["path"]))
    return chosen


def make_window(qtbot, tmp_path, **project_kw):
    folder = tmp_path / "room"
    save_project(export_project(folder, n_points=50, **project_kw))
    w = MainWindow(Document(load_project(folder)), show_3d=False, samples_dir=tmp_path / "none")
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    return w


def menu_texts(menu):
    return [a.text().replace("&", "") for a in menu.actions() if not a.isSeparator()]


def test_export_menu_items_write_their_files(qtbot, tmp_path, answer, errors):
    w = make_window(qtbot, tmp_path)
    ex = w.export_actions
    assert menu_texts(ex.menu) == ["PLY point cloud...", "OBJ points and lines...", "COLMAP model...",
                                   "Calibration JSON...", "OpenCV fish-eye JSON...",
                                   "3D screenshot...", "PLY, OBJ: only the points the 3D view shows",
                                   "OBJ: with the camera frusta"]
    assert ex.menu.menuAction() in w.file_menu.actions()
    assert not ex.actions["screenshot"].isEnabled()  # no 3D pane in this window
    for key, target in (("ply", "c.ply"), ("obj", "c.obj"), ("colmap", "sparse"),
                        ("calibration", "cal.json"), ("opencv", "cv.json")):
        assert ex.actions[key].isEnabled()
        answer["path"] = tmp_path / target
        ex.actions[key].trigger()
        assert str(tmp_path / target) in w.statusBar().currentMessage()
    assert errors == []
    assert PlyData.read(str(tmp_path / "c.ply"))["vertex"].count == 53 + 2 * 4  # and the segments' end points
    assert len(parse_obj(tmp_path / "c.obj")[0]) == 50 + 8 + 5 * 3  # points, segments, three frusta
    assert len(parse_colmap(tmp_path / "sparse")[2]) == 50
    assert len(json.loads((tmp_path / "cal.json").read_text())["theta_of_r"]) == 64
    assert np.array(json.loads((tmp_path / "cv.json").read_text())["D"]).shape == (4,)


def test_cancelled_dialog_writes_nothing(qtbot, tmp_path, answer, errors):
    w = make_window(qtbot, tmp_path)
    answer["path"] = ""
    assert w.export_actions.export_dialog("ply") is False
    assert errors == [] and not list(tmp_path.glob("*.ply"))


def test_errors_go_to_a_message_box_and_touch_no_project_file(qtbot, tmp_path, answer, errors):
    w = make_window(qtbot, tmp_path)
    project_json = w.project.folder / "project.json"
    before = project_json.read_bytes()
    answer["path"] = project_json
    w.export_actions.actions["obj"].trigger()
    assert len(errors) == 1 and "refusing to overwrite" in errors[0][1]
    assert project_json.read_bytes() == before
    answer["path"] = tmp_path / "missing" / "x.ply"
    w.export_actions.actions["ply"].trigger()
    assert len(errors) == 2 and "does not exist" in errors[1][1]


def test_items_follow_what_the_project_has(qtbot, tmp_path, errors):
    w = make_window(qtbot, tmp_path)
    p = w.project
    bare = type(p)(p.name, p.images, p.fov_deg, p.camera_type, None, p.points, folder=p.folder)
    w.document.replace(bare)
    ex = w.export_actions
    assert not any(ex.actions[k].isEnabled() for k in ("ply", "obj", "colmap", "calibration",
                                                         "opencv"))
    assert ex.export_to("ply", tmp_path / "a.ply") is False
    assert "no reconstruction" in errors[0][1] and not (tmp_path / "a.ply").exists()
    w.document.set_project(p, "reconstruction")
    assert all(ex.actions[k].isEnabled() for k in ("ply", "obj", "colmap", "calibration", "opencv"))


def test_export_dialogs_open_in_the_last_export_folder(qtbot, tmp_path, answer, errors, monkeypatch):
    """After an export into a folder, the next export dialog (of any kind, also in a new window: the folder is
    a per-user preference) opens there, not beside the project."""
    w = make_window(qtbot, tmp_path)
    elsewhere = tmp_path / "exports"
    elsewhere.mkdir()
    answer["path"] = elsewhere / "a.ply"
    assert w.export_actions.export_dialog("ply")
    offered = []
    monkeypatch.setattr(QFileDialog, "getSaveFileName",
                        lambda parent, caption, start, *a, **k: (offered.append(start), ("", ""))[1])
    w.export_actions.export_dialog("obj")
    w.close()
    w2 = make_window(qtbot, tmp_path / "second")
    w2.export_actions.export_dialog("calibration")
    assert len(offered) == 2 and all(str(elsewhere) == str(Path(p).parent) for p in offered), offered
