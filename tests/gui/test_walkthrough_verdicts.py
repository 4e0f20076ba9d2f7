"""The walkthrough's verdicts as a user sees them (offscreen): no tick on a doubtful or failed step, the verdict's
mark and reasons first in the details, warnings shown as plain text (a "<" is not markup), and Run all stopping
at a failed step with its reason instead of a modal dialog (issue 23 item 1, issue 19 defect 2)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from PySide6.QtGui import QTextDocument
from PySide6.QtWidgets import QMessageBox

from app.walkthrough import StepOutcome
from core.io.project import load_project
from core.scene.project import StepResult
from tests.gui.editing_helpers import open_window
from tests.gui.walkthrough_samples import copy_sample

pytestmark = pytest.mark.gui


@pytest.fixture(autouse=True)
def no_dialogs(monkeypatch):
    """Closing asks to save (answered Discard); an error dialog is recorded, so a test can say there was none."""
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)
    shown = []
    monkeypatch.setattr(QMessageBox, "critical", lambda *a, **k: shown.append(a[2] if len(a) > 2 else k))
    return shown


def make_window(qtbot, folder):
    return open_window(qtbot, folder, size=(1500, 950), samples_dir=folder.parent)


def shown_text(label) -> str:
    """What the details label displays (its rich text rendered to plain text)."""
    doc = QTextDocument()
    doc.setHtml(label.text())
    return doc.toPlainText()


def _fake(key: str, title: str, verdict: str, reasons, warnings=()) -> StepOutcome:
    return StepOutcome(StepResult(key=key, title=title, status="done", message="the step's own words",
                                  warnings=tuple(warnings), verdict=verdict, verdict_reasons=tuple(reasons)))


def test_marks_reasons_first_and_plain_text(qtbot, tmp_path):
    folder, _ = copy_sample(tmp_path / "room")
    w = make_window(qtbot, folder)
    wt = w.walkthrough
    walk = wt.walk
    k_zero, k_lin, k_tri = walk.index("zero"), walk.index("linear"), walk.index("triangulation")
    warning = "a link of only 78 <150 coherent matches> the closing pair failed"
    walk.outcomes[k_zero] = _fake("zero", walk.specs[k_zero].title, "good", ("far more than chance",), (warning,))
    walk.outcomes[k_lin] = _fake("linear", walk.specs[k_lin].title, "doubtful",
                                 ("the fit is worse than that of the step before: inliers 300 against 576",))
    walk.outcomes[k_tri] = _fake("triangulation", walk.specs[k_tri].title, "failed",
                                 ("these images cannot calibrate this camera: it did not move",))
    wt.refresh()
    items = [wt.panel.step_list.item(k).text() for k in (k_zero, k_lin, k_tri)]
    assert items[0].endswith("✔")
    assert "? doubtful" in items[1] and "✔" not in items[1]
    assert "✖ failed" in items[2] and "✔" not in items[2]
    assert wt.statuses()[k_lin] == "doubtful" and wt.statuses()[k_tri] == "failed"

    wt.panel.step_list.setCurrentRow(k_zero)
    wt._show(k_zero)
    text = shown_text(wt.panel.details)
    assert f"warning: {warning}" in text                   # nothing swallowed between "<" and ">"
    wt.panel.step_list.setCurrentRow(k_tri)
    wt._show(k_tri)
    lines = shown_text(wt.panel.details).splitlines()
    # the title, then the verdict's mark and reasons, then the step's own words
    assert lines[1] == "✖ failed" and lines[2].startswith("these images cannot calibrate this camera")
    assert lines.index("the step's own words") > 2
    wt.failed[k_lin] = "run the earlier steps first: <View field> & Matching"     # an error shown as it is
    wt._show(k_lin)
    assert "run the earlier steps first: <View field> & Matching" in shown_text(wt.panel.details)


@pytest.mark.slow
def test_run_all_stops_at_a_failed_step_without_a_dialog(qtbot, tmp_path, no_dialogs):
    """Every image-2 point replaced by another track's (random matches): Run all stops at the step whose
    verdict fails (or that raises), its reason in the panel, the later steps not run, and no error dialog."""
    folder, _ = copy_sample(tmp_path / "noise", outlier_fraction=1.0)
    w = make_window(qtbot, folder)
    wt = w.walkthrough
    wt.run_all()
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=300000)
    statuses = wt.statuses()
    assert "failed" in statuses, statuses
    k = statuses.index("failed")
    assert all(s in ("not run", "unavailable") for s in statuses[k + 1:]), statuses
    assert no_dialogs == []
    reason = wt.walk.outcomes[k].result.verdict_reasons[0]
    assert wt.panel.progress_label.text().startswith(f"Stopped at {wt.walk.specs[k].title}")
    assert reason in shown_text(wt.panel.details).splitlines()[2]
    assert "✔" not in wt.panel.step_list.item(k).text()


def test_a_step_that_raises_is_a_failed_row(tmp_path):
    """The walkthrough's job of a step whose core raises an EstimationError returns a failed outcome with the
    error as its reason (no job failure, so no dialog), and the step is not fresh."""
    from app.walkthrough import Walkthrough, pair_input

    folder, _ = copy_sample(tmp_path / "room")
    project = load_project(folder)
    walk = Walkthrough("fisheye")
    walk.set_input(pair_input(project, 0, 1))
    k = walk.index("view_field")
    walk.specs = tuple(replace(s, run=_raising) if i == k else s for i, s in enumerate(walk.specs))
    out = walk.job(k)(reporter=_Quiet())
    assert out.result.status == "failed" and out.result.verdict == "failed"
    assert out.result.verdict_reasons == ("no view field: the test's error",)
    walk.accept(k, out)
    assert walk.status(k) == "failed" and not walk.fresh(k)


def _raising(ctx, options, reporter):
    from core.errors import EstimationError

    raise EstimationError("no view field: the test's error")


class _Quiet:
    def update(self, fraction, message=""):
        pass

    def check_cancelled(self):
        pass


def test_a_doubtful_verdict_shows_its_passed_checks_in_green(qtbot, tmp_path):
    """A doubtful result's passed checks (its RMS, the camera moved) are not amber like the failing one (a new
    user's trial, session 13), and the colours come back with the saved project."""
    from core.io.project import save_project
    from app.walkthrough_dock import VERDICT_MARKS

    folder, _ = copy_sample(tmp_path / "room")
    w = make_window(qtbot, folder)
    wt = w.walkthrough
    k = wt.walk.index("statistics")
    result = replace(_fake("statistics", wt.walk.specs[k].title, "doubtful",
                           ("poor coverage: 12 % of the view field", "RMS 0.29 px")).result,
                     verdict_levels=("doubtful", "good"))
    wt.walk.outcomes[k] = StepOutcome(result)
    wt.panel.step_list.setCurrentRow(k)
    wt._show(k)
    html = wt.panel.details.text()
    amber, green = VERDICT_MARKS["doubtful"][1], VERDICT_MARKS["good"][1]
    assert f"color:{amber}'>poor coverage" in html and f"color:{green}'>RMS 0.29 px" in html
    project = replace(load_project(folder), walkthrough=(result,))
    save_project(project, folder)
    assert load_project(folder).walkthrough[0].verdict_levels == ("doubtful", "good")
