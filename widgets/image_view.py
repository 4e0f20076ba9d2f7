"""An image view with the view-field ellipse drawn over it: wheel zoom, fit, drag to pan.

Scene coordinates are the contract's pixels: (0, 0) is the centre of the top-left pixel, so the
image item sits at (-0.5, -0.5). The ellipse is the :class:`ViewField` (centre, semi-axes a >= b,
angle of the a axis from +x towards +y, which is Qt's clockwise-on-screen rotation).
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QRectF, Qt
from PySide6.QtGui import QColor, QImage, QPainter, QPen, QPixmap
from PySide6.QtWidgets import QGraphicsEllipseItem, QGraphicsPixmapItem, QGraphicsScene, QGraphicsView

from core.viewfield.precalibration import ViewField

ZOOM_STEP = 1.25
ELLIPSE_COLOR = QColor(255, 200, 0)


class ImageView(QGraphicsView):
    """Shows one image and its view-field ellipse."""

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.setScene(QGraphicsScene(self))
        self.setRenderHints(QPainter.RenderHint.Antialiasing | QPainter.RenderHint.SmoothPixmapTransform)
        self.setDragMode(QGraphicsView.DragMode.ScrollHandDrag)
        self.setTransformationAnchor(QGraphicsView.ViewportAnchor.AnchorUnderMouse)
        self.setBackgroundBrush(QColor(40, 40, 40))
        self._pixmap_item: QGraphicsPixmapItem | None = None
        self._ellipse_item: QGraphicsEllipseItem | None = None
        self.view_field: ViewField | None = None
        self._fitted = False  # True until the user zooms: then resizing the view refits

    # ---- content ---------------------------------------------------------------------------
    def set_image(self, image: QImage | QPixmap | str | Path | None) -> bool:
        """Show an image (a path or a Qt image); returns False if a path cannot be read."""
        self.clear()
        if image is None:
            return True
        pixmap = image if isinstance(image, QPixmap) else (
            QPixmap.fromImage(image) if isinstance(image, QImage) else QPixmap(str(image)))
        if pixmap.isNull():
            return False
        self._pixmap_item = self.scene().addPixmap(pixmap)
        self._pixmap_item.setOffset(-0.5, -0.5)
        self._pixmap_item.setZValue(0)
        self.scene().setSceneRect(QRectF(-0.5, -0.5, pixmap.width(), pixmap.height()))
        self.set_view_field(self.view_field)
        self.fit()
        return True

    def set_view_field(self, view_field: ViewField | None) -> None:
        """Draw (or remove, with None) the view-field ellipse."""
        self.view_field = view_field
        if self._ellipse_item is not None:
            self.scene().removeItem(self._ellipse_item)
            self._ellipse_item = None
        if view_field is None:
            return
        a, b = view_field.semi_axes
        item = QGraphicsEllipseItem(QRectF(-a, -b, 2 * a, 2 * b))
        item.setPos(*view_field.center)
        item.setRotation(view_field.angle_deg)
        pen = QPen(ELLIPSE_COLOR, 2.0)
        pen.setCosmetic(True)  # the same width on screen at any zoom
        item.setPen(pen)
        item.setZValue(1)
        self.scene().addItem(item)
        self._ellipse_item = item

    def clear(self) -> None:
        self.scene().clear()
        self._pixmap_item = None
        self._ellipse_item = None
        self.resetTransform()

    @property
    def ellipse_item(self) -> QGraphicsEllipseItem | None:
        return self._ellipse_item

    @property
    def has_image(self) -> bool:
        return self._pixmap_item is not None

    # ---- navigation ------------------------------------------------------------------------
    @property
    def zoom(self) -> float:
        """Screen pixels per image pixel."""
        return self.transform().m11()

    def zoom_by(self, factor: float) -> None:
        new = self.zoom * factor
        if 1e-3 <= new <= 200.0:
            self.scale(factor, factor)
            self._fitted = False

    def fit(self) -> None:
        """Show the whole image."""
        if self._pixmap_item is not None:
            self.fitInView(self.scene().sceneRect(), Qt.AspectRatioMode.KeepAspectRatio)
            self._fitted = True

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        if self._fitted:
            self.fit()

    def wheelEvent(self, event) -> None:
        steps = event.angleDelta().y() / 120.0
        if steps:
            self.zoom_by(ZOOM_STEP ** steps)
        event.accept()

    def mouseDoubleClickEvent(self, event) -> None:
        self.fit()
        event.accept()
