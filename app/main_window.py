"""The main window: thumbnails on the left, the image with its view field, the 3D pane.

The window holds the :class:`Document`, a QUndoStack ("modified" is ``not undo_stack.isClean()``,
shown by the ``[*]`` of the title) and the :class:`JobRunner`. Without a project it shows a start
page offering the sample projects. Errors opening or saving go to a message box and the window
stays usable.
"""

from __future__ import annotations

import html
import json
import sys
from pathlib import Path

from PySide6.QtCore import QSettings, QSize, Qt, QTimer, QUrl
from PySide6.QtGui import QAction, QDesktopServices, QIcon, QImageReader, QKeySequence, QPixmap, QUndoStack
from PySide6.QtWidgets import (QApplication, QDockWidget, QFileDialog, QHBoxLayout, QLabel, QListView,
                               QListWidget, QListWidgetItem, QMainWindow, QMessageBox,
                               QProgressBar, QPushButton, QSplitter, QStackedWidget, QVBoxLayout,
                               QWidget)

from app.actions_edit import install_editing
from app.actions_file import install_file_actions
from app.export_actions import install_export_actions
from app.family_default import family_unknown, start_family_evidence
from app.image_names import image_name, image_names
from app.view_tab import install_view_tab
from app.walkthrough import calibration_failure, multi_view_initial_pair
from app.walkthrough_dock import install_walkthrough
from app.document import Document
from app.job_runner import JobRunner
from core import __version__
from core.errors import InputError
from core.scene.project import Project
from core.io.export import point_quality
from core.io.atomic import os_error_text
from core.io.project import PROJECT_FILE, images_in_folder
from widgets.pyramid_view import PyramidImageView

APP_NAME = "OmniSfM"
REPO_ROOT = Path(__file__).resolve().parents[1]
SAMPLES_DIR = REPO_ROOT / "sample_projects"
THUMB_SIZE = QSize(128, 96)
#: the wide layout's shares of the width beside the thumbnails that the 3D pane gets, at least and at most: it gets
#: what its toolbars need to show every button within them, the image tabs the rest, where the first steps are
#: worked (the view-field editor's image was 265 px wide in a 1600 px window at equal shares, beside its 230 px of
#: fields); growing, the columns keep IMAGE_SHARE to SCENE_SHARE
SCENE_SHARE_RANGE = (0.4, 0.5)
IMAGE_SHARE, SCENE_SHARE = 3, 2
SAMPLE_ICON_SIZE = QSize(160, 160)
#: what the 3D pane says while the project has no reconstruction (the walkthrough rows from Triangulation on fill it)
EMPTY_SCENE_HINT = ("No 3D model yet. In the Walkthrough, Run all (or run the rows up to Triangulation) to see the "
                    "pair's two cameras and points here; the Multi-view row adds every view.")


def documentation_files(root: Path = REPO_ROOT) -> list[Path]:
    """The README and the Markdown pages of docs/ that ship with the program."""
    docs = sorted((root / "docs").glob("*.md")) if (root / "docs").is_dir() else []
    return [p for p in [root / "README.md", *docs] if p.is_file()]


def sample_projects(samples_dir: Path = SAMPLES_DIR) -> list[Path]:
    """The folders of ``samples_dir`` that hold a project.json, sorted by name."""
    if not samples_dir.is_dir():
        return []
    return sorted(p for p in samples_dir.iterdir() if (p / PROJECT_FILE).is_file())


def thumbnail(path: Path, size: QSize = THUMB_SIZE) -> QPixmap:
    """A small pixmap of an image, decoded at reduced size (null pixmap if unreadable)."""
    reader = QImageReader(str(path))
    full = reader.size()
    if full.isValid():
        reader.setScaledSize(full.scaled(size, Qt.AspectRatioMode.KeepAspectRatio))
    image = reader.read()
    return QPixmap.fromImage(image) if not image.isNull() else QPixmap()


