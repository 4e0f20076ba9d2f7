"""The main window's layout follows a live resize (run under ``xvfb-run -a -s "-screen 0 1920x1080x24"``):
narrower than COMPACT_WIDTH the 3D pane becomes a "3D" tab, wider it is a column again, the 3D pane's
toolbars show every item (nothing hidden behind the "»" extension button) and the walkthrough dock shows its
buttons and its pair text whole, the rest reachable by its scrollbar, at 1920x1080 and at 1366x768 and back."""

from __future__ import annotations

import pytest
from PySide6.QtCore import QPoint
from PySide6.QtWidgets import QScrollArea, QToolButton

from app.document import Document
from app.main_window import COMPACT_WIDTH, MainWindow
from core.io.project import load_project, save_project
from tests.gui.scene_samples import room_project

pytestmark = pytest.mark.vtk


def hidden_items(toolbar) -> bool:
    button = toolbar.findChild(QToolButton, "qt_toolbar_ext_button")
    return button is not None and button.isVisible()


def dock_clipped(w) -> list[str]:
    """What of the walkthrough dock a user cannot see whole: its buttons or its pair text cut by the dock's
    width, or a panel taller than the dock without a scrollbar to reach the rest."""
    scroll = w.walkthrough.dock.findChild(QScrollArea)
    viewport, panel = scroll.viewport(), w.walkthrough.panel
    out = []
    for name in ("run_button", "run_all_button", "cancel_button"):
        b = getattr(panel, name)
        right = b.mapTo(viewport, QPoint(b.width(), 0)).x()
        if right > viewport.width() or b.width() < b.minimumSizeHint().width():
            out.append(name)
    label = panel.pair_label
    if label.fontMetrics().horizontalAdvance(label.text()) > label.width() or \
            label.mapTo(viewport, QPoint(label.width(), 0)).x() > viewport.width():
        out.append("pair text")
    if panel.height() > viewport.height() and not scroll.verticalScrollBar().isVisible():
        out.append("no scrollbar")
    return out


def test_the_3d_pane_follows_a_live_resize(qtbot, tmp_path):
    folder = tmp_path / "room"
    save_project(room_project(folder))
    w = MainWindow(Document(load_project(folder)), show_3d=True, layout="auto")
    qtbot.addWidget(w)
    w.resize(1900, 1000)
    w.show()
    qtbot.waitExposed(w)
    qtbot.wait(1000)          # the window settled, as a user finds it before resizing it
    scene, tabs, splitter = w.scene_view, w.editing.tabs, w.project_page
    sizes = []
    for width, height in ((1900, 1000), (1366, 740), (1900, 1000)):
        w.resize(width, height)
        qtbot.waitUntil(lambda: w.width() == width, timeout=3000)
        qtbot.wait(100)
        compact = width < COMPACT_WIDTH
        assert w.compact == compact
        assert dock_clipped(w) == [], width     # as the resize left it, before any other click
        assert (tabs.indexOf(scene) >= 0) == compact and (splitter.indexOf(scene) >= 0) == (not compact)
        if compact:
            tabs.setCurrentWidget(scene)
            qtbot.wait(50)
        assert scene.isVisible() and scene.width() > 0.25 * width
        for bar in (scene.toolbar, scene.filter_bar):
            assert not hidden_items(bar), (width, bar.windowTitle())
        sizes.append(scene.width())
    assert sizes[0] == pytest.approx(sizes[2], rel=0.15)  # back to a column of the same width
