"""The default 3D view of a real reconstruction can be read (run under
``xvfb-run -a -s "-screen 0 1920x1080x24"``): the four-image fisheye2 project that ``omnisfm reconstruct``
makes (images 6, 13, 14, 15 of ocamcalib_fisheye2; a few of its points lie a hundred times farther out than the
cameras are apart) shown in the main window on a 1920x1080 screen. Everything is measured by projecting the
scene through the VTK camera with VTK's own coordinate transform (vtkCoordinate), not the pane's."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import vtk
from plyfile import PlyData

from app.document import Document
from app.main_window import MainWindow, fit_to_screen
from core.io.export import PointFilter
from core.io.project import load_project
from tests.cli_helpers import run_omnisfm

pytestmark = [pytest.mark.vtk, pytest.mark.slow]

FISHEYE2_IMAGES = (6, 13, 14, 15)
#: the issue's numbers: the cameras at least this far apart on the screen, and at least this fraction of the
#: framed points inside the 3D pane
MIN_CAMERA_GAP_PX = 40.0
MIN_INSIDE_FRACTION = 0.8


@pytest.fixture(scope="module")
def fisheye2_project(tmp_path_factory, shared_data):
    """The project folder ``omnisfm reconstruct`` makes of four fisheye2 photographs (about 40 s)."""
    folder = tmp_path_factory.mktemp("fisheye2") / "photos"
    folder.mkdir()
    for k in FISHEYE2_IMAGES:
        shutil.copy(shared_data / "omni" / "ocamcalib_fisheye2" / f"Fisheye2_{k}.jpg", folder)
    proc = run_omnisfm("reconstruct", folder, "--out", folder.parent / "RESULT.json", "--camera", "fisheye",
                       "--fov-deg", "180", timeout=600)
    assert proc.returncode == 0, proc.stderr
    return folder


def display_points(renderer, X: np.ndarray) -> np.ndarray:
    """World points (N, 3) -> display pixels (N, 2) through vtkCoordinate."""
    c = vtk.vtkCoordinate()
    c.SetCoordinateSystemToWorld()
    out = []
    for p in np.asarray(X, float):
        c.SetValue(*p)
        out.append(c.GetComputedDoubleDisplayValue(renderer))
    return np.array(out)


def in_front(renderer, X: np.ndarray) -> np.ndarray:
    cam = renderer.GetActiveCamera()
    direction = np.asarray(cam.GetDirectionOfProjection())
    return (np.asarray(X, float) - np.asarray(cam.GetPosition())) @ direction > 0


def bulk_of(rec, fraction: float = 0.8) -> np.ndarray:
    """The points a user calls "the scene": the given fraction nearest to the mean camera centre (an
    independent choice of centre and cut from the view's own framing)."""
    X = rec.points3d
    d = np.linalg.norm(X - rec.camera_centres()[rec.pose_valid].mean(axis=0), axis=1)
    return X[d <= np.quantile(d, fraction)]


@pytest.fixture
def window_1920(qtbot, fisheye2_project):
    window = MainWindow(Document(load_project(fisheye2_project)), show_3d=True, layout="auto")
    qtbot.addWidget(window)
    fit_to_screen(window)
    window.show()
    qtbot.waitExposed(window)
    qtbot.wait(300)
    yield window
    window.close()


def test_default_view_separates_the_cameras_and_holds_the_points(window_1920):
    w = window_1920
    geometry = w.screen().geometry()
    assert (geometry.width(), geometry.height()) == (1920, 1080), "run under xvfb-run -s '-screen 0 1920x1080x24'"
    scene = w.scene_view
    rec = w.project.reconstruction
    renderer = scene.plotter.renderer
    width, height = renderer.GetSize()
    assert width > 400 and height > 400
    for step in ("default", "reset"):
        if step == "reset":
            scene.plotter.view_isometric()  # somewhere else, then Reset view
            scene.reset_action.trigger()
        centres = rec.camera_centres()[rec.pose_valid]
        xy = display_points(renderer, centres)
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=2)[np.triu_indices(len(xy), 1)]
        assert np.all(in_front(renderer, centres)) and gaps.min() >= MIN_CAMERA_GAP_PX, (step, gaps)
        assert np.all((xy >= 0) & (xy <= [width, height])), (step, xy)
        bulk = bulk_of(rec)
        bxy = display_points(renderer, bulk)
        inside = in_front(renderer, bulk) & np.all((bxy >= 0) & (bxy <= [width, height]), axis=1)
        assert inside.mean() >= MIN_INSIDE_FRACTION, (step, inside.mean())
        # and the bulk is not a dot in the middle: it spans at least a third of the pane's height or width
        span = np.percentile(bxy[inside], 90, axis=0) - np.percentile(bxy[inside], 10, axis=0)
        assert np.max(span / [width, height]) > 1 / 3, (step, span)


