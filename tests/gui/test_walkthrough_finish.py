"""The last walkthrough steps and the calibrated drawing of lines, driven as a user would (offscreen):
the noncentral refinement of a para-catadioptric pair, the multi-view step of a turntable sequence, both
disabled with their reason where they do not apply, and line correspondences drawn as the images of their
great circles once the camera is calibrated."""

from __future__ import annotations

import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QMessageBox

from app.main_window import SAMPLES_DIR
from core.geometry.sphere_lines import great_circle_through
from core.geometry.rotations import angle_between_rotations
from core.io.project import load_project, save_project
from core.scene.tracks import Tracks
from tests.conftest import screenshot_folder
from tests.gui.editing_helpers import click, empty_spot, open_window, sample_copy
from tests.gui.sequence_samples import write_sequence
from tests.gui.walkthrough_samples import ground_truth, pair_matches, wait_idle

pytestmark = pytest.mark.gui
SIGMA_PX = 0.5


@pytest.fixture(autouse=True)
def no_modal_dialogs(monkeypatch):
    """A failing job would open a modal box offscreen and hang the test: fail instead."""
    def fail(_parent, title, message, *a, **k):
        raise AssertionError(f"{title}: {message}")
    monkeypatch.setattr(QMessageBox, "critical", fail)
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.StandardButton.Discard)



def row_of(wt, key):
    return wt.walk.index(key)


def test_steps_that_do_not_apply_are_disabled_with_the_reason(qtbot, tmp_path):
    """A fish-eye pair: no mirror to refine, only two images."""
    w = open_window(qtbot, sample_copy(tmp_path))
    wt, panel = w.walkthrough, w.walkthrough.panel
    for key, words in (("noncentral", "catadioptric"), ("multi_view", "at least 3 images")):
        item = panel.step_list.item(row_of(wt, key))
        assert not (item.flags() & Qt.ItemFlag.ItemIsEnabled)
        assert words in item.toolTip() and "n/a" in item.text()
        panel.step_list.setCurrentRow(row_of(wt, key))
        assert not panel.run_button.isEnabled() and words in panel.run_button.toolTip()
        assert words in panel.details.text()
    # a runnable step enables the button again; the paracatadioptric family enables the noncentral step
    panel.step_list.setCurrentRow(2)
    assert panel.run_button.isEnabled()
    panel.family_combo.setCurrentText("paracatadioptric")
    item = panel.step_list.item(row_of(wt, "noncentral"))
    assert item.flags() & Qt.ItemFlag.ItemIsEnabled and "Noncentral" in item.text()
    assert not panel.step_list.item(row_of(wt, "multi_view")).flags() & Qt.ItemFlag.ItemIsEnabled
    # the noncentral options: the mirror, the lens distance and the baseline (no threshold, no seed)
    panel.step_list.setCurrentRow(row_of(wt, "noncentral"))
    visible = {name for name, spin in panel.option_spins.items() if spin.isVisibleTo(panel)}
    assert visible == {"noncentral.iterations", "mirror_mm", "lens_distance_mm", "baseline_m"}


def _para_copy(tmp_path, n_tracks=200, seed=3):
    """The para-catadioptric sample with its first n_tracks matches and Gaussian noise of SIGMA_PX."""
    folder = tmp_path / "para"
    shutil.copytree(SAMPLES_DIR / "paracatadioptric_room", folder)
    project = load_project(folder)
    m = pair_matches(project)[:n_tracks]
    m = m + np.random.default_rng(seed).normal(0.0, SIGMA_PX, m.shape)
    ids = np.arange(len(m), dtype=float)
    obs = np.concatenate([np.column_stack([ids, np.zeros(len(m)), m[:, :2]]),
                          np.column_stack([ids, np.ones(len(m)), m[:, 2:]])])
    save_project(replace(project, points=Tracks(obs), point_inlier=None, calibration=None, reconstruction=None),
                 folder)
    return folder


