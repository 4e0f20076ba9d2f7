"""The 3D pane's defects a first day on the real mirror sets left (session 18b; needs a real X display: run under
xvfb-run -a -s "-screen 0 1920x1080x24"). Each test fails on the code of commit f1a2ae4 and passes after."""

from __future__ import annotations

from dataclasses import replace

import pytest

from app.document import Document
from app.main_window import MainWindow
from core.io.project import load_project, save_project
from tests.gui.scene_samples import room_project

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
    hint = window.scene_view.findChild(type(window.scene_view.count_label), "scene_empty_hint")
    assert hint is not None and hint.isVisible(), "no hint in the empty 3D pane"
    assert "Run all" in hint.text() and "Triangulation" in hint.text() and "Multi-view" in hint.text()
    assert hint.visibleRegion().boundingRect().height() >= hint.fontMetrics().height()   # on screen, not clipped
    window.document.set_project(project, "reconstruction")      # what a walkthrough row that triangulates does
    qtbot.wait(50)
    assert window.scene_view.actors.get("cameras") is not None and not hint.isVisible()
    window.close()
