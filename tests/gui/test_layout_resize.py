"""The main window's layout follows a live resize (run under ``xvfb-run -a -s "-screen 0 1920x1080x24"``):
narrower than COMPACT_WIDTH the 3D pane becomes a "3D" tab, wider it is a column again, and the 3D pane's
toolbars show every item (nothing hidden behind the "»" extension button) at 1920x1080 and at 1366x768."""

from __future__ import annotations

import pytest
from PySide6.QtWidgets import QToolButton

from app.document import Document
from app.main_window import COMPACT_WIDTH, MainWindow
from core.io.project import load_project, save_project
from tests.gui.scene_samples import room_project

pytestmark = pytest.mark.vtk


def hidden_items(toolbar) -> bool:
    button = toolbar.findChild(QToolButton, "qt_toolbar_ext_button")
    return button is not None and button.isVisible()


def test_the_3d_pane_follows_a_live_resize(qtbot, tmp_path):
    folder = tmp_path / "room"
    save_project(room_project(folder))
    w = MainWindow(Document(load_project(folder)), show_3d=True, layout="auto")
    qtbot.addWidget(w)
    w.resize(1900, 1000)
    w.show()
    qtbot.waitExposed(w)
    scene, tabs, splitter = w.scene_view, w.editing.tabs, w.project_page
    sizes = []
    for width, height in ((1900, 1000), (1366, 740), (1900, 1000)):
        w.resize(width, height)
        qtbot.waitUntil(lambda: w.width() == width, timeout=3000)
        qtbot.wait(100)
        compact = width < COMPACT_WIDTH
        assert w.compact == compact
        assert (tabs.indexOf(scene) >= 0) == compact and (splitter.indexOf(scene) >= 0) == (not compact)
        if compact:
            tabs.setCurrentWidget(scene)
            qtbot.wait(50)
        assert scene.isVisible() and scene.width() > 0.25 * width
        for bar in (scene.toolbar, scene.filter_bar):
            assert not hidden_items(bar), (width, bar.windowTitle())
        sizes.append(scene.width())
    assert sizes[0] == pytest.approx(sizes[2], rel=0.15)  # back to a column of the same width
