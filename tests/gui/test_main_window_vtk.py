"""The whole main window with its VTK pane (needs a real X display: run under xvfb-run -a)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.document import Document
from app.main_window import MainWindow
from core.io.project import load_project, save_project
from tests.conftest import screenshot_folder
from tests.gui.scene_samples import room_project
from widgets.scene_view import CAMERA_COLOR, SceneView

pytestmark = pytest.mark.vtk

SCREENSHOT = screenshot_folder() / "main_window.png"


def _orange_pixels(img: np.ndarray) -> int:
    r, g, b = img[..., 0].astype(int), img[..., 1].astype(int), img[..., 2].astype(int)
    return int(np.sum((r > 200) & (g > 120) & (g < 200) & (b < 60)))


def test_main_window_shows_the_reconstruction(qtbot, tmp_path):
    folder = tmp_path / "room3d"
    save_project(room_project(folder))
    window = MainWindow(Document(load_project(folder)), show_3d=True)
    qtbot.addWidget(window)
    window.resize(1280, 800)
    window.show()
    qtbot.waitExposed(window)
    qtbot.wait(300)
    scene = window.scene_view
    assert set(scene.actors) - {"ground_grid"} == {"points", "cameras", "camera_axes", "view_cones", "world_axes"}
    assert scene.actors["points"].GetMapper().GetInput().GetNumberOfPoints() == 600
    rendered = scene.plotter.screenshot(return_img=True)
    assert CAMERA_COLOR == "orange" and _orange_pixels(rendered) > 50  # the camera frusta are drawn
    background = rendered[0, 0]
    assert np.mean(np.any(rendered != background, axis=-1)) > 0.02  # the points are drawn too

    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    shot = window.screen().grabWindow(window.winId())  # includes the OpenGL pane
    assert not shot.isNull() and shot.save(str(SCREENSHOT))

    plotter = scene.plotter
    window.close()
    assert plotter._closed  # the render window was released


def test_scene_view_without_reconstruction_shows_axes(qtbot):
    view = SceneView()
    qtbot.addWidget(view)
    view.resize(400, 300)
    view.show()
    qtbot.waitExposed(view)
    assert set(view.actors) == {"world_axes"}
    img = view.plotter.screenshot(return_img=True)
    red = np.sum((img[..., 0] > 200) & (img[..., 1] < 80) & (img[..., 2] < 80))
    blue = np.sum((img[..., 2] > 200) & (img[..., 0] < 100) & (img[..., 1] < 130))  # AXIS_RGB's blue
    assert red > 20 and blue > 20
    view.close()
    assert view.plotter._closed
