"""Defects a new user met on a first day with the app on the real fisheye2 and fisheye190 images (session 18), each
reproduced on a small input (offscreen)."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import Qt

from tests.gui.editing_helpers import open_window
from tests.gui.test_first_day_real_images import mirror_project
from widgets.correspondence_table import CorrespondenceModel, CorrespondenceTable

pytestmark = pytest.mark.gui


def _dark_pixels_in_view(table, row: int, column: int) -> int:
    """How many dark (text) pixels of cell (row, column) the table shows in its viewport, without scrolling."""
    table.viewport().repaint()
    image = table.viewport().grab().toImage()
    cell = table.visualRect(table.model().index(row, column))
    x0, x1 = max(cell.left(), 0), min(cell.right(), image.width() - 1)
    dark = 0
    for y in range(cell.top() + 2, cell.bottom() - 1):
        for x in range(x0, x1 + 1, 1):
            if image.pixelColor(x, y).lightness() < 90:
                dark += 1
    return dark


def test_the_residuals_are_in_view_beside_a_long_step_title(qtbot):
    """At 1366 x 768 the table of the fisheye190 pair (columns "x Fisheye190deg1" ...) with the residual column
    titled "residual px (Calibration on the guided matches)" was wider than its pane: the residual numbers, drawn at
    the right end of that column, lay beyond the viewport, and the user saw an empty column unless they scrolled."""
    table = CorrespondenceTable()
    qtbot.addWidget(table)
    table.resize(900, 260)                              # the Correspondences dock's width at 1366 x 768
    table.show()
    qtbot.waitExposed(table)
    n = 6
    xy = np.column_stack([np.linspace(100, 700, n), np.linspace(50, 450, n)])
    table.set_rows(np.arange(n), xy, xy + 3.0, np.ones(n, bool), np.full(n, 0.64),
                   names=("Fisheye190deg1", "Fisheye190deg2"))
    table.set_residual_source("residual px (Calibration on the guided matches)", "the residual of that step")
    qtbot.wait(50)
    assert table.horizontalHeader().length() > table.viewport().width()     # the case: wider than the pane
    assert table.horizontalScrollBar().value() == 0
    assert _dark_pixels_in_view(table, 0, 1) > 10                              # a coordinate, for scale
    assert _dark_pixels_in_view(table, 0, CorrespondenceModel.RESIDUAL) > 10   # "0.64" in view


def test_a_step_run_at_once_on_a_new_mirror_project_still_starts_on_the_mirror(qtbot, tmp_path):
    """A user who pressed Run step as soon as the project opened (on fisheye2: within the second the camera-family
    job reads the images) cancelled that job: the walkthrough stayed on "fisheye" without a word, so a mirror
    camera's project would be calibrated as a fish-eye. The run now waits for the family and then starts."""
    folder = mirror_project(tmp_path / "mirror")
    w = open_window(qtbot)
    assert w.open_project(folder)
    wt = w.walkthrough
    assert w.jobs.busy and wt.walk.family == "fisheye"     # the family's job is running: the case
    wt.panel.step_list.setCurrentRow(0)
    qtbot.mouseClick(wt.panel.run_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: wt.statuses()[0] == "done" and not w.jobs.busy and not wt.plan, timeout=60000)
    assert wt.walk.family == "paracatadioptric" and wt.panel.family_combo.currentText() == "paracatadioptric"


def test_the_walkthroughs_bar_says_it_counts_the_run_not_the_step(qtbot, tmp_path):
    """On fisheye190 the Lines row ran the eight steps before it: the walkthrough's bar read "6%" while the status
    bar's read "Calibration on the guided matc... 18%", two numbers for one run and neither said what it counts.
    The walkthrough's bar now says it is the run's and which step of how many is running."""
    from tests.gui.editing_helpers import sample_copy

    w = open_window(qtbot, sample_copy(tmp_path))
    wt = w.walkthrough
    seen = []
    w.jobs.started.connect(lambda name: seen.append(wt.panel.progress.text()))
    wt.panel.step_list.setCurrentRow(1)                                  # View field and Matching
    qtbot.mouseClick(wt.panel.run_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan and not w.jobs.busy, timeout=60000)
    assert wt.statuses()[:2] == ["done", "done"]
    assert any("of the run, step 1 of 2" in t for t in seen), seen
    assert any("of the run, step 2 of 2" in t for t in seen), seen
