"""The View tab: the current image through the calibration, looking around by drag and wheel, the panorama's
mask, exports equal to ``omnisfm undistort``'s files, cancel, refused targets, and the page without a calibration.

The project is a copy of the fish-eye sample (sample_projects/fisheye190_room) with its true camera as the
calibration (ground_truth.json). For the looking-around tests its first image is replaced by a black picture with
one white dot where the camera sees a ray 20 degrees right of the optical axis: in a pinhole view of focal
length f turned by yaw, the dot must be at x = cx + f tan(20 deg - yaw), y = cy (the pinhole formula, written out
here)."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtGui import QWheelEvent
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication

from app.document import Document
from app.main_window import SAMPLES_DIR, MainWindow
from app.view_export import check_images_folder, export_images
from core.cameras.registry import camera_from_dict
from core.io.project import load_project, save_project
from core.jobs import Cancelled, FlagReporter
from tests.cli_helpers import run_omnisfm

SAMPLE = SAMPLES_DIR / "fisheye190_room"
DOT_DEG = 20.0
RENDER_TIMEOUT_MS = 60_000


def true_camera():
    return camera_from_dict(json.loads((SAMPLE / "ground_truth.json").read_text())["camera"])


def calibrated_copy(tmp_path: Path, dot: bool = False) -> Path:
    """The sample saved to tmp_path/room with its true camera as the calibration (``dot``: image 0 is the dot)."""
    folder = tmp_path / "room"
    save_project(replace(load_project(SAMPLE), calibration=true_camera()), folder)
    if dot:
        ray = np.array([[math.sin(math.radians(DOT_DEG)), 0.0, math.cos(math.radians(DOT_DEG))]])
        pixel, visible = true_camera().rays_to_pixels(ray)
        assert visible[0]
        image = np.zeros((1024, 1024, 3), np.uint8)
        cv2.circle(image, tuple(int(round(v * 16)) for v in pixel[0]), 5 * 16, (255, 255, 255), -1,
                   lineType=cv2.LINE_AA, shift=4)
        cv2.imwrite(str(folder / "images" / "view_0.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 100])
    return folder


def open_view_tab(qtbot, folder):
    w = MainWindow(Document(load_project(folder)), show_3d=False)
    qtbot.addWidget(w, before_close_func=lambda win: win.undo_stack.setClean())
    w.resize(1400, 900)
    w.show()
    qtbot.waitExposed(w)
    w.editing.tabs.setCurrentWidget(w.view_tab.tab)
    return w, w.view_tab, w.view_tab.tab


def wait_rendered(qtbot, features, **expected):
    """Wait until the full-size view with these fields has been rendered and shown; the shown view."""
    def done():
        v = features.rendered_view
        assert v is not None and features.settled
        assert "(preview)" not in features.tab.status.text()
        for k, value in expected.items():
            assert getattr(v, k) == pytest.approx(value, abs=1e-9), k
    qtbot.waitUntil(done, timeout=RENDER_TIMEOUT_MS)
    return features.rendered_view


def dot_x(image_bgr: np.ndarray) -> tuple[float, float]:
    """Centroid (x, y) of the bright pixels."""
    grey = image_bgr[..., 1].astype(float)
    ys, xs = np.nonzero(grey > 60)
    assert len(xs) > 10, "the dot is not in the view"
    w = grey[ys, xs]
    return float((xs * w).sum() / w.sum()), float((ys * w).sum() / w.sum())


def pinhole_x(view, angle_deg: float) -> float:
    W = view.size[0]
    f = 0.5 * W / math.tan(math.radians(view.fov_deg) / 2)
    return (W - 1) / 2 + f * math.tan(math.radians(angle_deg))


def set_size(tab, w: int, h: int | None = None) -> None:
    tab.width_spin.setValue(w)
    if h is not None:
        tab.height_spin.setValue(h)


def test_without_calibration_the_tab_says_to_run_it(qtbot, tmp_path):
    folder = tmp_path / "room"
    save_project(load_project(SAMPLE), folder)          # the sample has no calibration
    w, features, tab = open_view_tab(qtbot, folder)
    assert tab.message.isVisible()
    text = tab.message.text()
    assert "no calibration" in text and "Run all" in text and "omnisfm reconstruct" in text
    # no controls to play with: the viewer's page is not shown, only the button that leads to the calibration
    assert not tab.export_button.isVisible() and not tab.canvas.isVisible() and not tab.yaw_spin.isVisible()
    assert tab.calibrate_button.isVisible() and tab.calibrate_button.toolTip()
    w.walkthrough.dock.hide()
    qtbot.mouseClick(tab.calibrate_button, Qt.MouseButton.LeftButton)
    assert w.walkthrough.dock.isVisible()
    # once calibrated (as the walkthrough's result does), the tab shows the view
    w.document.set_project(replace(w.project, calibration=true_camera()), "calibration")
    view = wait_rendered(qtbot, features)
    assert tab.canvas.isVisible() and tab.export_button.isVisible() and view.kind == "perspective"
    assert tab.canvas.shown_width == 1024


def test_drag_and_wheel_move_the_scene_the_right_way(qtbot, tmp_path):
    w, features, tab = open_view_tab(qtbot, calibrated_copy(tmp_path, dot=True))
    set_size(tab, 640, 480)
    view = wait_rendered(qtbot, features, size=(640, 480), yaw_deg=0.0)
    x0, y0 = dot_x(tab.shown_bgr)
    assert x0 == pytest.approx(pinhole_x(view, DOT_DEG), abs=1.0) and y0 == pytest.approx(239.5, abs=1.0)
    assert tab.view(preview=True).output_size == (320, 240)     # what is rendered while dragging

    # drag 120 screen px to the right: the scene follows the mouse, the view turns left
    canvas = tab.canvas
    rect = canvas.image_rect()
    start = rect.center().toPoint() - QPoint(60, 0)
    QTest.mousePress(canvas, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, start)
    for k in range(1, 7):
        QTest.mouseMove(canvas, start + QPoint(20 * k, 0))
        qtbot.wait(30)
    QTest.mouseRelease(canvas, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, start + QPoint(120, 0))
    yaw = tab.yaw_spin.value()
    assert yaw < -1.0 and tab.pitch_spin.value() == pytest.approx(0.0)
    view = wait_rendered(qtbot, features, yaw_deg=yaw)
    x1, y1 = dot_x(tab.shown_bgr)
    assert x1 == pytest.approx(pinhole_x(view, DOT_DEG - yaw), abs=1.0) and y1 == pytest.approx(y0, abs=1.0)
    dragged = 120 * 640 / rect.width()                  # view pixels under the mouse's path
    assert 0.9 * dragged < x1 - x0 < 1.5 * dragged      # it moved right, about as far as the mouse

    # two wheel steps towards the user: a wider field of view, the dot nearer the centre by tan(45°)/tan(fov/2)
    def wheel(steps):
        pos = QPointF(canvas.rect().center())
        event = QWheelEvent(pos, QPointF(canvas.mapToGlobal(pos.toPoint())), QPoint(0, 0), QPoint(0, 120 * steps),
                            Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier, Qt.ScrollPhase.NoScrollPhase,
                            False)
        QApplication.sendEvent(canvas, event)

    wheel(-2)
    fov = tab.fov_spin.value()
    assert fov == pytest.approx(90.0 / 0.81, abs=0.06)
    view = wait_rendered(qtbot, features, fov_deg=fov)
    x2, _ = dot_x(tab.shown_bgr)
    ratio = math.tan(math.radians(45.0)) / math.tan(math.radians(fov / 2))
    assert x2 - 319.5 == pytest.approx(ratio * (x1 - 319.5), abs=1.5)
    wheel(3)                                            # away from the user: zoom in
    assert tab.fov_spin.value() == pytest.approx(fov * 0.9 ** 3, abs=0.06)
    wait_rendered(qtbot, features, fov_deg=tab.fov_spin.value())


def test_panorama_masks_what_the_camera_does_not_see(qtbot, tmp_path):
    w, features, tab = open_view_tab(qtbot, calibrated_copy(tmp_path))
    tab.mode_combo.setCurrentIndex(tab.mode_combo.findData("equirect"))
    assert not tab.fov_spin.isVisible()                 # no field of view to set on a panorama
    set_size(tab, 512, 256)
    view = wait_rendered(qtbot, features, size=(512, 256))
    assert view.kind == "equirect"
    # the 190-degree lens sees the cap within 95 degrees of its axis: those pixels of the lon-lat grid
    lon = -math.pi + (np.arange(512) + 0.5) * 2 * math.pi / 512
    lat = math.pi / 2 - (np.arange(256) + 0.5) * math.pi / 256
    z = np.cos(lat)[:, None] * np.cos(lon)[None, :]
    cap = z >= math.cos(math.radians(95.0))
    shown = tab.canvas.shown_rgb
    chequered = np.all(shown == 70, axis=2) | np.all(shown == 100, axis=2)
    assert np.mean(chequered != ~cap) < 0.01
    tab.mode_combo.setCurrentIndex(tab.mode_combo.findData("cubemap"))
    set_size(tab, 64)
    view = wait_rendered(qtbot, features, face_size=64)
    assert view.layout == "cross" and tab.canvas.shown_width == 256 and not tab.height_spin.isVisible()


def wait_export(qtbot, w, path: Path):
    qtbot.waitUntil(lambda: not w.jobs.busy and path.exists(), timeout=RENDER_TIMEOUT_MS)


def test_exports_equal_the_command_line(qtbot, tmp_path):
    folder = calibrated_copy(tmp_path)
    w, features, tab = open_view_tab(qtbot, folder)
    set_size(tab, 400, 300)
    tab.set_orientation(yaw_deg=15.0, pitch_deg=-10.0, roll_deg=5.0, fov_deg=80.0)
    wait_rendered(qtbot, features, yaw_deg=15.0, fov_deg=80.0)
    assert features.export_to("view", tmp_path / "app_view.png")
    wait_export(qtbot, w, tmp_path / "app_view.png")
    assert features.export_to("images", tmp_path / "app_all")
    wait_export(qtbot, w, tmp_path / "app_all" / "view_1_perspective.png")
    proc = run_omnisfm("undistort", folder, folder / "images" / "view_0.jpg", folder / "images" / "view_1.jpg",
                       "--out", tmp_path / "cli", "--fov-deg", "80", "--size", "400x300", "--yaw-deg", "15",
                       "--pitch-deg", "-10", "--roll-deg", "5", "--quiet")
    assert proc.returncode == 0, proc.stderr
    cli = cv2.imread(str(tmp_path / "cli" / "view_0_perspective.png"), cv2.IMREAD_UNCHANGED)
    assert cli.shape == (300, 400, 3)
    assert np.array_equal(cv2.imread(str(tmp_path / "app_view.png"), cv2.IMREAD_UNCHANGED), cli)
    cli_names = sorted(p.name for p in (tmp_path / "cli").iterdir())
    assert sorted(p.name for p in (tmp_path / "app_all").iterdir()) == cli_names
    for p in (tmp_path / "cli").iterdir():
        assert np.array_equal(cv2.imread(str(tmp_path / "app_all" / p.name), cv2.IMREAD_UNCHANGED),
                              cv2.imread(str(p), cv2.IMREAD_UNCHANGED)), p.name

    # the cube map's cross and the maps of a panorama band, as --cubemap --cube-layout cross and --maps write them
    tab.mode_combo.setCurrentIndex(tab.mode_combo.findData("cubemap"))
    set_size(tab, 96)
    tab.set_orientation(yaw_deg=30.0, pitch_deg=0.0, roll_deg=0.0)
    wait_rendered(qtbot, features, face_size=96, yaw_deg=30.0)
    assert features.export_to("view", tmp_path / "app_cube.png")
    wait_export(qtbot, w, tmp_path / "app_cube.png")
    assert features.export_to("maps", tmp_path / "app_maps.npz")
    wait_export(qtbot, w, tmp_path / "app_maps.npz")
    proc = run_omnisfm("undistort", folder, folder / "images" / "view_0.jpg", "--out", tmp_path / "cli_cube",
                       "--cubemap", "--size", "96", "--cube-layout", "cross", "--yaw-deg", "30",
                       "--maps", tmp_path / "cli_maps.npz", "--quiet")
    assert proc.returncode == 0, proc.stderr
    cli = cv2.imread(str(tmp_path / "cli_cube" / "view_0_cubemap.png"), cv2.IMREAD_UNCHANGED)
    assert cli.shape == (288, 384, 3)
    assert np.array_equal(cv2.imread(str(tmp_path / "app_cube.png"), cv2.IMREAD_UNCHANGED), cli)
    with np.load(tmp_path / "app_maps.npz") as a, np.load(tmp_path / "cli_maps.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            assert np.array_equal(a[name], b[name]), name


def test_cancelled_export_leaves_no_file(qtbot, tmp_path):
    folder = calibrated_copy(tmp_path)
    project = load_project(folder)
    w, features, tab = open_view_tab(qtbot, folder)
    view = tab.view(False)
    images = [project.image_path(i) for i in range(len(project.images))]

    # cancelled after the first image's file is written: that file goes too, into a folder that existed
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    updates = []

    def on_progress(fraction, message):
        updates.append(fraction)
        if len(updates) == 2:        # the second image starts: the first one's file is complete
            assert (out / "view_0_perspective.png").is_file()
            reporter.cancel()

    reporter = FlagReporter(on_progress=on_progress)
    names = check_images_folder(project, out, view)
    with pytest.raises(Cancelled):
        export_images(project.calibration, view, images, names, out, reporter=reporter)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]

    # from the GUI: Cancel in the status bar right after the start; the new folder is gone, nothing half written
    target = tmp_path / "gui_out"
    assert features.export_to("images", target)
    assert w.cancel_button.isVisible() and w.progress.isVisible()
    qtbot.mouseClick(w.cancel_button, Qt.MouseButton.LeftButton)
    assert w.jobs.wait(RENDER_TIMEOUT_MS)
    qtbot.waitUntil(lambda: not w.cancel_button.isVisible())
    assert not target.exists() or list(target.iterdir()) == []


def test_refused_targets_are_named(qtbot, tmp_path, monkeypatch):
    folder = calibrated_copy(tmp_path)
    w, features, tab = open_view_tab(qtbot, folder)
    errors = []
    monkeypatch.setattr(w, "show_error", lambda title, message: errors.append(message))
    image = folder / "images" / "view_0.jpg"
    before = image.read_bytes()
    assert not features.export_to("view", image)                      # over one of the project's images
    assert not features.export_to("view", tmp_path / "view.tiff")     # a format it does not write
    assert not features.export_to("maps", tmp_path / "maps.png")
    assert not features.export_to("images", folder / "project.json")  # a file, not a folder
    assert len(errors) == 4 and not w.jobs.busy
    assert str(image) in errors[0] and "view.tiff" in errors[1] and ".npz" in errors[2]
    assert "project.json" in errors[3]
    assert image.read_bytes() == before


def sleeping_job(seconds, *, reporter):
    time.sleep(seconds)
    return seconds


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs per-thread processor affinity and two processors")
def test_the_gui_thread_gets_its_processors_back_after_two_runners(qtbot):
    """The window's runner and the View tab's each pin the GUI thread to the jobs' core while their jobs run;
    overlapping jobs that end in either order leave it with all its processors again."""
    from app.job_runner import JobRunner

    before = os.sched_getaffinity(0)
    window_jobs, view_renders = JobRunner(), JobRunner()
    for first_to_end in (0, 1):
        durations = (0.1, 0.4) if first_to_end == 0 else (0.4, 0.1)
        window_jobs.start(sleeping_job, durations[0])
        view_renders.start(sleeping_job, durations[1])
        assert len(os.sched_getaffinity(0)) == 1
        qtbot.waitUntil(lambda: not window_jobs.busy and not view_renders.busy, timeout=10_000)
        assert os.sched_getaffinity(0) == before
    window_jobs.shutdown()
    view_renders.shutdown()
