"""The calibration walkthrough panel: the steps in order, each with its options, Run, and its results.

A view only: the application gives it the step titles and statuses (``set_steps``), the options of
the selected step (``set_settings``) and its results (``show_details``: text, residual histogram,
theta(r) curve); the panel asks for work through signals (``run_requested(k)``,
``run_all_requested``, ``cancel_requested``, ``family_changed(name)``,
``settings_changed(k, values)``). Stale steps are greyed with a "stale" badge.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QBrush, QColor, QFont
from PySide6.QtWidgets import (QComboBox, QDoubleSpinBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel,
                               QListWidget, QListWidgetItem, QProgressBar, QPushButton, QSpinBox,
                               QVBoxLayout, QWidget)

from widgets.plots import CurvePlot, HistogramPlot

BADGES = {"done": "✔", "stale": "⚠ stale", "not run": "·", "running": "▶ running", "failed": "✖ failed"}
COLORS = {"done": QColor(30, 130, 50), "stale": QColor(150, 150, 150), "not run": None,
          "running": QColor(30, 90, 200), "failed": QColor(200, 40, 30)}


class WalkthroughPanel(QWidget):
    """The steps list, the selected step's options and results, Run / Run all / Cancel, progress."""

    run_requested = Signal(int)
    run_all_requested = Signal()
    cancel_requested = Signal()
    family_changed = Signal(str)
    settings_changed = Signal(int, object)  # step index, {"threshold_px", "iterations", "seed"}
    current_changed = Signal(int)

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.statuses: list[str] = []
        self._uses: tuple[str, ...] = ()
        self._loading = False

        self.family_combo = QComboBox()
        self.family_combo.setToolTip("The camera family: the steps of its hierarchy (Mičušík–Pajdla §4.2.2)")
        self.family_combo.currentTextChanged.connect(self._on_family)
        self.pair_label = QLabel("")
        self.pair_label.setObjectName("walkthrough_pair")
        top = QHBoxLayout()
        top.addWidget(QLabel("Camera:"))
        top.addWidget(self.family_combo, 1)
        top.addWidget(self.pair_label)

        self.step_list = QListWidget()
        self.step_list.setObjectName("walkthrough_steps")
        self.step_list.currentRowChanged.connect(self._on_row)
        self.step_list.setMinimumHeight(150)

        self.threshold_spin = QDoubleSpinBox()
        self.threshold_spin.setRange(0.05, 100.0)
        self.threshold_spin.setDecimals(2)
        self.threshold_spin.setSingleStep(0.25)
        self.threshold_spin.setSuffix(" px")
        self.threshold_spin.setToolTip("Inlier threshold in pixels (3.03 sigma of the assumed pixel noise)")
        self.iterations_spin = QSpinBox()
        self.iterations_spin.setRange(1, 1_000_000)
        self.iterations_spin.setToolTip("Most RANSAC samples (bundle adjustment: most iterations)")
        self.seed_spin = QSpinBox()
        self.seed_spin.setRange(0, 2 ** 31 - 1)
        self.seed_spin.setToolTip("Random seed of the sampler")
        for w in (self.threshold_spin, self.iterations_spin, self.seed_spin):
            w.valueChanged.connect(self._on_settings)
        self.options_box = QGroupBox("Options")
        form = QFormLayout(self.options_box)
        form.addRow("Threshold:", self.threshold_spin)
        form.addRow("Iterations:", self.iterations_spin)
        form.addRow("Seed:", self.seed_spin)
        self._form = form

        self.run_button = QPushButton("Run step")
        self.run_button.setToolTip("Run the selected step (and the earlier steps it needs)")
        self.run_button.clicked.connect(lambda: self.run_requested.emit(self.step_list.currentRow()))
        self.run_all_button = QPushButton("Run all")
        self.run_all_button.setToolTip("Run every step that is not done yet, in order")
        self.run_all_button.clicked.connect(self.run_all_requested.emit)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("Stop the running step; the results of the earlier steps are kept")
        self.cancel_button.clicked.connect(self.cancel_requested.emit)
        self.cancel_button.setEnabled(False)
        buttons = QHBoxLayout()
        for b in (self.run_button, self.run_all_button, self.cancel_button):
            buttons.addWidget(b)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setValue(0)
        self.progress.setTextVisible(True)
        self.progress_label = QLabel("")
        self.progress_label.setWordWrap(True)

        self.details = QLabel("Select a step and press Run.")
        self.details.setObjectName("walkthrough_details")
        self.details.setWordWrap(True)
        self.details.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.details.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        self.histogram = HistogramPlot()
        self.theta_plot = CurvePlot()

        layout = QVBoxLayout(self)
        layout.addLayout(top)
        layout.addWidget(self.step_list, 2)
        layout.addWidget(self.options_box)
        layout.addLayout(buttons)
        layout.addWidget(self.progress)
        layout.addWidget(self.progress_label)
        layout.addWidget(self.details)
        layout.addWidget(self.histogram, 1)
        layout.addWidget(self.theta_plot, 1)

    # ---- content ---------------------------------------------------------------------------------
    def set_families(self, families, current: str) -> None:
        self._loading = True
        self.family_combo.clear()
        self.family_combo.addItems(list(families))
        self.family_combo.setCurrentText(current)
        self._loading = False

    def set_pair_text(self, text: str) -> None:
        self.pair_label.setText(text)

    def set_steps(self, titles, statuses) -> None:
        """One row per step: its number, title and status badge (greyed when stale)."""
        row = self.step_list.currentRow()
        self.statuses = list(statuses)
        self.step_list.blockSignals(True)
        if self.step_list.count() != len(titles):
            self.step_list.clear()
            for _ in titles:
                self.step_list.addItem(QListWidgetItem())
        for k, (title, status) in enumerate(zip(titles, statuses)):
            item = self.step_list.item(k)
            item.setText(f"{k + 1}. {title}    {BADGES[status]}")
            item.setData(Qt.ItemDataRole.UserRole, status)
            color = COLORS[status]
            item.setForeground(QBrush(color) if color is not None else self.palette().text())
            font = QFont(item.font())
            font.setItalic(status == "stale")
            font.setBold(status == "running")
            item.setFont(font)
        self.step_list.setCurrentRow(min(max(row, 0), len(titles) - 1))
        self.step_list.blockSignals(False)

    def set_settings(self, uses, values: dict) -> None:
        """Show the options the selected step uses (others hidden) with these values."""
        self._loading = True
        self._uses = tuple(uses)
        for name, w in (("threshold_px", self.threshold_spin), ("iterations", self.iterations_spin),
                        ("seed", self.seed_spin)):
            self._form.setRowVisible(w, name in self._uses)
            if name in values:
                w.setValue(values[name])
        self.options_box.setTitle("Options" if self._uses else "Options (none for this step)")
        self._loading = False

    def show_details(self, text: str, residuals=None, threshold_px: float | None = None,
                     theta_table=None, reference=None) -> None:
        """Results of the selected step: text, a residual histogram (px) with the threshold marked,
        theta(r) (K, 2) rad over px (and a reference table drawn dashed)."""
        self.details.setText(text)
        self.histogram.set_values(np.zeros(0) if residuals is None else residuals,
                                  marker=threshold_px)
        curves = []
        if theta_table is not None and len(theta_table):
            t = np.asarray(theta_table, float)
            curves.append((t[:, 0], np.degrees(t[:, 1]), "current model"))
        if reference is not None and len(reference):
            t = np.asarray(reference, float)
            curves.append((t[:, 0], np.degrees(t[:, 1]), "previous step"))
        self.theta_plot.set_curves(curves)

    def set_busy(self, busy: bool) -> None:
        self.run_button.setEnabled(not busy)
        self.run_all_button.setEnabled(not busy)
        self.family_combo.setEnabled(not busy)
        self.cancel_button.setEnabled(busy)
        if not busy:
            self.progress.setValue(0)

    def set_progress(self, fraction: float, message: str) -> None:
        if math.isfinite(fraction):
            self.progress.setValue(int(round(1000 * min(max(fraction, 0.0), 1.0))))
        if message:
            self.progress_label.setText(message)

    # ---- user input -------------------------------------------------------------------------------
    def _on_family(self, name: str) -> None:
        if not self._loading and name:
            self.family_changed.emit(name)

    def _on_row(self, row: int) -> None:
        if row >= 0:
            self.current_changed.emit(row)

    def _on_settings(self, *args) -> None:
        if self._loading:
            return
        values = {"threshold_px": float(self.threshold_spin.value()),
                  "iterations": int(self.iterations_spin.value()), "seed": int(self.seed_spin.value())}
        self.settings_changed.emit(self.step_list.currentRow(), {k: values[k] for k in self._uses})
