"""The correspondence table after a walkthrough step shows that step's own classification: its inlier flags and the
residual it classified the matches by (px, the numbers of its histogram), the column titled with the step and the
unit; the same after the project is saved and opened again."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QMessageBox

from app import edits
from tests.gui.test_walkthrough import make_window, wait_idle
from tests.gui.walkthrough_samples import copy_sample

pytestmark = pytest.mark.gui


@pytest.fixture(autouse=True)
def discard_on_close(monkeypatch):
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)


def shown_rows(table):
    """What the table displays: track ids, inlier column, residual column (text), residual header and tooltip."""
    m = table.model_
    col = m.RESIDUAL
    flags = [m.data(m.index(r, col - 1)) for r in range(m.rowCount())]
    residuals = [m.data(m.index(r, col)) for r in range(m.rowCount())]
    header = m.headerData(col, Qt.Orientation.Horizontal, Qt.ItemDataRole.DisplayRole)
    tip = m.headerData(col, Qt.Orientation.Horizontal, Qt.ItemDataRole.ToolTipRole)
    return m.ids.copy(), flags, residuals, header, tip


def assert_shows_step(table, result):
    ids, flags, residuals, header, tip = shown_rows(table)
    assert np.array_equal(np.sort(ids), np.sort(result.track_ids)) and len(ids) == 600
    row_of = {int(t): k for k, t in enumerate(result.track_ids)}
    want = [f"{result.residuals_px[row_of[int(t)]]:.2f}" for t in ids]
    assert residuals == want                                  # the step's own numbers, not a reprojection error
    assert flags == ["yes" if result.inlier_mask[row_of[int(t)]] else "no" for t in ids]
    shown = np.array([float(v) for v in residuals])
    inlier = np.array([f == "yes" for f in flags])
    # one inlier rule as the user reads it: "yes" exactly where the residual is within the step's threshold
    assert np.array_equal(inlier, shown <= round(result.threshold_px, 2) + 0.005)
    assert 0 < inlier.sum() < len(inlier)
    assert header == "residual px (Lens model)"
    assert result.title in tip and "px" in tip and f"{result.threshold_px:.2f} px" in tip


def test_residual_column_is_the_residual_of_the_step_whose_flags_it_shows(qtbot, tmp_path):
    folder, _ = copy_sample(tmp_path / "room")                 # noisy matches, 20 % outliers
    w = make_window(qtbot, folder)
    wt, table = w.walkthrough, w.editing.table
    assert shown_rows(table)[3] == "reprojection px"           # no step set flags yet
    k = wt.walk.index("lens_choice")
    wt.run_to(k)
    wait_idle(qtbot, wt)
    result = wt.walk.outcomes[k].result
    assert w.document.project.inlier_step == "lens_choice"
    assert np.array_equal(wt.panel.histogram.counts.sum(), result.inlier_mask.sum())
    assert_shows_step(table, result)
    # the reconstruction's reprojection error (what the column showed before) is another number
    reprojection = edits.pair_rows(replace(w.document.project, inlier_step=""), 0, 1)
    assert reprojection.residual_header == "reprojection px" and np.isfinite(reprojection.residual).sum() > 100
    step_px = np.array([float(v) if v else np.nan for v in shown_rows(table)[2]])
    both = np.isfinite(reprojection.residual) & np.isfinite(step_px)
    assert np.abs(reprojection.residual[both] - step_px[both]).max() > 0.1
    assert w.save()
    w.close()
    again = make_window(qtbot, folder)
    assert again.document.project.inlier_step == "lens_choice"
    assert_shows_step(again.editing.table, again.walkthrough.walk.outcomes[k].result)
