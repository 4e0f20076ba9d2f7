"""Project file features of the main window: New project (from images, a folder, or a video), Recent
projects, Sample projects, Import matches, autosave, and opening a project whose images are missing.

New project of a camera rig asks what camera took the images (:data:`RIG_CHOICES`): a single lens, or the
frames of a camera rig (side by side, dual fisheye, one file per lens with a pattern); a rig is recorded
in the project (:func:`core.pipeline.rig.rig_project.rig_of_layout`) and "Calibrate the camera rig" runs
:func:`core.pipeline.rig.rig_project.calibrate_project_rig` (the function of ``omnisfm reconstruct --rig``) as a
background job with progress and Cancel; its result is one undoable edit.

``install_file_actions(window)`` adds them to the File menu. Recent projects and the autosave
interval are per-user preferences in the window's QSettings (keys ``recent_projects``,
``autosave/interval_s``), never in the project. While the project is modified, a timer writes a
recovery copy to ``<project>/.autosave/`` (:mod:`app.recovery`); opening a project whose recovery
copy is newer than its project.json offers to restore it (as one undoable step).

Opening a project whose image files are gone (moved, deleted) offers to locate them (they are copied
into the project at their recorded paths: project.json keeps relative paths inside the folder) or to open
it with them marked missing ("(missing)" under the thumbnail and a note in the status bar).
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QTimer
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QFileDialog, QInputDialog, QLabel, QMenu, QMessageBox

from app import recovery
from app.cli_io import files_under, remove_new_files
from app.commands_undo import push_edit
from app.family_default import start_family_evidence
from app.image_names import image_name, pair_name
from core.errors import InputError
from core.io.atomic import os_error_text
from core.io.images import read_image
from core.scene.project import Project
from core.io.project import IMAGE_SUFFIXES, PROJECT_FILE, ProjectError, _natural_key, images_in_folder, import_images, load_project, missing_images, new_project, relocate_images, save_project

RECENT_KEY = "recent_projects"
RECENT_MAX = 10
AUTOSAVE_KEY = "autosave/interval_s"
AUTOSAVE_DEFAULT_S = 60
#: New project's question "what camera took the images": menu text -> rig layout (None: a single lens)
RIG_CHOICES = {"Single lens": None,
               "Side by side: a stereo module, both lenses in the halves of one frame": "side-by-side",
               "Dual fisheye: a 360-degree camera, two circles in a 2:1 frame": "dual-fisheye",
               "One file per lens: a rig writing a file per lens and frame": "files"}
#: the default pattern offered for one file per lens ({sensor}: the lens's name; *: the frame)
DEFAULT_RIG_PATTERN = "cam{sensor}_*"


def screen_images(image_paths) -> tuple[list, list[str]]:
    """The files of a folder a new project can take, and why each other was left out (not a readable image:
    :func:`core.io.images.read_image`'s message). Returns (usable paths in their order, one sentence per file
    left out)."""
    usable, left_out = [], []
    for path in image_paths:
        try:
            read_image(path)
        except InputError as exc:
            left_out.append(str(exc))
            continue
        usable.append(path)
    return usable, left_out


def size_note(project: Project) -> str | None:
    """A sentence when the project's images are not all of one size (a project is meant for one camera: images
    of another size are often of another camera), naming the first odd image; None when they are."""
    sizes = [tuple(im.size) for im in project.images]
    common = max(set(sizes), key=lambda wh: (sizes.count(wh), -sizes.index(wh)))
    odd = [k for k, wh in enumerate(sizes) if wh != common]
    if not odd:
        return None
    w, h = sizes[odd[0]]
    more = f" and {len(odd) - 1} more" if len(odd) > 1 else ""
    return (f"images of {len(set(sizes))} sizes: {image_name(project, odd[0])} is {w} x {h} px{more}, "
            f"the other {sizes.count(common)} {common[0]} x {common[1]} px (a project is meant for one camera)")


def create_project(folder, image_paths, rig_layout: str | None = None, rig_pattern: str | None = None) -> Project:
    """Copy the images into ``folder/images`` and save a new project there; returns it. With ``rig_layout``
    (:data:`core.scene.rig.RIG_LAYOUTS`; "files" with ``rig_pattern``) the images are a rig's frames
    (:func:`core.pipeline.rig.rig_project.rig_of_layout`).

    Every image is read first (strictly: a file that is no image or a truncated JPEG is refused naming
    it), so a refused or failed creation (full disk) leaves the folder as it was."""
    folder = Path(folder)
    if (folder / PROJECT_FILE).exists():
        raise ProjectError(f"{folder} already holds a project; open it or choose another folder")
    if not image_paths:
        raise ProjectError("a new project needs at least one image")
    for path in image_paths:
        read_image(path)
    before = files_under(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        copied = import_images(folder, image_paths)
        project = new_project(folder, copied)
        if rig_layout is not None:
            from core.pipeline.rig.rig_project import rig_of_layout

            project = rig_of_layout(project, rig_layout, rig_pattern)
        return save_project(project)
    except (InputError, OSError):
        remove_new_files(folder, before)
        raise


def create_video_project(video, folder, options, reporter) -> Project:
    """The keyframes of ``video`` written into ``folder`` as images
    (:func:`core.pipeline.keyframes.video_keyframes_to_folder` with ``options``) and saved as a new project
    there; returns it. A job of the job runner (``reporter``: progress and cancel); a failure or a cancel
    leaves the folder as it was."""
    from core.pipeline.keyframes import video_keyframes_to_folder

    folder = Path(folder)
    before = files_under(folder)
    paths, _selection = video_keyframes_to_folder(video, folder, options, reporter=reporter)
    try:
        return save_project(new_project(folder, paths))
    except (InputError, OSError):
        remove_new_files(folder, before)
        raise


class NewFolderDialog(QFileDialog):
    """A folder chooser that also accepts the path of a folder that does not exist yet: it makes it (with its
    missing parents) instead of Qt's "Directory not found"."""

    def __init__(self, parent, caption: str) -> None:
        super().__init__(parent, caption)
        self.setObjectName("new_project_folder")
        self.setFileMode(QFileDialog.FileMode.Directory)
        self.setOption(QFileDialog.Option.ShowDirsOnly, True)
        self.setOption(QFileDialog.Option.DontUseNativeDialog, True)  # a native dialog would not call accept()

    def accept(self) -> None:
        chosen = self.selectedFiles()
        if chosen and not Path(chosen[0]).exists():
            try:
                Path(chosen[0]).mkdir(parents=True)
            except OSError as exc:
                QMessageBox.warning(self, "Cannot create the folder", f"{chosen[0]}: {exc}")
                return
        super().accept()


