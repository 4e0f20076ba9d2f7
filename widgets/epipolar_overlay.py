"""Epipolar curves of very wide cameras drawn over image views.

For a pixel in image 1 with unit ray q1, the epipolar plane has the normal n = E q1 in camera-2
coordinates (q2ᵀ E q1 = 0, eq. 10 of Mičušík–Pajdla), so every possible match lies on the great circle
{X : nᵀ X = 0} of the unit sphere. :func:`epipolar_curve` samples that circle densely (the great-circle
helpers of :mod:`core.geometry.sphere_lines`), projects it through the camera of image 2
(:meth:`Camera.rays_to_pixels`) and splits the polyline where the samples are invisible: a conic for a para-catadioptric camera, a general closed or open curve for a fish-eye
(beyond 180° both halves of the circle may be seen). ``physical_only`` keeps the arc of directions to
points in front of camera 1 (between the epipole t and R q1) when R, t are given.

:class:`EpipolarOverlay` is a QGraphicsPathItem layer on an :class:`~widgets.image_view.ImageView`;
:class:`EpipolarController` links the two views of a pair: hover or click in one view shows the
curve in the other, and the curves of all selected matches are drawn in both.
"""

from __future__ import annotations

import numpy as np
import shiboken6
from PySide6.QtCore import QEvent, QObject, QPointF, Qt
from PySide6.QtGui import QColor, QPainterPath, QPen
from PySide6.QtWidgets import QGraphicsPathItem

from core.cameras.base import Camera
from core.geometry.sphere_lines import great_circle_arcs, great_circle_points, great_circle_through

CURVE_SAMPLES = 1440
#: the colour of epipolar curves, their own: apart from the line tracks' orange, the points' cyan, green and red,
#: the pending clicks' magenta and the selection's white (widgets/correspondence_view.py)
EPIPOLAR_COLOR = QColor(150, 110, 255)
#: a jump longer than this fraction of the view-field size splits a curve (wrap-around, domain edge)
MAX_JUMP_FRACTION = 0.25


def _split(pixels: np.ndarray, visible: np.ndarray, max_jump: float, closed: bool) -> list[np.ndarray]:
    """Runs of consecutive visible samples (K_i, 2), split also at jumps longer than max_jump."""
    n = len(pixels)
    ok = visible & np.all(np.isfinite(pixels), axis=1)
    if not ok.any():
        return []
    step = np.linalg.norm(np.roll(pixels, -1, axis=0) - pixels, axis=1)
    link = ok & np.roll(ok, -1) & (step <= max_jump)  # sample k joined to k + 1
    if not closed:
        link[-1] = False
    if link.all():
        return [np.vstack([pixels, pixels[:1]])]
    start = int(np.flatnonzero(~link)[0]) + 1  # begin just after a break so no run wraps
    order = (np.arange(n) + start) % n
    ends = np.flatnonzero(~link[order]) + 1  # a run ends at each unlinked sample
    runs = np.split(order, ends[:-1])
    # a run of two or more samples is linked throughout, hence visible throughout
    return [pixels[r] for r in runs if len(r) >= 2]


def epipolar_curve(E: np.ndarray, ray1: np.ndarray, camera2: Camera, n: int = CURVE_SAMPLES,
                   R: np.ndarray | None = None, t: np.ndarray | None = None,
                   physical_only: bool = False) -> list[np.ndarray]:
    """The epipolar curve in image 2 of the unit ray ray1 (3,) of image 1: visible polylines (K_i, 2) px.

    E (3, 3) with q2ᵀ E q1 = 0. With ``physical_only`` (needs R, t: X2 = R X1 + t) only the directions
    of the points λ q1, λ > 0, seen from camera 2 are kept: the arc from t to R q1.
    """
    normal = np.asarray(E, float) @ np.asarray(ray1, float)
    if not np.linalg.norm(normal) > 1e-12:
        return []
    if physical_only:
        if R is None or t is None:
            raise ValueError("physical_only needs R and t")
        a = np.asarray(t, float) / np.linalg.norm(t)
        b = np.asarray(R, float) @ ray1
        b /= np.linalg.norm(b)
        if not great_circle_through(a, b, 1e-12)[1]:
            return []
        ang = float(np.arccos(np.clip(a @ b, -1.0, 1.0)))
        dirs = great_circle_arcs(a, b, max(int(n * ang / (2 * np.pi)), 16))[0]
        closed = False
    else:
        dirs = great_circle_points(normal / np.linalg.norm(normal), np.linspace(0.0, 2.0 * np.pi, n, endpoint=False))
        closed = True
    pixels, visible = camera2.rays_to_pixels(dirs)
    return _split(np.asarray(pixels, float), np.asarray(visible, bool),
                  MAX_JUMP_FRACTION * 2.0 * camera2.view_field.r_max, closed)


def distance_to_curves(point: np.ndarray, curves: list[np.ndarray]) -> float:
    """Shortest distance (px) from point (2,) to the polylines (segments, not only vertices)."""
    best = np.inf
    p = np.asarray(point, float)
    for c in curves:
        a, b = c[:-1], c[1:]
        d = b - a
        L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
        s = np.clip(np.einsum("ij,ij->i", p - a, d) / L2, 0.0, 1.0)
        best = min(best, float(np.min(np.linalg.norm(a + s[:, None] * d - p, axis=1))))
    return best


