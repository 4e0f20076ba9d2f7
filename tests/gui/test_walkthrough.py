"""The calibration walkthrough panel driven as a user would, offscreen: run a step, run all, cancel,
rerun from an earlier step, edits that make steps stale, undo; the GUI-thread heartbeat during a real
autocalibration; the epipolar curves of true matches (ground truth of the fish-eye sample)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QPointF, Qt, QTimer
from PySide6.QtGui import QMouseEvent
from PySide6.QtWidgets import QApplication, QMessageBox

from app.document import Document
from app.main_window import MainWindow
from core.io.project import load_project
from tests.gui.walkthrough_samples import NOISE_PX, copy_sample, wait_idle
from widgets.epipolar_overlay import distance_to_curves

pytestmark = pytest.mark.gui

FISHEYE_ROWS = ["View field", "Matching", "Zero-parameter", "One-parameter linear", "One-parameter nonlinear",
                "Two-parameter", "Triangulation", "Lens model", "Influence check", "Bundle adjustment", "Result",
                "Guided matching", "Calibration on the guided matches", "Noncentral refinement", "Multi-view", "Lines"]
#: a fish-eye pair with its own matches: the lens-model choice adjusts it (no bundle passes), no guided matching,
#: no mirror to refine, no third image
DONE = ["done"] * 9 + ["skipped", "done"]
NA = ["unavailable"] * 4
#: the last step, the line stage on the calibrated pair (after Run all; stale after an earlier step ran again):
#: doubtful, as two views hold θ(r) too weakly for the joint adjustment with the lines, which would move it beyond
#: its 0.1° guard and is refused (the row's reasons: tests/gui/test_lines_app.py)
LINES, LINES_STALE = ["doubtful"], ["stale"]


@pytest.fixture(autouse=True)
def discard_on_close(monkeypatch):
    """Closing a modified window asks to save: the tests answer Discard instead of blocking."""
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)


@pytest.fixture
def room(tmp_path):
    return copy_sample(tmp_path / "room")


def make_window(qtbot, folder):
    w = MainWindow(Document(load_project(folder)), show_3d=False, samples_dir=folder.parent)
    qtbot.addWidget(w)
    w.resize(1500, 950)
    w.show()
    qtbot.waitExposed(w)
    return w



def row_texts(wt):
    lst = wt.panel.step_list
    return [lst.item(k).text() for k in range(lst.count())]


def click(qtbot, button):
    qtbot.mouseClick(button, Qt.MouseButton.LeftButton)


def run_all(qtbot, w):
    click(qtbot, w.walkthrough.panel.run_all_button)
    wait_idle(qtbot, w.walkthrough)


def inlier_f1(found, truth_inlier):
    return 2 * np.sum(found & truth_inlier) / (found.sum() + truth_inlier.sum())


def test_steps_listed_in_hierarchy_order(qtbot, room):
    w = make_window(qtbot, room[0])
    wt = w.walkthrough
    texts = row_texts(wt)
    assert len(texts) == len(FISHEYE_ROWS)
    for text, name in zip(texts, FISHEYE_ROWS):
        assert name in text
    wt.panel.family_combo.setCurrentText("hyperbolic")
    texts = row_texts(wt)
    assert any("Para-catadioptric" in t for t in texts) and "Hyperbolic" in texts[5]
    assert wt.panel.cancel_button.isEnabled() is False


def test_run_one_step_shows_results_and_applies_them_undoably(qtbot, room):
    folder, truth = room
    w = make_window(qtbot, folder)
    wt, panel = w.walkthrough, w.walkthrough.panel
    panel.step_list.setCurrentRow(2)
    click(qtbot, panel.run_button)  # runs the view field and matching first
    wait_idle(qtbot, wt)
    assert wt.statuses()[:4] == ["done", "done", "done", "not run"]
    state = wt.walk.outcomes[2].state
    shown = wt.walk.outcomes[2].result
    # the zero-parameter step separates the outliers we planted
    assert inlier_f1(state.inlier_mask, ~truth.outlier) > 0.9
    text = panel.details.text()
    assert "equiangular" in text and f"inliers: {state.n_inliers} of 600" in text
    assert panel.histogram.has_data() and panel.histogram.marker == pytest.approx(shown.threshold_px)
    assert f"threshold {shown.threshold_px:.2f} px" in text
    assert panel.histogram.counts.sum() == state.n_inliers                 # the inliers left of the line
    assert panel.histogram.edges[np.searchsorted(panel.histogram.edges, shown.threshold_px) - 1] <= shown.threshold_px
    assert panel.theta_plot.has_data()
    # applied to the document: calibration, per-track inlier flags, a log record; one undo step
    project = w.document.project
    assert project.calibration.model.name == "equiangular"
    inl = project.point_inlier[project.points.image_column == 1]
    assert np.array_equal(inl[np.argsort(project.points.in_image(1)[0])], state.inlier_mask)
    assert project.log[-1].name.startswith("walkthrough: Zero-parameter")
    assert w.undo_stack.undoText().startswith("Walkthrough: Zero-parameter") and w.isWindowModified()
    w.undo_stack.undo()
    assert w.document.project.calibration is None and w.document.project.point_inlier is None


@pytest.mark.slow
def test_run_all_calibrates_the_fisheye(qtbot, room):
    folder, truth = room
    w = make_window(qtbot, folder)
    wt = w.walkthrough
    run_all(qtbot, w)
    assert wt.statuses() == DONE + NA + LINES and not wt.failed
    final = wt.walk.outcomes[wt.walk.index("statistics")]
    cam = final.context.result.camera
    assert cam.model.family == "fisheye"
    r = np.linspace(0.0, 0.95 * truth.camera.view_field.r_max, 50)
    err_deg = np.degrees(np.abs(cam.theta_of_r(r) - truth.camera.theta_of_r(r))).max()
    assert err_deg < 0.5
    assert inlier_f1(final.result.inlier_mask, ~truth.outlier) > 0.95
    # the lens-model choice says why: the BIC of every candidate
    wt.panel.step_list.setCurrentRow(wt.walk.index("lens_choice"))
    assert "lowest BIC" in wt.panel.details.text() and "kannala_brandt" in wt.panel.details.text()
    # the result went into the document with a reconstruction of the inliers
    rec = w.document.project.reconstruction
    assert rec is not None and len(rec.points3d) > 400 and rec.pose_valid[:2].all()
    assert w.document.project.calibration.model.name == cam.model.name
    # the RMS reprojection error of the result is at the ML bound, about sigma / 2 per coordinate
    rms = final.context.result.rms_reprojection_px
    assert 0.25 * NOISE_PX < rms < 1.0 * NOISE_PX


@pytest.mark.slow
def test_cancel_in_the_middle_keeps_the_previous_results(qtbot, room):
    w = make_window(qtbot, room[0])
    wt, panel = w.walkthrough, w.walkthrough.panel
    run_all(qtbot, w)
    before = list(wt.walk.outcomes)
    undo_count = w.undo_stack.count()
    panel.step_list.setCurrentRow(4)  # one-parameter nonlinear: RANSAC over QEP samples and refinement
    with qtbot.waitSignal(w.jobs.progress, timeout=10000):
        click(qtbot, panel.run_button)
    assert panel.cancel_button.isEnabled() and "running" in row_texts(wt)[4]
    job = w.jobs.current
    click(qtbot, panel.cancel_button)
    assert job.reporter.cancelled and not w.jobs.busy
    assert w.jobs.wait(20000)
    qtbot.wait(50)  # any late result of the worker is delivered (and must be dropped)
    assert wt.walk.outcomes == before and wt.statuses() == DONE + NA + LINES
    assert w.undo_stack.count() == undo_count
    assert panel.run_button.isEnabled() and not panel.cancel_button.isEnabled()
    # the walkthrough is still usable
    click(qtbot, panel.run_button)
    wait_idle(qtbot, wt)
    assert wt.statuses() == ["done"] * 5 + ["stale"] * 6 + NA + LINES_STALE


def test_cancel_a_first_run_leaves_the_step_not_run(qtbot, room):
    w = make_window(qtbot, room[0])
    wt, panel = w.walkthrough, w.walkthrough.panel
    panel.step_list.setCurrentRow(2)
    click(qtbot, panel.run_button)
    qtbot.waitUntil(lambda: wt.running == 2, timeout=10000)
    click(qtbot, panel.cancel_button)
    assert w.jobs.wait(20000)
    qtbot.wait(50)
    assert wt.statuses()[:3] == ["done", "done", "not run"]
    assert w.document.project.calibration is None


@pytest.mark.slow
def test_rerun_from_an_earlier_step_marks_later_steps_stale(qtbot, room):
    w = make_window(qtbot, room[0])
    wt, panel = w.walkthrough, w.walkthrough.panel
    run_all(qtbot, w)
    panel.step_list.setCurrentRow(3)
    panel.option_spins["steps.pep_max_iterations"].setValue(8)  # a changed option: this step and the later ones
    assert wt.statuses() == ["done"] * 3 + ["stale"] * 8 + NA + LINES_STALE
    texts = row_texts(wt)
    assert all("stale" in t for t in texts[3:11]) and not any("stale" in t for t in texts[:3])
    assert panel.step_list.item(5).foreground().color().name() == "#969696"  # greyed
    kept = wt.walk.outcomes[:4]
    click(qtbot, panel.run_button)
    wait_idle(qtbot, wt)
    assert wt.statuses() == ["done"] * 4 + ["stale"] * 7 + NA + LINES_STALE
    assert wt.walk.outcomes[:3] == kept[:3] and wt.walk.outcomes[3] is not kept[3]
    assert wt.walk.outcomes[3].result.options["steps.pep_max_iterations"] == 8
    fourth = wt.walk.outcomes[3]
    click(qtbot, panel.run_all_button)  # runs only what is stale
    wait_idle(qtbot, wt)
    assert wt.statuses() == DONE + NA + LINES and wt.walk.outcomes[3] is fourth


@pytest.mark.slow
def test_editing_matches_makes_the_steps_after_matching_stale(qtbot, room):
    w = make_window(qtbot, room[0])
    wt, panel = w.walkthrough, w.walkthrough.panel
    panel.step_list.setCurrentRow(3)
    click(qtbot, panel.run_button)
    wait_idle(qtbot, wt)
    assert wt.statuses()[:4] == ["done"] * 4
    w.editing.delete_tracks([7, 8], [])  # the user deletes two matches (an undoable edit)
    assert wt.statuses()[:4] == ["done", "stale", "stale", "stale"]
    assert "599" not in panel.pair_label.text() and "598 matches" in panel.pair_label.text()
    run_all(qtbot, w)
    assert wt.statuses() == DONE + NA + LINES
    assert wt.walk.outcomes[wt.walk.index("statistics")].state.n_matches == 598


@pytest.mark.slow
@pytest.mark.serial  # a responsiveness measurement: run alone (make test runs it after the parallel part)
def test_gui_thread_never_blocked_100ms_during_autocalibration(qtbot, room):
    """A 10 ms heartbeat on the GUI thread while every step runs in the background.

    The best of up to three runs counts, as timeit takes the best of its repeats: work that blocks the GUI thread
    (a slot computing on it, a worker holding the GIL) blocks it in every run, while the other processes of a busy
    machine only delay some beats of some runs (a CI run once saw 101 ms that a rerun did not repeat).
    """
    largest = []
    for attempt in range(3):
        w = make_window(qtbot, room[0])
        wt = w.walkthrough
        beats = []
        timer = QTimer()
        timer.setInterval(10)
        timer.timeout.connect(lambda: beats.append(time.perf_counter()))
        timer.start()
        qtbot.wait(100)
        click(qtbot, wt.panel.run_all_button)
        t0 = time.perf_counter()
        wait_idle(qtbot, wt)
        seconds = time.perf_counter() - t0
        qtbot.wait(50)
        timer.stop()
        assert wt.statuses() == DONE + NA + LINES
        assert seconds > 0.5  # a real job ran (not only the bookkeeping)
        largest.append(np.diff(beats).max())
        print(f"walkthrough run {attempt + 1}: {seconds:.2f} s, {len(beats)} beats, "
              f"largest gap {1000 * largest[-1]:.1f} ms")
        w.close()
        if largest[-1] < 0.100:
            break
    assert min(largest) < 0.100, [f"{1000 * g:.1f} ms" for g in largest]


# ---- epipolar curves ---------------------------------------------------------------------------------------
def selection_polylines(layer):
    path = layer.item.path()
    return [np.array([[p.x(), p.y()] for p in poly]) for poly in path.toSubpathPolygons()]


def test_epipolar_curves_of_true_matches_pass_through_their_partners(qtbot, tmp_path):
    folder, truth = copy_sample(tmp_path / "clean", noise_px=0.0, outlier_fraction=0.0)
    w = make_window(qtbot, folder)
    w.editing.tabs.setCurrentWidget(w.editing.pair_view)
    epi = w.walkthrough.epipolar
    cam = truth.camera
    epi.set_geometry(cam, cam, truth.E)  # the true geometry: independent of any estimate
    ids = [3, 100, 250, 400, 590]
    w.editing.pair_view.set_selection(set(ids))
    # drawn in view 1: one curve per selected match of view 0; each passes its partner within 1 px
    curves1 = selection_polylines(epi.selection[1])
    curves0 = selection_polylines(epi.selection[0])
    for tid in ids:
        assert distance_to_curves(truth.clean[tid, 2:], curves1) < 1.0
        assert distance_to_curves(truth.clean[tid, :2], curves0) < 1.0
    # hover: move the mouse over a match in view 0, its curve appears in view 1
    v0 = w.editing.pair_view.views[0]
    x, y = truth.clean[250, :2]
    v0.fit()
    v0.zoom_by(8.0)
    v0.centerOn(x, y)
    pos = v0.mapFromScene(QPointF(x, y))
    scene = v0.mapToScene(pos)
    assert math.hypot(scene.x() - x, scene.y() - y) < 0.2
    event = QMouseEvent(QEvent.Type.MouseMove, QPointF(pos), QPointF(v0.viewport().mapToGlobal(pos)),
                        Qt.MouseButton.NoButton, Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier)
    QApplication.sendEvent(v0.viewport(), event)
    hover = selection_polylines(epi.hover[1])
    assert hover and distance_to_curves(truth.clean[250, 2:], hover) < 1.0
    assert distance_to_curves(truth.clean[100, 2:], hover) > 3.0  # another point is not on it
    # turning the curves off removes them
    w.walkthrough.epipolar_action.setChecked(False)
    assert not selection_polylines(epi.selection[1]) and not selection_polylines(epi.hover[1])


@pytest.mark.slow
def test_epipolar_curves_follow_the_estimate(qtbot, room):
    folder, truth = room
    w = make_window(qtbot, folder)
    run_all(qtbot, w)
    epi = w.walkthrough.epipolar
    assert epi.cameras is not None
    inl = np.flatnonzero(~truth.outlier)[::25]
    far = []
    for k in inl:
        curves = epi.curves_from(0, truth.clean[k, :2])
        far.append(distance_to_curves(truth.clean[k, 2:], curves))
    far = np.array(far)
    print(f"distance of true partners to the estimated curves: median {np.median(far):.3f}, max {far.max():.3f} px")
    assert far.max() < 1.0


def test_a_project_calibrated_before_shows_its_lens_until_a_step_runs(qtbot, room):
    """A project that already holds a calibration (from ``omnisfm reconstruct`` or an earlier session): before
    any step runs, the walkthrough says so, names the model and plots its theta(r); an uncalibrated project
    says only "not run yet"."""
    from dataclasses import replace

    from core.io.project import save_project

    folder, truth = room
    w = make_window(qtbot, folder)
    panel = w.walkthrough.panel
    panel.step_list.setCurrentRow(0)
    assert "not run yet" in panel.details.text() and "already holds" not in panel.details.text()
    assert not panel.theta_plot.has_data()
    w.close()
    save_project(replace(load_project(folder), calibration=truth.camera), folder)
    w = make_window(qtbot, folder)
    panel = w.walkthrough.panel
    panel.step_list.setCurrentRow(1)
    text = panel.details.text()
    assert "already holds a calibration" in text and truth.camera.model.name in text
    assert panel.theta_plot.has_data() and [c[2] for c in panel.theta_plot.curves] == ["project calibration"]
