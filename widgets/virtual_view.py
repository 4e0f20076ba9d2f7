"""The "View" tab's widget: a calibrated image seen through a virtual camera (``core/remap/views.py``).

:class:`VirtualViewTab` holds the controls (mode, field of view, yaw / pitch / roll, size, resampling, export
menu) and a :class:`ViewCanvas` showing the last rendered view, its unseen pixels (outside the camera's view
field) as a grey checkerboard. It computes nothing itself: it builds the virtual camera of its controls
(:meth:`VirtualViewTab.view`) and asks for it with ``view_requested(preview)``; whoever owns it renders off the
GUI thread and hands back the image with :meth:`VirtualViewTab.show_rendered`.

Looking around: dragging turns the view so that the scene follows the mouse (drag right: yaw decreases; drag down:
pitch increases), the wheel changes the field of view of the perspective view (up: narrower, zoom in), the
"Roll" field turns the picture. While dragging or turning the wheel the view is asked for at a preview size
(:data:`PREVIEW_WIDTH`), once released at its full size (what the exports write). Without a calibration the tab
only says what to do (:meth:`VirtualViewTab.set_calibrated`).
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import QPoint, QPointF, QRectF, QSize, Qt, QTimer, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPen
from PySide6.QtWidgets import (QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QMenu, QPushButton, QSizePolicy,
                               QSpinBox, QStackedWidget, QVBoxLayout, QWidget)

from core.remap import CubemapView, EquirectangularView, PerspectiveView
from core.remap.views import CROSS_CELLS

#: the modes of the tab: key -> (combo text, tooltip)
MODES = {
    "perspective": ("Perspective", "A pinhole camera looking along yaw / pitch: straight lines stay straight"),
    "equirect": ("Panorama", "An equirectangular (longitude-latitude) panorama of the whole sphere; what the "
                             "camera does not see is masked"),
    "cubemap": ("Cube map", "Six 90-degree faces as a cross: -x, front, +x, back in the middle row, up above and "
                            "down below the front"),
}
#: default full sizes: (W, H), or (face size, face size) for the cube map
DEFAULT_SIZES = {"perspective": (1024, 768), "equirect": (2048, 1024), "cubemap": (512, 512)}
#: width (px) of the views computed while dragging or turning the wheel
PREVIEW_WIDTH = {"perspective": 320, "equirect": 720, "cubemap": 720}
FOV_RANGE_DEG = (10.0, 160.0)
PITCH_RANGE_DEG = (-90.0, 90.0)
#: field of view change per wheel step (a factor)
WHEEL_FOV_FACTOR = 0.9
#: after the last wheel step, the full-size view is asked for this late (ms)
WHEEL_SETTLE_MS = 250
MAX_SIZE = 8192
#: what the faces of the cube cross (``core/remap/views.py``'s CROSS_CELLS) show, for their labels
FACE_NAMES = {"+z": "front", "+x": "right", "-z": "back", "-x": "left", "-y": "up", "+y": "down"}
#: unseen pixels: a checkerboard of these two greys, squares of this size (screen px)
MASK_GREYS = (70, 100)
MASK_SQUARE = 8


def masked_rgb(image_bgr: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The view (H, W, 3) uint8 BGR as RGB, its unseen pixels (``mask`` False, (H, W)) a grey checkerboard."""
    rgb = np.ascontiguousarray(image_bgr[..., 2::-1]) if image_bgr.ndim == 3 else np.dstack([image_bgr] * 3)
    H, W = mask.shape
    yy, xx = np.mgrid[0:H, 0:W]
    checker = np.where(((yy // MASK_SQUARE + xx // MASK_SQUARE) % 2) == 0, *MASK_GREYS).astype(np.uint8)
    rgb[~mask] = checker[~mask][:, None]
    return rgb


class ViewCanvas(QWidget):
    """Shows one image scaled to fit (aspect kept, centred); reports drags and wheel steps.

    Signals: ``dragged(dx, dy)`` in pixels of the shown image (not of the screen) for each mouse move with the
    left button down, ``released()`` when the button goes up, ``wheeled(steps)`` (positive: away from the user).
    """

    dragged = Signal(float, float)
    released = Signal()
    wheeled = Signal(float)

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self._image: QImage | None = None
        self._pixels: np.ndarray | None = None  # keeps the QImage's buffer alive
        self._last: QPointF | None = None
        self.cells: list[tuple[QRectF, str]] = []   # outlined, labelled rectangles in image pixels
        self.empty_cells: list[QRectF] = []          # image rectangles that are not part of the picture
        self.setMinimumSize(240, 180)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setCursor(Qt.CursorShape.OpenHandCursor)

    def sizeHint(self) -> QSize:
        return QSize(640, 480)

    def set_image(self, rgb: np.ndarray | None) -> None:
        """Show ``rgb`` (H, W, 3) uint8, or nothing."""
        if rgb is None:
            self._image = self._pixels = None
        else:
            self._pixels = np.ascontiguousarray(rgb)
            H, W = self._pixels.shape[:2]
            self._image = QImage(self._pixels.data, W, H, 3 * W, QImage.Format.Format_RGB888)
        self.update()

    @property
    def shown_rgb(self) -> np.ndarray | None:
        """The shown image (H, W, 3) uint8 RGB, unseen pixels chequered; None without one."""
        return self._pixels

    @property
    def shown_width(self) -> int | None:
        """Width (px) of the shown image, None without one."""
        return None if self._image is None else self._image.width()

    def image_rect(self) -> QRectF:
        """Where the image is drawn (widget px); empty without an image."""
        if self._image is None:
            return QRectF()
        W, H = self._image.width(), self._image.height()
        s = min(self.width() / W, self.height() / H)
        return QRectF((self.width() - s * W) / 2.0, (self.height() - s * H) / 2.0, s * W, s * H)

    def paintEvent(self, event) -> None:
        painter = QPainter(self)
        painter.fillRect(self.rect(), self.palette().window())
        if self._image is not None:
            painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform)
            rect = self.image_rect()
            painter.drawImage(rect, self._image)
            k = rect.width() / self._image.width()

            def on_screen(r: QRectF) -> QRectF:
                return QRectF(rect.x() + k * r.x(), rect.y() + k * r.y(), k * r.width(), k * r.height())

            for r in self.empty_cells:
                painter.fillRect(on_screen(r), self.palette().window())
            outline = QPen(QColor(255, 255, 255, 200), 1)
            for r, label in self.cells:
                box = on_screen(r)
                painter.setPen(outline)
                painter.drawRect(box)
                tag = painter.fontMetrics().boundingRect(label).adjusted(-3, -1, 3, 1)
                tag.moveTopLeft(box.topLeft().toPoint() + QPoint(2, 2))
                painter.fillRect(tag, QColor(0, 0, 0, 150))      # readable over any texture
                painter.drawText(tag, Qt.AlignmentFlag.AlignCenter, label)
        painter.end()

    def _image_per_widget(self) -> float:
        rect = self.image_rect()
        return self._image.width() / rect.width() if self._image is not None and rect.width() > 0 else 1.0

    def mousePressEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton:
            self._last = event.position()
            self.setCursor(Qt.CursorShape.ClosedHandCursor)

    def mouseMoveEvent(self, event) -> None:
        if self._last is None or not event.buttons() & Qt.MouseButton.LeftButton:
            return
        d = event.position() - self._last
        self._last = event.position()
        k = self._image_per_widget()
        if d.x() or d.y():
            self.dragged.emit(d.x() * k, d.y() * k)

    def mouseReleaseEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self._last is not None:
            self._last = None
            self.setCursor(Qt.CursorShape.OpenHandCursor)
            self.released.emit()

    def wheelEvent(self, event) -> None:
        steps = event.angleDelta().y() / 120.0
        if steps:
            self.wheeled.emit(steps)
        event.accept()


def _angle_spin(lo: float, hi: float, value: float, tip: str, wrap: bool = False) -> QDoubleSpinBox:
    spin = QDoubleSpinBox()
    spin.setRange(lo, hi)
    spin.setDecimals(1)
    spin.setSingleStep(5.0)
    spin.setSuffix("°")
    spin.setWrapping(wrap)
    spin.setValue(value)
    spin.setToolTip(tip)
    spin.setKeyboardTracking(False)
    return spin


class VirtualViewTab(QWidget):
    """The View tab: controls, the canvas, and the page shown without a calibration.

    Signals: ``view_requested(preview)`` (build :meth:`view` and render it), ``export_requested(what)`` with
    what = "view" | "images" | "maps", ``calibrate_requested()`` (the "no calibration" page's button).
    """

    view_requested = Signal(bool)
    export_requested = Signal(str)
    calibrate_requested = Signal()

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.sizes = dict(DEFAULT_SIZES)
        self.shown_bgr: np.ndarray | None = None     # the view shown last, (H, W, 3) uint8 BGR
        self.pages = QStackedWidget()
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.pages)

        # ---- without a calibration -------------------------------------------------------------
        empty = QWidget()
        col = QVBoxLayout(empty)
        col.addStretch(1)
        self.message = QLabel()
        self.message.setObjectName("view_tab_message")
        self.message.setWordWrap(True)
        self.message.setAlignment(Qt.AlignmentFlag.AlignCenter)
        col.addWidget(self.message)
        self.calibrate_button = QPushButton("Show the calibration walkthrough")
        self.calibrate_button.setToolTip("Open the Calibration walkthrough dock: its \"Run all\" calibrates the camera")
        self.calibrate_button.clicked.connect(self.calibrate_requested)
        row = QHBoxLayout()
        row.addStretch(1)
        row.addWidget(self.calibrate_button)
        row.addStretch(1)
        col.addLayout(row)
        col.addStretch(2)
        self.pages.addWidget(empty)

        # ---- the viewer ----------------------------------------------------------------------
        viewer = QWidget()
        vbox = QVBoxLayout(viewer)
        vbox.setContentsMargins(4, 4, 4, 4)
        bar = QHBoxLayout()
        self.mode_combo = QComboBox()
        for key, (text, tip) in MODES.items():
            self.mode_combo.addItem(text, key)
            self.mode_combo.setItemData(self.mode_combo.count() - 1, tip, Qt.ItemDataRole.ToolTipRole)
        self.mode_combo.setToolTip("The virtual camera: perspective, equirectangular panorama or cube map")
        self.fov_label = QLabel("FOV")
        self.fov_spin = _angle_spin(*FOV_RANGE_DEG, 90.0, "Horizontal field of view of the perspective view "
                                    f"({FOV_RANGE_DEG[0]:g}-{FOV_RANGE_DEG[1]:g}°; the mouse wheel changes it)")
        self.yaw_spin = _angle_spin(-180.0, 180.0, 0.0, "Turn the view to the right (degrees from the optical "
                                    "axis; drag the picture left to turn right)", wrap=True)
        self.pitch_spin = _angle_spin(*PITCH_RANGE_DEG, 0.0, "Turn the view upwards (degrees; drag the picture "
                                      "down to look up)")
        self.roll_spin = _angle_spin(-180.0, 180.0, 0.0, "Turn the picture counter-clockwise about the view axis "
                                     "(degrees)", wrap=True)
        self.width_spin = QSpinBox()
        self.height_spin = QSpinBox()
        for spin, tip in ((self.width_spin, "Width of the view in pixels (cube map: the size of a face); the "
                           "exports are this size"), (self.height_spin, "Height of the view in pixels")):
            spin.setRange(16, MAX_SIZE)
            spin.setKeyboardTracking(False)
            spin.setToolTip(tip)
        self.size_label = QLabel("Size")
        self.times_label = QLabel("×")
        self.interpolation_combo = QComboBox()
        self.interpolation_combo.addItem("Bilinear", "bilinear")
        self.interpolation_combo.addItem("Lanczos", "lanczos")
        self.interpolation_combo.setToolTip("Resampling (both are anti-aliased where the view shrinks the image); "
                                            "Lanczos is sharper")
        self.reset_button = QPushButton("Reset")
        self.reset_button.setToolTip("Look along the optical axis again (yaw, pitch, roll 0, field of view 90°)")
        self.export_button = QPushButton("Export")
        self.export_button.setToolTip("Write the current view, the views of all the project's images, or the "
                                      "remap tables (as omnisfm undistort does)")
        menu = QMenu(self.export_button)
        self.export_actions = {}
        for key, text, tip in (("view", "This view...", "The view of this image as a PNG or JPEG file"),
                               ("images", "All images...", "The view of every image of the project into a "
                                                           "folder, named <image>_<view>.png"),
                               ("maps", "Maps (.npz)...", "The remap tables (map_x, map_y for cv2.remap, "
                                                          "mask, scale) of this view")):
            action = menu.addAction(text)
            action.setToolTip(tip)
            action.triggered.connect(lambda _=False, k=key: self.export_requested.emit(k))
            self.export_actions[key] = action
        menu.setToolTipsVisible(True)
        self.export_button.setMenu(menu)
        # three rows, so that the tab is no wider than the others need: in two rows it was 533 px at its
        # narrowest, which narrowed the 3D pane beside it in a 1600 px window
        for w in (self.mode_combo, self.fov_label, self.fov_spin):
            bar.addWidget(w)
        bar.addStretch(1)
        bar.addWidget(self.reset_button)
        angles, bar2 = QHBoxLayout(), QHBoxLayout()
        for w in (QLabel("Yaw"), self.yaw_spin, QLabel("Pitch"), self.pitch_spin, QLabel("Roll"), self.roll_spin):
            angles.addWidget(w)
        angles.addStretch(1)
        for w in (self.size_label, self.width_spin, self.times_label, self.height_spin, self.interpolation_combo):
            bar2.addWidget(w)
        bar2.addStretch(1)
        bar2.addWidget(self.export_button)
        for row in (bar, angles, bar2):
            vbox.addLayout(row)
        self.canvas = ViewCanvas()
        self.canvas.setToolTip("Drag to look around, wheel to zoom (perspective)")
        vbox.addWidget(self.canvas, 1)
        self.status = QLabel()
        self.status.setObjectName("view_tab_status")
        # wrapped: one line of it ("view_0.jpg: perspective 1024 × 768, field of view 90.0°, yaw ...") made the tab
        # 760 px wide at its narrowest once a view was shown, which narrowed the 3D pane and the dock for good
        self.status.setWordWrap(True)
        vbox.addWidget(self.status)
        self.pages.addWidget(viewer)

        self._wheel_timer = QTimer(self)
        self._wheel_timer.setSingleShot(True)
        self._wheel_timer.setInterval(WHEEL_SETTLE_MS)
        self._wheel_timer.timeout.connect(lambda: self.view_requested.emit(False))
        self._load_size("perspective")
        self._update_mode_controls()
        for spin in (self.fov_spin, self.yaw_spin, self.pitch_spin, self.roll_spin):
            spin.valueChanged.connect(lambda _v: self.view_requested.emit(False))
        self.width_spin.valueChanged.connect(self._on_size_edited)
        self.height_spin.valueChanged.connect(self._on_size_edited)
        self.mode_combo.currentIndexChanged.connect(self._on_mode_changed)
        self.interpolation_combo.currentIndexChanged.connect(lambda _i: self.view_requested.emit(False))
        self.reset_button.clicked.connect(self.reset_orientation)
        self.canvas.dragged.connect(self._on_drag)
        self.canvas.released.connect(lambda: self.view_requested.emit(False))
        self.canvas.wheeled.connect(self._on_wheel)
        self.set_calibrated(False, "")

    # ---- state -------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.mode_combo.currentData()

    @property
    def interpolation(self) -> str:
        return self.interpolation_combo.currentData()

    def set_calibrated(self, calibrated: bool, message: str) -> None:
        """Show the viewer (True) or ``message`` saying what to do (False, e.g. no calibration yet)."""
        self.message.setText(message)
        self.pages.setCurrentIndex(1 if calibrated else 0)
        if not calibrated:
            self.canvas.set_image(None)

    def set_orientation(self, yaw_deg: float | None = None, pitch_deg: float | None = None,
                        roll_deg: float | None = None, fov_deg: float | None = None, preview: bool = False) -> None:
        """Set some of the angles (degrees; yaw and roll wrap to -180..180, pitch and FOV are clamped to their
        ranges) and ask for the view once."""
        for spin, value, wrap in ((self.yaw_spin, yaw_deg, True), (self.pitch_spin, pitch_deg, False),
                                  (self.roll_spin, roll_deg, True), (self.fov_spin, fov_deg, False)):
            if value is None:
                continue
            if wrap:
                value = (value + 180.0) % 360.0 - 180.0
            spin.blockSignals(True)
            spin.setValue(min(max(value, spin.minimum()), spin.maximum()))
            spin.blockSignals(False)
        self.view_requested.emit(preview)

    def reset_orientation(self) -> None:
        self.set_orientation(0.0, 0.0, 0.0, 90.0)

    def view(self, preview: bool = False):
        """The virtual camera of the controls (:mod:`core.remap.views`): at its full size, or scaled down to
        :data:`PREVIEW_WIDTH` with ``preview``."""
        mode = self.mode
        W, H = self.sizes[mode]
        if preview and W > PREVIEW_WIDTH[mode]:
            k = PREVIEW_WIDTH[mode] / W
            W, H = max(1, round(W * k)), max(1, round(H * k))
        turn = dict(yaw_deg=self.yaw_spin.value(), pitch_deg=self.pitch_spin.value(),
                    roll_deg=self.roll_spin.value())
        if mode == "perspective":
            return PerspectiveView(fov_deg=self.fov_spin.value(), size=(W, H), **turn)
        if mode == "equirect":
            return EquirectangularView(size=(W, H), **turn)
        return CubemapView(face_size=int(W), layout="cross", **turn)

    def _load_size(self, mode: str) -> None:
        W, H = self.sizes[mode]
        for spin, v in ((self.width_spin, W), (self.height_spin, H)):
            spin.blockSignals(True)
            spin.setValue(v)
            spin.blockSignals(False)

    def _on_size_edited(self, _value) -> None:
        W = self.width_spin.value()
        H = W if self.mode == "cubemap" else self.height_spin.value()
        self.sizes[self.mode] = (W, H)
        self.view_requested.emit(False)

    def _update_mode_controls(self) -> None:
        perspective, cube = self.mode == "perspective", self.mode == "cubemap"
        self.fov_label.setVisible(perspective)
        self.fov_spin.setVisible(perspective)
        self.times_label.setVisible(not cube)
        self.height_spin.setVisible(not cube)
        self.size_label.setText("Face" if cube else "Size")
        self.canvas.setToolTip("Drag to look around, wheel to zoom" if perspective else "Drag to turn the view")

    def _on_mode_changed(self, _index) -> None:
        self._load_size(self.mode)
        self._update_mode_controls()
        self.view_requested.emit(False)

    # ---- looking around ----------------------------------------------------------------------------
    def degrees_per_pixel(self, dx: float, dy: float) -> tuple[float, float]:
        """The turn (degrees, yaw right and pitch up positive) that moves the scene by (dx, dy) pixels of the
        shown view: perspective atan(d / f) (exact at the centre), panorama and cube map their pixels' angles."""
        mode = self.mode
        W, H = self.sizes[mode]
        if mode == "perspective":
            f = 0.5 * W / math.tan(math.radians(self.fov_spin.value()) / 2.0)
            return -math.degrees(math.atan(dx / f)), math.degrees(math.atan(dy / f))
        per_px = 360.0 / W if mode == "equirect" else 90.0 / W
        return -dx * per_px, dy * (180.0 / H if mode == "equirect" else per_px)

    def _on_drag(self, dx_shown: float, dy_shown: float) -> None:
        shown = self.canvas.shown_width
        W = self.view(False).output_size[0]
        k = W / shown if shown else 1.0          # the shown image may be a preview
        d_yaw, d_pitch = self.degrees_per_pixel(dx_shown * k, dy_shown * k)
        self.set_orientation(yaw_deg=self.yaw_spin.value() + d_yaw, pitch_deg=self.pitch_spin.value() + d_pitch,
                             preview=True)

    def _on_wheel(self, steps: float) -> None:
        if self.mode != "perspective":
            return
        self.set_orientation(fov_deg=self.fov_spin.value() * WHEEL_FOV_FACTOR ** steps, preview=True)
        self._wheel_timer.start()

    # ---- results -----------------------------------------------------------------------------------
    def show_rendered(self, image_bgr: np.ndarray, mask: np.ndarray, text: str) -> None:
        """Show a rendered view (H, W, 3) uint8 BGR with its mask (H, W) bool, and ``text`` below it."""
        self.shown_bgr = image_bgr
        H = image_bgr.shape[0]
        cross = image_bgr.shape[1] * 3 == H * 4 and self.mode == "cubemap"
        S = H / 3.0
        self.canvas.cells = [(QRectF(col * S, row * S, S, S), f"{FACE_NAMES[name]} ({name})")
                             for name, (col, row) in CROSS_CELLS.items()] if cross else []
        used = set(CROSS_CELLS.values())
        self.canvas.empty_cells = [QRectF(col * S, row * S, S, S) for col in range(4) for row in range(3)
                                   if (col, row) not in used] if cross else []
        self.canvas.set_image(masked_rgb(image_bgr, mask))
        self.status.setText(text)

    def show_status(self, text: str) -> None:
        self.status.setText(text)
