"""A point picked in the 3D pane shows its track: the pair view switches to two images observing
it, the track is selected (ringed) in both images and its row is selected in the table."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from PySide6.QtGui import QColor, QImage

from app.actions_edit import _pair_showing
from tests.gui.editing_helpers import open_window, viewport_pos
from tests.gui.many_images import write_project
from widgets.correspondence_view import SELECTED

pytestmark = pytest.mark.gui


def _selected_pixels(view, x: float, y: float, half: int = 16) -> int:
    """Pixels of the selection colour in a (2 half)^2 window around scene point (x, y)."""
    view.viewport().repaint()
    image = view.viewport().grab().toImage().convertToFormat(QImage.Format.Format_RGB32)
    p = viewport_pos(view, x, y)
    want = QColor(SELECTED).rgb()
    n = 0
    for u in range(max(p.x() - half, 0), min(p.x() + half, image.width())):
        for v in range(max(p.y() - half, 0), min(p.y() + half, image.height())):
            n += image.pixel(u, v) == want
    return n


def test_pair_choice_keeps_what_it_can():
    assert _pair_showing((0, 1), [0, 1, 5], 8) == (0, 1)     # both seen: keep
    assert _pair_showing((0, 1), [1, 4], 8) == (4, 1)        # right side kept in place
    assert _pair_showing((2, 3), [2, 6, 7], 8) == (2, 6)     # left side kept
    assert _pair_showing((0, 1), [3, 6], 8) == (3, 6)        # neither: first two observers
    assert _pair_showing((0, 1), [5], 8) == (5, 1)           # seen once: any other image beside it


def test_picked_track_selected_in_table_and_ringed_in_both_images(qtbot, tmp_path):
    project = write_project(tmp_path / "p", n_images=6, n_tracks=400, size=512, seed=3)
    window = open_window(qtbot, project.folder)
    ed = window.editing
    start = ed.pair_view.pair                      # (the walkthrough opens on the pair with the most matches)
    pts = project.points
    # a track seen in neither image of the pair shown: the pair must change to show it
    track, image = pts.track_column.astype(int), pts.image_column.astype(int)
    in_start = np.unique(track[np.isin(image, list(start))])
    tid = int(np.setdiff1d(np.unique(track), in_start)[0])
    seen = sorted(image[track == tid].tolist())

    assert ed.show_track(tid)  # what SceneView.point_picked is connected to
    i, j = ed.pair_view.pair
    assert (i, j) == (seen[0], seen[1])
    assert ed.tabs.currentWidget() is ed.pair_view and ed.table_dock.isVisible()
    assert ed.table.selected_ids() == {tid}
    row = ed.table.row_of(tid)
    xy_i = pts.obs[(track == tid) & (image == i), 2:][0]
    xy_j = pts.obs[(track == tid) & (image == j), 2:][0]
    model = ed.table.model()
    shown = [float(model.data(model.index(row, c))) for c in (1, 2, 3, 4)]
    assert np.allclose(shown, [*xy_i, *xy_j], atol=0.006)   # the table shows 2 decimals
    qtbot.waitUntil(lambda: all(v.has_image for v in ed.pair_view.views))
    for view, xy in zip(ed.pair_view.views, (xy_i, xy_j)):
        assert view.selected_points == {tid}
        assert _selected_pixels(view, *xy) > 10           # the white ring around the marker

    # another track of the same pair, far from the first in image i: the pair stays, the ring moves
    ids_pair, a, b = ed.pair_view.filtered_rows()[:3]
    both = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1) & (ids_pair != tid)
    k = np.flatnonzero(both)[np.argmax(np.linalg.norm(a[both] - xy_i, axis=1))]
    other = int(ids_pair[k])
    assert ed.show_track(other) and ed.pair_view.pair == (i, j)
    assert ed.table.selected_ids() == {other}
    assert _selected_pixels(ed.pair_view.views[0], *xy_i) == 0
    assert _selected_pixels(ed.pair_view.views[0], *a[k]) > 10


def test_unknown_track_changes_nothing(qtbot, tmp_path):
    project = write_project(tmp_path / "p", n_images=3, n_tracks=50, size=256, seed=1)
    window = open_window(qtbot, project.folder)
    ed = window.editing
    before = ed.pair_view.pair
    assert not ed.show_track(10_000)
    assert ed.pair_view.pair == before and ed.table.selected_ids() == set()
    assert "no image observations" in window.statusBar().currentMessage()


@pytest.mark.vtk
def test_clicking_a_3d_point_selects_its_track(qtbot, tmp_path):
    """The real signal path: a click in the VTK pane -> point_picked -> table and pair view."""
    from app.document import Document
    from app.main_window import MainWindow
    from core.geometry.transforms import Rigid3
    from core.io.project import load_project, save_project
    from core.scene.project import Reconstruction
    from tests.gui.test_scene_view import click, display_of

    project = write_project(tmp_path / "p", n_images=4, n_tracks=30, size=256, seed=2)
    ids = project.points.track_ids
    rng = np.random.default_rng(0)
    points3d = np.column_stack([rng.uniform(-1, 1, (len(ids), 2)), rng.uniform(3, 5, len(ids))])
    poses = tuple(Rigid3(np.eye(3), [-0.3 * k, 0.0, 0.0]) for k in range(4))
    rec = Reconstruction(poses, np.ones(4, bool), points3d, np.full((len(ids), 3), 200, np.uint8),
                         ids[::-1].astype(np.int64).copy())  # not the point index
    save_project(replace(project, reconstruction=rec))
    window = MainWindow(Document(load_project(project.folder)), show_3d=True)
    qtbot.addWidget(window, before_close_func=lambda win: win.undo_stack.setClean())
    window.resize(2000, 900)  # the pair view's toolbar is wide: leave the 3D pane room
    window.show()
    qtbot.waitExposed(window)
    splitter = window.project_page
    splitter.setSizes([150] + [300] * (splitter.count() - 2) + [700])  # room for the 3D pane
    qtbot.wait(200)
    window.scene_view.reset_view()
    renderer = window.scene_view.plotter.renderer
    display = np.array([display_of(renderer, X) for X in points3d])
    w, h = renderer.GetSize()
    d = np.linalg.norm(display[:, None] - display[None], axis=-1) + np.eye(len(ids)) * 1e9
    ok = np.all((display > 20) & (display < [w - 20, h - 20]), axis=1) & (d.min(axis=1) > 15)
    j = int(np.flatnonzero(ok)[0])
    tid = int(rec.point_track_ids[j])
    click(window.scene_view, *display[j])
    ed = window.editing
    assert window.scene_view.highlighted_track == tid
    assert ed.table.selected_ids() == {tid}
    assert all(view.selected_points == {tid} for view in ed.pair_view.views)
    seen = set(project.points.image_column[project.points.track_column == tid].astype(int).tolist())
    assert set(ed.pair_view.pair) <= seen
