"""A project saved part way through the walkthrough of two real images, opened again: its steps show what they
showed, and running the rest gives the calibration of ``omnisfm autocalibrate IMAGE1 IMAGE2`` (the matching step
found its matches in the images, so it matches them again as the command line does, and the tracks it added are
replaced, not doubled)."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtWidgets import QMessageBox

from app.actions_file import create_project
from tests.cli_helpers import assert_same_as_cli, autocalibrate_json
from tests.gui.test_walkthrough import click, make_window, wait_idle

pytestmark = pytest.mark.gui


@pytest.fixture(autouse=True)
def discard_on_close(monkeypatch):
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)


@pytest.mark.slow
def test_a_reopened_project_runs_on_to_the_command_lines_calibration(qtbot, shared_data, tmp_path):
    data = shared_data / "omni" / "ocamcalib_fisheye2"
    images = [data / "Fisheye2_2.jpg", data / "Fisheye2_3.jpg"]
    folder = tmp_path / "pair"
    create_project(folder, images)
    w = make_window(qtbot, folder)
    wt = w.walkthrough
    zero = wt.walk.index("zero")
    wt.run_to(zero)
    wait_idle(qtbot, wt, timeout=600_000)
    shown = wt.walk.outcomes[zero].result
    n_automatic = len(wt.walk.outcomes[wt.walk.index("matching")].context.matches)
    assert w.document.project.points.n_tracks == n_automatic
    assert w.save()
    w.close()

    again = make_window(qtbot, folder)
    wt = again.walkthrough
    statuses = wt.statuses()
    assert statuses[:zero + 1] == ["done"] * (zero + 1)
    assert statuses[wt.walk.index("guided")] == "not run"      # the matches were found in the images
    reopened = wt.walk.outcomes[zero].result
    assert reopened.message == shown.message and np.array_equal(reopened.inlier_mask, shown.inlier_mask)
    click(qtbot, wt.panel.run_all_button)
    wait_idle(qtbot, wt, timeout=900_000)
    *points, lines = wt.statuses()
    assert all(s in ("done", "skipped", "unavailable") for s in points), wt.statuses()
    assert lines in ("done", "doubtful"), wt.statuses()   # a pair's lines may not hold θ(r) with the points
    res = wt.walk.outcomes[wt.walk.index("second")].context.result
    assert_same_as_cli(res, autocalibrate_json(*images, "--camera", "fisheye"))
    # the pair's tracks are the guided matches of the kept calibration, once each
    project = again.document.project
    ids, xy_i, xy_j = project.points.pair(0, 1)
    assert project.points.n_tracks == len(ids) == len(res.matches)
    np.testing.assert_array_equal(np.hstack([xy_i, xy_j])[np.argsort(ids)], res.matches)
