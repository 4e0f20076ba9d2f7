"""Lines in the app, driven as a user would (offscreen): "Auto-match lines" on the fish-eye room sample finds the
edges the command line's line stage finds for the pair, as one undoable edit whose tracks are edited like drawn
ones; the walkthrough's Lines step reports what ``omnisfm reconstruct`` reports; line mode places an end point at
every click, also on a point marker, and says which; epipolar curves have a colour of their own."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from PySide6.QtCore import Qt
from PySide6.QtGui import QColor
from PySide6.QtWidgets import QMessageBox, QToolButton

from app import edits
from core.io.project import load_project, save_project
from core.scene.tracks import LineTracks
from tests.cli_helpers import run_omnisfm
from tests.gui.editing_helpers import SAMPLE, click, drag, open_window, sample_copy
from widgets import correspondence_view as cv
from widgets.epipolar_overlay import EPIPOLAR_COLOR

pytestmark = pytest.mark.gui


@pytest.fixture(autouse=True)
def no_modal_dialogs(monkeypatch):
    """A failing job would open a modal box offscreen and hang the test: fail instead."""
    def fail(_parent, title, message, *a, **k):
        raise AssertionError(f"{title}: {message}")
    monkeypatch.setattr(QMessageBox, "critical", fail)


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory):
    """The sample after ``omnisfm reconstruct`` (its calibration, poses and line tracks) and RESULT.json."""
    folder = tmp_path_factory.mktemp("reconstructed") / "room"
    shutil.copytree(SAMPLE, folder)
    out = folder.parent / "RESULT.json"
    proc = run_omnisfm("reconstruct", folder, "--out", out, "--quiet", timeout=600)
    assert proc.returncode == 0, proc.stderr
    return folder, json.loads(out.read_text())


def _without_lines(src, dst):
    """A copy of project ``src`` without line tracks nor 3D segments."""
    project = load_project(src)
    rec = replace(project.reconstruction, lines3d=np.zeros((0, 6)), line_track_ids=np.zeros(0, np.int64))
    save_project(replace(project, lines=LineTracks.empty(), reconstruction=rec), dst)
    return dst


def _matched(a: np.ndarray, b: np.ndarray, tol_px: float) -> np.ndarray:
    """(len(a),) whether each segment of a (A, 4) has one in b (B, 4) with both end points within tol_px."""
    return edits._same_segments(a, b, tol_px).any(axis=1)


@pytest.mark.slow
def test_auto_match_lines_finds_the_edges_of_the_cli_stage_and_undo_restores(qtbot, tmp_path, reconstructed):
    folder, result = reconstructed
    cli_ids, cli_0, cli_1 = edits.pair_lines(load_project(folder), 0, 1)
    assert result["lines3d"] == len(cli_ids) >= 40          # the room's edges: the stage finds many
    w = open_window(qtbot, _without_lines(folder, tmp_path / "room"))
    pv = w.editing.pair_view
    assert pv.pair == (0, 1) and len(w.document.project.lines) == 0
    assert pv.automatch_lines_action in w.edit_menu.actions() and pv.automatch_lines_action.isEnabled()
    qtbot.mouseClick(pv.findChild(QToolButton, "automatch_lines_button"), Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(w.document.project.lines) > 0, timeout=120000)
    project = w.document.project
    ids, seg_0, seg_1 = edits.pair_lines(project, 0, 1)
    assert len(ids) >= len(cli_ids)
    # every edge the command line reconstructed is among the app's matches, in both images, to 1 px
    found = _matched(cli_0, seg_0, 1.0) & _matched(cli_1, seg_1, 1.0)
    assert found.all(), f"{int((~found).sum())} of {len(found)} CLI edges not auto-matched"
    assert "Added" in pv.result_label.text() and "epipolar" in pv.result_label.text()
    assert w.undo_stack.undoText().startswith("Auto-match") and "lines" in w.undo_stack.undoText()
    # the two images' arcs are kept in the project's cache (core/io/image_cache.py), as the line stage keeps them
    arcs = sorted((tmp_path / "room" / "cache").glob("arcs-*.npz"))
    assert len(arcs) == 2, arcs
    stamps = [a.stat().st_mtime_ns for a in arcs]
    # a second run adds nothing new (the same edges are there), its arcs read from the cache, not written again
    n = len(ids)
    pv.automatch_lines_action.trigger()
    qtbot.waitUntil(lambda: "no new line matches" in pv.result_label.text(), timeout=120000)
    assert len(edits.pair_lines(w.document.project, 0, 1)[0]) == n
    assert sorted((tmp_path / "room" / "cache").glob("arcs-*.npz")) == arcs
    assert [a.stat().st_mtime_ns for a in arcs] == stamps
    # editable like a drawn line: drag an end point in select mode, then delete the track
    view = pv.views[0]
    view.fit()
    # a track whose first end point no other marker (point or line end) shares within two hit radii, so the press
    # takes that one (a press takes the nearest marker)
    _, point_xy = project.points.in_image(0)
    others = [np.concatenate([np.delete(seg_0.reshape(-1, 2), 2 * k, axis=0), point_xy.reshape(-1, 2)])
              for k in range(len(ids))]
    k = next(k for k in range(len(ids))
             if np.min(np.linalg.norm(others[k] - seg_0[k, :2], axis=1)) * view.zoom > 2 * cv.HIT_PX)
    tid = int(ids[k])
    start = seg_0[k, :2]
    end = start + np.array([12.0, 9.0]) / view.zoom          # 15 screen px away
    pv.set_mode("select")
    released = drag(qtbot, view, start, end)
    moved = w.document.project.lines.obs
    row = moved[(moved[:, 0] == tid) & (moved[:, 1] == 0)][0]
    assert np.linalg.norm(row[2:4] - released) < 1e-6 and np.allclose(row[4:6], seg_0[k, 2:])
    pv.set_selection(set(), {tid})
    w.editing.delete_selected()
    assert tid not in set(w.document.project.lines.track_ids)
    # undo: the delete, the move, the auto-match; the project has no line tracks again
    for _ in range(3):
        w.undo_stack.undo()
    assert len(w.document.project.lines) == 0


@pytest.mark.slow
def test_walkthrough_line_step_reports_the_count_of_omnisfm_reconstruct(qtbot, tmp_path, reconstructed):
    _, result = reconstructed
    w = open_window(qtbot, sample_copy(tmp_path))
    wt, panel = w.walkthrough, w.walkthrough.panel
    k = wt.walk.index("lines")
    assert k == len(wt.walk) - 1 and wt.walk.index("multi_view") == k - 1    # after the multi-view step
    qtbot.mouseClick(panel.run_all_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: wt.running is None and not wt.plan, timeout=300000)
    # the row's verdict is the command line's: the sample's point tracks are noise-free, so the joint adjustment
    # with the lines (which would move θ(r)) is refused, and the row is marked doubtful saying why
    assert wt.statuses()[k] == "doubtful", (wt.statuses(), wt.failed)
    out = wt.walk.outcomes[k]
    assert out.result.verdict == result["lines"]["verdict"]["status"] == "doubtful"
    assert any("the lines disagree with the points" in r for r in out.result.verdict_reasons)
    assert out.result.numbers["lines3d"] == result["lines3d"] and out.result.numbers["joint_kept"] is False
    panel.step_list.setCurrentRow(k)
    text = panel.details.text()
    assert f"{result['lines3d']} 3D line segments" in text and "rejected:" in text
    assert "joint adjustment with the points: the points-only result is kept" in text
    assert "near-parallel pairs" in text and "near-perpendicular pairs" in text
    # a box room: its edges are parallel or square to each other (the renderer's geometry); with each direction
    # within the goal of 1 deg of the truth (issue 22), the angle of two is within sqrt(2) deg
    limit = np.sqrt(2.0) + 0.1
    assert out.result.numbers["median_parallel_deg"] < limit and out.result.numbers["median_perpendicular_deg"] < limit
    assert panel.histogram.has_data() and "Line residuals" in panel.histogram.title
    project = w.document.project
    assert len(project.reconstruction.lines3d) == result["lines3d"]
    assert set(project.reconstruction.line_track_ids) <= set(project.lines.track_ids)
    assert w.undo_stack.undoText() == "Walkthrough: Lines (3D segments over all images)"


def test_hand_drawn_line_tracks_are_triangulated_by_the_line_step(qtbot, tmp_path, reconstructed):
    """A line drawn by hand on an edge the stage found (its end points on the edge's image, a tenth of the way in
    from the stage's: another drawing of it) becomes a 3D segment of its own id along the stage's line."""
    from core.cameras.line_images import segment_images
    from core.pipeline.lines.multi_view_lines import project_cameras, reconstruct_project_lines

    folder, result = reconstructed
    project = load_project(folder)
    ids, seg_0, seg_1 = edits.pair_lines(project, 0, 1)
    k = int(np.argmax(np.linalg.norm(seg_0[:, 2:] - seg_0[:, :2], axis=1)))      # the longest edge
    cameras = project_cameras(project)
    inner = {}
    for image, seg in ((0, seg_0[k]), (1, seg_1[k])):
        curve, _ = segment_images(cameras[image], seg, 21)
        inner[image] = np.concatenate([curve[0, 2], curve[0, -3]])
    hand = _without_lines(folder, tmp_path / "hand")
    drawn, tid = edits.add_line_track(load_project(hand), inner)

    updated, lines = reconstruct_project_lines(drawn)
    assert len(lines) == result["lines3d"] + 1
    assert tid in set(lines.track_ids) and tid in set(updated.lines.track_ids)
    mine = lines.segments[list(lines.track_ids).index(tid)]
    d = mine[3:] - mine[:3]
    auto = np.array(result["lines"]["segments"])[list(result["lines"]["track_ids"]).index(int(ids[k]))]
    e = auto[3:] - auto[:3]
    cos = abs(d @ e) / np.linalg.norm(d) / np.linalg.norm(e)
    assert np.degrees(np.arccos(min(cos, 1.0))) < 1.0


def test_line_mode_places_end_points_on_point_markers_with_feedback(qtbot, tmp_path):
    w = open_window(qtbot, sample_copy(tmp_path))
    pv = w.editing.pair_view
    project = w.document.project
    n_points, n_lines = len(project.points), len(project.lines)
    _, xy0 = project.points.in_image(0)
    _, xy1 = project.points.in_image(1)
    pv.set_mode("lines")
    assert "line mode" in pv.status.text()
    clicks = [(0, xy0[0]), (0, xy0[5]), (1, xy1[0]), (1, xy1[5])]          # each exactly on a point marker
    texts = ["line endpoint 1 of 2 in the left view", "line endpoint 2 of 2 in the left view",
             "line endpoint 1 of 2 in the right view"]
    placed = []
    for n, (side, xy) in enumerate(clicks):
        placed.append(click(qtbot, pv.views[side], *xy))
        if n < 3:
            assert texts[n] in pv.status.text(), pv.status.text()
            assert len(pv.views[side].pending) == (n % 2) + 1       # a marker at every click
        assert not pv.selected_points                               # the marker under it is not selected
    lines = w.document.project.lines
    assert len(lines.track_ids) == len(project.lines.track_ids) + 1 and len(w.document.project.points) == n_points
    new = lines.obs[lines.track_column == lines.track_ids.max()]
    np.testing.assert_allclose(new[new[:, 1] == 0][0, 2:], np.ravel(placed[:2]))
    np.testing.assert_allclose(new[new[:, 1] == 1][0, 2:], np.ravel(placed[2:]))
    assert len(lines) == n_lines + 2 and not any(len(v.pending) for v in pv.views)
    # select mode presses a marker again (it selects the point)
    pv.set_mode("select")
    click(qtbot, pv.views[0], *xy0[0])
    assert pv.selected_points or pv.selected_lines, (pv.selected_points, pv.selected_lines)


def test_epipolar_curves_have_a_colour_of_their_own():
    def apart(a: QColor, b: QColor) -> float:
        return float(np.linalg.norm(np.array(a.getRgb()[:3]) - np.array(b.getRgb()[:3])))
    for name in ("LINE", "NEUTRAL", "INLIER", "OUTLIER", "SELECTED", "PENDING"):
        assert apart(EPIPOLAR_COLOR, getattr(cv, name)) > 100, name


@pytest.mark.vtk
def test_clicking_a_3d_segment_selects_its_line_track(qtbot, tmp_path, reconstructed):
    """The real signal path: a click in the VTK pane on a segment (away from every point) -> line_picked -> the
    segment highlighted and its line track selected in both images of the pair view."""
    from app.document import Document
    from app.main_window import MainWindow
    from tests.gui.test_scene_view import click as click_3d, display_of

    folder, _ = reconstructed
    project = load_project(folder)
    window = MainWindow(Document(project), show_3d=True)
    qtbot.addWidget(window, before_close_func=lambda win: win.undo_stack.setClean())
    window.resize(2000, 900)
    window.show()
    qtbot.waitExposed(window)
    splitter = window.project_page
    splitter.setSizes([150] + [300] * (splitter.count() - 2) + [700])
    qtbot.wait(200)
    sv = window.scene_view
    sv.reset_view()
    renderer = sv.plotter.renderer
    rec = project.reconstruction
    w, h = renderer.GetSize()
    points = np.array([display_of(renderer, X)[:2] for X in rec.points3d])
    chosen = None
    for k, seg in enumerate(np.asarray(rec.lines3d)):       # a segment's midpoint far from every drawn point
        mid = np.array(display_of(renderer, 0.5 * (seg[:3] + seg[3:]))[:2])
        if 20 < mid[0] < w - 20 and 20 < mid[1] < h - 20 and np.min(np.linalg.norm(points - mid, axis=1)) > 15:
            chosen = (k, mid)
            break
    assert chosen is not None
    k, mid = chosen
    tid = int(rec.line_track_ids[k])
    click_3d(sv, *mid)
    assert sv.highlighted_line == tid and sv.highlighted_track is None
    pv = window.editing.pair_view
    assert pv.selected_lines == {tid} and all(v.selected_lines == {tid} for v in pv.views)
    seen = set(project.lines.image_column[project.lines.track_column == tid].astype(int).tolist())
    assert set(pv.pair) <= seen
    # empty space clears the highlight
    click_3d(sv, 3, 3)
    assert sv.highlighted_line is None
