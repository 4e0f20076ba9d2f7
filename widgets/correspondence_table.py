"""The correspondence table: one row per point track of the pair (id, x/y in each image, inlier
flag, residual when known), with a selection that the pair view mirrors.

``set_rows`` takes plain arrays; ``set_residual_source(header, tooltip)`` names what the residual column
shows (e.g. the residual of the step whose inlier flags the table shows, in px); ``selection_changed(ids)``
reports the user's selection (a set of track ids); ``set_selection(ids)`` mirrors a selection made elsewhere
without echoing it back.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QAbstractTableModel, QItemSelection, QItemSelectionModel, QModelIndex, Qt, Signal
from PySide6.QtGui import QBrush, QColor
from PySide6.QtWidgets import QAbstractItemView, QHeaderView, QTableView

_INLIER_BRUSH = QBrush(QColor(200, 255, 200))
_OUTLIER_BRUSH = QBrush(QColor(255, 205, 205))


class CorrespondenceModel(QAbstractTableModel):
    """Columns: track, x i, y i, x j, y j, inlier, residual (titled ``residual_header``, its tooltip
    ``residual_tooltip``)."""

    RESIDUAL = 6

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.ids = np.zeros(0, np.int64)
        self.values = np.zeros((0, 4))
        self.inlier: np.ndarray | None = None
        self.residual = np.zeros(0)
        self.names = ("i", "j")
        self.residual_header = "residual px"
        self.residual_tooltip = ""

    def set_residual_source(self, header: str, tooltip: str) -> None:
        self.residual_header, self.residual_tooltip = str(header), str(tooltip)
        self.headerDataChanged.emit(Qt.Orientation.Horizontal, self.RESIDUAL, self.RESIDUAL)

    def set_rows(self, ids, xy_i, xy_j, inlier, residual, names=("i", "j")) -> None:
        self.beginResetModel()
        self.ids = np.asarray(ids, np.int64)
        self.values = np.column_stack([np.asarray(xy_i, float).reshape(-1, 2),
                                       np.asarray(xy_j, float).reshape(-1, 2)])
        self.inlier = None if inlier is None else np.asarray(inlier, bool)
        self.residual = np.asarray(residual, float)
        self.names = tuple(names)
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else len(self.ids)

    def columnCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else 7

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):
        if orientation != Qt.Orientation.Horizontal:
            return None
        if role == Qt.ItemDataRole.ToolTipRole and section == self.RESIDUAL:
            return self.residual_tooltip or None
        if role != Qt.ItemDataRole.DisplayRole:
            return None
        a, b = self.names
        return ["track", f"x {a}", f"y {a}", f"x {b}", f"y {b}", "inlier", self.residual_header][section]

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if not index.isValid():
            return None
        r, c = index.row(), index.column()
        if role == Qt.ItemDataRole.BackgroundRole and self.inlier is not None:
            return _INLIER_BRUSH if self.inlier[r] else _OUTLIER_BRUSH
        if role == Qt.ItemDataRole.TextAlignmentRole:   # the residual column, as wide as its title and the spare
            # width, starts with its number: at its right end it lay beyond a narrow pane's view (1366 x 768)
            side = (Qt.AlignmentFlag.AlignLeft if c == self.RESIDUAL else Qt.AlignmentFlag.AlignHCenter if c == 5
                    else Qt.AlignmentFlag.AlignRight)     # (the inlier's yes/no centred: not run into the number)
            return int(side | Qt.AlignmentFlag.AlignVCenter)
        if role != Qt.ItemDataRole.DisplayRole:
            return None
        if c == 0:
            return str(int(self.ids[r]))
        if 1 <= c <= 4:
            v = self.values[r, c - 1]
            return "" if not np.isfinite(v) else f"{v:.2f}"
        if c == 5:
            return "" if self.inlier is None else ("yes" if self.inlier[r] else "no")
        v = self.residual[r]
        return "" if not np.isfinite(v) else f"{v:.2f}"


class CorrespondenceTable(QTableView):
    """The table of the pair's point tracks."""

    selection_changed = Signal(object)  # set[int] of track ids

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.model_ = CorrespondenceModel(self)
        self.setModel(self.model_)
        self.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.setSelectionMode(QAbstractItemView.SelectionMode.ExtendedSelection)
        self.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.verticalHeader().hide()
        # fixed sizes: sizing to contents would ask for every cell at each update (slow for 10^4 rows)
        self.verticalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Fixed)
        self.verticalHeader().setDefaultSectionSize(self.fontMetrics().height() + 6)
        self.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Interactive)
        self.horizontalHeader().setDefaultSectionSize(self.fontMetrics().horizontalAdvance("00000.00") + 16)
        self.horizontalHeader().setMinimumSectionSize(self.fontMetrics().horizontalAdvance("residual px") + 16)
        self.horizontalHeader().setStretchLastSection(True)   # the residual column takes the table's spare width
        self.setToolTip("Point tracks of the pair: select rows to select the points in both views")
        self._mirroring = False
        self.selectionModel().selectionChanged.connect(self._on_selection)

    def set_rows(self, ids, xy_i, xy_j, inlier, residual, names=("i", "j")) -> None:
        keep = self.selected_ids()
        self._mirroring = True
        self.model_.set_rows(ids, xy_i, xy_j, inlier, residual, names)
        self._mirroring = False
        self._fit_titles(range(1, 5))          # "x Fisheye190deg1" ...: the coordinate columns show the file names
        self.set_selection(keep)

    def _fit_titles(self, columns) -> None:
        """Widen the ``columns`` whose title is wider than they are (never narrow one the user widened)."""
        bar = self.horizontalHeader()
        for c in columns:
            title = bar.fontMetrics().horizontalAdvance(str(self.model_.headerData(c, Qt.Orientation.Horizontal))) + 24
            if bar.sectionSize(c) < title:
                bar.resizeSection(c, title)

    def set_residual_source(self, header: str, tooltip: str) -> None:
        """Title and tooltip of the residual column: what its numbers are and their unit. The column is made wide
        enough for its whole title."""
        self.model_.set_residual_source(header, tooltip)
        self._fit_titles((CorrespondenceModel.RESIDUAL,))

    def selected_ids(self) -> set[int]:
        rows = {i.row() for i in self.selectionModel().selectedRows()}
        return {int(self.model_.ids[r]) for r in rows}

    def row_of(self, track_id: int) -> int | None:
        hit = np.flatnonzero(self.model_.ids == int(track_id))
        return int(hit[0]) if len(hit) else None

    def set_selection(self, ids) -> None:
        """Select the rows of ``ids`` (ids not in the table are ignored); no signal is emitted."""
        self._mirroring = True
        try:
            sel = QItemSelection()
            rows = np.flatnonzero(np.isin(self.model_.ids, list(ids)))
            last = self.model_.columnCount() - 1
            for r in rows:
                sel.select(self.model_.index(int(r), 0), self.model_.index(int(r), last))
            self.selectionModel().select(sel, QItemSelectionModel.SelectionFlag.ClearAndSelect)
            if len(rows):
                self.scrollTo(self.model_.index(int(rows[0]), 0))
        finally:
            self._mirroring = False

    def _on_selection(self, *args) -> None:
        if not self._mirroring:
            self.selection_changed.emit(self.selected_ids())