@pytest.mark.slow
def test_noncentral_refinement_of_a_paracatadioptric_pair(qtbot, tmp_path):
    w = open_window(qtbot, _para_copy(tmp_path))
    wt, panel = w.walkthrough, w.walkthrough.panel
    assert wt.walk.family == "paracatadioptric"
    k = row_of(wt, "noncentral")
    panel.step_list.setCurrentRow(k)
    panel.option_spins["baseline_m"].setValue(2.0)        # the user's baseline: the mirror fixes the scale
    assert wt.walk.option_values(k)["baseline_m"] == 2.0
    qtbot.mouseClick(panel.run_button, Qt.MouseButton.LeftButton)   # runs the earlier steps first
    qtbot.waitUntil(lambda: wt.running == k, timeout=60000)
    qtbot.mouseClick(panel.cancel_button, Qt.MouseButton.LeftButton)   # cancel the refinement itself
    wait_idle(qtbot, wt)
    # the mirror's lens model is chosen by its ladder (adjusted per model): the bundle-adjustment passes are skipped
    assert wt.statuses()[k] == "not run" and wt.statuses()[row_of(wt, "lens_choice")] == "done"
    assert wt.statuses()[row_of(wt, "bundle")] == "skipped"
    assert w.undo_stack.undoText().startswith("Walkthrough: Result")
    panel.step_list.setCurrentRow(k)
    qtbot.mouseClick(panel.run_button, Qt.MouseButton.LeftButton)   # rerun: only the refinement runs now
    wait_idle(qtbot, wt)
    # the matches are the project's: no guided matching; two images: no multi-view step
    # (and the line step, after it, not run by the step's Run)
    assert wt.statuses() == ["unavailable" if wt.walk.unavailable(m) else "not run" if wt.walk.specs[m].key == "lines"
                             else "skipped" if wt.walk.specs[m].key == "bundle" else "done"
                             for m in range(len(wt.walk))], wt.failed
    out = wt.walk.outcomes[k]
    # the data are central with sigma = 0.5 px: the rig fits them to the ML bound sigma sqrt((N - d) / N) per
    # coordinate, N = 4 n measurements, d = 3 n points + 8 rig parameters + 5 pose
    n = out.inliers
    assert n >= 190
    per_coordinate = math.sqrt(np.mean(out.result.residuals_px ** 2) / 2)
    bound = SIGMA_PX * math.sqrt((4 * n - 3 * n - 13) / (4 * n))
    assert 0.85 * bound < per_coordinate < 1.15 * bound
    text = panel.details.text()
    # the data are central: BIC keeps the central model, says so, and shows the rig's numbers for comparison
    assert "noncentral parabolic mirror" in text and "f = " in text and "±" in text
    assert "the project uses the central model" in text and "held at their prior" in text
    assert out.result.numbers["kept"] == "central" and out.result.model == "paracatadioptric"
    assert out.result.numbers["bic"]["central"] < out.result.numbers["bic"]["noncentral"]
    assert "✔" in panel.step_list.item(k).text()
    assert panel.histogram.has_data() and panel.theta_plot.has_data()
    # laid out once the events are processed: the Options box under the step list, not drawn over its last rows
    qtbot.waitUntil(lambda: panel.options_box.geometry().top() >= panel.step_list.geometry().bottom(), timeout=10000)
    shot = screenshot_folder() / "walkthrough_noncentral.png"
    shot.parent.mkdir(parents=True, exist_ok=True)
    assert w.grab().save(str(shot))
    # theta(r) of the rig (along +x from the axis image: a tilted lens makes it direction dependent) against the
    # central camera of the result (the lens-model choice's; the bundle passes are skipped): within 3 degrees over
    # most radii
    bundle = wt.walk.outcomes[row_of(wt, "statistics")]
    rig = out.context.noncentral.refined.theta_of_r
    r = rig[:, 0]
    central = np.interp(r, bundle.result.theta_of_r[:, 0], bundle.result.theta_of_r[:, 1])
    inner = (r > 0.2 * r.max()) & (r < 0.95 * r.max())
    assert np.degrees(np.abs(rig[inner, 1] - central[inner])).max() < 3.0
    # applied as one undoable log record (the project keeps the central calibration and reconstruction, which
    # the rig's points would not fit); the text names the mirror and the user's 2 m baseline
    project = w.document.project
    assert project.log[-1].name == "walkthrough: Noncentral refinement for mirrors"
    assert project.log[-1].params == pytest.approx(out.result.params) and "baseline 2 m" in text
    assert project.calibration.model.name == "paracatadioptric"
    # the project records the comparison: it uses the central model, the rig kept for comparison
    assert project.model_used == "central" and project.noncentral.kept == "central"
    assert project.noncentral.pair == (0, 1) and project.noncentral.std == out.context.noncentral.refined.std
    assert np.linalg.norm(project.reconstruction.cams_from_world[1].t) == pytest.approx(1.0, rel=1e-6)
    assert w.undo_stack.undoText().startswith("Walkthrough: Noncentral")
    n_log = len(project.log)
    w.undo_stack.undo()
    assert len(w.document.project.log) == n_log - 1
    assert wt.statuses()[k] == "not run" and "✔" not in panel.step_list.item(k).text()      # undone, not done
    w.undo_stack.redo()
    assert wt.statuses()[k] == "done"
    # changing an option makes the step stale, visibly
    panel.option_spins["mirror_mm"].setValue(20.0)
    assert wt.statuses()[k] == "stale" and "stale" in panel.step_list.item(k).text()


