"""One image of a correspondence pair: point markers, line segments, selection, drag with magnifier.

With a calibrated camera (``set_camera``) a line segment is drawn as the image of the great-circle arc
between its end points' rays (curved under a fish-eye or mirror), before calibration as a straight segment.

The view draws what it is given (``set_points``, ``set_lines``, ``set_pending``) and reports what
the user does as signals, in full-resolution pixels: ``clicked(x, y)`` for a click on an empty spot,
``select_requested(kind, track_id, additive)`` for a press on a marker ("point" or "line"),
``point_moved(track_id, x, y)`` / ``line_moved(track_id, segment)`` when a drag ends (one signal
per drag). The owner turns those into undoable edits. Markers keep their size on screen at any
zoom (cosmetic pens); hit testing is vectorised over all markers.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPoint, QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor, QPainter, QPen, QPixmap, QPolygonF
from PySide6.QtWidgets import QGraphicsItem, QLabel

from core.cameras.line_images import segment_images
from widgets.pyramid_view import PyramidImageView

NEUTRAL = QColor(0, 200, 255)
INLIER = QColor(40, 220, 40)
OUTLIER = QColor(240, 40, 40)
SELECTED = QColor(255, 255, 255)
PENDING = QColor(255, 0, 255)
LINE = QColor(255, 160, 0)
MARKER_PX = 7.0
HIT_PX = 8.0
CLICK_SLOP_PX = 4.0
MAGNIFIER_PX = 140
MAGNIFIER_ZOOM = 4.0
#: samples of the image of a line's great-circle arc (calibrated views)
LINE_SAMPLES = 48


def _polygon(xy: np.ndarray) -> QPolygonF:
    return QPolygonF([QPointF(float(x), float(y)) for x, y in xy])


class _Overlay(QGraphicsItem):
    """Paints every marker and segment in a few draw calls."""

    def __init__(self, view: "CorrespondenceView") -> None:
        super().__init__()
        self.view = view
        self.setZValue(5)

    def boundingRect(self) -> QRectF:
        return self.view.sceneRect().adjusted(-1e4, -1e4, 1e4, 1e4)

    def paint(self, painter: QPainter, option, widget=None) -> None:
        v = self.view

        def pen(color, width, cap=Qt.PenCapStyle.RoundCap):
            p = QPen(color, width)
            p.setCosmetic(True)
            p.setCapStyle(cap)
            return p

        seg = v.line_segments
        paths = v.line_paths()
        for k in range(len(v.line_ids)):
            sel = int(v.line_ids[k]) in v.selected_lines
            painter.setPen(pen(SELECTED if sel else LINE, 3.0 if sel else 2.0))
            painter.drawPolyline(_polygon(paths[k]))
            painter.setPen(pen(SELECTED if sel else LINE, 6.0))
            painter.drawPoints(_polygon(seg[k].reshape(2, 2)))
        for state, color in ((0, NEUTRAL), (1, INLIER), (2, OUTLIER)):
            mask = v.point_state == state
            if mask.any():
                painter.setPen(pen(color, MARKER_PX))
                painter.drawPoints(_polygon(v.point_xy[mask]))
        sel = np.isin(v.point_ids, list(v.selected_points))
        if sel.any():
            painter.setPen(pen(SELECTED, 2.0))
            painter.setBrush(Qt.BrushStyle.NoBrush)
            scale = max(painter.worldTransform().m11(), 1e-9)
            r = (MARKER_PX + 3) / scale
            for x, y in v.point_xy[sel]:
                painter.drawEllipse(QPointF(x, y), r, r)
        if len(v.pending):
            painter.setPen(pen(PENDING, 2.0))
            scale = max(painter.worldTransform().m11(), 1e-9)
            d = 6.0 / scale
            for x, y in v.pending:
                painter.drawLine(QPointF(x - d, y), QPointF(x + d, y))
                painter.drawLine(QPointF(x, y - d), QPointF(x, y + d))


class CorrespondenceView(PyramidImageView):
    """One image of the pair with its correspondences."""

    clicked = Signal(float, float)
    select_requested = Signal(str, int, bool)
    point_moved = Signal(int, float, float)
    line_moved = Signal(int, object)

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.point_ids = np.zeros(0, np.int64)
        self.point_xy = np.zeros((0, 2))
        self.point_state = np.zeros(0, np.int8)  # 0 unknown, 1 inlier, 2 outlier
        self.line_ids = np.zeros(0, np.int64)
        self.line_segments = np.zeros((0, 4))
        self.selected_points: set[int] = set()
        self.selected_lines: set[int] = set()
        self.pending = np.zeros((0, 2))
        self.camera = None          # calibrated Camera of this image: lines are drawn as great-circle images
        self.pressable: tuple[str, ...] = ("point", "line")   # the markers a press selects (else it is a click)
        self._paths_key = None
        self._paths: list[np.ndarray] = []
        self._overlay: _Overlay | None = None
        self._drag: tuple[str, int, int, int] | None = None  # kind, id, row, endpoint
        self._drag_moved = False
        self._press_at: QPointF | None = None
        self.magnifier = QLabel(self.viewport())
        self.magnifier.setObjectName("magnifier")
        self.magnifier.setFixedSize(MAGNIFIER_PX, MAGNIFIER_PX)
        self.magnifier.setStyleSheet("border: 2px solid white; background: black;")
        self.magnifier.hide()

    # ---- content -------------------------------------------------------------------------------
    def set_image(self, image) -> bool:
        ok = super().set_image(image)
        self._overlay = None
        if ok and self.has_image:
            self._overlay = _Overlay(self)
            self.scene().addItem(self._overlay)
        return ok

    def clear(self) -> None:
        super().clear()
        self._overlay = None

    def _refresh(self) -> None:
        if self._overlay is not None:
            self._overlay.update()
        self.viewport().update()

    def set_points(self, ids: np.ndarray, xy: np.ndarray, state: np.ndarray | None = None) -> None:
        """Markers at xy (N, 2) for track ids (N,); state (N,) 0 unknown / 1 inlier / 2 outlier."""
        self.point_ids = np.asarray(ids, np.int64)
        self.point_xy = np.asarray(xy, float).reshape(-1, 2)
        self.point_state = (np.zeros(len(self.point_ids), np.int8) if state is None
                            else np.asarray(state, np.int8))
        self._refresh()

    def set_lines(self, ids: np.ndarray, segments: np.ndarray) -> None:
        self.line_ids = np.asarray(ids, np.int64)
        self.line_segments = np.asarray(segments, float).reshape(-1, 4)
        self._refresh()

    def set_camera(self, camera) -> None:
        """The calibrated camera of this image (None: uncalibrated, lines are drawn straight)."""
        self.camera = camera
        self._paths_key = None
        self._refresh()

    def line_paths(self) -> list[np.ndarray]:
        """The drawn path (K, 2) of each line segment: the segment itself without a camera, else the image
        of the great-circle arc between the end points' rays (:func:`core.cameras.line_images.segment_images`),
        its visible samples; follows the segments while they are dragged."""
        key = (id(self.camera), self.line_segments.tobytes())
        if key != self._paths_key:
            seg = self.line_segments
            if self.camera is None or not len(seg):
                self._paths = [s.reshape(2, 2) for s in seg]
            else:
                curves, visible = segment_images(self.camera, seg, LINE_SAMPLES)
                self._paths = [c[m] if m.sum() >= 2 else s.reshape(2, 2) for c, m, s in zip(curves, visible, seg)]
            self._paths_key = key
        return self._paths

    def set_selection(self, points: set[int], lines: set[int]) -> None:
        self.selected_points, self.selected_lines = set(points), set(lines)
        self._refresh()

    def set_pending(self, xy: np.ndarray) -> None:
        """Crosses at clicked points that wait for their match (K, 2)."""
        self.pending = np.asarray(xy, float).reshape(-1, 2)
        self._refresh()

    # ---- hit testing -------------------------------------------------------------------------------
    def hit(self, scene: QPointF) -> tuple[str, int, int, int] | None:
        """(kind, track id, row, endpoint) of the marker of a ``pressable`` kind within HIT_PX screen px, nearest
        first."""
        p = np.array([scene.x(), scene.y()])
        best = None
        if len(self.point_xy) and "point" in self.pressable:
            d = np.linalg.norm(self.point_xy - p, axis=1) * self.zoom
            k = int(np.argmin(d))
            if d[k] <= HIT_PX:
                best = (d[k], ("point", int(self.point_ids[k]), k, 0))
        if len(self.line_segments) and "line" in self.pressable:
            ends = self.line_segments.reshape(-1, 2)
            d = np.linalg.norm(ends - p, axis=1) * self.zoom
            k = int(np.argmin(d))
            if d[k] <= HIT_PX and (best is None or d[k] < best[0]):
                best = (d[k], ("line", int(self.line_ids[k // 2]), k // 2, k % 2))
        return None if best is None else best[1]

    # ---- magnifier -----------------------------------------------------------------------------------
    def update_magnifier(self, scene: QPointF, cursor: QPointF) -> None:
        """A zoomed inset of the full-resolution image around ``scene``, away from the cursor."""
        if self.image is None:
            return
        half = MAGNIFIER_PX / (2 * MAGNIFIER_ZOOM)
        src = QRectF(scene.x() + 0.5 - half, scene.y() + 0.5 - half, 2 * half, 2 * half)
        pix = QPixmap(MAGNIFIER_PX, MAGNIFIER_PX)
        pix.fill(QColor(0, 0, 0))
        painter = QPainter(pix)
        painter.drawImage(QRectF(0, 0, MAGNIFIER_PX, MAGNIFIER_PX), self.image, src)
        painter.setPen(QPen(PENDING, 1.0))
        c = MAGNIFIER_PX / 2
        painter.drawLine(QPointF(c - 10, c), QPointF(c + 10, c))
        painter.drawLine(QPointF(c, c - 10), QPointF(c, c + 10))
        painter.end()
        self.magnifier.setPixmap(pix)
        left = cursor.x() > MAGNIFIER_PX + 20 or cursor.y() > MAGNIFIER_PX + 20
        x = 4 if left else self.viewport().width() - MAGNIFIER_PX - 4
        self.magnifier.move(QPoint(int(x), 4))
        self.magnifier.show()
        self.magnifier.raise_()

    # ---- mouse ---------------------------------------------------------------------------------------
    def mousePressEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self.has_image:
            scene = self.mapToScene(event.position().toPoint())
            target = self.hit(scene)
            if target is not None:
                kind, tid, _, _ = target
                additive = bool(event.modifiers() & Qt.KeyboardModifier.ControlModifier)
                self.select_requested.emit(kind, tid, additive)
                self._drag, self._drag_moved = target, False
                event.accept()
                return
            self._press_at = event.position()
        super().mousePressEvent(event)

    def mouseMoveEvent(self, event) -> None:
        if self._drag is not None:
            scene = self.mapToScene(event.position().toPoint())
            kind, _, row, end = self._drag
            xy = np.array([scene.x(), scene.y()])
            if kind == "point":
                self.point_xy = self.point_xy.copy()
                self.point_xy[row] = xy
            else:
                self.line_segments = self.line_segments.copy()
                self.line_segments[row, 2 * end:2 * end + 2] = xy
            self._drag_moved = True
            self.update_magnifier(scene, event.position())
            self._refresh()
            event.accept()
            return
        super().mouseMoveEvent(event)

    def mouseReleaseEvent(self, event) -> None:
        if self._drag is not None:
            kind, tid, row, _ = self._drag
            self._drag = None
            self.magnifier.hide()
            if self._drag_moved:
                if kind == "point":
                    x, y = self.point_xy[row]
                    self.point_moved.emit(tid, float(x), float(y))
                else:
                    self.line_moved.emit(tid, self.line_segments[row].copy())
            event.accept()
            return
        press, self._press_at = self._press_at, None
        super().mouseReleaseEvent(event)
        if press is not None and event.button() == Qt.MouseButton.LeftButton:
            moved = event.position() - press
            if abs(moved.x()) + abs(moved.y()) <= CLICK_SLOP_PX:
                scene = self.mapToScene(event.position().toPoint())
                self.clicked.emit(scene.x(), scene.y())
