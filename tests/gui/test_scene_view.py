"""The 3D pane on a real X display (run under ``xvfb-run -a -s "-screen 0 1280x1024x24"``):
actors, show/hide, picking, 100 000 points, the screenshot in docs/screenshots/scene_view.png."""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import vtk

from core.scene.project import Reconstruction
from tests.conftest import screenshot_folder
from tests.core.export_samples import stereographic_camera
from tests.gui.scene_samples import room_project
from widgets.scene_view import SceneView

pytestmark = pytest.mark.vtk

SCREENSHOT = screenshot_folder() / "scene_view.png"


def count(img, lo, hi) -> int:
    """Pixels of an RGB image with every channel within [lo, hi]."""
    return int(np.sum(np.all((img >= lo) & (img <= hi), axis=-1)))


def orange(img) -> int:  # the camera frusta (255, 165, 0)
    return count(img, (200, 130, 0), (255, 195, 60))


def yellow(img) -> int:  # the field-of-view glyphs (255, 255, 0)
    return count(img, (200, 210, 0), (255, 255, 90))


def magenta(img) -> int:
    return count(img, (200, 0, 200), (255, 60, 255))


@pytest.fixture
def view(qtbot):
    v = SceneView()
    qtbot.addWidget(v)
    v.resize(800, 600)
    v.show()
    qtbot.waitExposed(v)
    yield v
    v.close()


def with_lines(rec: Reconstruction) -> Reconstruction:
    lines = np.array([[-2, 1.25, -2, 2, 1.25, -2], [-2, 1.25, 2, 2, 1.25, 2.0],
                      [-2, -1.25, 2, -2, 1.25, 2.0]])
    return Reconstruction(rec.cams_from_world, rec.pose_valid, rec.points3d, rec.point_colors,
                          rec.point_track_ids, lines, np.arange(3))


def display_of(renderer, X) -> tuple[float, float]:
    """World -> display pixel by VTK's own coordinate transform (independent of the pane's)."""
    c = vtk.vtkCoordinate()
    c.SetCoordinateSystemToWorld()
    c.SetValue(*map(float, X))
    return c.GetComputedDoubleDisplayValue(renderer)


def click(view, x, y, release_at=None):
    iren = view.plotter.iren.interactor
    iren.SetEventInformation(int(round(x)), int(round(y)))
    iren.InvokeEvent("LeftButtonPressEvent")
    rx, ry = release_at if release_at is not None else (x, y)
    iren.SetEventInformation(int(round(rx)), int(round(ry)))
    iren.InvokeEvent("LeftButtonReleaseEvent")


def test_actors_and_show_hide(view, tmp_path):
    project = room_project(tmp_path)
    view.show_reconstruction(with_lines(project.reconstruction), camera=stereographic_camera())
    assert set(view.actors) - {"ground_grid"} == {"points", "cameras", "camera_axes", "view_cones", "lines",
                                                 "world_axes"}
    img = view.plotter.screenshot(return_img=True)
    assert orange(img) > 50 and yellow(img) > 50
    view.kind_actions["cameras"].trigger()  # the toolbar check box
    assert not view.actors["cameras"].GetVisibility()
    assert not view.actors["camera_axes"].GetVisibility() and view.actors["points"].GetVisibility()
    img_hidden = view.plotter.screenshot(return_img=True)
    assert orange(img_hidden) < 0.1 * orange(img)
    view.set_kind_visible("fields", False)
    assert not view.kind_actions["fields"].isChecked()
    assert yellow(view.plotter.screenshot(return_img=True)) < 0.2 * yellow(img)
    # the choice survives a reload, and showing again brings the frusta back
    view.show_reconstruction(project.reconstruction, fov_deg=190.0)
    assert not view.actors["cameras"].GetVisibility()
    view.kind_actions["cameras"].trigger()
    assert view.actors["cameras"].GetVisibility() and orange(view.plotter.screenshot(return_img=True)) > 50


def test_point_size_changes_the_drawn_area(view, tmp_path):
    view.show_reconstruction(room_project(tmp_path, n_points=200).reconstruction)
    view.set_kind_visible("cameras", False)
    background = view.plotter.screenshot(return_img=True)[0, 0]

    def drawn():
        return int(np.sum(np.any(view.plotter.screenshot(return_img=True) != background, axis=-1)))

    view.point_size_box.setValue(2)
    small = drawn()
    view.point_size_box.setValue(10)
    assert view.actors["points"].GetProperty().GetPointSize() == 10
    assert drawn() > 3 * small


