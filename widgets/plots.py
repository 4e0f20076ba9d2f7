"""Small plots drawn with QPainter: a histogram of residuals and a curve theta(r).

Both share :class:`_Plot`: a frame with tick labels on both axes, a title, and "no data" text when
empty. Data are plain numpy arrays; the widgets never compute anything beyond binning.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import QPointF, QRectF, QSize, Qt
from PySide6.QtGui import QColor, QPainter, QPainterPath, QPen
from PySide6.QtWidgets import QSizePolicy, QWidget

MARGINS = (46, 22, 12, 30)  # left, top, right, bottom (px)


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """Round tick values covering [lo, hi] (about n of them)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo])
    raw = (hi - lo) / max(n - 1, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    first = math.ceil(lo / step - 1e-9) * step
    return np.arange(first, hi + 1e-9 * step, step)


class _Plot(QWidget):
    """The frame of a plot; subclasses give ``has_data()`` and ``draw_data(painter)``."""

    def __init__(self, title: str, x_label: str, y_label: str, parent=None) -> None:
        super().__init__(parent)
        self.title, self.x_label, self.y_label = title, x_label, y_label
        self.setMinimumSize(220, 150)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)
        self.x_range = (0.0, 1.0)
        self.y_range = (0.0, 1.0)

    def sizeHint(self) -> QSize:
        return QSize(300, 180)

    def plot_rect(self) -> QRectF:
        left, top, right, bottom = MARGINS
        return QRectF(left, top, max(self.width() - left - right, 10), max(self.height() - top - bottom, 10))

    def to_screen(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self.plot_rect()
        (x0, x1), (y0, y1) = self.x_range, self.y_range
        sx = r.left() + (np.asarray(x, float) - x0) / max(x1 - x0, 1e-300) * r.width()
        sy = r.bottom() - (np.asarray(y, float) - y0) / max(y1 - y0, 1e-300) * r.height()
        return sx, sy

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        p.setRenderHint(QPainter.RenderHint.Antialiasing)
        p.fillRect(self.rect(), self.palette().base())
        r = self.plot_rect()
        text = self.palette().text().color()
        p.setPen(text)
        p.drawText(QRectF(0, 2, self.width(), MARGINS[1] - 2), Qt.AlignmentFlag.AlignCenter, self.title)
        if not self.has_data():
            p.setPen(QColor(140, 140, 140))
            p.drawRect(r)
            p.drawText(r, Qt.AlignmentFlag.AlignCenter, "no data yet")
            p.end()
            return
        grid = QPen(QColor(200, 200, 200, 90), 1, Qt.PenStyle.DotLine)
        fm = p.fontMetrics()
        for v in nice_ticks(*self.x_range):
            sx, _ = self.to_screen(np.array([v]), np.array([0.0]))
            p.setPen(grid)
            p.drawLine(QPointF(sx[0], r.top()), QPointF(sx[0], r.bottom()))
            p.setPen(text)
            label = f"{v:g}"
            p.drawText(QPointF(sx[0] - fm.horizontalAdvance(label) / 2, r.bottom() + fm.ascent() + 2), label)
        for v in nice_ticks(*self.y_range):
            _, sy = self.to_screen(np.array([0.0]), np.array([v]))
            p.setPen(grid)
            p.drawLine(QPointF(r.left(), sy[0]), QPointF(r.right(), sy[0]))
            p.setPen(text)
            label = f"{v:g}"
            p.drawText(QPointF(r.left() - fm.horizontalAdvance(label) - 4, sy[0] + fm.ascent() / 2 - 1), label)
        p.setPen(text)
        p.drawText(QRectF(r.left(), self.height() - fm.height() - 1, r.width(), fm.height()),
                   Qt.AlignmentFlag.AlignRight, self.x_label)
        p.drawText(QPointF(4, r.top() - 4), self.y_label)
        p.save()
        p.setClipRect(r.adjusted(-1, -1, 1, 1))
        self.draw_data(p)
        p.restore()
        p.setPen(QPen(text, 1))
        p.drawRect(r)
        p.end()


class HistogramPlot(_Plot):
    """A histogram of values (M,) (e.g. the inliers' residuals in px) from 0 with a marker line (the threshold), and
    optionally of other values (the outliers', drawn grey on top; those past the range counted in the last bin)."""

    def __init__(self, title: str = "Residuals (inliers blue, outliers grey)", x_label: str = "px",
                 parent=None) -> None:
        super().__init__(title, x_label, "count", parent)
        self.counts = np.zeros(0)
        self.other_counts = np.zeros(0)
        self.edges = np.zeros(0)
        self.marker: float | None = None

    def set_values(self, values, bins: int = 30, marker: float | None = None, others=None) -> None:
        """Bin the finite values (M,) over [0, max(values, marker)] (``others`` over the same range, up to three
        times it, the rest clipped into the last bin); ``marker`` draws a vertical line."""
        v = np.asarray(values, float).ravel()
        v = v[np.isfinite(v)]
        o = np.zeros(0) if others is None else np.asarray(others, float).ravel()
        o = o[np.isfinite(o)]
        self.marker = marker
        if not len(v) and not len(o):
            self.counts, self.other_counts, self.edges = np.zeros(0), np.zeros(0), np.zeros(0)
        else:
            top = max(float(v.max()) if len(v) else 0.0, marker or 0.0, 1e-9)
            hi = top if not len(o) else max(top, min(float(o.max()), 3.0 * top))
            self.counts, self.edges = np.histogram(v, bins=bins, range=(0.0, hi * 1.02))
            self.other_counts = np.histogram(np.minimum(o, hi), bins=self.edges)[0] if len(o) \
                else np.zeros(len(self.counts))
            self.x_range = (0.0, float(self.edges[-1]))
            self.y_range = (0.0, max(float((self.counts + self.other_counts).max()), 1.0) * 1.1)
        self.update()

    def has_data(self) -> bool:
        return len(self.counts) > 0

    def draw_data(self, p: QPainter) -> None:
        x0, _ = self.to_screen(self.edges[:-1], np.zeros(len(self.counts)))
        x1, top = self.to_screen(self.edges[1:], self.counts)
        _, top2 = self.to_screen(self.edges[1:], self.counts + self.other_counts)
        _, base = self.to_screen(np.zeros(1), np.zeros(1))
        for a, b, t, t2 in zip(x0, x1, top, top2):
            p.setPen(QPen(QColor(30, 90, 160), 1))
            p.setBrush(QColor(70, 140, 220))
            p.drawRect(QRectF(a, t, max(b - a - 1, 1), base[0] - t))
            if t2 < t:
                p.setPen(QPen(QColor(120, 120, 120), 1))
                p.setBrush(QColor(180, 180, 180))
                p.drawRect(QRectF(a, t2, max(b - a - 1, 1), t - t2))
        if self.marker is not None:
            mx, _ = self.to_screen(np.array([self.marker]), np.zeros(1))
            p.setPen(QPen(QColor(220, 60, 40), 2, Qt.PenStyle.DashLine))
            p.drawLine(QPointF(mx[0], self.plot_rect().top()), QPointF(mx[0], self.plot_rect().bottom()))


class CurvePlot(_Plot):
    """One or more curves y(x), e.g. theta(r) of the camera (degrees over pixels)."""

    COLORS = (QColor(220, 80, 30), QColor(60, 60, 60), QColor(40, 150, 60))

    def __init__(self, title: str = "θ(r)", x_label: str = "r [px]", y_label: str = "θ [°]", parent=None) -> None:
        super().__init__(title, x_label, y_label, parent)
        self.curves: list[tuple[np.ndarray, np.ndarray, str]] = []

    def set_curves(self, curves) -> None:
        """curves: list of (x (K,), y (K,), label); ranges fit all finite points."""
        self.curves = []
        for x, y, label in curves:
            x, y = np.asarray(x, float), np.asarray(y, float)
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.sum() >= 2:
                self.curves.append((x[ok], y[ok], label))
        if self.curves:
            xs = np.concatenate([c[0] for c in self.curves])
            ys = np.concatenate([c[1] for c in self.curves])
            self.x_range = (min(0.0, float(xs.min())), float(xs.max()) if xs.max() > 0 else 1.0)
            self.y_range = (min(0.0, float(ys.min())), float(ys.max()) * 1.05 if ys.max() > 0 else 1.0)
        self.update()

    def has_data(self) -> bool:
        return bool(self.curves)

    def draw_data(self, p: QPainter) -> None:
        fm = p.fontMetrics()
        r = self.plot_rect()
        for k, (x, y, label) in enumerate(self.curves):
            sx, sy = self.to_screen(x, y)
            path = QPainterPath(QPointF(sx[0], sy[0]))
            for a, b in zip(sx[1:], sy[1:]):
                path.lineTo(a, b)
            color = self.COLORS[k % len(self.COLORS)]
            p.setPen(QPen(color, 2, Qt.PenStyle.SolidLine if k == 0 else Qt.PenStyle.DashLine))
            p.setBrush(Qt.BrushStyle.NoBrush)
            p.drawPath(path)
            if label:
                p.drawText(QPointF(r.left() + 6, r.top() + fm.ascent() + 4 + k * fm.height()), label)