def _first_image_thumbnail(folder: Path) -> QPixmap:
    """The thumbnail of a project's first image (null if the project has none or is unreadable)."""
    try:
        doc = json.loads((folder / PROJECT_FILE).read_text(encoding="utf-8"))
        first = Path(doc["images"][0]["path"])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return QPixmap()
    path = (folder / first).resolve()
    if first.is_absolute() or not path.is_relative_to(folder.resolve()):
        return QPixmap()
    return thumbnail(path, SAMPLE_ICON_SIZE)


class StartPage(QWidget):
    """Shown without a project: 'New project...' and 'Open project...' buttons, the recent projects
    (:meth:`set_recent`) and the sample projects."""

    def __init__(self, samples_dir: Path, parent=None) -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        title = QLabel(f"<h2>{APP_NAME}</h2><p>Autocalibration and structure from motion for "
                       "very wide fish-eye and catadioptric cameras.</p>")
        title.setWordWrap(True)
        layout.addWidget(title)
        self.samples = QListWidget()
        self.samples.setObjectName("samples")
        self.samples.setViewMode(QListView.ViewMode.IconMode)
        self.samples.setMovement(QListView.Movement.Static)
        self.samples.setResizeMode(QListView.ResizeMode.Adjust)
        self.samples.setIconSize(SAMPLE_ICON_SIZE)
        self.samples.setGridSize(SAMPLE_ICON_SIZE + QSize(60, 40))
        for folder in sample_projects(samples_dir):
            item = QListWidgetItem(QIcon(_first_image_thumbnail(folder)), folder.name)
            item.setData(Qt.ItemDataRole.UserRole, str(folder))
            item.setToolTip(str(folder))
            self.samples.addItem(item)
        self.new_button = QPushButton("New project...")
        self.new_button.setToolTip("Create a project from image files (they are copied into it)")
        self.open_button = QPushButton("Open project...")
        row = QHBoxLayout()
        row.addWidget(self.new_button)
        row.addWidget(self.open_button)
        row.addStretch(1)
        layout.addLayout(row)
        self.recent_label = QLabel("Recent projects (double-click to open):")
        self.recent = QListWidget()
        self.recent.setObjectName("recent")
        self.recent.setMaximumHeight(140)
        layout.addWidget(self.recent_label)
        layout.addWidget(self.recent)
        label = QLabel("Sample projects (double-click to open):" if self.samples.count()
                       else f"No sample projects found in {samples_dir}.")
        layout.addWidget(label)
        layout.addWidget(self.samples, 1)
        self.set_recent([])

    def set_recent(self, folders: list[str]) -> None:
        """List the project folders ``folders`` (most recent first); hidden when there is none."""
        self.recent.clear()
        for folder in folders:
            item = QListWidgetItem(f"{Path(folder).name}    {folder}")
            item.setData(Qt.ItemDataRole.UserRole, str(folder))
            item.setToolTip(str(folder))
            self.recent.addItem(item)
        self.recent.setVisible(bool(folders))
        self.recent_label.setVisible(bool(folders))


#: the width (px) of the status bar's progress bar
PROGRESS_WIDTH = 260
#: below this available screen width (px) the 3D pane is a tab beside the pair view, not a third column
COMPACT_WIDTH = 1600


def compact_screen(screen=None) -> bool:
    """Whether the (primary) screen is too narrow for images, 3D pane and walkthrough side by side."""
    screen = screen or QApplication.primaryScreen()
    return screen is not None and screen.availableGeometry().width() < COMPACT_WIDTH