class FileFeatures:
    def __init__(self, window) -> None:
        self.window = window
        self.settings = window.settings
        self.document = window.document
        menu = window.file_menu
        first = window.open_action
        self.new_action = self._action("&New project...", self.new_project_dialog, QKeySequence.StandardKey.New,
                                       "Create a project from image files (they are copied into it)")
        self.new_folder_action = self._action("New project from &folder...", self.new_project_from_folder_dialog,
                                              None, "Create a project from every image in a folder")
        self.new_video_action = self._action("New project from &video...", self.new_project_from_video_dialog,
                                             None, "Create a project from the keyframes of a video (sharp frames "
                                                   "with parallax; written into the project as images)")
        menu.insertAction(first, self.new_action)
        menu.insertAction(first, self.new_folder_action)
        menu.insertAction(first, self.new_video_action)
        self.new_rig_action = self._action("New project of a camera &rig...", self.new_rig_project_dialog, None,
                                           "Create a project of a camera's frames, choosing the camera: single lens, "
                                           "side by side, dual fisheye, one file per lens")
        menu.insertAction(first, self.new_rig_action)
        self.rig_action = self._action("Calibrate the camera &rig", self.calibrate_rig_dialog, None,
                                       "Autocalibrate the project's camera rig from its frames: its lenses and the "
                                       "transforms between them (a background job)")
        menu.insertAction(first, self.rig_action)
        self.import_matches_action = self._action(
            "&Import matches...", self.import_matches_dialog, None,
            "Add tentative matches from a MATCHES.json file to the current image pair (undoable)")
        menu.insertAction(window.quit_action, self.import_matches_action)
        window.open_action.setToolTip("Open a project folder (Ctrl+O)")
        window.save_action.setToolTip("Save the project (Ctrl+S)")
        window.save_as_action.setToolTip("Save the project into another folder (Ctrl+Shift+S)")
        after = window.quit_action
        self.recent_menu = QMenu("&Recent projects", window)
        self.recent_menu.aboutToShow.connect(self._fill_recent)
        self.samples_menu = QMenu("Sample &projects", window)
        self.samples_menu.aboutToShow.connect(self._fill_samples)
        menu.insertMenu(after, self.recent_menu).setToolTip("Reopen a project you worked on")
        menu.insertMenu(after, self.samples_menu).setToolTip("Open a sample project shipped with OmniSfM")
        menu.insertSeparator(after)
        window.quit_action.setToolTip("Quit OmniSfM (asks about unsaved changes)")
        self._fill_recent()
        self._fill_samples()

        self.missing_label = QLabel()
        self.missing_label.setObjectName("missing_images")
        self.missing_label.hide()
        window.statusBar().addPermanentWidget(self.missing_label)

        self.timer = QTimer(window)
        self.timer.setInterval(1000 * self.autosave_interval_s())
        self.timer.timeout.connect(self.autosave)
        self.timer.start()
        self._folder = None
        self.document.project_replaced.connect(self._on_replaced)
        self.document.saved.connect(self._on_saved)
        window._close_hooks.append(self.close)
        self._on_replaced(self.document.project)

    def _action(self, text, slot, shortcut, tip) -> QAction:
        action = QAction(text, self.window)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        action.setToolTip(tip)
        action.setStatusTip(tip)
        action.triggered.connect(slot)
        return action

    # ---- new projects ----------------------------------------------------------------------------
    def new_project(self, folder, image_paths, rig_layout: str | None = None, rig_pattern: str | None = None) -> bool:
        if not self.window._maybe_save():
            return False
        try:
            project = create_project(folder, image_paths, rig_layout, rig_pattern)
        except InputError as exc:
            self.window.show_error("Cannot create the project", str(exc))
            return False
        except OSError as exc:   # (not the raw "[Errno 30] ..." text)
            self.window.show_error("Cannot create the project", os_error_text(exc))
            return False
        self.document.replace(project)
        note = size_note(project) if project.rig is None else None   # (a rig's lenses, one file each, may differ)
        self.window.statusBar().showMessage(f"Created {project.folder}" + (
            f" with a {rig_layout} rig of {len(project.rig.sensors)} lenses ({len(project.rig_frames)} frames): "
            f"File > Calibrate the camera rig" if project.rig is not None else "") + (f"; note: {note}" if note
                                                                                     else ""), 15000)
        if project.rig is None:
            start_family_evidence(self.window, note)  # the walkthrough starts on the family the images show
        return True

    def ask_rig_choice(self) -> tuple[str | None, str | None] | None:
        """Ask what camera took the images (:data:`RIG_CHOICES`) and, for one file per lens, the pattern:
        (layout or None, pattern or None), or None if cancelled."""
        item, ok = QInputDialog.getItem(self.window, "Camera of the new project", "The images are:",
                                        list(RIG_CHOICES), 0, False)
        if not ok:
            return None
        layout = RIG_CHOICES[item]
        if layout != "files":
            return layout, None
        pattern, ok = QInputDialog.getText(self.window, "Files of the lenses",
                                           "File name pattern ({sensor}: the lens's name, *: the frame):",
                                           text=DEFAULT_RIG_PATTERN)
        return (layout, pattern) if ok and pattern else None

    def _has_rig(self) -> bool:
        project = self.document.project
        if project is None or project.rig is None or project.folder is None:
            self.window.show_error("No camera rig", "The project has no camera rig: choose one in File > New "
                                                    "project of a camera rig (side by side, dual fisheye, one file "
                                                    "per lens)")
            return False
        return True

    def calibrate_rig_dialog(self):
        """Ask the distance between the lenses (0: the rig up to scale), then :meth:`calibrate_rig`."""
        if not self._has_rig():
            return None
        baseline, ok = QInputDialog.getDouble(
            self.window, "Calibrate the camera rig", "Distance between the lenses' centres in metres\n(the rig's "
            "scale; 0: up to scale, as omnisfm reconstruct --rig without --baseline-m):", 0.0, 0.0, 100.0, 4)
        return self.calibrate_rig(baseline if baseline > 0 else None) if ok else None

    def calibrate_rig(self, baseline_m: float | None = None):
        """Start the rig calibration job of the project (progress, Cancel) with the command line's options
        (:func:`core.pipeline.rig.rig_project.image_rig_options` of the project's camera type; ``baseline_m`` the
        distance between lens 0 and lens 1, None: up to scale); its result replaces the rig and the reconstruction
        as one undoable edit. Returns the job, or None when the project has no rig."""
        from core.pipeline.rig.rig_project import calibrate_project_rig, image_rig_options
        from core.pipeline.two_view.hierarchy import CAMERA_CHOICES

        if not self._has_rig():
            return None
        project = self.document.project
        camera = project.camera_type if project.camera_type in CAMERA_CHOICES else "auto"
        options = image_rig_options(camera, baseline=baseline_m)

        def done(run) -> None:
            if self.document.project is None:
                return
            push_edit(self.window.undo_stack, self.document, run.project, "all", "Calibrate the camera rig")
            cal = run.calibration
            self.window.statusBar().showMessage(
                f"Rig calibrated: {len(cal.sensors)} lenses, {cal.n_frames} frames, RMS "
                f"{cal.rms_reprojection_px:.3f} px, verdict {cal.verdict.status}", 10000)

        return self.window.jobs.start(calibrate_project_rig, project, project.rig.layout, None, options,
                                      name="Calibrate the camera rig", on_result=done)

    def new_project_dialog(self) -> bool:
        """Ask for the images (taken in natural name order: 6 before 13) and the project's folder."""
        pattern = " ".join(f"*{s}" for s in IMAGE_SUFFIXES)
        files, _ = QFileDialog.getOpenFileNames(self.window, "Images of the new project", "",
                                                f"Images ({pattern})")
        if not files:
            return False
        folder = self.ask_project_folder()
        return self.new_project(folder, sorted(files, key=lambda f: _natural_key(Path(f)))) if folder else False

    def new_rig_project_dialog(self) -> bool:
        """Ask what camera took the images (:meth:`ask_rig_choice`), then the images and the project's folder."""
        choice = self.ask_rig_choice()
        if choice is None:
            return False
        pattern = " ".join(f"*{s}" for s in IMAGE_SUFFIXES)
        files, _ = QFileDialog.getOpenFileNames(self.window, "Frames of the camera rig", "", f"Images ({pattern})")
        if not files:
            return False
        folder = self.ask_project_folder()
        return self.new_project(folder, sorted(files, key=lambda f: _natural_key(Path(f))), *choice) if folder \
            else False

    def ask_project_folder(self) -> str:
        """The folder of a new project: an existing (empty) one, or a typed path that does not exist yet
        (:class:`NewFolderDialog` creates it). "" if cancelled."""
        dialog = NewFolderDialog(self.window, "Folder of the new project (empty, or type a new one)")
        if not dialog.exec() or not dialog.selectedFiles():
            return ""
        return dialog.selectedFiles()[0]

    def new_project_from_folder_dialog(self) -> bool:
        source = QFileDialog.getExistingDirectory(self.window, "Folder with the images")
        if not source:
            return False
        images = images_in_folder(source)
        if not images:
            self.window.show_error("Cannot create the project", f"{source}: no images found")
            return False
        images, left_out = screen_images(images)
        if not images:
            self.window.show_error("Cannot create the project", f"{source}: no readable images:\n"
                                   + "\n".join(left_out[:10]))
            return False
        if left_out:  # the rest is usable: say what is left out rather than refuse the folder
            more = f"\n(and {len(left_out) - 10} more)" if len(left_out) > 10 else ""
            answer = QMessageBox.warning(
                self.window, "Some files are left out",
                f"{len(left_out)} of the folder's files are left out of the new project:\n"
                + "\n".join(left_out[:10]) + more + f"\n\nCreate the project with the other {len(images)} images?",
                QMessageBox.StandardButton.Ok | QMessageBox.StandardButton.Cancel)
            if answer != QMessageBox.StandardButton.Ok:
                return False
        folder = self.ask_project_folder()
        return self.new_project(folder, images) if folder else False

    def new_project_from_video_dialog(self) -> bool:
        """Ask for the video, the folder and the choice of frames (:class:`app.video_dialog.VideoProjectDialog`),
        then choose and write the frames as a background job (progress, Cancel); the project opens when done."""
        from app.video_dialog import VideoProjectDialog

        if not self.window._maybe_save():
            return False
        dialog = VideoProjectDialog(self.window)
        if not dialog.exec():
            return False
        try:
            video, folder, options = dialog.choice()
        except InputError as exc:
            self.window.show_error("Cannot create the project", str(exc))
            return False
        self.start_video_project(video, folder, options)
        return True

    def start_video_project(self, video, folder, options):
        """Start the job that makes a project of ``video``'s frames in ``folder``; returns the job."""
        def opened(project) -> None:
            self.document.replace(project)
            self.window.statusBar().showMessage(
                f"Created {project.folder} from {len(project.images)} frames of {Path(video).name}", 8000)

        return self.window.jobs.start(create_video_project, Path(video), Path(folder), options,
                                      name=f"Frames of {Path(video).name}", on_result=opened)

    # ---- opening: missing images ---------------------------------------------------------------------
    def load_for_open(self, folder) -> Project | None:
        """Load ``folder`` for the window; if image files are missing ask whether to locate them (Yes: pick
        the folder they are in now), open them marked missing (No), or not open (Cancel: None)."""
        project = load_project(folder, allow_missing_images=True)
        missing = missing_images(project)
        if not missing:
            return project
        names = [project.images[i].path for i in missing]
        listed = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        answer = QMessageBox.question(
            self.window, "Images missing",
            f"{len(missing)} of the {len(project.images)} images of {project.folder} are missing: {listed}.\n\n"
            "Yes: locate them (choose the folder they are in now; they are copied into the project).\n"
            "No: open the project with them marked missing.\nCancel: do not open it.",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No | QMessageBox.StandardButton.Cancel)
        if answer == QMessageBox.StandardButton.Cancel:
            return None
        if answer == QMessageBox.StandardButton.Yes:
            search = QFileDialog.getExistingDirectory(self.window, f"Folder with the missing images of {project.name}")
            if search:
                found, problems = relocate_images(project, search)
                if problems:
                    QMessageBox.warning(self.window, "Some images were not found",
                                        f"Found {len(found)} of {len(missing)} missing images in {search}.\n"
                                        + "\n".join(problems[:10]))
                project = load_project(folder, allow_missing_images=True)
        return project

    def _mark_missing(self, project) -> None:
        missing = [] if project is None or project.folder is None else missing_images(project)
        thumbs = self.window.thumbnails
        for i in missing:
            item = thumbs.item(i)
            if item is not None:
                item.setText(f"{image_name(project, i)} (missing)")
                item.setToolTip(f"{project.images[i].path}: image file not found in {project.folder}")
        if missing:
            names = ", ".join(project.images[i].path for i in missing[:3]) + (" ..." if len(missing) > 3 else "")
            self.missing_label.setText(f"{len(missing)} image(s) missing: {names}")
            self.missing_label.setToolTip("Reopen the project to locate them (File > Open project...)")
        self.missing_label.setVisible(bool(missing))

    # ---- importing matches -------------------------------------------------------------------------
    def current_pair(self) -> tuple[int, int]:
        editing = getattr(self.window, "editing", None)
        pair = getattr(getattr(editing, "pair_view", None), "pair", None)
        return tuple(pair) if pair is not None else (0, 1)

    def import_matches(self, path) -> bool:
        """Add the matches of a MATCHES.json file to the current pair as one undoable edit; a bad file
        (NaN, malformed, other image size) goes to a message box naming it and changes nothing."""
        from app import edits
        from app.commands.autocalibrate import read_matches_file
        from core.scene.tracks import TrackError

        project = self.document.project
        try:
            if project is None or len(project.images) < 2:
                raise InputError("importing matches needs a project with two images")
            i, j = self.current_pair()
            matches, _, size, _, _ = read_matches_file(Path(path))
            for k in (i, j):
                if tuple(project.images[k].size) != size:
                    w, h = project.images[k].size
                    raise InputError(f"matches file {path}: image_size is {size[0]} x {size[1]}, but image "
                                     f"{k} ({project.images[k].path}) is {w} x {h}")
            new, ids = edits.add_matches(project, i, j, matches)
        except (InputError, TrackError) as exc:
            self.window.show_error("Cannot import the matches", str(exc))
            return False
        push_edit(self.window.undo_stack, self.document, new, "points",
                  f"Import {len(ids)} matches from {Path(path).name}")
        self.window.statusBar().showMessage(f"Imported {len(ids)} matches from {path} into {pair_name(project, i, j)}", 8000)
        return True

    def import_matches_dialog(self) -> bool:
        path, _ = QFileDialog.getOpenFileName(self.window, "Import matches", "", "MATCHES.json (*.json)")
        return self.import_matches(path) if path else False

    # ---- recent and sample projects ------------------------------------------------------------------
    def recent_projects(self) -> list[str]:
        value = self.settings.value(RECENT_KEY, [])
        if isinstance(value, str):
            value = [value]
        return [str(v) for v in (value or [])]

    def remember(self, folder) -> None:
        folder = str(Path(folder).resolve())
        recent = [folder] + [f for f in self.recent_projects() if f != folder]
        self.settings.setValue(RECENT_KEY, recent[:RECENT_MAX])
        self.settings.sync()

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        recent = [f for f in self.recent_projects() if (Path(f) / PROJECT_FILE).is_file()]
        for folder in recent:
            act = self.recent_menu.addAction(Path(folder).name)
            act.setToolTip(folder)
            act.setData(folder)
            act.triggered.connect(lambda checked=False, f=folder: self.window.open_project(f))
        if not recent:
            self.recent_menu.addAction("(none)").setEnabled(False)
        else:
            self.recent_menu.addSeparator()
            clear = self.recent_menu.addAction("Clear the list")
            clear.triggered.connect(lambda: self.settings.setValue(RECENT_KEY, []))

    def _fill_samples(self) -> None:
        from app.main_window import sample_projects

        self.samples_menu.clear()
        samples = sample_projects(self.window.samples_dir)
        for folder in samples:
            act = self.samples_menu.addAction(folder.name)
            act.setToolTip(str(folder))
            act.triggered.connect(lambda checked=False, f=folder: self.window.open_project(f))
        if not samples:
            self.samples_menu.addAction("(none found)").setEnabled(False)

    # ---- autosave -------------------------------------------------------------------------------------
    def autosave_interval_s(self) -> int:
        try:
            value = int(self.settings.value(AUTOSAVE_KEY, AUTOSAVE_DEFAULT_S))
        except (TypeError, ValueError):
            value = AUTOSAVE_DEFAULT_S
        return max(1, value)

    def autosave(self) -> bool:
        """Write the recovery copy if the project is modified; True if written."""
        project = self.document.project
        if project is None or project.folder is None or self.window.undo_stack.isClean():
            return False
        try:
            recovery.write_recovery(project)
        except (InputError, OSError) as exc:
            self.window.statusBar().showMessage(f"Autosave failed: {exc}", 8000)
            return False
        return True

    def _on_replaced(self, project) -> None:
        if self._folder is not None and (project is None or project.folder != self._folder):
            recovery.remove_recovery(self._folder)  # the user saved or discarded those changes
        self._folder = None if project is None else project.folder
        self._mark_missing(project)
        self.import_matches_action.setEnabled(project is not None and len(project.images) >= 2)
        if project is None or project.folder is None:
            return
        self.remember(project.folder)
        if recovery.recovery_is_newer(project.folder):
            self._offer_restore(project)

    def _offer_restore(self, project) -> None:
        answer = QMessageBox.question(
            self.window, "Restore unsaved changes?",
            f"{project.name} has autosaved changes newer than the saved project. Restore them?",
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No)
        if answer != QMessageBox.StandardButton.Yes:
            recovery.remove_recovery(project.folder)
            return
        try:
            restored = recovery.load_recovery(project.folder)
        except InputError as exc:
            self.window.show_error("Cannot restore the autosaved changes", str(exc))
            return
        push_edit(self.window.undo_stack, self.document, restored, "all", "Restore autosaved changes")

    def _on_saved(self, project) -> None:
        if self._folder is not None and self._folder != project.folder:
            recovery.remove_recovery(self._folder)  # saved as another project
        if project.folder is not None:
            recovery.remove_recovery(project.folder)
            self.remember(project.folder)
        self._folder = project.folder

    def close(self) -> None:
        self.timer.stop()
        if self._folder is not None:
            recovery.remove_recovery(self._folder)
        self.document.project_replaced.disconnect(self._on_replaced)
        self.document.saved.disconnect(self._on_saved)


def install_file_actions(window) -> FileFeatures:
    window.file_features = FileFeatures(window)
    return window.file_features
