"""File > New project from video...: the dialog that asks for the video, the new project's folder and how
frames are taken (keyframes by sharpness and parallax, or every N-th sharp frame; :mod:`core.pipeline.keyframes`)."""

from __future__ import annotations

from pathlib import Path

from PySide6.QtWidgets import (QDialog, QDialogButtonBox, QDoubleSpinBox, QFileDialog, QFormLayout, QHBoxLayout,
                               QLineEdit, QPushButton, QRadioButton, QSpinBox, QWidget)

from core.io.video import VIDEO_SUFFIXES
from core.pipeline.keyframes import KeyframeOptions

_DEFAULTS = KeyframeOptions()


class VideoProjectDialog(QDialog):
    """Video file, project folder (default: the video's name without its suffix, beside it), and the choice
    of frames. :meth:`choice` gives (video, folder, KeyframeOptions) once accepted."""

    def __init__(self, parent=None, video: str = "") -> None:
        super().__init__(parent)
        self.setObjectName("video_project_dialog")
        self.setWindowTitle("New project from video")
        form = QFormLayout(self)
        self.video_edit = QLineEdit(video)
        self.video_edit.setObjectName("video_file")
        self.video_edit.setToolTip("The video whose frames become the images of the project")
        self.folder_edit = QLineEdit()
        self.folder_edit.setObjectName("video_project_folder")
        self.folder_edit.setToolTip("A new or empty folder: the chosen frames are written into it as JPEG images")
        self._folder_typed = False
        self.folder_edit.textEdited.connect(lambda _text: setattr(self, "_folder_typed", True))
        self.video_edit.textChanged.connect(self._default_folder)
        form.addRow("Video:", self._with_button(self.video_edit, "Browse...", self._browse_video))
        form.addRow("Project folder:", self._with_button(self.folder_edit, "Browse...", self._browse_folder))

        self.keyframes_radio = QRadioButton("Keyframes: sharp frames with parallax against the last one")
        self.keyframes_radio.setChecked(True)
        self.parallax_spin = QDoubleSpinBox()
        self.parallax_spin.setObjectName("min_parallax_deg")
        self.parallax_spin.setRange(0.2, 30.0)
        self.parallax_spin.setDecimals(1)
        self.parallax_spin.setSuffix(" °")
        self.parallax_spin.setValue(_DEFAULTS.min_parallax_deg)
        self.parallax_spin.setToolTip("Rotation-compensated parallax a keyframe has against the last one: "
                                      "turning on the spot adds none")
        self.every_radio = QRadioButton("Every N-th frame (a blurred one is replaced by the next sharp one)")
        self.every_spin = QSpinBox()
        self.every_spin.setObjectName("every_n")
        self.every_spin.setRange(1, 100_000)
        self.every_spin.setValue(10)
        form.addRow(self.keyframes_radio)
        form.addRow("Min parallax:", self.parallax_spin)
        form.addRow(self.every_radio)
        form.addRow("N:", self.every_spin)
        self.keyframes_radio.toggled.connect(self._enable)
        self._enable()

        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        self.ok_button = buttons.button(QDialogButtonBox.StandardButton.Ok)
        self.video_edit.textChanged.connect(self._enable)
        self.folder_edit.textChanged.connect(self._enable)
        form.addRow(buttons)
        self._default_folder(video)
        self._enable()

    def _with_button(self, edit: QLineEdit, text: str, slot) -> QWidget:
        row = QWidget()
        layout = QHBoxLayout(row)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(edit)
        button = QPushButton(text)
        button.clicked.connect(slot)
        layout.addWidget(button)
        return row

    def _default_folder(self, video: str) -> None:
        if not self._folder_typed and video.strip():
            self.folder_edit.setText(str(Path(video.strip()).with_suffix("")))

    def _enable(self, *_args) -> None:
        keyframes = self.keyframes_radio.isChecked()
        self.parallax_spin.setEnabled(keyframes)
        self.every_spin.setEnabled(not keyframes)
        if hasattr(self, "ok_button"):
            self.ok_button.setEnabled(bool(self.video_edit.text().strip() and self.folder_edit.text().strip()))

    def _browse_video(self) -> None:
        pattern = " ".join(f"*{s}" for s in VIDEO_SUFFIXES)
        path, _ = QFileDialog.getOpenFileName(self, "Video", self.video_edit.text(), f"Videos ({pattern})")
        if path:
            self.video_edit.setText(path)

    def _browse_folder(self) -> None:
        path = QFileDialog.getExistingDirectory(self, "Folder of the new project (new or empty)")
        if path:
            self._folder_typed = True
            self.folder_edit.setText(path)

    def choice(self) -> tuple[Path, Path, KeyframeOptions]:
        """(video, project folder, options) as entered."""
        every = self.every_spin.value() if self.every_radio.isChecked() else None
        options = KeyframeOptions(every=every, min_parallax_deg=float(self.parallax_spin.value()))
        return Path(self.video_edit.text().strip()), Path(self.folder_edit.text().strip()), options