@pytest.mark.slow
def test_multi_view_step_reconstructs_the_sequence(qtbot, tmp_path):
    # five views 72 degrees apart: three consecutive views share points (the chaining scales need them)
    folder, poses, _ = write_sequence(tmp_path / "seq", n_views=5, step_deg=72.0, n_points=200)
    w = open_window(qtbot, folder)
    wt, panel = w.walkthrough, w.walkthrough.panel
    w.editing.pair_view.set_pair(0, 1)      # the pair this test was written on (it opens on the one most matched)
    k = row_of(wt, "multi_view")
    assert panel.step_list.item(k).flags() & Qt.ItemFlag.ItemIsEnabled
    qtbot.mouseClick(panel.run_all_button, Qt.MouseButton.LeftButton)
    wait_idle(qtbot, wt, 240000)
    statuses = wt.statuses()
    # Five views of a turntable do not determine the lens to the 1 deg a many-view calibration is to reach: the
    # final adjustment's theta(r) deviation at 0.85 r_max is 0.77-1.17 deg, and over the scene's noise seeds 2-5
    # the lens came out -0.52, +0.95, +0.11 and +1.52 deg off there (this seed: 0.24 deg; 400 and 800 points:
    # deviations 0.45-0.60 deg). So the step ends doubtful, saying why, and not with a tick.
    assert statuses[row_of(wt, "noncentral")] == "unavailable" and statuses[k] == "doubtful", wt.failed
    out = wt.walk.outcomes[k]
    assert any(r.startswith("the calibration is not trustworthy: the views do not determine the lens")
               for r in out.result.verdict_reasons), out.result.verdict_reasons
    panel.step_list.setCurrentRow(k)
    text = panel.details.text()
    assert "5 views" in text and "closed" in text and "loop gap after the global bundle adjustment" in text
    names = [Path(im.path).name for im in w.document.project.images]        # the images named by their files
    assert all(f"{names[v]}: camera centre" in text for v in range(5)) and f"pair {names[4]}–{names[0]}" in text
    assert panel.histogram.has_data() and panel.theta_plot.has_data()
    # (docs/screenshots/walkthrough_multi_view.png comes from the walk sample: test_samples_walk_vtk.py)
    assert w.grab().save(str(tmp_path / "walkthrough_multi_view_turntable.png"))
    # the document: every view posed, within a degree and 2 % of the circumference of the truth (world = view 0,
    # scale from the first baseline)
    rec = w.document.project.reconstruction
    assert rec.pose_valid.all() and len(rec.cams_from_world) == 5 and len(rec.points3d) > 150
    p0 = poses[0]
    centres = np.array([-pose.R.T @ pose.t for pose in rec.cams_from_world])
    true_centres = np.array([p0.R @ (p.center - p0.center) for p in poses])
    scale = np.linalg.norm(true_centres[1]) / np.linalg.norm(centres[1])
    assert np.linalg.norm(scale * centres - true_centres, axis=1).max() < 0.02 * 2 * math.pi * 0.3
    for v in range(5):
        assert math.degrees(angle_between_rotations(rec.cams_from_world[v].R, poses[v].R @ p0.R.T)) < 1.0, v
    # per-observation residuals of the histogram: the noise level (no outliers were planted)
    assert np.median(out.result.residuals_px) < 3 * SIGMA_PX
    # the sequence kept the project's tracks and their flags: the table still shows the pair step's residuals
    assert w.document.project.inlier_step == "statistics"
    assert w.editing.table.model_.residual_header == "residual px (Result)"
    assert w.undo_stack.undoText().startswith("Walkthrough: Lines")       # Run all ends with the line step
    w.undo_stack.undo()
    assert w.undo_stack.undoText().startswith("Walkthrough: Multi-view")
    w.undo_stack.undo()
    assert w.document.project.reconstruction.pose_valid.sum() == 2
    assert statuses[k] == "doubtful" and wt.statuses()[k] == "not run"     # undone: shown as not run
    w.undo_stack.redo()                                                   # the multi-view result back
    assert wt.statuses()[k] == "doubtful" and w.document.project.reconstruction.pose_valid.all()
    # an edit in another pair's tracks makes only the multi-view step stale
    project = w.document.project
    keep = project.points.obs[:, 1] != 3
    w.document.set_project(replace(project, points=Tracks(project.points.obs[keep])), "points")
    statuses = wt.statuses()
    # (the pair's own result is doubtful: its 43 inliers cover 6 of the 24 view-field cells, it says so)
    assert statuses[k] == "stale" and statuses[row_of(wt, "statistics")] == "doubtful"
    assert wt.walk.outcomes[row_of(wt, "statistics")].result.verdict_reasons[0].startswith("poor coverage")