class MainWindow(QMainWindow):
    """The OmniSfM main window. ``show_3d=False`` leaves out the VTK pane (no OpenGL needed).

    ``layout``: "wide" puts the 3D pane in a column right of the image tabs, "compact" makes it a "3D" tab
    beside the image, view-field and pair tabs (small screens, e.g. 1366x768: the walkthrough dock would
    squeeze a third column to nothing), "auto" (what ``run_app`` uses) chooses by the screen width
    (:data:`COMPACT_WIDTH`)."""

    def __init__(self, document: Document | None = None, show_3d: bool = True,
                 samples_dir: Path = SAMPLES_DIR, settings: QSettings | None = None,
                 layout: str = "wide") -> None:
        super().__init__()
        self.samples_dir = Path(samples_dir)
        self.settings = settings if settings is not None else QSettings(APP_NAME, APP_NAME)
        self._close_hooks: list = []  # called on close (editing features disconnect there)
        self.document = document or Document()
        self.undo_stack = QUndoStack(self)
        self.jobs = JobRunner(self)
        self.resize(1200, 800)

        self.stack = QStackedWidget()
        self.start_page = StartPage(samples_dir)
        self.start_page.samples.itemActivated.connect(
            lambda item: self.open_project(item.data(Qt.ItemDataRole.UserRole)))
        self.start_page.open_button.clicked.connect(self.open_project_dialog)
        self.start_page.recent.itemActivated.connect(
            lambda item: self.open_project(item.data(Qt.ItemDataRole.UserRole)))
        self.stack.addWidget(self.start_page)

        self.thumbnails = QListWidget()
        self.thumbnails.setViewMode(QListView.ViewMode.IconMode)  # names under the pictures
        self.thumbnails.setFlow(QListView.Flow.TopToBottom)
        self.thumbnails.setWrapping(False)
        self.thumbnails.setMovement(QListView.Movement.Static)
        self.thumbnails.setResizeMode(QListView.ResizeMode.Adjust)
        self.thumbnails.setIconSize(THUMB_SIZE)
        self.thumbnails.setGridSize(QSize(THUMB_SIZE.width() + 16, THUMB_SIZE.height() + 28))
        self.thumbnails.setFixedWidth(THUMB_SIZE.width() + 40)
        self.thumbnails.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.thumbnails.currentRowChanged.connect(self.show_image)
        self.image_view = PyramidImageView()
        self.scene_view = None
        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(self.thumbnails)
        splitter.addWidget(self.image_view)
        if show_3d:
            from widgets.scene_view import SceneView  # VTK only when asked for

            self.scene_view = SceneView(empty_hint=EMPTY_SCENE_HINT)
            splitter.addWidget(self.scene_view)
            splitter.setSizes([170, 580, 460])
        splitter.setStretchFactor(1, IMAGE_SHARE)
        splitter.setStretchFactor(2, SCENE_SHARE)
        self.project_page = splitter
        self.stack.addWidget(self.project_page)
        self.setCentralWidget(self.stack)

        self._build_menus()
        self._build_status_bar()
        self.undo_stack.cleanChanged.connect(self._on_clean_changed)  # a method: dies with the window
        self.document.project_replaced.connect(self._on_project_replaced)
        self.document.project_changed.connect(self._on_project_changed)
        self.document.saved.connect(self._on_saved)
        self._on_project_replaced(self.document.project)
        install_editing(self)
        install_file_actions(self)
        install_export_actions(self)
        install_walkthrough(self)
        install_view_tab(self)
        if self.scene_view is not None:         # the 3D model's initial pair beside the Pair tab's (its link shows it)
            self.editing.pair_view.pair_changed.connect(self._update_scene_note)
            self.scene_view.note_link_activated.connect(self._on_scene_note_link)
            self._update_scene_note()
        self.start_page.new_button.clicked.connect(self.file_features.new_project_dialog)
        self.layout_mode = layout
        self._arrange_panes(layout)
        self._show_docks(self.document.project is not None)
        self.refresh_start_page()

    def refresh_start_page(self) -> None:
        """The start page's recent projects: those of File > Recent projects that still exist."""
        features = getattr(self, "file_features", None)
        if features is not None:
            self.start_page.set_recent([f for f in features.recent_projects() if (Path(f) / PROJECT_FILE).is_file()])

    def _show_docks(self, on: bool) -> None:
        """The docks (walkthrough, correspondences) only with a project: the start page stands alone."""
        for dock in self.findChildren(QDockWidget):
            dock.setVisible(on)

    def _arrange_panes(self, layout: str) -> None:
        """Place the 3D pane (column or tab, see the class docstring) and share the width sensibly."""
        if layout not in ("auto", "wide", "compact"):
            raise InputError(f"layout must be auto, wide or compact, got {layout!r}")
        self.compact = compact_screen(self.screen()) if layout == "auto" else layout == "compact"
        self._place_scene_view()
        # the walkthrough (right) takes the full height, the correspondence table only the width under the images
        self.setCorner(Qt.Corner.BottomRightCorner, Qt.DockWidgetArea.RightDockWidgetArea)
        splitter = self.project_page
        splitter.setCollapsible(splitter.indexOf(self.editing.tabs), False)
        if self.scene_view is not None:
            self.scene_view.setMinimumWidth(320)
            if not self.compact:
                splitter.setCollapsible(splitter.indexOf(self.scene_view), False)
                self._share_columns()
        self.share_docks()

    def _place_scene_view(self) -> None:
        """The 3D pane as a "3D" tab (compact) or as the splitter's third column (wide)."""
        tabs, splitter = self.editing.tabs, self.project_page
        if self.scene_view is None:
            return
        in_tabs = tabs.indexOf(self.scene_view) >= 0
        if self.compact and not in_tabs:
            tabs.addTab(self.scene_view, "3D")
            tabs.setTabToolTip(tabs.indexOf(self.scene_view), "The reconstruction: cameras, points and lines")
        elif not self.compact and (in_tabs or splitter.indexOf(self.scene_view) < 0):
            if in_tabs:
                tabs.removeTab(tabs.indexOf(self.scene_view))
            splitter.addWidget(self.scene_view)
            splitter.setCollapsible(splitter.indexOf(self.scene_view), False)
            self.scene_view.show()
            self._share_columns()

    def _share_columns(self) -> None:
        """The wide layout's columns: the thumbnails, the 3D pane as wide as its toolbars need within
        :data:`SCENE_SHARE_RANGE` of the rest, the image tabs the remainder."""
        splitter = self.project_page
        width = max(splitter.width() - 170 - splitter.handleWidth() * (splitter.count() - 1), 2)
        low, high = SCENE_SHARE_RANGE
        needed = self.scene_view.toolbars_width() if self.scene_view is not None else 0
        scene = int(min(max(needed, low * width), high * width))
        splitter.setSizes([170, width - scene, scene])

    def showEvent(self, event) -> None:
        """Once the window has its size, the wide layout's columns are shared again (they were set at a
        splitter's default size)."""
        super().showEvent(event)
        if not getattr(self, "_shown_once", False):
            self._shown_once = True
            if self.scene_view is not None and not self.compact:
                QTimer.singleShot(0, self._share_columns)

    def resizeEvent(self, event) -> None:
        """With the automatic layout, the 3D pane follows the window's width (:data:`COMPACT_WIDTH`)."""
        super().resizeEvent(event)
        if getattr(self, "layout_mode", None) == "auto" and hasattr(self, "editing"):
            compact = self.width() < COMPACT_WIDTH
            if compact != self.compact:
                self.compact = compact
                self._place_scene_view()
                self.share_docks()
        walkthrough = getattr(self, "walkthrough", None)
        if walkthrough is not None and walkthrough.dock.isVisible() and \
                walkthrough.dock.width() < walkthrough.panel.minimumWidth():
            # squeezed while the layout changed (144 px after a live resize to 1366x740, its buttons and pair text
            # cut, and so it stayed): sized again once the layout has settled
            QTimer.singleShot(0, self.share_docks)

    def share_docks(self) -> None:
        """Dock sizes for the current window size: the walkthrough ~340 px wide, the table ~22 % high."""
        docks = [d for d in (getattr(getattr(self, "walkthrough", None), "dock", None),) if d is not None]
        if docks:
            self.resizeDocks(docks, [340 if self.compact else 380], Qt.Orientation.Horizontal)
        table = getattr(getattr(self, "editing", None), "table_dock", None)
        if table is not None:
            self.resizeDocks([table], [max(120, int(0.22 * self.height()))], Qt.Orientation.Vertical)

    def show_3d_pane(self) -> None:
        """Bring the 3D pane into view (its tab in the compact layout)."""
        if self.scene_view is not None and self.compact:
            self.editing.tabs.setCurrentWidget(self.scene_view)

    # ---- construction ----------------------------------------------------------------------
    def _action(self, menu, text: str, slot, shortcut=None) -> QAction:
        action = QAction(text, self)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        action.triggered.connect(slot)
        menu.addAction(action)
        return action

    def _build_menus(self) -> None:
        file_menu = self.file_menu = self.menuBar().addMenu("&File")
        self.open_action = self._action(file_menu, "&Open project...", self.open_project_dialog,
                                        QKeySequence.StandardKey.Open)
        self.save_action = self._action(file_menu, "&Save", self.save, QKeySequence.StandardKey.Save)
        self.save_as_action = self._action(file_menu, "Save &as...", self.save_as_dialog,
                                           QKeySequence.StandardKey.SaveAs)
        file_menu.addSeparator()
        self.quit_action = self._action(file_menu, "&Quit", self.close, QKeySequence.StandardKey.Quit)
        edit_menu = self.edit_menu = self.menuBar().addMenu("&Edit")
        undo = self.undo_stack.createUndoAction(self, "&Undo")
        undo.setShortcut(QKeySequence.StandardKey.Undo)
        redo = self.undo_stack.createRedoAction(self, "&Redo")
        redo.setShortcut(QKeySequence.StandardKey.Redo)
        edit_menu.addAction(undo)
        edit_menu.addAction(redo)
        self.undo_action, self.redo_action = undo, redo
        help_menu = self.help_menu = self.menuBar().addMenu("&Help")
        self.docs_menu = help_menu.addMenu("&Documentation")
        for path in documentation_files():
            title = "README (getting started)" if path.name == "README.md" else path.stem.replace("_", " ")
            action = self.docs_menu.addAction(title)
            action.setToolTip(str(path))
            action.setData(str(path))
            action.triggered.connect(lambda checked=False, p=path: QDesktopServices.openUrl(QUrl.fromLocalFile(str(p))))
        self.shortcuts_action = self._action(help_menu, "&Keyboard shortcuts", self.show_shortcuts,
                                             QKeySequence.StandardKey.HelpContents)
        help_menu.addSeparator()
        self.about_action = self._action(help_menu, "&About", self.show_about)

    def _build_status_bar(self) -> None:
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setFixedWidth(PROGRESS_WIDTH)
        self.progress.hide()
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.hide()
        self.cancel_button.clicked.connect(self.jobs.cancel)
        self.statusBar().addPermanentWidget(self.progress)
        self.statusBar().addPermanentWidget(self.cancel_button)
        self.jobs.started.connect(self._on_job_started)
        self.jobs.progress.connect(self._on_job_progress)
        self.jobs.idle.connect(self._on_job_idle)
        self.jobs.failed.connect(lambda msg: self.show_error("The job failed", msg))
        self.jobs.cancelled.connect(lambda name: self.statusBar().showMessage(f"{name}: cancelled", 5000))

    # ---- document -> views -----------------------------------------------------------------
    @property
    def project(self) -> Project | None:
        return self.document.project

    def _update_title(self) -> None:
        name = self.document.title
        self.setWindowTitle(f"{APP_NAME} — {name}[*]" if self.project is not None else f"{APP_NAME}[*]")

    def _on_clean_changed(self, clean: bool) -> None:
        self.setWindowModified(not clean)

    def _on_project_replaced(self, project: Project | None) -> None:
        self.undo_stack.clear()
        self.undo_stack.setClean()
        self.setWindowModified(False)
        self._update_title()
        self.save_action.setEnabled(project is not None)
        self.save_as_action.setEnabled(project is not None)
        self.thumbnails.blockSignals(True)
        self.thumbnails.clear()
        self.thumbnails.blockSignals(False)
        self.image_view.clear()
        self._show_docks(project is not None)
        if project is None:
            self.refresh_start_page()
            self.stack.setCurrentWidget(self.start_page)
        else:
            from_start_page = self.stack.currentWidget() is not self.project_page
            self.stack.setCurrentWidget(self.project_page)
            if from_start_page and self.isVisible() and self.scene_view is not None and not self.compact:
                # the hidden page's splitter kept the start page's sizes: the 3D pane took twice the images' width
                # (830 against 410 px at 1920x1080) and the view-field editor's image shrank to 135 px
                QTimer.singleShot(0, self._share_columns)
            for i, im in enumerate(project.images):
                pix = thumbnail(project.image_path(i)) if project.folder is not None else QPixmap()
                item = QListWidgetItem(QIcon(pix), image_name(project, i))
                item.setToolTip(f"{im.path}  {im.size[0]}x{im.size[1]}")
                self.thumbnails.addItem(item)
            if project.images:
                self.thumbnails.setCurrentRow(0)
        self._show_reconstruction()

    def _on_project_changed(self, project: Project, what: str) -> None:
        self._update_title()
        if what in ("reconstruction", "all"):
            self._show_reconstruction()
        else:
            self._update_scene_note()      # a walkthrough row's verdict may say the model shown failed
        if what in ("images", "view_field", "all"):
            self.show_image(self.thumbnails.currentRow())

    def _on_saved(self, project: Project) -> None:
        self.undo_stack.setClean()
        self._update_title()
        self.statusBar().showMessage(f"Saved {project.folder}", 5000)

    def _show_reconstruction(self) -> None:
        if self.scene_view is None:
            return
        p = self.project
        if p is None or p.reconstruction is None:
            self.scene_view.show_reconstruction(None)
            return
        try:  # the render filters' measures; an empty reconstruction has none
            quality = point_quality(p)
        except InputError:
            quality = None
        from core.pipeline.rig.rig_project import rig_bodies

        self.scene_view.show_reconstruction(p.reconstruction, camera=p.calibration, fov_deg=p.fov_deg,
                                            quality=quality, image_names=image_names(p),
                                            rig_bodies=rig_bodies(p))
        self._update_scene_note()

    def _update_scene_note(self, *_) -> None:
        """The 3D pane's note: that the model shown is not a reconstruction (:func:`calibration_failure`), or else
        which pair the multi-view model started from (the walkthrough's Multi-view row, its incremental structure),
        with a link to show it when the Pair tab shows another pair."""
        editing = getattr(self, "editing", None)
        if self.scene_view is None or editing is None:
            return
        failure = calibration_failure(self.project)
        if failure is not None and self.project.reconstruction is not None:
            self.scene_view.set_note(f"<span style='color:#c8281e'><b>Not a reconstruction</b> (the walkthrough's "
                                     f"{html.escape(failure)}): these points and cameras come from a model that "
                                     f"failed.</span>")
            return
        start = multi_view_initial_pair(self.project)
        if start is None:
            self.scene_view.set_note("")
            return
        names = [html.escape(n) for n in image_names(self.project)]
        i, j = start
        note = f"This 3D model started from the pair {names[i]}–{names[j]} (Multi-view row)"
        shown = editing.pair_view.pair
        if shown is not None and tuple(sorted(shown)) != (min(i, j), max(i, j)):
            note += (f"; the Pair tab shows {names[shown[0]]}–{names[shown[1]]}: "
                     f"<a href='pair:{i},{j}'>show {names[i]}–{names[j]}</a>")
        self.scene_view.set_note(note + ".")

    def _on_scene_note_link(self, href: str) -> None:
        if href.startswith("pair:"):
            i, j = (int(v) for v in href[len("pair:"):].split(","))
            self.editing.tabs.setCurrentWidget(self.editing.pair_view)
            self.editing.pair_view.set_pair(i, j)

    def show_image(self, row: int) -> None:
        """Show image ``row`` of the project with its view-field ellipse."""
        project = self.project
        if project is None or not 0 <= row < len(project.images):
            self.image_view.clear()
            return
        self.image_view.view_field = project.images[row].view_field
        if not self.image_view.set_image(project.image_path(row)):
            self.statusBar().showMessage(f"Cannot read {project.images[row].path}", 5000)

    # ---- jobs ------------------------------------------------------------------------------
    def _on_job_started(self, name: str) -> None:
        self.progress.setValue(0)
        self.progress.setToolTip(name)
        # the job's name elided to what the bar holds beside its percentage
        room = self.progress.maximumWidth() - self.progress.fontMetrics().horizontalAdvance(" 100%") - 16
        shown = self.progress.fontMetrics().elidedText(name, Qt.TextElideMode.ElideRight, max(room, 20))
        self.progress.setFormat(shown.replace("%", "%%") + " %p%")
        self.progress.show()
        self.cancel_button.show()

    def _on_job_progress(self, fraction: float, message: str) -> None:
        # a job reports from its start to its end: the bar never goes back within one job
        self.progress.setValue(max(self.progress.value(), int(round(1000 * fraction))))
        if message:
            self._job_message = message
            self.statusBar().showMessage(message)

    def _on_job_idle(self) -> None:
        """No job runs: the bar goes, and so does the last job's progress message (a result message the job
        showed since stays)."""
        self.progress.hide()
        self.cancel_button.hide()
        if getattr(self, "_job_message", None) and self.statusBar().currentMessage() == self._job_message:
            self.statusBar().clearMessage()
        self._job_message = None

    # ---- actions ---------------------------------------------------------------------------
    def show_error(self, title: str, message: str) -> None:
        QMessageBox.critical(self, title, message)

    def open_project(self, folder) -> bool:
        """Open a project folder; on error show the message and keep the current state."""
        if not self._maybe_save():
            return False
        if not (Path(folder) / PROJECT_FILE).exists() and Path(folder).is_dir():
            images = images_in_folder(folder)
            if images:  # a folder of photographs, not a project: say how to make one of them
                self.show_error("Cannot open project", f"{folder} is not a project (it has no {PROJECT_FILE}); it "
                                f"holds {len(images)} images: File > New project from folder makes a project of "
                                f"them")
                return False
        try:  # missing images: the file features offer to locate them, or open them marked missing
            project = self.file_features.load_for_open(Path(folder))
        except InputError as exc:
            self.show_error("Cannot open project", str(exc))
            return False
        except OSError as exc:
            self.show_error("Cannot open project", os_error_text(exc))
            return False
        if project is None:  # the user cancelled
            return False
        self.document.replace(project)
        self.statusBar().showMessage(f"Opened {folder}", 5000)
        if family_unknown(project):      # the family the images show, as File > New project found it
            start_family_evidence(self)
        return True

    def open_project_dialog(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Open project folder")
        if folder:
            self.open_project(folder)

    def save(self) -> bool:
        if self.project is None:
            return False
        if self.project.folder is None:
            return self.save_as_dialog()
        return self.save_to(None)

    def save_to(self, folder) -> bool:
        """Save (into ``folder``, default the project's own); on failure the project stays modified and a
        failed save in place offers to save into another folder instead."""
        try:
            self.document.save(folder)
        except (InputError, OSError) as exc:
            text = os_error_text(exc) if isinstance(exc, OSError) else str(exc)
            if folder is None:
                answer = QMessageBox.critical(
                    self, "Cannot save project", f"{text}\n\nYour changes are kept in the open project. "
                    "Save it into another folder instead?",
                    QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No)
                if answer == QMessageBox.StandardButton.Yes:
                    return self.save_as_dialog()
            else:
                self.show_error("Cannot save project", text)
            return False
        return True

    def save_as_dialog(self) -> bool:
        if self.project is None:
            return False
        folder = QFileDialog.getExistingDirectory(self, "Save project into folder")
        return self.save_to(folder) if folder else False

    def shortcut_rows(self) -> list[tuple[str, str]]:
        """(action text, shortcut) of every action of the window that has a shortcut, sorted by text."""
        rows = {}
        for action in self.findChildren(QAction):
            keys = [k.toString(QKeySequence.SequenceFormat.NativeText) for k in action.shortcuts() if not k.isEmpty()]
            if keys:
                rows[action.text().replace("&", "").rstrip(".")] = ", ".join(keys)
        return sorted(rows.items(), key=lambda r: r[0].lower())

    def show_shortcuts(self) -> None:
        """A dialog listing :meth:`shortcut_rows`."""
        from PySide6.QtWidgets import QDialog, QDialogButtonBox, QTableWidget, QTableWidgetItem

        rows = self.shortcut_rows()
        dialog = QDialog(self)
        dialog.setWindowTitle(f"{APP_NAME} keyboard shortcuts")
        table = QTableWidget(len(rows), 2, dialog)
        table.setObjectName("shortcuts")
        table.setHorizontalHeaderLabels(["Action", "Shortcut"])
        for r, (text, keys) in enumerate(rows):
            table.setItem(r, 0, QTableWidgetItem(text))
            table.setItem(r, 1, QTableWidgetItem(keys))
        table.resizeColumnsToContents()
        table.horizontalHeader().setStretchLastSection(True)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close, parent=dialog)
        buttons.rejected.connect(dialog.reject)
        layout = QVBoxLayout(dialog)
        layout.addWidget(table)
        layout.addWidget(buttons)
        dialog.resize(520, 520)
        self.shortcuts_dialog = dialog
        dialog.open()

    def show_about(self) -> None:
        QMessageBox.about(self, f"About {APP_NAME}",
                          f"<b>{APP_NAME} {__version__}</b><p>Autocalibration of very wide "
                          "(&ge; 180&deg;) fish-eye and catadioptric cameras from point "
                          "correspondences (Mičušík &amp; Pajdla, TPAMI 2006) and structure from "
                          "motion with points and lines (Bartoli &amp; Sturm).</p>")

    def _maybe_save(self) -> bool:
        """Offer to save unsaved changes; False if the user cancels."""
        if self.undo_stack.isClean() or self.project is None:
            return True
        answer = QMessageBox.question(
            self, APP_NAME, f"Save the changes to {self.project.name}?",
            QMessageBox.StandardButton.Save | QMessageBox.StandardButton.Discard
            | QMessageBox.StandardButton.Cancel)
        if answer == QMessageBox.StandardButton.Save:
            return self.save()
        return answer == QMessageBox.StandardButton.Discard

    def closeEvent(self, event) -> None:
        if not self._maybe_save():
            event.ignore()
            return
        self.jobs.shutdown()
        for hook in self._close_hooks:
            hook()
        self.document.project_replaced.disconnect(self._on_project_replaced)
        self.document.project_changed.disconnect(self._on_project_changed)
        self.document.saved.disconnect(self._on_saved)
        if self.scene_view is not None:
            self.scene_view.close()
        super().closeEvent(event)


def run_app(project: Project | None = None, show_3d: bool = True) -> int:
    """Create the application and the main window (on ``project`` if given) and run it."""
    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName(APP_NAME)
    app.setOrganizationName(APP_NAME)
    window = MainWindow(Document(project), show_3d=show_3d, layout="auto")
    fit_to_screen(window)
    window.show()
    return app.exec()


def fit_to_screen(window: QMainWindow, fraction: float = 0.94) -> None:
    """Give the window most of the available screen (the image, 3D and walkthrough panes all want room)."""
    screen = window.screen() or QApplication.primaryScreen()
    if screen is None:
        return
    area = screen.availableGeometry()
    width, height = int(area.width() * fraction), int(area.height() * fraction)
    window.resize(max(width, 1000), max(height, 700))
    window.move(area.x() + (area.width() - window.width()) // 2,
                area.y() + (area.height() - window.height()) // 2)
    if isinstance(window, MainWindow):
        window.share_docks()