def test_filters_count_what_they_hide_and_reset_frames_what_is_shown(window_1920, tmp_path):
    w = window_1920
    scene = w.scene_view
    rec = w.project.reconstruction
    n = len(rec.points3d)
    assert scene.count_label.text().strip() == f"{n} of {n} points"
    seen = np.bincount(w.project.points.track_column[np.asarray(w.project.point_inlier, bool)].astype(np.int64))
    expected = int(np.sum(seen[rec.point_track_ids] >= 3))  # tracks seen by three or more images
    assert 0 < expected < n
    scene.min_track_box.setValue(3)
    assert scene.count_label.text().strip() == f"{expected} of {n} points"
    assert scene.actors["points"].GetMapper().GetInput().GetNumberOfPoints() == expected
    # asked to, the exports keep what the view shows; otherwise every point
    ex = w.export_actions
    ex.filtered_action.setChecked(True)
    assert ex.export_to("ply", tmp_path / "shown.ply")
    ex.filtered_action.setChecked(False)
    assert ex.export_to("ply", tmp_path / "all.ply")
    for name, n_points in (("shown.ply", expected), ("all.ply", n)):
        ply = PlyData.read(str(tmp_path / name))
        v = ply["vertex"]
        # the 3D line segments' end points (two per edge) follow the cameras and are not points either
        n_ends = 2 * ply["edge"].count if "edge" in ply else 0
        assert int(np.sum(np.asarray(v["is_camera"]) == 0)) - n_ends == n_points
    scene.set_point_filter(PointFilter())
    # hiding the points and the 3D line segments and pressing Reset frames the cameras alone: they fill the pane
    scene.set_kind_visible("points", False)
    scene.set_kind_visible("lines", False)
    scene.reset_action.trigger()
    renderer = scene.plotter.renderer
    width, height = renderer.GetSize()
    xy = display_points(renderer, rec.camera_centres()[rec.pose_valid])
    assert np.max(np.ptp(xy, axis=0) / [width, height]) > 0.4, xy


def test_wheel_zoom_keeps_the_point_under_the_cursor(window_1920):
    scene = window_1920.scene_view
    renderer = scene.plotter.renderer
    width, height = renderer.GetSize()
    cursor = (0.8 * width, 0.3 * height)
    anchor = scene.cursor_anchor(*cursor)
    before = display_points(renderer, anchor[None])[0]
    distance = np.linalg.norm(np.subtract(renderer.GetActiveCamera().GetPosition(), anchor))
    iren = scene.plotter.iren.interactor
    for _ in range(3):
        iren.SetEventInformation(int(cursor[0]), int(cursor[1]))
        iren.InvokeEvent("MouseWheelForwardEvent")
    after = display_points(renderer, anchor[None])[0]
    np.testing.assert_allclose(before, cursor, atol=1.5)
    np.testing.assert_allclose(after, cursor, atol=1.5)  # the default zoom to the centre moved it ~ 400 px
    closer = np.linalg.norm(np.subtract(renderer.GetActiveCamera().GetPosition(), anchor))
    assert closer == pytest.approx(distance / 1.2 ** 3, rel=1e-4)  # three steps of 1.2 nearer


def test_hovering_a_camera_names_its_image(window_1920):
    scene = window_1920.scene_view
    rec = window_1920.project.reconstruction
    xy = display_points(scene.plotter.renderer, rec.camera_centres())
    for k, name in enumerate(im.path for im in window_1920.project.images):
        assert scene.camera_at(*xy[k]) == k
        assert name in scene.camera_label(k)
    assert scene.camera_at(xy[0, 0] + 200, xy[0, 1] + 200) is None