def test_lines_are_straight_before_and_great_circle_images_after_calibration(qtbot, tmp_path):
    folder = sample_copy(tmp_path)
    w = open_window(qtbot, folder)
    pv, doc = w.editing.pair_view, w.document
    w.editing.tabs.setCurrentWidget(pv)
    qtbot.wait(20)
    left, right = pv.views
    pv.mode_actions["lines"].trigger()
    # a long segment off the centre: the 190 degree lens bends its image by tens of pixels
    ends = [empty_spot(v, doc.project, k, p) for v, k, p in ((left, 0, (150, 420)), (right, 1, (160, 430)),
                                                              (left, 0, (560, 120)), (right, 1, (570, 130)))]
    for view, p in zip((left, right, left, right), ends):
        click(qtbot, view, *p)
    assert doc.project.lines.n_tracks == 1
    for view in (left, right):
        seg = view.line_segments[0]
        path = view.line_paths()[0]
        assert len(path) == 2 and np.allclose(path, seg.reshape(2, 2))         # straight: the segment itself
    # calibrate: the sample's true camera in the project (what a finished walkthrough does)
    truth = ground_truth(pair_matches(doc.project), np.zeros(600, bool)).camera
    doc.set_project(replace(doc.project, calibration=truth), "calibration")
    for k, view in enumerate((left, right)):
        seg = view.line_segments[0]
        path = view.line_paths()[0]
        assert len(path) > 20
        np.testing.assert_allclose(path[0], seg[:2], atol=1e-6)
        np.testing.assert_allclose(path[-1], seg[2:], atol=1e-6)
        # every drawn point's ray lies on the great circle through the end points' rays
        cam = replace(truth, view_field=doc.project.images[k].view_field)
        ends_rays = cam.pixels_to_rays(seg.reshape(2, 2))
        normal = great_circle_through(ends_rays[0], ends_rays[1])[0]
        assert np.abs(cam.pixels_to_rays(path) @ normal).max() < 1e-6
        # and the path is visibly curved: far from the chord in the middle
        d = seg[2:] - seg[:2]
        rel = path - seg[:2]
        off_chord = np.abs(d[0] * rel[:, 1] - d[1] * rel[:, 0]) / np.linalg.norm(d)
        assert off_chord.max() > 10.0
    # uncalibrated again (undo): straight again
    doc.set_project(replace(doc.project, calibration=None), "calibration")
    assert len(left.line_paths()[0]) == 2
