"""The walkthrough dock's texts say what is true at the end of a run (issue 19, offscreen): the progress bar after
Run all, the Matching step's report, the pair's number of matches against the pair view's. Each test fails on the
code of commit b324a92 and passes after."""

from __future__ import annotations

import re

import pytest

from tests.gui.editing_helpers import open_window
from tests.gui.walk_sample import open_from_samples_menu, samples_copy
from tests.gui.walkthrough_samples import copy_sample, wait_idle

pytestmark = pytest.mark.gui



@pytest.mark.slow
def test_the_progress_bar_counts_the_run_and_ends_full_with_what_ran(qtbot, tmp_path):
    """It used to go from 0 to 100 % at every step and drop back to "0%" when Run all ended, under the last
    step's last progress message."""
    folder, _ = copy_sample(tmp_path / "room")
    w = open_window(qtbot, folder, size=(1500, 950))
    wt, panel = w.walkthrough, w.walkthrough.panel
    seen: list[tuple[int, str]] = []
    w.jobs.progress.connect(lambda *_: seen.append((panel.progress.value(), panel.progress_label.text())))
    panel.run_all_button.click()
    wait_idle(qtbot, wt)
    ran = [k for k, s in enumerate(wt.statuses()) if s in ("done", "doubtful")]   # a doubtful step ran too
    assert len(ran) >= 9
    values = [v for v, _ in seen]
    assert len(values) > len(ran)          # progress was reported within the steps, not only between them
    assert all(b >= a for a, b in zip(values, values[1:])), values   # never back towards 0 during the run
    assert panel.progress.value() == panel.progress.maximum() and panel.progress.text() == "100%"
    text = panel.progress_label.text()
    assert text.startswith("Done: ") and wt.walk.specs[ran[0]].title in text, text
    assert wt.walk.specs[ran[-1]].title in text and re.search(r"\b\d+ steps\b", text), text
    assert text not in {m for _, m in seen}           # not the last step's progress message left standing


def test_matching_reports_its_matches_not_zero_inliers(qtbot, tmp_path):
    """The Matching step classifies nothing: it used to report "inliers: 0 of 600"."""
    folder, _ = copy_sample(tmp_path / "room")
    w = open_window(qtbot, folder, size=(1500, 950))
    wt, panel = w.walkthrough, w.walkthrough.panel
    n = len(wt.walk.input.matches)
    k = wt.walk.index("matching")
    panel.step_list.setCurrentRow(k)
    panel.run_button.click()
    wait_idle(qtbot, wt)
    assert wt.statuses()[k] == "done"
    text = panel.details.text()
    assert f"{n} correspondences" in text, text
    assert not re.search(r"inliers: \d+ of", text), text
    zero = wt.walk.index("zero")       # the first step that classifies them does report its inliers
    panel.step_list.setCurrentRow(zero)
    panel.run_button.click()
    wait_idle(qtbot, wt)
    found = re.search(r"inliers: (\d+) of (\d+)", panel.details.text())
    assert found and int(found.group(2)) == n and 0.5 * n < int(found.group(1)) <= n, panel.details.text()


def test_the_pairs_matches_are_the_pair_views_tracks_seen_in_both_images(qtbot, tmp_path):
    """On the six-image walk sample the pair view lists every track seen in image 0 or 1 (652), the walkthrough
    counted the pair's matches (the tracks seen in both, 312): the pair view used to give only its total, so the two
    numbers seemed to disagree."""
    w = open_window(qtbot, None, size=(1500, 950), samples_dir=samples_copy(tmp_path))
    open_from_samples_menu(w)
    project = w.document.project
    pair = w.editing.pair_view.pair                # (the pair with the most matches: the walkthrough's first)
    seen_in = [set(project.points.track_column[project.points.image_column == k].tolist()) for k in pair]
    both, either = len(seen_in[0] & seen_in[1]), len(seen_in[0] | seen_in[1])
    assert 0 < both < either                       # the sample has tracks seen in one image of the pair only
    pair_text = w.walkthrough.panel.pair_label.text()
    status = w.editing.pair_view.status.text()
    assert f"{both} matches" in pair_text, pair_text
    assert status.startswith(f"{either} point tracks, {both} in both images"), status


def test_every_step_row_names_its_whole_title_on_hover(qtbot, tmp_path):
    """In a narrow dock (1366x768) the list elides long titles ("Guided matching an…el refinement"); the rows of
    the steps that do not apply used to show only the reason on hover, not which step it is."""
    folder, _ = copy_sample(tmp_path / "room")
    w = open_window(qtbot, folder, size=(1500, 950))
    wt, lst = w.walkthrough, w.walkthrough.panel.step_list
    unavailable = [k for k in range(len(wt.walk)) if wt.walk.unavailable(k) is not None]
    assert unavailable
    for k, spec in enumerate(wt.walk.specs):
        assert lst.item(k).toolTip().startswith(f"{spec.title}: "), lst.item(k).toolTip()
    for k in unavailable:
        assert wt.walk.unavailable(k) in lst.item(k).toolTip()


def test_a_narrow_dock_wraps_the_step_titles_whole(qtbot, tmp_path):
    """At 1366 x 768 the dock is narrow: the step list elided long titles mid-word ("Two-v…justment", a new user's
    trial); each row now holds its whole title, wrapped at its words, and every row is in view without a scroll
    bar. (The dock made as narrow as it goes: at its 1366 x 768 width the app's titles fit on one line.)"""
    from PySide6.QtCore import QRect, Qt

    folder, _ = copy_sample(tmp_path / "room")
    w = open_window(qtbot, folder, size=(1366, 768))
    lst = w.walkthrough.panel.step_list
    qtbot.waitUntil(lambda: lst.count() > 0)
    before = lst.viewport().width()
    w.resizeDocks([w.walkthrough.dock], [1], Qt.Orientation.Horizontal)
    qtbot.waitUntil(lambda: lst.viewport().width() < before)
    width = lst.viewport().width()
    metrics = lst.fontMetrics()
    wrapped = 0
    for k in range(lst.count()):
        item = lst.item(k)
        needed = metrics.boundingRect(QRect(0, 0, width, 10_000), int(Qt.TextFlag.TextWordWrap), item.text())
        one_line = metrics.height()
        wrapped += needed.height() > one_line
        assert lst.visualItemRect(item).height() >= needed.height(), (item.text(), width)
    assert wrapped > 0, "no title is long enough to wrap at this width: the test proves nothing"
    assert lst.verticalScrollBar().maximum() == 0
