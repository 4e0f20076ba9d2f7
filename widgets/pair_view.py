"""The pair view: choose images i and j, see and edit their correspondences. The two images are shown side by
side, or one above the other when that draws them larger (a tall pane: :func:`stack_pair`), on every resize.

Modes (the ``mode_actions``): "select" (press a marker to select it, drag it to adjust, drag the
image to pan), "points" (click a point in one view and its match in the other: a new track; with a
selected track that lacks this image, a click extends it), "lines" (click two endpoints in each
view: a new line track). The view only *requests* edits through signals; the application turns
each into one undoable command and calls ``set_rows`` / ``set_lines`` with the result. The filter
(all / inliers / outliers) applies to the views and to a linked :class:`CorrespondenceTable`.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QAction, QActionGroup, QKeySequence
from PySide6.QtWidgets import (QComboBox, QHBoxLayout, QLabel, QSplitter, QStyle, QStyleOptionComboBox,
                               QStylePainter, QToolButton, QVBoxLayout, QWidget)

from widgets.correspondence_table import CorrespondenceTable
from widgets.correspondence_view import CorrespondenceView

MODES = ("select", "points", "lines")
FILTERS = ("all", "inliers", "outliers", "both")


def stack_pair(area_w: float, area_h: float, image_w: float, image_h: float) -> bool:
    """Whether two images of ``image_w`` x ``image_h`` px, each scaled to fit its half of an ``area_w`` x ``area_h``
    px area, are drawn larger one above the other than side by side."""
    if min(area_w, area_h, image_w, image_h) <= 0:
        return False
    side_by_side = min(area_w / (2.0 * image_w), area_h / image_h)
    stacked = min(area_w / image_w, area_h / (2.0 * image_h))
    return stacked > side_by_side


def common_prefix(names: list[str]) -> str:
    """The start all ``names`` share, cut back to just after a separator (``_-. /``) so that a number is never
    split: ["Fisheye2_13.jpg", "Fisheye2_14.jpg"] -> "Fisheye2_"."""
    if len(names) < 2:
        return ""
    first, last = min(names), max(names)
    n = 0
    while n < min(len(first), len(last)) and first[n] == last[n]:
        n += 1
    while n > 0 and first[n - 1] not in "_-. /":
        n -= 1
    return first[:n]


class ElidedComboBox(QComboBox):
    """A combo box of image names that, when a name does not fit, drops the start all the names share
    (``…13.jpg`` for Fisheye2_13.jpg among Fisheye2_*.jpg) and elides the rest on the right; the full name is the
    tooltip of the box and of each item."""

    def __init__(self, tip: str, parent=None) -> None:
        super().__init__(parent)
        self.base_tip = tip
        self.prefix = ""
        self.setToolTip(tip)
        self.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.setMinimumContentsLength(8)
        self.currentIndexChanged.connect(self._update_tip)

    def set_names(self, names: list[str]) -> None:
        self.clear()
        self.prefix = common_prefix(list(names))
        for name in names:
            self.addItem(name)
            self.setItemData(self.count() - 1, name, Qt.ItemDataRole.ToolTipRole)

    def _update_tip(self, *_) -> None:
        text = self.currentText()
        self.setToolTip(f"{text}\n{self.base_tip}" if text else self.base_tip)

    def displayed_text(self) -> str:
        """The current name as drawn in the width of the text field (see the class docstring)."""
        option = QStyleOptionComboBox()
        self.initStyleOption(option)
        width = self.style().subControlRect(QStyle.ComplexControl.CC_ComboBox, option,
                                            QStyle.SubControl.SC_ComboBoxEditField, self).width()
        text, metrics = self.currentText(), self.fontMetrics()
        if metrics.horizontalAdvance(text) <= width:
            return text
        if self.prefix and text.startswith(self.prefix):
            text = "…" + text[len(self.prefix):]
        return metrics.elidedText(text, Qt.TextElideMode.ElideRight, width)

    def paintEvent(self, event) -> None:
        painter = QStylePainter(self)
        option = QStyleOptionComboBox()
        self.initStyleOption(option)
        option.currentText = self.displayed_text()
        painter.drawComplexControl(QStyle.ComplexControl.CC_ComboBox, option)
        painter.drawControl(QStyle.ControlElement.CE_ComboBoxLabel, option)


SIDES = ("left", "right")


def line_click_hint(n_left: int, n_right: int, last_side: int | None) -> str:
    """The status text of line mode after a click: which end point it placed ("line endpoint 1 of 2 in the
    left view") and what is missing, from the end points placed in the left and right views (0, 1 or 2 each) and
    the view of the last click (0 left, 1 right, None: no click yet)."""
    counts = (n_left, n_right)
    if last_side is None or not any(counts):
        return "line mode: click the two end points of a line in one view, then in the other (Esc cancels)"
    placed = f"line endpoint {counts[last_side]} of 2 in the {SIDES[last_side]} view"
    if counts[last_side] < 2:
        return f"{placed}; click its other end point there (Esc cancels)"
    other = 1 - last_side
    return f"{placed}; now endpoint {counts[other] + 1} of 2 in the {SIDES[other]} view (Esc cancels)"


class PairView(QWidget):
    """Two :class:`CorrespondenceView` side by side for the pair (i, j)."""

    pair_changed = Signal(int, int)
    add_track_requested = Signal(object)            # {image: (x, y)} for two images
    extend_requested = Signal(int, int, float, float)  # track id, image, x, y
    point_move_requested = Signal(int, int, float, float)
    line_add_requested = Signal(object)             # {image: (x0, y0, x1, y1)}
    line_move_requested = Signal(int, int, object)  # track id, image, segment (4,)
    delete_requested = Signal(object, object)       # point ids, line ids
    automatch_requested = Signal(int, int)
    automatch_lines_requested = Signal(int, int)
    guided_requested = Signal(int, int)
    selection_changed = Signal(object)              # set of point track ids

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.paths: list[Path] = []
        self.names: list[str] = []
        self.mode = "select"
        self.filter = "all"
        self.selected_points: set[int] = set()
        self.selected_lines: set[int] = set()
        self.pending: list[list[tuple[float, float]]] = [[], []]
        self._last_side: int | None = None      # the view of the last line end point clicked
        self.table: CorrespondenceTable | None = None
        self._rows = None
        self._lines = (np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, 4)))

        self.combo_i = ElidedComboBox("The image shown on the left (i)")
        self.combo_j = ElidedComboBox("The image shown on the right (j)")
        self.combo_i.currentIndexChanged.connect(self._on_combo)
        self.combo_j.currentIndexChanged.connect(self._on_combo)
        self.filter_combo = QComboBox()
        self.filter_combo.addItems(["All", "Inliers", "Outliers", "In both"])
        self.filter_combo.setToolTip("Show all correspondences, only inliers (green), only outliers (red), or only "
                                     "the tracks seen in both images (in a project of many images, those seen in "
                                     "one of the two are shown too under All)")
        self.filter_combo.currentIndexChanged.connect(lambda k: self.set_filter(FILTERS[k]))

        self.mode_group = QActionGroup(self)
        self.mode_actions: dict[str, QAction] = {}
        specs = {"select": ("Select", "S", "Select and drag correspondences; drag the image to pan (S)"),
                 "points": ("Add points", "P", "Click a point in one view and its match in the other (P)"),
                 "lines": ("Add lines", "L", "Click two endpoints of a line in each view (L)")}
        choosers, bar = QHBoxLayout(), QHBoxLayout()
        choosers.addWidget(QLabel("i:"))
        choosers.addWidget(self.combo_i, 1)
        choosers.addWidget(QLabel("j:"))
        choosers.addWidget(self.combo_j, 1)
        for mode, (text, key, tip) in specs.items():
            act = QAction(text, self)
            act.setIconText(text.removeprefix("Add ").capitalize())  # the toolbar's short label
            act.setCheckable(True)
            act.setShortcut(QKeySequence(key))
            act.setShortcutContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            act.setToolTip(tip)
            act.triggered.connect(lambda checked=False, m=mode: self.set_mode(m))
            self.mode_group.addAction(act)
            self.addAction(act)
            self.mode_actions[mode] = act
            button = QToolButton()
            button.setDefaultAction(act)
            bar.addWidget(button)
        self.mode_actions["select"].setChecked(True)
        self.cancel_action = QAction("Cancel pending clicks", self)
        self.cancel_action.setShortcut(QKeySequence(Qt.Key.Key_Escape))
        self.cancel_action.setShortcutContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
        self.cancel_action.setToolTip("Forget the clicked points that wait for their match (Esc)")
        self.cancel_action.triggered.connect(self.clear_pending)
        self.addAction(self.cancel_action)
        self.automatch_action = QAction("Auto-match points", self)
        self.automatch_action.setIconText("Auto-match")  # the toolbar's short label (menus show the text)
        self.automatch_action.setToolTip("Detect and match SIFT points inside both view fields; "
                                         "adds the matches as new tracks (one undoable step)")
        self.automatch_action.triggered.connect(
            lambda: self.automatch_requested.emit(*self.pair) if self.pair is not None else None)
        auto_button = QToolButton()
        auto_button.setDefaultAction(self.automatch_action)
        bar.addWidget(auto_button)
        self.automatch_lines_action = QAction("Auto-match lines", self)
        self.automatch_lines_action.setIconText("Auto lines")
        self.automatch_lines_action.setToolTip(
            "Detect the lines of both images and match them: with the project's calibration along the epipolar "
            "geometry of the pair's poses when it has them, else guided by the pair's point matches; adds the "
            "matches as new line tracks (one undoable step), editable like hand-drawn ones")
        self.automatch_lines_action.triggered.connect(
            lambda: self.automatch_lines_requested.emit(*self.pair) if self.pair is not None else None)
        auto_lines_button = QToolButton()
        auto_lines_button.setObjectName("automatch_lines_button")
        auto_lines_button.setDefaultAction(self.automatch_lines_action)
        bar.addWidget(auto_lines_button)
        self.guided_action = QAction("Guided matching", self)
        self.guided_action.setIconText("Guided")
        self.guided_action.triggered.connect(
            lambda: self.guided_requested.emit(*self.pair) if self.pair is not None else None)
        self.set_guided_available(False, "open a project with two images")
        guided_button = QToolButton()
        guided_button.setObjectName("guided_button")
        guided_button.setDefaultAction(self.guided_action)
        bar.addWidget(guided_button)
        # (no "show:" label: its items and tooltip say it). The bar is two rows, the images and the filter above,
        # the tools below: in one row it was 757 px at its narrowest, which held the 3D pane beside it to its
        # 320 px minimum in a 1600 px window (a new user's trial, session 13)
        choosers.addWidget(self.filter_combo)
        self.status = QLabel("")
        self.status.setObjectName("pair_status")
        self.result_label = QLabel("")
        self.result_label.setObjectName("pair_result")
        self.result_label.setWordWrap(True)

        self.views = (CorrespondenceView(), CorrespondenceView())
        self.splitter = splitter = QSplitter(Qt.Orientation.Horizontal)
        for side, view in enumerate(self.views):
            view.setToolTip("")
            view.clicked.connect(lambda x, y, s=side: self._on_click(s, x, y))
            view.select_requested.connect(self._on_select)
            view.point_moved.connect(lambda tid, x, y, s=side: self.point_move_requested.emit(
                tid, self.pair[s], x, y))
            view.line_moved.connect(lambda tid, seg, s=side: self.line_move_requested.emit(
                tid, self.pair[s], seg))
            splitter.addWidget(view)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        bar.addStretch(1)
        layout.addLayout(choosers)
        layout.addLayout(bar)
        layout.addWidget(splitter, 1)
        layout.addWidget(self.status)
        layout.addWidget(self.result_label)

    #: the tooltip of the guided-matching action when it can run
    GUIDED_TIP = ("Match again along the epipolar curves of the project's calibration (strong SIFT, "
                  "guided matching, sub-pixel refinement) and add the new matches as tracks "
                  "(one undoable step); needs a calibration. When the project's reconstruction holds "
                  "both images, the curves come from its poses: pairs that cannot be matched on their "
                  "own (little common texture, repeated patterns) are matched too")

    def show_result(self, text: str) -> None:
        """The outcome of the last job on this pair (matching), shown until the pair changes."""
        self.result_label.setText(text)

    def set_guided_available(self, available: bool, reason: str = "") -> None:
        """Enable the guided-matching action, or grey it out with ``reason`` in its tooltip."""
        self.guided_action.setEnabled(bool(available))
        tip = self.GUIDED_TIP if available else f"{self.GUIDED_TIP}. Not available: {reason}"
        self.guided_action.setToolTip(tip)
        self.guided_action.setStatusTip(tip)

    # ---- images and pair -------------------------------------------------------------------------
    def set_images(self, paths: list[Path], names: list[str]) -> None:
        """The project's images; keeps the chosen pair when it still exists, else (0, 1)."""
        old = self.pair
        self.paths, self.names = list(paths), list(names)
        for combo in (self.combo_i, self.combo_j):
            combo.blockSignals(True)
            combo.set_names(self.names)
            combo.blockSignals(False)
        n = len(self.names)
        i, j = old if old is not None and max(old) < n else (0, min(1, n - 1))
        self.combo_i.blockSignals(True)
        self.combo_j.blockSignals(True)
        self.combo_i.setCurrentIndex(i if n else -1)
        self.combo_j.setCurrentIndex(j if n else -1)
        self.combo_i.blockSignals(False)
        self.combo_j.blockSignals(False)
        for combo in (self.combo_i, self.combo_j):
            combo._update_tip()
        self._load_images()

    @property
    def pair(self) -> tuple[int, int] | None:
        i, j = self.combo_i.currentIndex(), self.combo_j.currentIndex()
        return None if i < 0 or j < 0 else (i, j)

    def set_pair(self, i: int, j: int) -> None:
        self.combo_i.blockSignals(True)
        self.combo_i.setCurrentIndex(i)
        self.combo_i.blockSignals(False)
        self.combo_j.setCurrentIndex(j)
        if self.combo_j.currentIndex() == j:
            self._on_combo()

    def _on_combo(self, *args) -> None:
        self.clear_pending()
        self.result_label.clear()
        self._load_images()
        if self.pair is not None:
            self.pair_changed.emit(*self.pair)

    def _load_images(self) -> None:
        pair = self.pair
        for side, view in enumerate(self.views):
            if pair is None:
                view.clear()
            elif not view.set_image(self.paths[pair[side]]):
                self.status.setText(f"Cannot read {self.paths[pair[side]]}")
        self._orient_views()
        self._show()

    def _orient_views(self) -> None:
        """Side by side or one above the other, whichever draws the images larger in the splitter's area."""
        rects = [v.scene().sceneRect() for v in self.views if v.has_image]
        if not rects:
            return
        w, h = max(r.width() for r in rects), max(r.height() for r in rects)
        size = self.splitter.size()
        wanted = Qt.Orientation.Vertical if stack_pair(size.width(), size.height(), w, h) else Qt.Orientation.Horizontal
        if self.splitter.orientation() != wanted:
            self.splitter.setOrientation(wanted)
            half = (size.height() if wanted == Qt.Orientation.Vertical else size.width()) // 2
            self.splitter.setSizes([half, half])

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        self._orient_views()

    # ---- data -----------------------------------------------------------------------------------
    def link_table(self, table: CorrespondenceTable) -> None:
        self.table = table
        table.selection_changed.connect(self._on_table_selection)

    def set_rows(self, ids, xy_i, xy_j, inlier, residual) -> None:
        """The pair's point tracks: ids (N,), xy_i, xy_j (N, 2) (NaN where unseen), inlier (N,) or
        None, residual (N,) px (NaN where unknown)."""
        self._rows = (np.asarray(ids, np.int64), np.asarray(xy_i, float), np.asarray(xy_j, float),
                      None if inlier is None else np.asarray(inlier, bool), np.asarray(residual, float))
        present = set(self._rows[0].tolist())
        self.selected_points &= present
        judged = inlier is not None
        for k in (FILTERS.index("inliers"), FILTERS.index("outliers")):  # need the inlier flags
            self.filter_combo.model().item(k).setEnabled(judged)
        if not judged and self.filter in ("inliers", "outliers"):
            self.set_filter("all")
            return
        self._show()

    def set_cameras(self, camera_i, camera_j) -> None:
        """The calibrated cameras of images i and j (None: not calibrated): line correspondences are then
        drawn as the images of their great circles, curved like the lens bends them."""
        for view, cam in zip(self.views, (camera_i, camera_j)):
            view.set_camera(cam)

    def set_lines(self, ids, seg_i, seg_j) -> None:
        self._lines = (np.asarray(ids, np.int64), np.asarray(seg_i, float).reshape(-1, 4),
                       np.asarray(seg_j, float).reshape(-1, 4))
        self.selected_lines &= set(self._lines[0].tolist())
        self._show()

    def filtered_rows(self):
        """The rows that pass the filter: (ids, xy_i, xy_j, inlier, residual)."""
        if self._rows is None:
            return (np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), None, np.zeros(0))
        ids, a, b, inlier, res = self._rows
        if self.filter == "both":
            keep = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
        elif inlier is None or self.filter == "all":
            return self._rows
        else:
            keep = inlier if self.filter == "inliers" else ~inlier
        return ids[keep], a[keep], b[keep], None if inlier is None else inlier[keep], res[keep]

    def _show(self, table: bool = True) -> None:
        """Redraw the views (and, with ``table``, reload the linked table's rows)."""
        ids, a, b, inlier, res = self.filtered_rows()
        state = np.zeros(len(ids), np.int8) if inlier is None else np.where(inlier, 1, 2).astype(np.int8)
        lids, la, lb = self._lines
        for view, xy, seg in ((self.views[0], a, la), (self.views[1], b, lb)):
            seen = np.all(np.isfinite(xy), axis=1)
            view.set_points(ids[seen], xy[seen], state[seen])
            lseen = np.all(np.isfinite(seg), axis=1)
            view.set_lines(lids[lseen], seg[lseen])
            view.set_selection(self.selected_points, self.selected_lines)
        for side, view in enumerate(self.views):
            view.set_pending(np.array(self.pending[side]).reshape(-1, 2))
            # what a press selects: nothing in line mode (every click an end point), nothing in the view a point
            # waits for its match in (the click is the match, also among the markers of a densely matched image)
            waits = self.mode == "points" and bool(self.pending[1 - side])
            view.pressable = () if self.mode == "lines" or waits else ("point", "line")
        if self.table is not None and table:
            pair = self.pair
            # the columns name the images by their files' stems ("x Fisheye2_8"), as the selectors above them
            names = ("i", "j") if pair is None else tuple(
                PurePosixPath(self.names[k]).stem if k < len(self.names) else str(k) for k in pair)
            self.table.set_rows(ids, a, b, inlier, res, names)
        if self.table is not None:
            self.table.set_selection(self.selected_points)
        n_in = "" if inlier is None else f", {int(inlier.sum())} inliers"
        # the tracks seen in both images are the pair's matches (the walkthrough's count); the others are seen in
        # one of them and in another image of the project
        n_both = int(np.sum(np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)))
        self.status.setText(f"{len(ids)} point tracks, {n_both} in both images{n_in}, {len(lids)} line tracks"
                            + self._pending_hint())

    def _pending_hint(self) -> str:
        if self.mode == "points" and any(self.pending):
            return " — now click the match in the other view (Esc cancels)"
        if self.mode == "lines":
            return " — " + line_click_hint(len(self.pending[0]), len(self.pending[1]), self._last_side)
        return ""

    # ---- modes, filter, selection ------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        """Select, add points or add lines; in line mode every click places an end point, also on or near a
        marker (markers are moved in select mode), and so does the click of a point's match in points mode."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; choose one of {MODES}")
        self.mode = mode
        self.mode_actions[mode].setChecked(True)
        self.clear_pending()

    def set_filter(self, name: str) -> None:
        if name not in FILTERS:
            raise ValueError(f"unknown filter {name!r}; choose one of {FILTERS}")
        self.filter = name
        if self.filter_combo.currentIndex() != FILTERS.index(name):
            self.filter_combo.setCurrentIndex(FILTERS.index(name))
        self._show()

    def clear_pending(self) -> None:
        self.pending = [[], []]
        self._last_side = None
        self._show(table=False)

    def set_selection(self, points: set[int], lines: set[int] = frozenset()) -> None:
        self.selected_points, self.selected_lines = set(points), set(lines)
        self._show(table=False)
        self.selection_changed.emit(set(self.selected_points))

    def _on_table_selection(self, ids) -> None:
        self.selected_points, self.selected_lines = set(ids), set()
        for view in self.views:
            view.set_selection(self.selected_points, self.selected_lines)
        self.selection_changed.emit(set(self.selected_points))

    def _on_select(self, kind: str, tid: int, additive: bool) -> None:
        points = set(self.selected_points) if additive else set()
        lines = set(self.selected_lines) if additive else set()
        target = points if kind == "point" else lines
        if additive and tid in target:
            target.discard(tid)
        else:
            target.add(tid)
        self.set_selection(points, lines)

    def delete_selected(self) -> bool:
        """Ask to delete the selected tracks; False if nothing is selected."""
        if not self.selected_points and not self.selected_lines:
            return False
        self.delete_requested.emit(sorted(self.selected_points), sorted(self.selected_lines))
        return True

    # ---- clicks ------------------------------------------------------------------------------------
    def _on_click(self, side: int, x: float, y: float) -> None:
        pair = self.pair
        if pair is None:
            return
        other = 1 - side
        if self.mode == "select":
            if self.selected_points or self.selected_lines:
                self.set_selection(set(), set())
            return
        if self.mode == "points":
            if self.pending[other]:
                (ox, oy), = self.pending[other]
                self.pending = [[], []]
                self.add_track_requested.emit({pair[other]: (ox, oy), pair[side]: (x, y)})
                self._show(table=False)
                return
            extend = self._extendable(side)
            if extend is not None and not self.pending[side]:
                self.extend_requested.emit(extend, pair[side], x, y)
                return
            self.pending[side] = [(x, y)]
            self._show(table=False)
            return
        # lines: two endpoints per view
        if len(self.pending[side]) >= 2:
            self.pending[side] = []
        self.pending[side].append((x, y))
        self._last_side = side
        if len(self.pending[0]) == 2 and len(self.pending[1]) == 2:
            segs = {pair[s]: tuple(np.ravel(self.pending[s])) for s in (0, 1)}
            self.pending = [[], []]
            self.line_add_requested.emit(segs)
        self._show(table=False)

    def _extendable(self, side: int) -> int | None:
        """The one selected point track seen in the other image but not in this one, if any."""
        if len(self.selected_points) != 1 or self._rows is None:
            return None
        (tid,) = self.selected_points
        ids, a, b, _, _ = self._rows
        hit = np.flatnonzero(ids == tid)
        if not len(hit):
            return None
        here, there = (a, b) if side == 0 else (b, a)
        k = hit[0]
        if not np.all(np.isfinite(here[k])) and np.all(np.isfinite(there[k])):
            return tid
        return None
