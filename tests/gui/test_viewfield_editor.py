"""The view-field editor driven like a user: handle drags, numeric fields, fitting clicked
boundary points, automatic detection through the job runner, undo/redo; zoom on large images."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PySide6.QtCore import QPointF, Qt
from PySide6.QtGui import QColor, QImage

from core.viewfield.precalibration import ViewField
from tests.gui.editing_helpers import click, drag, open_window, sample_copy
from widgets.pyramid_view import PyramidImageView
from widgets.viewfield_editor import handle_positions

pytestmark = pytest.mark.gui


@pytest.fixture
def window(qtbot, tmp_path):
    w = open_window(qtbot, sample_copy(tmp_path))
    w.editing.tabs.setCurrentWidget(w.editing.viewfield_editor)
    qtbot.wait(20)
    return w


def _vf(w, k=0) -> ViewField:
    return w.project.images[k].view_field


def test_dragging_the_centre_handle_is_one_undoable_command(qtbot, window):
    editor = window.editing.viewfield_editor
    view = editor.view
    before = _vf(window)
    depth = window.undo_stack.count()
    start = handle_positions(before)["centre"]
    end = drag(qtbot, view, start, start + [40.0, -25.0], steps=8)
    after = _vf(window)
    assert window.undo_stack.count() == depth + 1 and window.isWindowModified()
    tol = 1.5 / view.zoom
    np.testing.assert_allclose(after.center, np.asarray(before.center) + (end - start), atol=tol)
    assert after.semi_axes == before.semi_axes and after.angle_deg == before.angle_deg
    assert editor.fields["cx"].value() == pytest.approx(after.center[0], abs=0.01)
    assert window.image_view.view_field == after  # the Image tab's ellipse follows
    window.undo_stack.undo()
    assert _vf(window) == before and editor.fields["cx"].value() == pytest.approx(before.center[0], abs=0.01)
    assert not window.isWindowModified()
    window.undo_stack.redo()
    assert _vf(window) == after


def test_axis_and_angle_handles(qtbot, window):
    view = window.editing.viewfield_editor.view
    before = _vf(window)
    pos = handle_positions(before)
    phi = math.radians(before.angle_deg)
    # pull the a-axis end 30 px outwards along the axis: a grows by 30, b stays
    drag(qtbot, view, pos["a"], pos["a"] + 30 * np.array([math.cos(phi), math.sin(phi)]))
    assert _vf(window).semi_axes[0] == pytest.approx(before.semi_axes[0] + 30, abs=2 / view.zoom)
    assert _vf(window).semi_axes[1] == before.semi_axes[1]
    window.undo_stack.undo()
    # turn the angle handle by 25 degrees about the centre
    c = np.asarray(before.center)
    r = np.linalg.norm(pos["angle"] - c)
    target = c + r * np.array([math.cos(phi + math.radians(25)), math.sin(phi + math.radians(25))])
    drag(qtbot, view, pos["angle"], target, steps=10)
    turned = _vf(window)
    assert turned.angle_deg == pytest.approx(before.angle_deg + 25, abs=0.5)
    assert turned.semi_axes == before.semi_axes and turned.center == before.center
    assert window.undo_stack.count() == 1  # ten moves, one command (it replaced the undone one)


def test_numeric_fields_and_rmax_and_fov(qtbot, window):
    editor = window.editing.viewfield_editor
    before = _vf(window)
    spin = editor.fields["cy"]
    spin.lineEdit().selectAll()
    qtbot.keyClicks(spin.lineEdit(), "500.5")
    qtbot.keyClick(spin.lineEdit(), Qt.Key.Key_Return)
    assert _vf(window).center == pytest.approx((before.center[0], 500.5))
    spin = editor.fields["r_max"]
    spin.lineEdit().selectAll()
    qtbot.keyClicks(spin.lineEdit(), "400")
    qtbot.keyClick(spin.lineEdit(), Qt.Key.Key_Return)
    vf = _vf(window)
    assert vf.r_max == pytest.approx(400) and vf.semi_axes[1] == pytest.approx(before.semi_axes[1] * 400 / 480)
    spin = editor.fields["fov"]
    spin.lineEdit().selectAll()
    qtbot.keyClicks(spin.lineEdit(), "185")
    qtbot.keyClick(spin.lineEdit(), Qt.Key.Key_Return)
    assert window.project.fov_deg == pytest.approx(185)
    assert window.undo_stack.count() == 3
    for _ in range(3):
        window.undo_stack.undo()
    assert _vf(window) == before and window.project.fov_deg == 190.0
    assert editor.fields["r_max"].value() == pytest.approx(480)


def test_fit_to_clicked_boundary_points(qtbot, window):
    editor = window.editing.viewfield_editor
    view = editor.view
    truth = ViewField((500.0, 520.0), (430.0, 400.0), 30.0)
    editor.collect_action.trigger()
    pts = truth.boundary(7)
    clicked = []
    for k, (x, y) in enumerate(pts):
        clicked.append(click(qtbot, view, x, y))
        assert editor.fit_button.isEnabled() == (k + 1 >= 5)
    assert _vf(window) != truth  # nothing changes before "Fit"
    qtbot.mouseClick(editor.fit_button, Qt.MouseButton.LeftButton)
    vf = _vf(window)
    # the clicks land within half a screen pixel of the true boundary; the fit follows them
    err = 1.0 / view.zoom
    np.testing.assert_allclose(vf.center, truth.center, atol=3 * err)
    np.testing.assert_allclose(vf.semi_axes, truth.semi_axes, atol=3 * err)
    assert abs(vf.angle_deg - truth.angle_deg) < 2.0
    assert not editor.collect_action.isChecked() and window.undo_stack.count() == 1
    window.undo_stack.undo()
    assert _vf(window).semi_axes == (480.0, 477.0)


def test_fit_refuses_points_off_an_ellipse(qtbot, window):
    editor = window.editing.viewfield_editor
    editor.collect_action.trigger()
    for x, y in [(300, 300), (310, 305), (320, 310), (330, 315), (340, 320)]:  # a line
        click(qtbot, editor.view, x, y)
    qtbot.mouseClick(editor.fit_button, Qt.MouseButton.LeftButton)
    assert "Cannot fit" in editor.message.text() and window.undo_stack.count() == 0


def test_detect_automatically_runs_as_a_job(qtbot, window):
    editor = window.editing.viewfield_editor
    truth = _vf(window)  # the renderer's view field of the sample (ground_truth.json)
    editor.fields["cx"].setValue(truth.center[0] + 60)
    editor.fields["cx"].editingFinished.emit()
    assert _vf(window).center[0] == pytest.approx(truth.center[0] + 60)
    with qtbot.waitSignal(window.jobs.finished, timeout=60000):
        editor.detect_action.trigger()
    vf = _vf(window)
    np.testing.assert_allclose(vf.center, truth.center, atol=2.0)
    assert vf.r_max == pytest.approx(truth.r_max, abs=3.0)
    assert window.undo_stack.undoText().startswith("Detect") and "confidence" in editor.message.text()
    window.undo_stack.undo()
    assert _vf(window).center[0] == pytest.approx(truth.center[0] + 60)


def test_large_image_shows_a_small_level_and_clicks_map_to_full_resolution(qtbot):
    view = PyramidImageView()
    qtbot.addWidget(view)
    view.resize(640, 480)
    view.show()
    qtbot.waitExposed(view)
    img = QImage(6000, 4000, QImage.Format.Format_RGB32)
    img.fill(QColor(0, 0, 0))
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            img.setPixelColor(4500 + dx, 1000 + dy, QColor(255, 255, 255))
    assert view.set_image(img)
    w, h = view.displayed_size
    assert w < 1300 and w >= 6000 * view.zoom  # a downscaled level, still sharper than the screen
    p = view.mapToScene(view.mapFromScene(QPointF(4500, 1000)))  # a click there, back to pixels
    assert np.allclose((p.x(), p.y()), (4500, 1000), atol=1.0 / view.zoom)
    view.zoom_1to1()
    assert view.zoom == pytest.approx(1.0) and view.displayed_size == (6000, 4000)
    view.centerOn(4500, 1000)
    qtbot.wait(10)
    shot = view.viewport().grab().toImage()
    q = view.mapFromScene(QPointF(4500, 1000))
    assert shot.pixelColor(q).red() > 200  # at 1:1 the 3 x 3 white spot is on screen
    view.zoom_out()
    assert view.zoom == pytest.approx(0.8)
    view.fit()
    assert view.displayed_size == (w, h)


def test_inner_ellipse_add_drag_type_remove_each_undoable(qtbot, window, tmp_path):
    editor = window.editing.viewfield_editor
    view = editor.view
    before = _vf(window)
    assert before.inner is None and editor.inner_button.text() == "Add inner ellipse"
    qtbot.mouseClick(editor.inner_button, Qt.MouseButton.LeftButton)
    added = _vf(window)
    # a circle of 0.2 r_max about the outer centre, now the ellipse the handles and fields act on
    assert added.outer == before and added.inner == ViewField.circle(*before.center, 0.2 * before.r_max)
    assert view.target == "inner" and editor.fields["a"].value() == pytest.approx(0.2 * before.r_max)
    assert editor.inner_button.text() == "Remove inner ellipse"
    # the dashed inner ellipse is drawn: a pixel on it is cyan-ish, the same pixel without it is not
    shot = view.viewport().grab().toImage()
    on = view.mapFromScene(QPointF(before.center[0], before.center[1] - 0.2 * before.r_max))
    colours = [shot.pixelColor(on.x() + dx, on.y() + dy) for dx in range(-3, 4) for dy in range(-2, 3)]
    assert any(c.blue() > 200 and c.green() > 180 and c.red() < 90 for c in colours)
    # drag the inner centre handle: the inner ellipse moves, the outer one stays
    start = handle_positions(added.inner)["centre"]
    end = drag(qtbot, view, start, start + [25.0, 10.0], steps=6)
    moved = _vf(window)
    assert moved.outer == before
    np.testing.assert_allclose(moved.inner.center, np.asarray(added.inner.center) + (end - start),
                               atol=1.5 / view.zoom)
    # type the inner semi-axis b
    spin = editor.fields["b"]
    spin.lineEdit().selectAll()
    qtbot.keyClicks(spin.lineEdit(), "60")
    qtbot.keyClick(spin.lineEdit(), Qt.Key.Key_Return)
    typed = _vf(window)
    assert typed.inner.semi_axes == pytest.approx((0.2 * before.r_max, 60.0)) and typed.outer == before
    # editing the outer ellipse keeps the inner one
    editor.set_target("outer")
    assert editor.fields["a"].value() == pytest.approx(before.semi_axes[0])
    spin = editor.fields["cx"]
    spin.lineEdit().selectAll()
    qtbot.keyClicks(spin.lineEdit(), f"{before.center[0] + 5:.2f}")
    qtbot.keyClick(spin.lineEdit(), Qt.Key.Key_Return)
    assert _vf(window).inner == typed.inner and _vf(window).center[0] == pytest.approx(before.center[0] + 5)
    qtbot.mouseClick(editor.inner_button, Qt.MouseButton.LeftButton)
    assert _vf(window).inner is None
    assert window.undo_stack.count() == 5
    for expected in (typed.inner, typed.inner, moved.inner, added.inner, None):
        window.undo_stack.undo()
        assert _vf(window).inner == expected
    assert _vf(window) == before and not window.isWindowModified()


def test_inner_ellipse_outside_the_outer_is_refused_with_a_message(qtbot, window):
    editor = window.editing.viewfield_editor
    qtbot.mouseClick(editor.inner_button, Qt.MouseButton.LeftButton)
    depth = window.undo_stack.count()
    spin = editor.fields["a"]
    spin.lineEdit().selectAll()
    qtbot.keyClicks(spin.lineEdit(), "900")
    qtbot.keyClick(spin.lineEdit(), Qt.Key.Key_Return)
    assert "must be below the outer" in editor.message.text()
    assert window.undo_stack.count() == depth and _vf(window).inner.r_max == pytest.approx(0.2 * 480)


@pytest.mark.parametrize("folder, names, family", [
    ("ocamcalib_kaidan_catadioptric", [f"KaidanOmni{k}.jpg" for k in (1, 5, 9, 13)], "paracatadioptric"),
    ("ocamcalib_fisheye2", [f"Fisheye2_{k}.jpg" for k in (8, 15)], "fisheye"),
])
def test_new_project_starts_the_walkthrough_on_the_family_its_images_show(qtbot, tmp_path, shared_data,
                                                                          folder, names, family):
    w = open_window(qtbot)
    combo = w.walkthrough.panel.family_combo
    assert combo.currentText() == "fisheye"
    with qtbot.waitSignal(w.jobs.finished, timeout=120000):
        assert w.file_features.new_project(tmp_path / "fresh", [shared_data / "omni" / folder / n for n in names])
    qtbot.waitUntil(lambda: "Walkthrough camera" in w.statusBar().currentMessage(), timeout=5000)
    assert combo.currentText() == family and w.walkthrough.walk.family == family
    assert ("mirror" if family != "fisheye" else "fisheye") in w.statusBar().currentMessage()
    combo.setCurrentText("hyperbolic")  # the user can still choose another family
    assert w.walkthrough.walk.family == "hyperbolic"



def test_detect_automatically_sets_the_lens_view_field_of_all_its_images_in_one_undo(qtbot, tmp_path):
    """A new project of three images of the walk sample (at half size) has no view fields: Detect automatically on
    image 2 found image 2's field only, so the other two stayed undetected (the command line detects the lens
    over all its images). Now every image gets the lens's field, the renderer's ellipse, and one Undo takes them
    all back."""
    import cv2

    from tests.gui.walk_sample import WALK_DIR, ground_truth

    src = []
    for k in range(3):
        img = cv2.imread(str(WALK_DIR / "images" / f"view_{k}.jpg"))
        path = tmp_path / f"half_{k}.png"
        cv2.imwrite(str(path), cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA))
        src.append(path)
    w = open_window(qtbot)
    assert w.file_features.new_project(tmp_path / "lens", src)
    editor = w.editing.viewfield_editor
    w.editing.tabs.setCurrentWidget(editor)
    w.thumbnails.setCurrentRow(2)
    depth = w.undo_stack.count()
    with qtbot.waitSignal(w.jobs.finished, timeout=60000):
        editor.detect_action.trigger()
    full = ground_truth()["camera"]["view_field"]
    # pixel centres: x_half = (x_full + 0.5) / 2 - 0.5
    centre = (np.asarray(full["center"]) + 0.5) / 2 - 0.5
    fields = [_vf(w, k) for k in range(3)]
    assert all(vf is not None for vf in fields), fields
    for vf in fields:
        np.testing.assert_allclose(vf.center, centre, atol=2.0)
        np.testing.assert_allclose(sorted(vf.semi_axes), sorted(np.asarray(full["semi_axes"]) / 2), atol=2.5)
    assert w.undo_stack.count() == depth + 1
    text = editor.message.text()
    assert "3 images" in text and "confidence" in text, text
    w.undo_stack.undo()
    assert all(_vf(w, k) is None for k in range(3))
