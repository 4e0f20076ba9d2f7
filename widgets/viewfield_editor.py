"""The view-field editor: the ellipse over the image with draggable handles, numeric fields, fitting.

A view field has an outer ellipse and, for a mirror, an optional inner one (the camera's reflection,
:attr:`core.viewfield.precalibration.ViewField.inner`), drawn dashed. "Edit: outer / inner" chooses the ellipse
the handles, the fields and the fit act on; "Add inner ellipse" / "Remove inner ellipse" are edits too.
Handles (constant size on screen): the centre (moves the ellipse), the ends of the a and b axes
(change one semi-axis), and the angle handle on the a axis (turns it). A drag previews live and
reports ONE ``view_field_edited(ViewField)`` on release (the whole view field, both ellipses). The numeric
fields (cx, cy, a, b, angle, precalibrated radius r_max = a, Mičušík–Pajdla eq. 4, and the nominal field of
view) report one edit when editing finishes. "Fit to clicked boundary points" collects clicks on the boundary
and fits :func:`core.viewfield.fit_ellipse` (>= 5 points); "Detect automatically" only asks
(``detect_requested``): the application runs the detection as a job.

A rig frame (:func:`ViewFieldEditor.set_rig`, ``core/scene/rig.py``) holds several view fields, one per lens in its
region of the frame file: "Lens" chooses the one the handles, fields and fit act on; the others are drawn dashed.
The editor shows them in the frame's pixels and reports an edit of lens k as ONE
``sensor_view_field_edited(k, ViewField)`` in that lens's region pixels (as the rig keeps it).

The lens's images together (``core/viewfield/joint.py``, Mičušík–Pajdla §3.2, Fig. 6b): "Brightness envelope" /
"Edge frequency" show, instead of the image, the per-pixel statistics of all images of the lens
(:func:`core.viewfield.joint.lens_envelopes`), with the joint ellipse (:func:`detect_view_field_jointly`) drawn
dash-dotted beside the image's own one and the images whose own fit disagrees with it listed in the side panel.
The editor only asks for them (``envelope_requested``); the application computes them as a job and hands them
over with :meth:`ViewFieldEditor.set_lens_envelope`. "Use the joint ellipse" reports it as one edit of this image
(``view_field_edited``) or asks for it on all images of the lens (``joint_for_lens_requested``).
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QAction, QActionGroup, QColor, QImage, QPainter, QPen, QPolygonF
from PySide6.QtWidgets import (QButtonGroup, QComboBox, QDoubleSpinBox, QFormLayout, QFrame, QGraphicsItem,
                               QHBoxLayout, QLabel, QPushButton, QRadioButton, QScrollArea, QToolButton, QVBoxLayout,
                               QWidget)

from core.errors import InputError
from core.scene.rig import SHARED_FILE_LAYOUTS, Rig
from core.viewfield.fit import fit_ellipse
from core.viewfield.joint import ImageAgreement
from core.viewfield.precalibration import ViewField, ViewFieldError
from widgets.pyramid_view import PyramidImageView

HANDLE_PX = 11.0
HIT_PX = 10.0
ANGLE_HANDLE_AT = 0.6  # the angle handle sits at this fraction of a along the major axis
HANDLE_COLOR = QColor(255, 200, 0)
CLICK_COLOR = QColor(255, 0, 255)
INNER_COLOR = QColor(0, 220, 255)
#: the view fields of a rig frame's other lenses (not edited), drawn dashed
OTHER_LENS_COLOR = QColor(120, 255, 120)
#: the joint ellipse of the lens's images (core/viewfield/joint.py), drawn dash-dotted and labelled
JOINT_COLOR = QColor(255, 80, 160)
#: what the view shows under the ellipses: the image, or one of the lens's envelopes (lens_envelopes)
UNDERLAYS = ("image", "envelope", "edge frequency")
#: the side panel's width (px), and the disagreeing images listed there by name (the others counted)
SIDE_PANEL_PX = 230
#: the label of the lens's joint ellipse in the view, and its least distance from the view's edges (px)
JOINT_LABEL = "joint (all images of the lens)"
LABEL_MARGIN_PX = 4
LISTED_DISAGREEING = 8
HANDLES = ("centre", "a", "b", "angle")
TARGETS = ("outer", "inner")
#: a new inner ellipse: a circle about the outer centre of this fraction of r_max (the zoo's reflection: 0.2)
NEW_INNER_FRACTION = 0.2


def target_ellipse(vf: ViewField | None, target: str) -> ViewField | None:
    """The ellipse ``target`` ("outer" or "inner") of a view field: the outer one alone, or its inner one."""
    if vf is None:
        return None
    return vf.outer if target == "outer" else vf.inner


def with_target(vf: ViewField, target: str, ellipse: ViewField) -> ViewField:
    """The view field with its ``target`` ellipse replaced by ``ellipse`` (the other one kept); ViewFieldError
    when the two do not fit together (the inner one not inside the outer one)."""
    if target == "outer":
        return ellipse.with_inner(vf.inner)
    return vf.with_inner(ellipse.outer)


def outer_replaced(vf: ViewField | None, outer: ViewField) -> ViewField:
    """``outer`` (e.g. the lens's joint ellipse) as the outer ellipse of the view field ``vf``: its inner ellipse
    kept when it lies inside ``outer``, else ``outer`` alone."""
    if vf is not None and vf.inner is not None:
        try:
            return with_target(vf, "outer", outer.outer)
        except ViewFieldError:
            pass
    return outer.outer


def shifted(vf: ViewField | None, dx: float, dy: float) -> ViewField | None:
    """The view field (and its inner ellipse) moved by (dx, dy) px: a lens's region pixels -> the frame's, with
    (dx, dy) the region's (x0, y0), and back with (-x0, -y0)."""
    if vf is None:
        return None
    inner = None if vf.inner is None else shifted(vf.inner, dx, dy)
    return ViewField((vf.center[0] + dx, vf.center[1] + dy), vf.semi_axes, vf.angle_deg, inner)


def handle_positions(vf: ViewField) -> dict[str, np.ndarray]:
    """Scene positions (2,) of the centre, a-end, b-end and angle handles."""
    c = np.asarray(vf.center)
    phi = math.radians(vf.angle_deg)
    da = np.array([math.cos(phi), math.sin(phi)])
    db = np.array([-math.sin(phi), math.cos(phi)])
    a, b = vf.semi_axes
    return {"centre": c, "a": c + a * da, "b": c + b * db, "angle": c + ANGLE_HANDLE_AT * a * da}


def dragged(vf: ViewField, handle: str, p: np.ndarray, grab: np.ndarray) -> ViewField:
    """The view field after dragging ``handle`` to scene point p (2,); grab = p0 - handle position."""
    c = np.asarray(vf.center)
    phi = math.radians(vf.angle_deg)
    da = np.array([math.cos(phi), math.sin(phi)])
    db = np.array([-math.sin(phi), math.cos(phi)])
    a, b = vf.semi_axes
    q = p - grab
    if handle == "centre":
        return ViewField(tuple(q), (a, b), vf.angle_deg)
    if handle == "a":
        return ViewField(tuple(c), (max(abs(float((q - c) @ da)), 1.0), b), vf.angle_deg)
    if handle == "b":
        return ViewField(tuple(c), (a, max(abs(float((q - c) @ db)), 1.0)), vf.angle_deg)
    d = q - c
    if np.hypot(*d) < 1e-9:
        return vf
    return ViewField(tuple(c), (a, b), math.degrees(math.atan2(d[1], d[0])))


class _Handles(QGraphicsItem):
    def __init__(self, view: "ViewFieldView") -> None:
        super().__init__()
        self.view = view
        self.setZValue(6)

    def boundingRect(self) -> QRectF:
        return self.view.sceneRect().adjusted(-1e5, -1e5, 1e5, 1e5)

    def paint(self, painter: QPainter, option, widget=None) -> None:
        v = self.view
        scale = max(painter.worldTransform().m11(), 1e-9)
        if v.other_view_fields:
            pen = QPen(OTHER_LENS_COLOR, 1.5, Qt.PenStyle.DashLine)
            pen.setCosmetic(True)
            painter.setPen(pen)
            painter.setBrush(Qt.BrushStyle.NoBrush)
            for other in v.other_view_fields:
                painter.drawPolygon(QPolygonF([QPointF(x, y) for x, y in other.boundary(180)]))
        if v.view_field is not None and v.view_field.inner is not None:
            pen = QPen(INNER_COLOR, 2.0, Qt.PenStyle.DashLine)
            pen.setCosmetic(True)
            painter.setPen(pen)
            painter.setBrush(Qt.BrushStyle.NoBrush)
            painter.drawPolygon(QPolygonF([QPointF(x, y) for x, y in v.view_field.inner.boundary(180)]))
        if v.joint_view_field is not None:
            pen = QPen(JOINT_COLOR, 2.0, Qt.PenStyle.DashDotLine)
            pen.setCosmetic(True)
            painter.setPen(pen)
            painter.setBrush(Qt.BrushStyle.NoBrush)
            boundary = v.joint_view_field.boundary(180)
            painter.drawPolygon(QPolygonF([QPointF(x, y) for x, y in boundary]))
            label = v.joint_label()
            if label is not None:             # in viewport pixels: constant size, inside the view
                painter.save()
                painter.resetTransform()
                painter.setFont(v.viewport().font())
                painter.drawText(label[1], int(Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop), label[0])
                painter.restore()
        edited = target_ellipse(v.view_field, v.target)
        if edited is not None:
            pos = handle_positions(edited)
            pen = QPen(HANDLE_COLOR, 1.5)
            pen.setCosmetic(True)
            painter.setPen(pen)
            c = QPointF(*pos["centre"])
            painter.drawLine(c, QPointF(*pos["a"]))
            painter.drawLine(c, QPointF(*pos["b"]))
            s = HANDLE_PX / 2 / scale
            for name, p in pos.items():
                painter.setBrush(QColor(255, 255, 255) if name == v.active_handle else HANDLE_COLOR)
                rect = QRectF(p[0] - s, p[1] - s, 2 * s, 2 * s)
                if name == "angle":
                    painter.drawEllipse(rect)
                else:
                    painter.drawRect(rect)
        if len(v.boundary_clicks):
            pen = QPen(CLICK_COLOR, 7.0)
            pen.setCosmetic(True)
            pen.setCapStyle(Qt.PenCapStyle.RoundCap)
            painter.setPen(pen)
            painter.drawPoints(QPolygonF([QPointF(x, y) for x, y in v.boundary_clicks]))


class ViewFieldView(PyramidImageView):
    """The image with the editable ellipse."""

    view_field_edited = Signal(object)    # ViewField, once per drag
    boundary_clicked = Signal(float, float)

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.target = "outer"                 # the ellipse the handles act on (TARGETS)
        self.other_view_fields: tuple[ViewField, ...] = ()   # a rig frame's other lenses, frame pixels
        self.joint_view_field: ViewField | None = None      # the lens's joint ellipse, drawn dash-dotted
        self.collecting = False
        self.boundary_clicks: list[tuple[float, float]] = []
        self.active_handle: str | None = None
        self._handles: _Handles | None = None
        self._start: ViewField | None = None
        self._grab = np.zeros(2)
        self._press_at: QPointF | None = None

    def set_image(self, image) -> bool:
        ok = super().set_image(image)
        self._handles = None
        if ok and self.has_image:
            self._handles = _Handles(self)
            self.scene().addItem(self._handles)
        return ok

    def clear(self) -> None:
        super().clear()
        self._handles = None

    def set_view_field(self, view_field: ViewField | None) -> None:
        super().set_view_field(view_field)
        if self._handles is not None:
            self._handles.update()
        self.viewport().update()

    def joint_label(self) -> tuple[str, QRectF] | None:
        """The joint ellipse's label and where it is drawn (viewport px): right of and above the ellipse's top, moved
        inside the viewport; the short "joint" when the whole label is wider than the view (the legend beside the
        view says the rest). None without a joint ellipse."""
        if self.joint_view_field is None:
            return None
        boundary = self.joint_view_field.boundary(180)
        top = boundary[int(np.argmin(boundary[:, 1]))]
        at = self.mapFromScene(QPointF(top[0], top[1]))
        metrics = self.viewport().fontMetrics()
        width, height = self.viewport().width(), self.viewport().height()
        text = JOINT_LABEL if metrics.horizontalAdvance(JOINT_LABEL) + 2 * LABEL_MARGIN_PX <= width else "joint"
        w, h = metrics.horizontalAdvance(text), metrics.height()
        x = max(LABEL_MARGIN_PX, min(at.x() + 6, width - w - LABEL_MARGIN_PX))
        y = max(LABEL_MARGIN_PX, min(at.y() - 6 - h, height - h - LABEL_MARGIN_PX))
        return text, QRectF(x, y, w, h)

    def set_other_view_fields(self, view_fields) -> None:
        """The view fields (frame pixels) of a rig frame's other lenses, drawn dashed and not edited."""
        self.other_view_fields = tuple(view_fields)
        if self._handles is not None:
            self._handles.update()
        self.viewport().update()

    def set_joint_view_field(self, view_field: ViewField | None) -> None:
        """The joint ellipse of the lens's images (drawn dash-dotted and labelled, not edited); None: none."""
        self.joint_view_field = view_field
        if self._handles is not None:
            self._handles.update()
        self.viewport().update()

    def set_target(self, target: str) -> None:
        """Choose the ellipse the handles act on: "outer" or "inner"."""
        if target not in TARGETS:
            raise ValueError(f"target must be one of {', '.join(TARGETS)}, got {target!r}")
        self.target = target
        if self._handles is not None:
            self._handles.update()
        self.viewport().update()

    def hit_handle(self, scene: QPointF) -> str | None:
        edited = target_ellipse(self.view_field, self.target)
        if edited is None:
            return None
        p = np.array([scene.x(), scene.y()])
        pos = handle_positions(edited)
        d = {name: np.hypot(*(q - p)) * self.zoom for name, q in pos.items()}
        name = min(d, key=d.get)
        return name if d[name] <= HIT_PX else None

    def mousePressEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self.has_image:
            scene = self.mapToScene(event.position().toPoint())
            handle = self.hit_handle(scene)
            if handle is not None and not self.collecting:
                self.active_handle, self._start = handle, self.view_field
                self._grab = (np.array([scene.x(), scene.y()])
                              - handle_positions(target_ellipse(self.view_field, self.target))[handle])
                event.accept()
                return
            self._press_at = event.position()
        super().mousePressEvent(event)

    def mouseMoveEvent(self, event) -> None:
        if self.active_handle is not None:
            scene = self.mapToScene(event.position().toPoint())
            try:
                moved = dragged(target_ellipse(self._start, self.target), self.active_handle,
                                np.array([scene.x(), scene.y()]), self._grab)
                self.set_view_field(with_target(self._start, self.target, moved))
            except ViewFieldError:  # e.g. the inner ellipse dragged out of the outer one: not shown
                pass
            event.accept()
            return
        super().mouseMoveEvent(event)

    def mouseReleaseEvent(self, event) -> None:
        if self.active_handle is not None:
            self.active_handle = None
            start, self._start = self._start, None
            if self.view_field != start:
                self.view_field_edited.emit(self.view_field)
            self.viewport().update()
            event.accept()
            return
        press, self._press_at = self._press_at, None
        super().mouseReleaseEvent(event)
        if press is not None and self.collecting and event.button() == Qt.MouseButton.LeftButton:
            moved = event.position() - press
            if abs(moved.x()) + abs(moved.y()) <= 4:
                scene = self.mapToScene(event.position().toPoint())
                self.boundary_clicks.append((scene.x(), scene.y()))
                self.viewport().update()
                if self._handles is not None:
                    self._handles.update()
                self.boundary_clicked.emit(scene.x(), scene.y())


def _spin(lo: float, hi: float, decimals: int, tip: str, suffix: str = "") -> QDoubleSpinBox:
    s = QDoubleSpinBox()
    s.setRange(lo, hi)
    s.setDecimals(decimals)
    s.setKeyboardTracking(False)
    s.setToolTip(tip)
    if suffix:
        s.setSuffix(suffix)
    return s


class ViewFieldEditor(QWidget):
    """The view and its panel: numeric fields, detection and fitting buttons."""

    view_field_edited = Signal(object)   # ViewField: one undoable edit (a single-lens image)
    sensor_view_field_edited = Signal(int, object)   # lens k of a rig frame, ViewField in its region's pixels
    fov_edited = Signal(float)
    detect_requested = Signal()
    envelope_requested = Signal()            # the lens's envelopes and joint ellipse are wanted (a job)
    joint_for_lens_requested = Signal(object)   # ViewField: the joint ellipse for all images of the lens

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.view = ViewFieldView()
        self.rig: Rig | None = None
        self.sensor = 0
        self.view.view_field_edited.connect(self._report)
        self.view.view_field_edited.connect(lambda _: self.message.clear())  # a report on the old field
        self.view.boundary_clicked.connect(lambda x, y: self._update_fit_button())
        big = 1e6
        self.fields = {
            "cx": _spin(-big, big, 2, "Centre x of the view-field ellipse (px)"),
            "cy": _spin(-big, big, 2, "Centre y of the view-field ellipse (px)"),
            "a": _spin(1.0, big, 2, "Major semi-axis a (px)"),
            "b": _spin(1.0, big, 2, "Minor semi-axis b (px)"),
            "angle": _spin(-90.0, 90.0, 2, "Angle of the a axis from +x towards +y (degrees)", " °"),
            "r_max": _spin(1.0, big, 2, "Precalibrated radius r_max = a (eq. 4): scales both axes"),
            "fov": _spin(1.0, 360.0, 1, "Nominal field of view of the lens (degrees)", " °"),
        }
        form = QFormLayout()
        labels = {"cx": "cx", "cy": "cy", "a": "a", "b": "b", "angle": "angle",
                  "r_max": "r_max", "fov": "field of view"}
        for key, spin in self.fields.items():
            spin.setObjectName(f"vf_{key}")
            form.addRow(labels[key], spin)
            spin.editingFinished.connect(lambda k=key: self._on_field(k))
        self.detect_action = QAction("Detect automatically", self)
        self.detect_action.setToolTip("Find the view-field ellipse of the lens over all its images and set it for all "
                                       "of them (runs in the background; one Undo)")
        self.detect_action.triggered.connect(self.detect_requested)
        self.collect_action = QAction("Fit to clicked boundary points", self)
        self.collect_action.setCheckable(True)
        self.collect_action.setToolTip("Click at least 5 points on the view-field boundary, then press Fit")
        self.collect_action.toggled.connect(self._on_collect)
        self.fit_button = QPushButton("Fit")
        self.fit_button.setToolTip("Fit an ellipse to the clicked boundary points (at least 5)")
        self.fit_button.clicked.connect(self.fit_clicked_points)
        self.target_buttons = QButtonGroup(self)
        targets = QHBoxLayout()
        targets.addWidget(QLabel("Edit:"))
        for name, tip in (("outer", "Edit the outer ellipse, the boundary of the view field"),
                          ("inner", "Edit the inner ellipse of a mirror (the camera's reflection), drawn dashed")):
            radio = QRadioButton(name)
            radio.setObjectName(f"vf_target_{name}")
            radio.setToolTip(tip)
            radio.setChecked(name == "outer")
            radio.toggled.connect(lambda on, n=name: on and self.set_target(n))
            self.target_buttons.addButton(radio)
            targets.addWidget(radio)
        self.inner_button = QPushButton("Add inner ellipse")
        self.inner_button.setObjectName("vf_inner_toggle")
        self.inner_button.setToolTip("A mirror's view field: add (or remove) the inner ellipse inside which the "
                                     "camera sees itself; nothing is detected or matched inside it")
        self.inner_button.clicked.connect(self.toggle_inner)
        self.message = QLabel("")
        self.message.setWordWrap(True)
        self.message.setObjectName("vf_message")
        self.underlay = "image"
        self._image_path = None
        self._lens = None          # (envelope, edge frequency, joint | None, agreements, image name, note)
        self.lens_view_fields: tuple = ()     # the view fields of the images of this image's lens (the app's)
        self._lens_pending = False
        self.underlay_group = QActionGroup(self)
        self.underlay_group.setExclusionPolicy(QActionGroup.ExclusionPolicy.ExclusiveOptional)
        self.underlay_actions = {}
        for name, text, tip in (
                ("envelope", "Envelope",
                 "Show the brightness envelope of all images of this lens (per pixel the 90th percentile of their "
                 "grey levels) instead of the image, with the joint ellipse beside the image's own; again: the image"),
                ("edge frequency", "Edge frequency",
                 "Show per pixel the fraction of this lens's images with an edge there instead of the image, with "
                 "the joint ellipse beside the image's own; again: the image")):
            act = QAction(text, self)
            act.setCheckable(True)
            act.setToolTip(tip)
            act.setObjectName(f"vf_underlay_{name.replace(' ', '_')}")
            self.underlay_group.addAction(act)
            self.underlay_actions[name] = act
        self.underlay_group.triggered.connect(lambda _: self.set_underlay(self._checked_underlay()))
        self.use_joint_action = QAction("Use the joint ellipse here", self)
        self.use_joint_action.setToolTip("Set this image's view field to the joint ellipse of its lens (one Undo; "
                                         "an inner ellipse is kept)")
        self.use_joint_action.triggered.connect(self.use_joint_here)
        self.use_joint_all_action = QAction("Use it for all of the lens", self)
        self.use_joint_all_action.setToolTip("Set the view field of every image of this lens to the joint ellipse "
                                             "(one Undo for all of them)")
        self.use_joint_all_action.triggered.connect(self.use_joint_for_lens)
        self.lens_info = QLabel("")
        self.lens_info.setWordWrap(True)
        self.lens_info.setObjectName("vf_lens_info")
        self.lens_info.setTextFormat(Qt.TextFormat.RichText)
        self.lens_box = QComboBox()
        self.lens_box.setObjectName("vf_lens")
        self.lens_box.setToolTip("The lens of the rig frame whose view field is edited (the others are dashed)")
        self.lens_box.currentIndexChanged.connect(lambda k: k >= 0 and self.set_sensor(k))
        self.lens_row = QWidget()
        lens_layout = QHBoxLayout(self.lens_row)
        lens_layout.setContentsMargins(0, 0, 0, 0)
        lens_layout.addWidget(QLabel("Lens:"))
        lens_layout.addWidget(self.lens_box, 1)
        self.lens_row.setVisible(False)
        panel = QVBoxLayout()
        panel.addWidget(self.lens_row)
        panel.addLayout(targets)
        panel.addWidget(self.inner_button)
        panel.addLayout(form)
        for act in (self.detect_action, self.collect_action):
            b = QToolButton()
            b.setDefaultAction(act)
            b.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextOnly)
            panel.addWidget(b)
        panel.addWidget(self.fit_button)
        panel.addWidget(QLabel("All images of the lens:"))
        underlays = QHBoxLayout()
        panel.addLayout(underlays)
        for act in (*self.underlay_actions.values(), self.use_joint_action, self.use_joint_all_action):
            b = QToolButton()
            b.setDefaultAction(act)
            b.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextOnly)
            (underlays if act.isCheckable() else panel).addWidget(b)
        panel.addWidget(self.lens_info)
        panel.addWidget(self.message)
        panel.addStretch(1)
        side = QWidget()
        side.setLayout(panel)
        side.setFixedWidth(SIDE_PANEL_PX)
        scroll = QScrollArea()        # the lens's list of disagreeing images and the reports can be long
        scroll.setWidget(side)
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QFrame.Shape.NoFrame)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        scroll.setFixedWidth(SIDE_PANEL_PX + scroll.verticalScrollBar().sizeHint().width())
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.view, 1)
        layout.addWidget(scroll)
        self.set_view_field(None)
        self._update_fit_button()
        self._update_joint_actions()

    # ---- content ---------------------------------------------------------------------------------
    def set_image(self, path) -> bool:
        """Show an image (the drawn view field stays; a message about the previous image goes); False if it
        cannot be read."""
        self.message.clear()
        self._image_path = path
        self._lens = None
        self._lens_pending = False
        self.view.set_joint_view_field(None)
        self._update_joint_actions()
        if self.underlay != "image" and path is not None:
            ok = self.view.set_image(path)       # until the envelope of this image's lens is handed over
            self._request_envelope()
            return ok
        return self.view.set_image(path)

    # ---- the lens's images together -----------------------------------------------------------------
    def _checked_underlay(self) -> str:
        act = self.underlay_group.checkedAction()
        return "image" if act is None else next(k for k, a in self.underlay_actions.items() if a is act)

    def set_underlay(self, underlay: str) -> None:
        """Show the image ("image") or one of the lens's envelopes ("envelope", "edge frequency") under the
        ellipses; an envelope not handed over yet is asked for (``envelope_requested``). Zoom and centre stay."""
        if underlay not in UNDERLAYS:
            raise ValueError(f"underlay must be one of {', '.join(UNDERLAYS)}, got {underlay!r}")
        self.underlay = underlay
        for name, act in self.underlay_actions.items():
            act.blockSignals(True)
            act.setChecked(name == underlay)
            act.blockSignals(False)
        if underlay != "image" and self._lens is None:
            self._request_envelope()
            return
        self._show_underlay()

    def _request_envelope(self) -> None:
        if not self._lens_pending:
            self._lens_pending = True
            self.lens_info.setText("Computing the envelope of the lens's images in the background "
                                   "(the status bar shows its progress and can cancel it)…")
            self.envelope_requested.emit()

    def set_lens_envelope(self, envelope: np.ndarray, edge_frequency: np.ndarray, joint: ViewField | None,
                          agreements=(), image_name: str | None = None, note: str = "") -> None:
        """Hand over the lens's envelopes ((H, W) in [0, 1], :func:`core.viewfield.joint.lens_envelopes`, in the
        pixels of the image shown), its joint ellipse (None: none was found, ``note`` says why), the images'
        :class:`ImageAgreement` with it and the name of the image shown; emits nothing."""
        envelope, edge_frequency = np.asarray(envelope), np.asarray(edge_frequency)
        if envelope.ndim != 2 or envelope.shape != edge_frequency.shape:
            raise ValueError(f"the envelopes must be two (H, W) arrays of one size, got {envelope.shape} and "
                             f"{edge_frequency.shape}")
        self._lens = (envelope, edge_frequency, joint, tuple(agreements), image_name, note)
        self._lens_pending = False
        self.view.set_joint_view_field(joint)
        self.lens_info.setText(self._lens_text())
        self._update_joint_actions()
        self._show_underlay()

    def lens_envelope_failed(self, reason: str) -> None:
        """The envelope asked for did not come (cancelled, failed): back to the image, saying why."""
        self._lens_pending = False
        self.set_underlay("image")
        self.lens_info.setText(f"No envelope of the lens: {reason}")

    def disagreeing(self) -> list[ImageAgreement]:
        """The images (ImageAgreement) whose own fit disagrees with the joint ellipse or that have none."""
        return [] if self._lens is None else [a for a in self._lens[3] if not a.agrees]

    def _lens_text(self) -> str:
        """The legend of the two ellipses and the images whose own fit disagrees with the joint one (rich text)."""
        envelope, _, joint, agreements, here, note = self._lens
        own, jc = HANDLE_COLOR.name(), JOINT_COLOR.name()
        words = [f"<span style='color:{own}'>━━</span> this image's ellipse (handles)" if self.view.view_field
                 is not None else "this image has no view field yet (Detect, fit or Use the joint ellipse)"]
        if joint is None:
            words.append(f"no joint ellipse{': ' + note if note else ''}")
        else:
            words.append(f"<span style='color:{jc}'>━ ·</span> joint ellipse of the {len(agreements)} images: centre "
                         f"({joint.center[0]:.1f}, {joint.center[1]:.1f}), r_max {joint.r_max:.1f} px")
            stray = self.disagreeing()
            if not stray:
                words.append("every image's own fit agrees with it")
            else:
                lines = []
                for a in stray[:LISTED_DISAGREEING]:
                    name = a.name.replace("\\", "/").split("/")[-1]        # the file name; this image's in bold
                    name = f"<b>{name}</b>" if a.name == here else name
                    lines.append(f"{name}: no fit of its own ({a.message})" if a.detection is None else
                                 f"{name}: centre {a.centre_offset_px:.1f} px, r_max {a.radius_offset_px:+.1f} px "
                                 f"off ({a.sigmas:.1f} σ)")
                if len(stray) > LISTED_DISAGREEING:
                    lines.append(f"and {len(stray) - LISTED_DISAGREEING} more")
                words.append(f"<span style='color:{jc}'>{len(stray)} own fit(s) disagree</span> (not used):<br>"
                             + "<br>".join(lines))
        return "<br>".join(words)

    def _show_underlay(self) -> None:
        """The image or the chosen envelope under the ellipses, keeping the zoom and the centre on show."""
        if self.underlay == "image" or self._lens is None:
            if self._image_path is None:
                return
            image = self._image_path
        else:
            values = self._lens[0] if self.underlay == "envelope" else self._lens[1]
            grey = np.ascontiguousarray(np.clip(np.rint(values * 255.0), 0, 255).astype(np.uint8))
            h, w = grey.shape
            image = QImage(grey.data, w, h, w, QImage.Format.Format_Grayscale8).copy()
        view = self.view
        keep = view.has_image and not view._fitted
        transform, centre = view.transform(), view.mapToScene(view.viewport().rect().center())
        view.set_image(image)
        if keep and view.has_image:
            view.setTransform(transform)
            view.centerOn(centre)
            view._fitted = False
            view._update_level()

    def set_lens_view_fields(self, view_fields) -> None:
        """The view fields (or None) of the images of the lens of the image shown: "Use it for all of the lens" is
        offered while one of them is not the joint ellipse yet."""
        self.lens_view_fields = tuple(view_fields)
        self._update_joint_actions()

    def _update_joint_actions(self) -> None:
        """The "Use the joint ellipse" buttons are enabled when there is a joint ellipse (Envelope, Edge frequency)
        and it would change something: this image's view field, or one of the lens's; the tooltip says why not."""
        joint = self._lens[2] if self._lens is not None and self.rig is None else None
        new_here = joint is not None and outer_replaced(self.view.view_field, joint) != self.view.view_field
        new_all = joint is not None and any(outer_replaced(vf, joint) != vf for vf in self.lens_view_fields)
        for act, new, done, tip in (
                (self.use_joint_action, new_here, "this image's view field is the joint ellipse already",
                 "Set this image's view field to the joint ellipse of its lens (one Undo; an inner ellipse is kept)"),
                (self.use_joint_all_action, new_all, "every image of the lens has the joint ellipse already",
                 "Set the view field of every image of this lens to the joint ellipse (one Undo for all of them)")):
            act.setEnabled(new)
            act.setToolTip(tip if new else "Nothing to use: " + (
                done if joint is not None else "show Envelope or Edge frequency first (the joint ellipse of the "
                                               "lens's images)"))

    def use_joint_here(self) -> None:
        """Report the joint ellipse as one edit of this image's view field (its inner ellipse kept)."""
        if self._lens is None or self._lens[2] is None:
            return
        self.message.setText("This image's view field is now the joint ellipse of its lens")
        self._report(outer_replaced(self.view.view_field, self._lens[2]))

    def use_joint_for_lens(self) -> None:
        """Ask for the joint ellipse on all images of the lens (``joint_for_lens_requested``)."""
        if self._lens is None or self._lens[2] is None:
            return
        self.joint_for_lens_requested.emit(self._lens[2])

    def set_view_field(self, vf: ViewField | None) -> None:
        """Show a view field (from the document) in the view and the fields; emits nothing. Showing a single-lens
        image's view field leaves a rig frame (:meth:`set_rig`)."""
        if self.rig is not None:
            self.set_rig(None)
        self.view.set_view_field(vf)
        self._show_fields()
        self._update_joint_actions()

    def set_rig(self, rig: Rig | None, sensor: int | None = None) -> None:
        """Show the view fields of a rig frame (``rig`` sharing one frame file; the image shown is the frame) and edit
        lens ``sensor`` (default: the one edited before, else 0); None: back to one view field (none shown).
        Emits nothing."""
        if rig is not None and rig.layout not in SHARED_FILE_LAYOUTS:
            raise ValueError(f"the editor shows the lenses of one frame file; a {rig.layout!r} rig has a file per lens")
        self.rig = rig
        self.lens_row.setVisible(rig is not None)
        self.lens_box.blockSignals(True)
        self.lens_box.clear()
        if rig is not None:
            self.lens_box.addItems([s.name for s in rig.sensors])
        self.lens_box.blockSignals(False)
        if rig is None:
            self.sensor = 0
            self.view.set_other_view_fields(())
            self.view.set_view_field(None)
            self._show_fields()
            return
        self.set_sensor(self.sensor if sensor is None and self.sensor < len(rig.sensors) else sensor or 0)

    def set_sensor(self, sensor: int) -> None:
        """Edit lens ``sensor`` of the rig frame shown; emits nothing."""
        if self.rig is None or not 0 <= sensor < len(self.rig.sensors):
            raise ValueError(f"lens {sensor} is not a lens of the rig frame shown")
        self.sensor = sensor
        self.lens_box.blockSignals(True)
        self.lens_box.setCurrentIndex(sensor)
        self.lens_box.blockSignals(False)
        frame = [shifted(s.view_field, s.region[0], s.region[1]) for s in self.rig.sensors]
        self.view.set_other_view_fields([vf for k, vf in enumerate(frame) if k != sensor and vf is not None])
        self.view.set_view_field(frame[sensor])
        self._show_fields()

    def _report(self, vf: ViewField) -> None:
        """One edit of the view field shown (frame pixels): ``view_field_edited``, or for a rig frame
        ``sensor_view_field_edited`` of the lens edited, in its region's pixels."""
        if self.rig is None:
            self.view_field_edited.emit(vf)
            return
        x0, y0 = self.rig.sensors[self.sensor].region[:2]
        self.sensor_view_field_edited.emit(self.sensor, shifted(vf, -x0, -y0))

    def set_target(self, target: str) -> None:
        """Edit the "outer" or the "inner" ellipse (handles, fields, fit); emits nothing."""
        self.view.set_target(target)
        for radio in self.target_buttons.buttons():
            radio.blockSignals(True)
            radio.setChecked(radio.text() == target)
            radio.blockSignals(False)
        self._show_fields()

    def _show_fields(self) -> None:
        vf = self.view.view_field
        e = target_ellipse(vf, self.view.target)
        values = {} if e is None else {"cx": e.center[0], "cy": e.center[1], "a": e.semi_axes[0],
                                       "b": e.semi_axes[1], "angle": e.angle_deg, "r_max": e.r_max}
        for key in ("cx", "cy", "a", "b", "angle", "r_max"):
            spin = self.fields[key]
            spin.blockSignals(True)
            spin.setEnabled(e is not None)
            if e is not None:
                spin.setValue(values[key])
            else:  # empty, not the numbers of the image shown before
                spin.clear()
            spin.blockSignals(False)
        if self._lens is not None:
            self.lens_info.setText(self._lens_text())
        self.inner_button.setEnabled(vf is not None)
        self.inner_button.setText("Remove inner ellipse" if vf is not None and vf.inner is not None
                                  else "Add inner ellipse")

    def toggle_inner(self) -> None:
        """Add an inner ellipse (a circle of NEW_INNER_FRACTION r_max about the outer centre, then edited as
        the inner one) or remove it: one edit."""
        vf = self.view.view_field
        if vf is None:
            return
        if vf.inner is not None:
            self.set_target("outer")
            self._report(vf.outer)
            return
        self.set_target("inner")
        self._report(vf.with_inner(ViewField.circle(*vf.center, NEW_INNER_FRACTION * vf.r_max)))

    def set_fov(self, fov: float | None) -> None:
        spin = self.fields["fov"]
        spin.blockSignals(True)
        spin.setSpecialValueText("unknown")
        spin.setValue(spin.minimum() if fov is None else fov)
        spin.blockSignals(False)

    # ---- editing ------------------------------------------------------------------------------------
    def _on_field(self, key: str) -> None:
        if key == "fov":
            value = self.fields["fov"].value()
            if value > self.fields["fov"].minimum():
                self.fov_edited.emit(value)
            return
        vf = self.view.view_field
        e = target_ellipse(vf, self.view.target)
        if e is None:
            return
        f = {k: s.value() for k, s in self.fields.items()}
        try:
            if key == "r_max":
                k = f["r_max"] / e.r_max
                new = ViewField(e.center, (e.semi_axes[0] * k, e.semi_axes[1] * k), e.angle_deg)
            else:
                new = ViewField((f["cx"], f["cy"]), (f["a"], f["b"]), f["angle"])
            new = with_target(vf, self.view.target, new)
        except ViewFieldError as exc:
            self.message.setText(str(exc))
            return
        if new != vf:
            self.message.clear()  # a detection or fit report was about the old field
            self._report(new)

    def _on_collect(self, on: bool) -> None:
        self.view.collecting = on
        self.view.boundary_clicks = []
        self.view.viewport().update()
        self.message.setText("Click points on the view-field boundary" if on else "")
        self._update_fit_button()

    def _update_fit_button(self) -> None:
        n = len(self.view.boundary_clicks)
        self.fit_button.setEnabled(self.view.collecting and n >= 5)
        self.fit_button.setText(f"Fit ellipse to {n} points" if self.view.collecting else "Fit")

    def fit_clicked_points(self) -> None:
        """Fit the ellipse to the clicked points and report it as one edit."""
        pts = np.array(self.view.boundary_clicks, float).reshape(-1, 2)
        target = self.view.target
        try:
            fitted = fit_ellipse(pts)
            vf = fitted if self.view.view_field is None else with_target(self.view.view_field, target, fitted)
        except (InputError, ViewFieldError) as exc:
            self.message.setText(f"Cannot fit: {exc}")
            return
        self.collect_action.setChecked(False)
        self.message.setText(f"Fitted the {target} ellipse to {len(pts)} points")
        self._report(vf)
