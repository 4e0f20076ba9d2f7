"""The image view: the view-field ellipse where the contract puts it, pixel centres, zoom, fit, pan."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
from PySide6.QtGui import QColor, QImage, QMouseEvent, QPainter, QPainterPath, QWheelEvent
from PySide6.QtWidgets import QApplication

from core.viewfield.precalibration import ViewField
from widgets.image_view import ELLIPSE_COLOR, ZOOM_STEP, ImageView

pytestmark = pytest.mark.gui


def _black(w=80, h=60) -> QImage:
    img = QImage(w, h, QImage.Format.Format_RGB32)
    img.fill(QColor(0, 0, 0))
    return img


@pytest.fixture
def view(qtbot):
    v = ImageView()
    qtbot.addWidget(v)
    v.resize(640, 480)
    v.show()
    qtbot.waitExposed(v)
    return v


@pytest.mark.parametrize("vf", [ViewField((40.5, 30.25), (25.0, 15.0), 30.0),
                                ViewField((35.0, 28.0), (22.0, 12.0), -60.0),
                                ViewField.circle(40.0, 30.0, 20.0)])
def test_ellipse_geometry_follows_the_contract(view, vf):
    """Every point of the drawn ellipse has precalibrated radius a (cli-contract: angle from +x to +y)."""
    view.set_image(_black())
    view.set_view_field(vf)
    item = view.ellipse_item
    path = QPainterPath()
    path.addEllipse(item.rect())
    scene_path = item.sceneTransform().map(path)
    pts = np.array([[scene_path.pointAtPercent(t).x(), scene_path.pointAtPercent(t).y()]
                    for t in np.linspace(0, 1, 50, endpoint=False)])
    np.testing.assert_allclose(vf.precalibrated_radius(pts), vf.r_max, rtol=1e-3)


def test_drawn_ellipse_pixels_lie_on_the_view_field(view):
    vf = ViewField((40.0, 30.0), (26.0, 16.0), 35.0)
    view.set_image(_black())
    view.set_view_field(vf)
    shot = view.viewport().grab().toImage()
    target = np.array([ELLIPSE_COLOR.red(), ELLIPSE_COLOR.green(), ELLIPSE_COLOR.blue()])
    coloured = []
    for y in range(0, shot.height(), 2):
        for x in range(0, shot.width(), 2):
            c = shot.pixelColor(x, y)
            if np.abs(np.array([c.red(), c.green(), c.blue()]) - target).max() < 40:
                p = view.mapToScene(QPoint(x, y))
                coloured.append((p.x(), p.y()))
    coloured = np.array(coloured)
    assert len(coloured) > 100  # the ellipse is visible
    r = vf.precalibrated_radius(coloured)
    # within the 2 px line width, as seen at the current zoom (image px per screen px)
    tol = (1.5 + 1.0) / view.zoom * (vf.semi_axes[0] / vf.semi_axes[1])
    assert np.abs(r - vf.r_max).max() < tol
    # and it goes all round: points in every quadrant of the ellipse
    angles = np.arctan2(*(vf.to_precalibrated(coloured)[:, ::-1].T))
    assert np.histogram(angles, bins=8, range=(-np.pi, np.pi))[0].min() > 0


def test_pixel_centres_are_integer_scene_points(view):
    """(0, 0) is the centre of the top-left pixel: one white pixel spans [x-0.5, x+0.5]."""
    img = _black(20, 10)
    img.setPixelColor(10, 5, QColor(255, 255, 255))
    view.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, False)
    view.set_image(img)
    shot = view.viewport().grab().toImage()

    def value(x, y):
        p = view.mapFromScene(QPointF(x, y))
        return shot.pixelColor(p.x(), p.y()).red()

    assert view.zoom > 10
    for dx, dy in [(0, 0), (0.35, 0), (-0.35, 0), (0, 0.35), (0, -0.35)]:
        assert value(10 + dx, 5 + dy) > 200, (dx, dy)
    for dx, dy in [(0.7, 0), (-0.7, 0), (0, 0.7), (0, -0.7)]:
        assert value(10 + dx, 5 + dy) < 50, (dx, dy)


def _wheel(view, steps):
    pos = QPointF(view.viewport().rect().center())
    event = QWheelEvent(pos, view.viewport().mapToGlobal(pos), QPoint(0, 0), QPoint(0, 120 * steps),
                        Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier,
                        Qt.ScrollPhase.NoScrollPhase, False)
    view.wheelEvent(event)


def test_wheel_zoom_and_fit(view):
    view.set_image(_black(800, 600))
    fitted = view.zoom
    visible = view.mapToScene(view.viewport().rect()).boundingRect()
    assert visible.contains(view.sceneRect().adjusted(1, 1, -1, -1))
    _wheel(view, 2)
    assert view.zoom == pytest.approx(fitted * ZOOM_STEP**2)
    visible = view.mapToScene(view.viewport().rect()).boundingRect()
    assert not visible.contains(view.sceneRect())  # zoomed in: part of the image is off screen
    _wheel(view, -1)
    assert view.zoom == pytest.approx(fitted * ZOOM_STEP)
    view.fit()
    assert view.zoom == pytest.approx(fitted)


def test_drag_pans(view, qtbot):
    view.set_image(_black(800, 600))
    _wheel(view, 4)
    before = view.mapToScene(view.viewport().rect().center())
    vp = view.viewport()
    start, end = QPointF(300, 200), QPointF(200, 150)

    def send(kind, pos, buttons):
        ev = QMouseEvent(kind, pos, vp.mapToGlobal(pos), Qt.MouseButton.LeftButton, buttons,
                         Qt.KeyboardModifier.NoModifier)
        QApplication.sendEvent(vp, ev)

    send(QEvent.Type.MouseButtonPress, start, Qt.MouseButton.LeftButton)
    send(QEvent.Type.MouseMove, end, Qt.MouseButton.LeftButton)
    send(QEvent.Type.MouseButtonRelease, end, Qt.MouseButton.NoButton)
    after = view.mapToScene(view.viewport().rect().center())
    moved = (after.x() - before.x(), after.y() - before.y())
    # dragging the image up-left by (100, 50) screen px shows what lay to the lower right
    assert moved[0] * view.zoom == pytest.approx(100, abs=2)
    assert moved[1] * view.zoom == pytest.approx(50, abs=2)


def test_unreadable_image_and_removal(view, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"nope")
    assert view.set_image(bad) is False and not view.has_image
    view.set_image(_black())
    view.set_view_field(ViewField.circle(40, 30, 20))
    assert view.ellipse_item is not None
    view.set_view_field(None)
    assert view.ellipse_item is None