def test_picking_a_point_emits_its_track_id(view, qtbot, tmp_path):
    rec = room_project(tmp_path, n_points=40, seed=5).reconstruction
    track_ids = np.arange(1000, 1040)[::-1].copy()  # not the point index
    rec = Reconstruction(rec.cams_from_world, rec.pose_valid, rec.points3d, rec.point_colors, track_ids)
    view.show_reconstruction(rec)
    renderer = view.plotter.renderer
    display = np.array([display_of(renderer, X) for X in rec.points3d])
    w, h = renderer.GetSize()
    d = np.linalg.norm(display[:, None] - display[None], axis=-1) + np.eye(40) * 1e9
    on_screen = np.all((display > 20) & (display < [w - 20, h - 20]), axis=1)
    isolated = np.flatnonzero(on_screen & (d.min(axis=1) > 15))
    assert len(isolated) >= 3
    for j in isolated[:3]:
        with qtbot.waitSignal(view.point_picked, timeout=2000) as blocker:
            click(view, *(display[j] + [2, -1]))  # a little off the centre still hits
        assert blocker.args == [int(track_ids[j])]
        assert view.highlighted_track == track_ids[j]
    assert magenta(view.plotter.screenshot(return_img=True)) > 10  # the highlight is drawn
    j = isolated[0]
    with qtbot.assertNotEmitted(view.point_picked):
        click(view, *display[j], release_at=display[j] + [30, 0])  # a drag rotates, never picks
        click(view, 3, 3)  # empty space clears the highlight
    assert view.highlighted_track is None
    assert view.highlight_track(int(track_ids[5])) and not view.highlight_track(7)


@pytest.mark.slow
def test_hundred_thousand_points_in_one_actor(view, tmp_path):
    rng = np.random.default_rng(0)
    rec = room_project(tmp_path, n_points=10).reconstruction
    n = 100_000
    pts = rng.normal(size=(n, 3)) * [2, 1, 2]
    rec = Reconstruction(rec.cams_from_world, rec.pose_valid, pts, rng.integers(0, 256, (n, 3)).astype(np.uint8),
                         np.arange(n))
    start = time.perf_counter()
    view.show_reconstruction(rec)
    view.plotter.render()
    build = time.perf_counter() - start
    mapper_input = view.actors["points"].GetMapper().GetInput()
    assert mapper_input.GetNumberOfPoints() == n
    assert len(view.plotter.renderer.GetActors()) <= 10  # one actor per kind, none per point
    start = time.perf_counter()
    for k in range(5):  # interaction: the camera moves, the scene is redrawn
        view.plotter.camera.azimuth = 10 * k
        view.plotter.render()
    frame = (time.perf_counter() - start) / 5
    img = view.plotter.screenshot(return_img=True)
    assert np.mean(np.any(img != img[0, 0], axis=-1)) > 0.05
    print(f"\n100k points: build + first render {build:.3f} s, {frame * 1000:.1f} ms per frame")


def test_screenshot_of_the_pane(view, tmp_path):
    project = room_project(tmp_path, n_points=1500)
    view.resize(1000, 750)
    view.show_reconstruction(with_lines(project.reconstruction), camera=stereographic_camera())
    view.highlight_track(int(project.reconstruction.point_track_ids[10]))
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    path = view.save_screenshot(SCREENSHOT)
    img = cv2.imread(str(path))[..., ::-1]
    w, h = view.plotter.renderer.GetSize()
    assert img.shape[:2] == (h, w)
    assert orange(img) > 50 and yellow(img) > 50 and magenta(img) > 10
    assert count(img, (0, 150, 200), (60, 220, 255)) > 30  # deep-sky-blue 3D lines
    with pytest.raises(ValueError, match="screenshot"):
        view.save_screenshot(tmp_path / "shot.gif")
    assert not (tmp_path / "shot.gif").exists()
    assert math.isclose(view.save_screenshot(tmp_path / "shot").stat().st_size > 0, True)


def test_main_window_screenshot_item_and_picked_point_in_the_status_bar(qtbot, tmp_path,
                                                                       monkeypatch):
    from PySide6.QtWidgets import QFileDialog

    from app.document import Document
    from app.main_window import MainWindow
    from core.io.project import load_project, save_project
    from tests.core.export_samples import export_project

    save_project(export_project(tmp_path / "room", n_points=15))
    window = MainWindow(Document(load_project(tmp_path / "room")), show_3d=True,
                        samples_dir=tmp_path / "none")
    qtbot.addWidget(window)
    window.resize(1260, 900)
    window.show()
    qtbot.waitExposed(window)
    scene = window.scene_view
    assert "view_cones" in scene.actors  # the project's camera gives the field of view
    target = tmp_path / "shot.png"
    monkeypatch.setattr(QFileDialog, "getSaveFileName", lambda *a, **k: (str(target), "PNG"))
    window.export_actions.actions["screenshot"].trigger()
    img = cv2.imread(str(target))
    w, h = scene.plotter.renderer.GetSize()
    assert img is not None and img.shape[:2] == (h, w)
    assert str(target) in window.statusBar().currentMessage()

    rec = window.project.reconstruction
    display = np.array([display_of(scene.plotter.renderer, X) for X in rec.points3d])
    d = np.linalg.norm(display[:, None] - display[None], axis=-1) + np.eye(len(display)) * 1e9
    inside = np.all((display > 10) & (display < [w - 10, h - 10]), axis=1)
    assert inside.any()
    spacing = np.where(inside, d.min(axis=1), -1.0)
    j = int(np.argmax(spacing))  # the most isolated point on screen
    assert spacing[j] > 12  # farther than the pick radius from any other point
    click(scene, *display[j])
    track = int(rec.point_track_ids[j])
    assert f"track {track} " in window.statusBar().currentMessage()
    window.close()
