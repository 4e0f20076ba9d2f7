"""The correspondence editor driven like a user: clicks in the pair view, drags, Del, the table,
lines, the inlier filter, automatic matching, undo/redo of every edit, save -> reopen."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QPointF, Qt
from PySide6.QtWidgets import QApplication

from core.io.project import load_project, save_project
from tests.gui.editing_helpers import click, drag, empty_spot, open_window, sample_copy

pytestmark = pytest.mark.gui


@pytest.fixture
def window(qtbot, tmp_path):
    w = open_window(qtbot, sample_copy(tmp_path))
    w.editing.tabs.setCurrentWidget(w.editing.pair_view)
    qtbot.wait(20)
    return w



def test_click_a_point_and_its_match_adds_one_undoable_track(qtbot, window):
    pv, doc = window.editing.pair_view, window.document
    before = doc.project
    pv.mode_actions["points"].trigger()
    left, right = pv.views
    p_left = empty_spot(left, before, 0, (300, 700))
    p_right = empty_spot(right, before, 1, (320, 690))
    got_left = click(qtbot, left, *p_left)
    assert len(doc.project.points) == len(before.points)  # waits for the match
    assert len(left.pending) == 1 and "other view" in pv.status.text()
    got_right = click(qtbot, right, *p_right)
    after = doc.project
    assert after.points.n_tracks == before.points.n_tracks + 1
    tid = int(after.points.track_ids.max())
    tol = 1.0 / left.zoom  # one screen pixel, in image pixels
    np.testing.assert_allclose(after.points.observation(tid, 0), got_left, atol=1e-9)
    np.testing.assert_allclose(after.points.observation(tid, 0), p_left, atol=tol)
    np.testing.assert_allclose(after.points.observation(tid, 1), p_right, atol=tol)
    np.testing.assert_allclose(after.points.observation(tid, 1), got_right, atol=1e-9)
    assert window.isWindowModified() and pv.selected_points == {tid}
    assert window.editing.table.selected_ids() == {tid}  # the new track is selected in the table too
    window.undo_stack.undo()
    assert doc.project.points.n_tracks == before.points.n_tracks and not window.isWindowModified()
    window.undo_stack.redo()
    np.testing.assert_allclose(doc.project.points.observation(tid, 1), got_right)


def test_extend_a_selected_track_into_the_other_view(qtbot, tmp_path):
    folder = sample_copy(tmp_path)
    project = load_project(folder)
    pts = project.points
    keep = ~((pts.track_column == 5) & (pts.image_column == 1))  # track 5 only in image 0
    from dataclasses import replace

    from core.scene.tracks import Tracks
    save_project(replace(project, points=Tracks(pts.obs[keep])))
    w = open_window(qtbot, folder)
    pv = w.editing.pair_view
    w.editing.tabs.setCurrentWidget(pv)
    left, right = pv.views
    x0, y0 = w.project.points.observation(5, 0)
    click(qtbot, left, x0, y0)  # select mode: pressing the marker selects the track
    assert pv.selected_points == {5}
    pv.mode_actions["points"].trigger()
    target = empty_spot(right, w.project, 1, (500, 500))
    got = click(qtbot, right, *target)
    np.testing.assert_allclose(w.project.points.observation(5, 1), got)
    w.undo_stack.undo()
    with pytest.raises(ValueError):
        w.project.points.observation(5, 1)


def test_drag_moves_a_point_as_one_command_with_a_magnifier(qtbot, window):
    pv, doc = window.editing.pair_view, window.document
    left = pv.views[0]
    tid = 7
    start = doc.project.points.observation(tid, 0)
    depth = window.undo_stack.count()
    seen = []
    end = drag(qtbot, left, start, start + np.array([25.0, -15.0]), steps=6,
               during=lambda: seen.append(left.magnifier.isVisible()))
    assert seen == [True] and not left.magnifier.isVisible()
    assert window.undo_stack.count() == depth + 1  # six mouse moves, one command
    np.testing.assert_allclose(doc.project.points.observation(tid, 0), end)
    assert np.linalg.norm(end - start - [25.0, -15.0]) < 2.0 / left.zoom
    np.testing.assert_allclose(doc.project.points.observation(tid, 1),
                               load_project(doc.project.folder).points.observation(tid, 1))
    window.undo_stack.undo()
    np.testing.assert_allclose(doc.project.points.observation(tid, 0), start)
    window.undo_stack.redo()
    np.testing.assert_allclose(doc.project.points.observation(tid, 0), end)


def test_magnifier_shows_the_image_around_the_cursor(qtbot, window):
    left = window.editing.pair_view.views[0]
    x, y = 400.0, 380.0
    left.update_magnifier(QPointF(x, y), QPointF(300, 300))
    shot = left.magnifier.pixmap().toImage()
    full = left.image
    c = shot.width() / 2
    # magnifier pixel (c + 4 u + 2, c + 4 v + 2) shows image pixel (x + u, y + v): 4x zoom, centred
    diffs, shifted = [], []
    for u in range(-12, 13, 3):
        for v in (-12, -7, 6, 11):  # off the crosshair
            got = shot.pixelColor(int(c + 4 * u + 2), int(c + 4 * v + 2))
            for ref, out in ((full.pixelColor(int(x + u), int(y + v)), diffs),
                             (full.pixelColor(int(x + u + 9), int(y + v - 9)), shifted)):
                out.append(abs(got.red() - ref.red()) + abs(got.green() - ref.green())
                           + abs(got.blue() - ref.blue()))
    assert np.median(diffs) < 30 and np.median(diffs) < 0.5 * np.median(shifted)


def test_linked_selection_and_delete_key(qtbot, window):
    pv, table, doc = window.editing.pair_view, window.editing.table, window.document
    n = doc.project.points.n_tracks
    x, y = doc.project.points.observation(11, 1)
    click(qtbot, pv.views[1], x, y)  # select in the right view
    assert pv.selected_points == {11} and table.selected_ids() == {11}
    assert pv.views[0].selected_points == {11}  # highlighted in the other view as well
    table.selectRow(table.row_of(20))  # select in the table
    assert pv.selected_points == {20} and pv.views[1].selected_points == {20}
    pv.views[0].setFocus()
    qtbot.keyClick(pv.views[0].viewport(), Qt.Key.Key_Delete)
    assert doc.project.points.n_tracks == n - 1 and 20 not in doc.project.points.track_ids
    assert table.row_of(20) is None and table.model().rowCount() == n - 1
    qtbot.keyClick(pv.views[0].viewport(), Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    assert doc.project.points.n_tracks == n and table.row_of(20) is not None
    qtbot.keyClick(pv.views[0].viewport(), Qt.Key.Key_Z,
                   Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier)
    assert doc.project.points.n_tracks == n - 1


def test_add_a_line_match_by_clicking_endpoints(qtbot, window):
    pv, doc = window.editing.pair_view, window.document
    left, right = pv.views
    pv.views[0].setFocus()
    qtbot.keyClick(left.viewport(), Qt.Key.Key_L)  # the shortcut of "Add lines"
    assert pv.mode == "lines"
    ends_left = [empty_spot(left, doc.project, 0, p) for p in ((200, 300), (400, 320))]
    ends_right = [empty_spot(right, doc.project, 1, p) for p in ((210, 310), (420, 330))]
    got = [click(qtbot, left, *ends_left[0]), click(qtbot, right, *ends_right[0]),
           click(qtbot, left, *ends_left[1])]
    assert len(doc.project.lines) == 0 and len(left.pending) == 2
    got.append(click(qtbot, right, *ends_right[1]))
    assert doc.project.lines.n_tracks == 1
    np.testing.assert_allclose(doc.project.lines.observation(0, 0), np.r_[got[0], got[2]])
    np.testing.assert_allclose(doc.project.lines.observation(0, 1), np.r_[got[1], got[3]])
    assert len(left.line_ids) == 1 and len(right.line_ids) == 1  # drawn in both views
    window.undo_stack.undo()
    assert len(doc.project.lines) == 0 and len(left.line_ids) == 0


def test_inliers_are_coloured_and_filtered(qtbot, tmp_path):
    from dataclasses import replace

    folder = sample_copy(tmp_path)
    project = load_project(folder)
    inlier = np.ones(len(project.points), bool)
    outlier_tracks = [2, 9, 30]
    inlier[np.isin(project.points.track_column, outlier_tracks)] = False
    save_project(replace(project, point_inlier=inlier))
    w = open_window(qtbot, folder)
    pv = w.editing.pair_view
    left = pv.views[0]
    red = set(left.point_ids[left.point_state == 2].tolist())
    green = left.point_state == 1
    assert red == set(outlier_tracks) and green.sum() == project.points.n_tracks - 3
    # the colours on screen: an outlier marker is red, an inlier marker green
    w.editing.tabs.setCurrentWidget(pv)
    qtbot.wait(20)
    shot = left.viewport().grab().toImage()
    for tid, want in ((2, "r"), (0, "g")):
        p = left.mapFromScene(*project.points.observation(tid, 0))
        c = shot.pixelColor(p)
        assert (c.red() > 200 and c.green() < 80) if want == "r" else (c.green() > 180 and c.red() < 100)
    pv.filter_combo.setCurrentIndex(2)  # outliers
    assert set(left.point_ids.tolist()) == set(outlier_tracks)
    assert w.editing.table.model().rowCount() == 3
    assert w.editing.table.model().data(w.editing.table.model().index(0, 5)) == "no"
    pv.filter_combo.setCurrentIndex(1)
    assert len(left.point_ids) == project.points.n_tracks - 3
    pv.filter_combo.setCurrentIndex(0)
    assert len(left.point_ids) == project.points.n_tracks


def test_edits_survive_save_and_reopen(qtbot, window, tmp_path):
    pv, doc = window.editing.pair_view, window.document
    pv.mode_actions["points"].trigger()
    a = click(qtbot, pv.views[0], *empty_spot(pv.views[0], doc.project, 0, (250, 650)))
    b = click(qtbot, pv.views[1], *empty_spot(pv.views[1], doc.project, 1, (260, 640)))
    pv.mode_actions["select"].trigger()
    start = doc.project.points.observation(4, 1)
    end = drag(qtbot, pv.views[1], start, start + [10.0, 10.0])
    assert window.save()
    assert not window.isWindowModified()
    again = load_project(doc.project.folder)
    tid = int(again.points.track_ids.max())
    np.testing.assert_allclose(again.points.observation(tid, 0), a)
    np.testing.assert_allclose(again.points.observation(tid, 1), b)
    np.testing.assert_allclose(again.points.observation(4, 1), end)


def _half_size_sample(folder):
    """The room sample at half resolution (faster SIFT): images, view fields and tracks scaled."""
    import cv2

    from core.scene.project import ImageInfo, Project
    from core.scene.tracks import Tracks
    from tests.gui.editing_helpers import SAMPLE

    src = load_project(SAMPLE)
    (folder / "images").mkdir(parents=True)
    images = []
    for k, im in enumerate(src.images):
        img = cv2.imread(str(src.image_path(k)))
        small = cv2.resize(img, (im.size[0] // 2, im.size[1] // 2), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(folder / im.path), small)
        vf = im.view_field
        half = type(vf)(((vf.center[0] + 0.5) / 2 - 0.5, (vf.center[1] + 0.5) / 2 - 0.5),
                        (vf.semi_axes[0] / 2, vf.semi_axes[1] / 2), vf.angle_deg)
        images.append(ImageInfo(im.path, (im.size[0] // 2, im.size[1] // 2), half))
    obs = src.points.obs.copy()
    obs[:, 2:] = (obs[:, 2:] + 0.5) / 2 - 0.5
    save_project(Project("half", tuple(images), points=Tracks(obs), folder=folder), folder)
    return folder


def test_auto_match_runs_as_a_job_and_is_one_undoable_step(qtbot, tmp_path):
    w = open_window(qtbot, _half_size_sample(tmp_path / "half"))
    pv, doc = w.editing.pair_view, w.document
    n = doc.project.points.n_tracks
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        pv.automatch_action.trigger()
        assert w.jobs.busy  # off the GUI thread
    added = doc.project.points.n_tracks - n
    assert added > 100
    ids, xy0, xy1 = doc.project.points.pair(0, 1)
    new = ids >= n
    vf0, vf1 = (im.view_field for im in doc.project.images)
    assert vf0.contains(xy0[new]).all() and vf1.contains(xy1[new]).all()
    # the sample's ground-truth tracks give the true image motion: a match near a ground-truth
    # track in image 0 moves like it (the motion field is smooth over 8 px)
    gt0, gt1 = xy0[~new], xy1[~new]
    d = np.linalg.norm(xy0[new][:, None] - gt0[None], axis=2)
    k = np.argmin(d, axis=1)
    close = d[np.arange(len(k)), k] < 8
    flow_gt = gt1[k[close]] - gt0[k[close]]
    flow = xy1[new][close] - xy0[new][close]
    assert close.sum() > 20 and np.median(np.linalg.norm(flow - flow_gt, axis=1)) < 5
    assert w.undo_stack.undoText().startswith("Auto-match") and w.isWindowModified()
    assert w.editing.table.model().rowCount() == n + added
    w.undo_stack.undo()
    assert doc.project.points.n_tracks == n and w.editing.table.model().rowCount() == n
    QApplication.processEvents()


def test_actions_have_tooltips_and_zoom_shortcuts(qtbot, window):
    e, f = window.editing, window.file_features
    actions = [f.new_action, f.new_folder_action, e.delete_action, e.zoom_in_action, e.zoom_out_action,
               e.fit_action, e.one_to_one_action, e.pair_view.automatch_action, e.pair_view.cancel_action,
               e.viewfield_editor.detect_action, e.viewfield_editor.collect_action,
               window.undo_action, window.redo_action, *e.pair_view.mode_actions.values()]
    for act in actions:
        assert act.toolTip() and act.toolTip() != act.text().replace("&", ""), act.text()
    assert window.redo_action.shortcuts()[0].toString() == "Ctrl+Shift+Z"
    left, right = e.pair_view.views
    fitted = left.zoom
    qtbot.keyClick(window, Qt.Key.Key_1, Qt.KeyboardModifier.ControlModifier)
    assert left.zoom == pytest.approx(1.0) and right.zoom == pytest.approx(1.0)
    qtbot.keyClick(window, Qt.Key.Key_0, Qt.KeyboardModifier.ControlModifier)
    assert left.zoom == pytest.approx(fitted)


def test_the_in_both_filter_hides_tracks_that_the_other_image_does_not_see(window):
    """In a project of many images a pair shows, under All, the tracks of either image; "In both" keeps those
    seen in both. Without inlier flags the Inliers / Outliers entries cannot be chosen."""
    from dataclasses import replace

    from app.commands_undo import push_edit
    from core.scene.tracks import Tracks

    pv, doc = window.editing.pair_view, window.document
    obs = doc.project.points.obs
    lone = [3, 7, 11]
    keep = ~(np.isin(obs[:, 0], lone) & (obs[:, 1] == 1))  # these tracks lose their image-1 observation
    push_edit(window.undo_stack, doc, replace(doc.project, points=Tracks(obs[keep]), point_inlier=None), "points",
              "Drop three observations")
    left, right = pv.views
    n = doc.project.points.n_tracks
    assert len(left.point_ids) == n and len(right.point_ids) == n - 3
    model = pv.filter_combo.model()
    assert not model.item(1).isEnabled() and not model.item(2).isEnabled() and model.item(3).isEnabled()
    pv.filter_combo.setCurrentIndex(3)
    assert pv.filter == "both"
    assert set(left.point_ids.tolist()) == set(right.point_ids.tolist()) and not set(lone) & set(left.point_ids)
    assert window.editing.table.model().rowCount() == n - 3
    pv.filter_combo.setCurrentIndex(0)
    assert len(left.point_ids) == n