class EpipolarOverlay:
    """A layer of curves (QGraphicsPathItem, cosmetic pen) on an image view's scene.

    The view's ``clear()`` empties its scene; the layer then makes a new item on the next draw.
    """

    def __init__(self, view, color: QColor = EPIPOLAR_COLOR, width: float = 1.5, z: float = 5.0) -> None:
        self.view = view
        self.color, self.width, self.z = color, width, z
        self.item: QGraphicsPathItem | None = None
        self.curves: list[np.ndarray] = []

    def _item(self) -> QGraphicsPathItem:
        if self.item is None or not shiboken6.isValid(self.item) or self.item.scene() is not self.view.scene():
            self.item = QGraphicsPathItem()
            pen = QPen(self.color, self.width)
            pen.setCosmetic(True)
            self.item.setPen(pen)
            self.item.setZValue(self.z)
            self.view.scene().addItem(self.item)
        return self.item

    def set_curves(self, curves: list[np.ndarray]) -> None:
        """Draw these polylines (each (K, 2) scene px) instead of the previous ones."""
        self.curves = [np.asarray(c, float) for c in curves if len(c) >= 2]
        path = QPainterPath()
        for c in self.curves:
            path.moveTo(QPointF(*c[0]))
            for x, y in c[1:]:
                path.lineTo(x, y)
        self._item().setPath(path)

    def clear(self) -> None:
        self.set_curves([])


class EpipolarController(QObject):
    """Epipolar curves between the two views of a pair.

    ``set_geometry(camera1, camera2, E)`` (E maps view 0 to view 1: q2ᵀ E q1 = 0; None clears). Mouse
    hover (or a click) over one view draws the point's curve in the other (``hover`` layer); the
    selected matches ``set_matches(xy1, xy2)`` draw their curves in both (``selection`` layer, thinner), both in
    :data:`EPIPOLAR_COLOR`.
    """

    def __init__(self, views, parent=None) -> None:
        super().__init__(parent)
        self.views = tuple(views)
        self.hover = tuple(EpipolarOverlay(v) for v in self.views)
        self.selection = tuple(EpipolarOverlay(v, EPIPOLAR_COLOR, 1.2, 4.0) for v in self.views)
        self.cameras: tuple[Camera, Camera] | None = None
        self.E: np.ndarray | None = None
        self.enabled = True
        self._matches = (np.zeros((0, 2)), np.zeros((0, 2)))
        for v in self.views:
            v.setMouseTracking(True)
            v.viewport().setMouseTracking(True)
            v.viewport().installEventFilter(self)

    def set_geometry(self, camera1: Camera | None, camera2: Camera | None, E: np.ndarray | None) -> None:
        if camera1 is None or camera2 is None or E is None:
            self.cameras, self.E = None, None
        else:
            self.cameras, self.E = (camera1, camera2), np.asarray(E, float)
        self.clear_hover()
        self._draw_selection()

    def set_enabled(self, on: bool) -> None:
        self.enabled = bool(on)
        self.clear_hover()
        self._draw_selection()

    def curves_from(self, side: int, xy) -> list[np.ndarray]:
        """The epipolar curve, in view 1 - side, of pixel xy (2,) of view ``side``."""
        if self.cameras is None:
            return []
        ray = self.cameras[side].pixels_to_rays(np.asarray(xy, float).reshape(1, 2))[0]
        if not np.all(np.isfinite(ray)):
            return []
        E = self.E if side == 0 else self.E.T
        return epipolar_curve(E, ray, self.cameras[1 - side])

    def show_point(self, side: int, x: float, y: float) -> None:
        """Draw the curve of (x, y) of view ``side`` in the other view."""
        if not self.enabled:
            return
        self.hover[1 - side].set_curves(self.curves_from(side, (x, y)))
        self.hover[side].clear()

    def clear_hover(self) -> None:
        for layer in self.hover:
            layer.clear()

    def set_matches(self, xy1, xy2) -> None:
        """Selected matches (M, 2), (M, 2) (NaN where unseen): their curves in both views."""
        self._matches = (np.asarray(xy1, float).reshape(-1, 2), np.asarray(xy2, float).reshape(-1, 2))
        self._draw_selection()

    def _draw_selection(self) -> None:
        if not self.enabled or self.cameras is None:
            for layer in self.selection:
                layer.clear()
            return
        for side in (0, 1):
            curves = []
            for xy in self._matches[side]:
                if np.all(np.isfinite(xy)):
                    curves.extend(self.curves_from(side, xy))
            self.selection[1 - side].set_curves(curves)

    def eventFilter(self, obj, event) -> bool:
        if event.type() in (QEvent.Type.MouseMove, QEvent.Type.MouseButtonPress) and self.cameras is not None:
            for side, v in enumerate(self.views):
                if obj is v.viewport() and v.has_image:
                    scene = v.mapToScene(event.position().toPoint())
                    self.show_point(side, scene.x(), scene.y())
        elif event.type() == QEvent.Type.Leave:
            self.clear_hover()
        return False
