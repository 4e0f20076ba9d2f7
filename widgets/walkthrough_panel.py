"""The calibration walkthrough panel: the steps in order, each with its options, Run, and its results.

A view only: the application gives it the step titles and statuses (``set_steps``), the options of
the selected step (``set_settings``) and its results (``show_details``: text, residual histogram,
theta(r) curve); the panel asks for work through signals (``run_requested(k)``,
``run_all_requested``, ``cancel_requested``, ``family_changed(name)``,
``settings_changed(k, values)``). Stale steps are greyed with a "stale" badge; steps that cannot run
(``set_steps(..., reasons)``) are disabled, with the reason as their tooltip and on the Run button.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QBrush, QColor, QFont
from PySide6.QtWidgets import (QComboBox, QDoubleSpinBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel,
                               QListView, QListWidget, QListWidgetItem, QProgressBar, QPushButton, QSpinBox,
                               QVBoxLayout, QWidget)

from widgets.plots import CurvePlot, HistogramPlot

#: a step's badge by its status; "done" is a good result, "doubtful" and "failed" (a result whose verdict failed, or
#: a step that raised) never get the tick, nor "after failure" (its own check passed on images an earlier row judged
#: unable to calibrate the camera: a static camera, a pure rotation)
BADGES = {"done": "✔", "stale": "⚠ stale", "not run": "·", "running": "▶ running", "failed": "✖ failed",
          "unavailable": "— n/a", "skipped": "○ skipped", "doubtful": "? doubtful",
          "after failure": "✖ images failed above"}
COLORS = {"done": QColor(30, 130, 50), "doubtful": QColor(180, 110, 0), "stale": QColor(150, 150, 150), "not run": None,
          "running": QColor(30, 90, 200), "failed": QColor(200, 40, 30), "unavailable": QColor(160, 160, 160),
          "skipped": QColor(110, 110, 110), "after failure": QColor(200, 40, 30)}
#: option name (a field of the pipeline's TwoViewOptions, "steps.x" of its StepOptions, or the noncentral mirror)
#: -> (form label, minimum, maximum, decimals (None: integer), step, suffix, tooltip)
OPTIONS = {
    "sigma_px": ("Pixel noise σ:", 0.05, 20.0, 2, 0.1, " px",
                 "The assumed noise of the matches; a step's inlier threshold is k · max(σ, the inliers' spread)"),
    "steps.inlier_sigmas": ("Threshold k:", 0.5, 20.0, 2, 0.1, " σ",
                            "The inlier threshold in units of the effective pixel noise (3.03: the 99 % quantile)"),
    "seed": ("Seed:", 0, 2 ** 31 - 1, None, 1, "", "Random seed of the samplers"),
    "steps.max_iterations": ("RANSAC samples:", 1, 1_000_000, None, 100, "",
                             "Most RANSAC samples of the zero-parameter step"),
    "steps.pep_max_iterations": ("Solver samples:", 1, 100_000, None, 1, "",
                                 "Most RANSAC samples of the minimal solvers of the later hierarchy steps"),
    "min_parallax_deg": ("Min parallax:", 0.0, 44.0, 2, 0.1, " °", "Triangulated points need rays this far apart"),
    "bundle_passes": ("Passes:", 1, 20, None, 1, "", "Most adjustment / re-classification rounds"),
    "mirror_mm": ("Mirror a / A:", 0.1, 1e4, 2, 0.5, " mm",
                  "The mirror from its specification: parabola parameter a (twice the focal length), or the "
                  "hyperbola's semi-axis A; it fixes the scale of the rig"),
    "mirror_b_mm": ("Mirror B:", 0.1, 1e4, 2, 0.5, " mm", "The hyperbolic mirror's semi-axis B"),
    "lens_distance_mm": ("Lens distance:", 0.1, 1e5, 1, 5.0, " mm",
                         "Initial distance of the lens centre from the mirror focus along the axis (refined)"),
    "baseline_m": ("Baseline:", 0.001, 1e4, 3, 0.1, " m",
                   "Distance between the two camera positions (the mirror size makes it observable)"),
    "noncentral.iterations": ("Iterations:", 1, 10_000, None, 1, "", "Most iterations of each refinement stage"),
}


class WalkthroughPanel(QWidget):
    """The steps list, the selected step's options and results, Run / Run all / Cancel, progress."""

    run_requested = Signal(int)
    run_all_requested = Signal()
    cancel_requested = Signal()
    family_changed = Signal(str)
    settings_changed = Signal(int, object)  # step index, {option name: value} of the step's options
    current_changed = Signal(int)

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.statuses: list[str] = []
        self._busy = False
        self._uses: tuple[str, ...] = ()
        self._loading = False

        self.family_combo = QComboBox()
        self.family_combo.setToolTip("The camera family: the steps of its hierarchy (Mičušík–Pajdla §4.2.2)")
        self.family_combo.currentTextChanged.connect(self._on_family)
        self.pair_label = QLabel("")
        self.pair_label.setObjectName("walkthrough_pair")
        self.pair_label.setWordWrap(True)
        self.pair_hint = QLabel("")          # why the walkthrough is on this pair, and how to choose another
        self.pair_hint.setObjectName("walkthrough_pair_hint")
        self.pair_hint.setWordWrap(True)
        self.pair_hint.setTextFormat(Qt.TextFormat.PlainText)
        self.pair_hint.setStyleSheet("color: #666")
        top = QHBoxLayout()   # the camera's whole name ("paracatadioptric"); the pair and its matches below it
        top.addWidget(QLabel("Camera:"))
        top.addWidget(self.family_combo, 1)

        self.step_list = QListWidget()
        self.step_list.setObjectName("walkthrough_steps")
        self.step_list.currentRowChanged.connect(self._on_row)
        self.step_list.setMinimumHeight(150)
        # a long title wraps at its words in a narrow dock (it was elided mid-word: "Two-v…justment"); the whole
        # title is in the tooltip too
        self.step_list.setWordWrap(True)
        self.step_list.setTextElideMode(Qt.TextElideMode.ElideNone)
        self.step_list.setResizeMode(QListView.ResizeMode.Adjust)
        self.step_list.setUniformItemSizes(False)
        self.step_list.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)

        self.options_box = QGroupBox("Options")
        form = QFormLayout(self.options_box)
        self.option_spins: dict[str, QSpinBox | QDoubleSpinBox] = {}
        for name, (label, lo, hi, decimals, step, suffix, tip) in OPTIONS.items():
            w = QSpinBox() if decimals is None else QDoubleSpinBox()
            if decimals is not None:
                w.setDecimals(decimals)
            w.setRange(lo, hi)
            w.setSingleStep(step)
            w.setSuffix(suffix)
            w.setToolTip(tip)
            w.setObjectName(f"option_{name}")
            w.valueChanged.connect(self._on_settings)
            form.addRow(label, w)
            self.option_spins[name] = w
        self.sigma_spin = self.option_spins["sigma_px"]
        self.seed_spin = self.option_spins["seed"]
        self._form = form
        self.reasons: list[str | None] = []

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
        self.progress_label.setTextFormat(Qt.TextFormat.PlainText)  # a "<" in a reason is text, not markup

        self.setMinimumWidth(300)
        self.details = QLabel("Select a step and press Run.")
        self.details.setObjectName("walkthrough_details")
        self.details.setWordWrap(True)
        self.details.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.details.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        self.histogram = HistogramPlot(self.RESIDUALS_TITLE)
        self.theta_plot = CurvePlot()

        layout = QVBoxLayout(self)
        layout.addLayout(top)
        layout.addWidget(self.pair_label)
        layout.addWidget(self.pair_hint)
        layout.addWidget(self.step_list)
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

    def set_pair_text(self, text: str, hint: str = "") -> None:
        """The pair the steps run on and their matches; below it ``hint``, why this pair (hidden when empty)."""
        self.pair_label.setText(text)
        self.pair_hint.setText(hint)
        self.pair_hint.setVisible(bool(hint))

    def set_steps(self, titles, statuses, reasons=None) -> None:
        """One row per step: its number, title and status badge (greyed when stale), its tooltip the whole title
        with the status; a step with a reason (why it cannot run) is disabled with the reason in its tooltip."""
        row = self.step_list.currentRow()
        self.reasons = list(reasons) if reasons is not None else [None] * len(titles)
        statuses = ["unavailable" if r else s for s, r in zip(statuses, self.reasons)]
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
            reason = self.reasons[k]
            flags = item.flags()
            item.setFlags(flags & ~Qt.ItemFlag.ItemIsEnabled if reason else flags | Qt.ItemFlag.ItemIsEnabled)
            item.setToolTip(f"{title}: {reason or status}")   # the whole title: a narrow list elides it
        self.step_list.setCurrentRow(min(max(row, 0), len(titles) - 1))
        self.step_list.blockSignals(False)
        self._update_run_button()
        self._fit_step_list()

    def _fit_step_list(self) -> None:
        """The list as high as its rows (wrapped at the list's width): all steps visible, no empty space."""
        lst = self.step_list
        lst.doItemsLayout()
        rows = sum(max(lst.sizeHintForRow(k), lst.visualItemRect(lst.item(k)).height()) for k in range(lst.count()))
        lst.setFixedHeight(max(rows, lst.fontMetrics().height()) + 2 * lst.frameWidth() + 4)

    def resizeEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        super().resizeEvent(event)
        self._fit_step_list()   # wrapped rows change height with the width

    def _update_run_button(self) -> None:
        row = self.step_list.currentRow()
        reason = self.reasons[row] if 0 <= row < len(self.reasons) else None
        self.run_button.setEnabled(not self._busy and not reason)
        self.run_button.setToolTip(reason or "Run the selected step (and the earlier steps it needs)")

    def set_settings(self, uses, values: dict) -> None:
        """Show the options the selected step uses (others hidden) with these values."""
        self._loading = True
        self._uses = tuple(uses)
        for name, w in self.option_spins.items():
            self._form.setRowVisible(w, name in self._uses)
            if name in values:
                w.setValue(values[name])
        self.options_box.setTitle("Options" if self._uses else "Options (none for this step)")
        self._loading = False

    #: the histogram's title unless a step names its residuals
    RESIDUALS_TITLE = "Residuals (inliers blue, outliers grey)"

    def show_details(self, text: str, residuals=None, threshold_px: float | None = None,
                     theta_table=None, reference=None, theta_label: str = "current model", inlier_mask=None,
                     residuals_title: str | None = None) -> None:
        """Results of the selected step: text, the residuals (px) it classified the matches by with its threshold
        marked (inliers and outliers apart when ``inlier_mask`` is given) under ``residuals_title`` (default
        :attr:`RESIDUALS_TITLE`), theta(r) (K, 2) rad over px under ``theta_label`` (and a reference table drawn
        dashed)."""
        self.details.setText(text)
        self.histogram.title = residuals_title or self.RESIDUALS_TITLE
        values = np.zeros(0) if residuals is None else np.asarray(residuals, float)
        mask = None if inlier_mask is None or len(inlier_mask) != len(values) else np.asarray(inlier_mask, bool)
        self.histogram.set_values(values if mask is None else values[mask], marker=threshold_px,
                                  others=None if mask is None else values[~mask])
        curves = []
        if theta_table is not None and len(theta_table):
            t = np.asarray(theta_table, float)
            curves.append((t[:, 0], np.degrees(t[:, 1]), theta_label))
        if reference is not None and len(reference):
            t = np.asarray(reference, float)
            curves.append((t[:, 0], np.degrees(t[:, 1]), "previous step"))
        self.theta_plot.set_curves(curves)

    def set_busy(self, busy: bool) -> None:
        """Buttons for a running (or an ended) run; the progress bar keeps what the run reached (its percentage
        alone once the run ended: the text below says what ran)."""
        self._busy = busy
        if not busy:
            self.set_run_step(0, 0)
        self._update_run_button()
        self.run_all_button.setEnabled(not busy)
        self.family_combo.setEnabled(not busy)
        self.cancel_button.setEnabled(busy)

    def set_run_step(self, step: int, steps: int) -> None:
        """The bar says which step of a run of several it is at ("40% of the run, step 3 of 8"): its percentage is
        the run's, while the status bar's job bar is the step's own."""
        self.progress.setFormat(f"%p% of the run, step {step} of {steps}" if steps > 1 else "%p%")

    def set_progress(self, fraction: float, message: str) -> None:
        """The bar at ``fraction`` (0..1) of the run, ``message`` below it (kept when empty)."""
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
            self._update_run_button()
            self.current_changed.emit(row)

    def _on_settings(self, *args) -> None:
        if self._loading:
            return
        # only the option the user changed: the others' spins show rounded values that must not be written back
        changed = [name for name, w in self.option_spins.items() if w is self.sender()]
        values = {name: (int(w.value()) if isinstance(w, QSpinBox) else float(w.value()))
                  for name, w in self.option_spins.items() if name in changed and name in self._uses}
        if values:
            self.settings_changed.emit(self.step_list.currentRow(), values)
