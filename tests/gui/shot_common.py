"""Shared by the screenshot scripts run in their own Xvfb (layout_shot.py, walk_shot.py, lines_shot.py)."""

from __future__ import annotations

import time


def wait(app, seconds: float, until=None) -> None:
    """Process events for up to ``seconds`` (stop early once ``until()`` is true)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end and not (until is not None and until()):
        app.processEvents()
        time.sleep(0.01)


def isolate_settings() -> str:
    """Per-user preferences (QSettings) of a screenshot run go to a new temporary folder (returned)."""
    import tempfile

    from PySide6.QtCore import QSettings

    folder = tempfile.mkdtemp(prefix="omnisfm-settings-")
    for fmt in (QSettings.Format.IniFormat, QSettings.Format.NativeFormat):
        QSettings.setPath(fmt, QSettings.Scope.UserScope, folder)
    QSettings.setDefaultFormat(QSettings.Format.IniFormat)
    return folder


def open_and_run_all(app, project, seconds: float = 300):
    """A main window of ``project`` fitted to the screen as the app does (3D pane, automatic layout), shown, with
    the whole walkthrough run from its "Run all" button (waiting up to ``seconds``)."""
    from PySide6.QtCore import Qt
    from PySide6.QtTest import QTest

    from app.document import Document
    from app.main_window import MainWindow, fit_to_screen

    w = MainWindow(Document(project), show_3d=True, layout="auto")      # as run_app does
    fit_to_screen(w)
    w.show()
    QTest.qWaitForWindowExposed(w)
    wt = w.walkthrough
    QTest.mouseClick(wt.panel.run_all_button, Qt.MouseButton.LeftButton)
    wait(app, seconds, lambda: wt.running is None and not wt.plan)
    return w
