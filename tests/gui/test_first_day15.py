"""Defects of a first day with the app on real images (session 15: a new project of ocamcalib_fisheye2's 15 images
and of fisheye190's 8, from the start page), each reproduced on a small input."""

from __future__ import annotations

import pytest
from PySide6.QtCore import Qt
from PySide6.QtTest import QTest

from app.document import Document
from app.main_window import SCENE_SHARE_RANGE, MainWindow, fit_to_screen
from core.io.project import load_project, save_project
from tests.gui.editing_helpers import open_window
from tests.gui.scene_samples import room_project
from tests.gui.test_layout_resize import hidden_items

pytestmark = pytest.mark.gui


@pytest.mark.vtk
def test_a_project_opened_from_the_start_page_shares_the_width_between_images_and_3d(qtbot, tmp_path):
    """Opened from the start page (as every new project is), the wide layout kept the hidden page's splitter sizes:
    at 1920x1080 the empty 3D pane took 830 px and the images 410, so the view-field editor's image was 135 px
    wide and the pair view stacked its images. The 3D pane now gets the width its toolbars need (within 40-50 % of
    the two columns, since session 17) and the images the rest."""
    folder = tmp_path / "room"
    save_project(room_project(folder))
    w = MainWindow(Document(), show_3d=True, layout="auto")      # as run_app opens it on a 1920x1080 screen
    qtbot.addWidget(w, before_close_func=lambda win: win.undo_stack.setClean())
    fit_to_screen(w)
    w.show()
    qtbot.waitExposed(w)
    qtbot.wait(500)                                  # the start page settled, as a user sees it before choosing
    assert w.stack.currentWidget() is w.start_page and not w.compact
    assert w.open_project(folder)
    tabs, scene = w.editing.tabs, w.scene_view
    low, high = SCENE_SHARE_RANGE
    qtbot.waitUntil(lambda: low - 0.02 <= scene.width() / (tabs.width() + scene.width()) <= high + 0.02,
                    timeout=20000)
    assert not hidden_items(scene.toolbar) and not hidden_items(scene.filter_bar)
    assert tabs.width() > 500                        # the view-field editor's image beside its 230 px of fields


def test_the_multi_view_step_does_not_show_one_pairs_spread_as_pairs_agreeing(tmp_path):
    """The 15 fisheye2 images (incremental structure: one pair autocalibrated, the other views registered to it)
    listed "pair 6–14: 335 inliers of 494" and "pair spread of the parameters: f 0, k1 0, ...": a spread of one pair,
    read as pairs that agree perfectly. The step now names the initial pair and says how the others were posed;
    a spread is shown only over two pairs or more."""
    from types import SimpleNamespace

    from app.walkthrough import _describe_multi_view
    from core.pipeline.multi_view.incremental import reconstruct_incremental
    from tests.core.pipeline.multi_view.test_incremental import OPTIONS
    from tests.core.pipeline.multi_view.test_sequence_order import N, SIZE, VF, synthetic_matches

    n = 4                                             # four of the synthetic turntable's views (seconds)
    matches = {key: xy for key, xy in synthetic_matches(list(range(N)))[0].items() if max(key) < n}
    result = reconstruct_incremental(matches, n, [VF] * n, SIZE, 183.0, OPTIONS)
    assert result.structure == "incremental" and len(result.pairs) == 1
    step = _describe_multi_view(dict(key="multi_view", title="Multi-view", options={}, seconds=0.0),
                                SimpleNamespace(sequence=(result, None)))
    pair = result.pairs[0]
    assert f"initial pair {pair.i}–{pair.j}: " in step.message
    assert f"the other {n - 2} views registered" in step.message
    assert "spread" not in step.message


def test_a_cancelled_rerun_on_a_reopened_project_keeps_the_saved_results_fresh(qtbot, tmp_path):
    """Reopened, the fisheye2 project showed its 14 saved step results; "Run step" on the multi-view step runs the
    earlier steps again first (their contexts are not saved), and a Cancel during the third left every later
    result "stale" (and saved so), though neither the matches nor the options had changed: 11 minutes of
    results to run again. The results the run did not reach now keep their state."""
    from tests.gui.test_pair_editing import _half_size_sample

    folder = tmp_path / "room"
    _half_size_sample(folder)
    w = open_window(qtbot, folder)
    wt = w.walkthrough
    last = wt.walk.index("triangulation")
    wt.run_to(last)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=300000)
    ran = wt.statuses()[:last + 1]
    assert "stale" not in ran and "not run" not in ran
    assert w.save()
    w2 = open_window(qtbot, folder)                        # reopened: the saved results, no contexts
    wt2 = w2.walkthrough
    assert wt2.statuses()[:last + 1] == ran
    wt2.run_to(last)
    qtbot.waitUntil(lambda: wt2.running is not None and wt2.running >= 2, timeout=300000)
    cancelled_at = wt2.running
    QTest.mouseClick(wt2.panel.cancel_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: not w2.jobs.busy, timeout=60000)
    assert wt2.statuses()[:last + 1] == ran, cancelled_at  # none "stale": the same matches, view fields, options
    assert w2.save()
    assert all(not r.stale for r in load_project(folder).walkthrough)
