"""File > Export of the main window: PLY, OBJ, COLMAP model, calibration JSON, OpenCV fish-eye JSON,
3D screenshot; and the 3D pane's picked point in the status bar.

``install_export_actions(window)`` adds the submenu before Quit. Each item asks for a file (or a
folder for COLMAP) and calls :mod:`core.io.export`; an error goes to a message box, success to
the status bar. An export never overwrites one of the project's own files (project.json, its
side files, its images). The items are enabled only when the project has what they need. Two check
items: PLY and OBJ keep only the points the 3D view's filters show, and the OBJ holds the camera
frusta. The dialogs open in the folder of the last export (QSettings ``export/folder``).
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtGui import QAction
from PySide6.QtWidgets import QFileDialog, QMenu

from app.cli_io import check_not_input
from app.walkthrough import calibration_failure
from core.errors import InputError
from core.io import export
from core.io.export import project_files
from core.scene.project import Project

STATUS_MS = 8000
#: QSettings key of the folder of the last export
LAST_FOLDER_KEY = "export/folder"


class ExportActions:
    """The File > Export submenu of ``window`` (a :class:`app.main_window.MainWindow`)."""

    #: action key -> (menu text, file-dialog filter or None for a folder, default file name)
    ITEMS = {
        "ply": ("&PLY point cloud...", "PLY point cloud (*.ply)", "points.ply"),
        "obj": ("&OBJ points and lines...", "Wavefront OBJ (*.obj)", "scene.obj"),
        "colmap": ("&COLMAP model...", None, "colmap"),
        "calibration": ("Ca&libration JSON...", "JSON (*.json)", "calibration.json"),
        "opencv": ("Open&CV fish-eye JSON...", "JSON (*.json)", "opencv_fisheye.json"),
        "screenshot": ("3D &screenshot...", "PNG image (*.png)", "scene.png"),
    }

    def __init__(self, window) -> None:
        self.window = window
        self.document = window.document
        self.menu = QMenu("&Export", window)
        self.actions: dict[str, QAction] = {}
        for key, (text, _, _) in self.ITEMS.items():
            action = QAction(text, window)
            action.triggered.connect(lambda _=False, k=key: self.export_dialog(k))
            self.menu.addAction(action)
            self.actions[key] = action
        self.menu.insertSeparator(self.actions["calibration"])
        self.menu.insertSeparator(self.actions["screenshot"])
        self.menu.addSeparator()
        self.filtered_action = QAction("PLY, OBJ: only the points the 3D view shows", window)
        self.filtered_action.setCheckable(True)
        self.filtered_action.setToolTip("Apply the 3D view's render filters (track length, error, angle, "
                                        "distance) to the exported points")
        self.obj_cameras_action = QAction("OBJ: with the camera frusta", window)
        self.obj_cameras_action.setCheckable(True)
        self.obj_cameras_action.setChecked(True)
        self.menu.addAction(self.filtered_action)
        self.menu.addAction(self.obj_cameras_action)
        window.file_menu.insertMenu(window.quit_action, self.menu)
        window.file_menu.insertSeparator(window.quit_action)
        self.document.project_replaced.connect(self._on_replaced)
        self.document.project_changed.connect(self._on_changed)
        if window.scene_view is not None:
            window.scene_view.point_picked.connect(self._on_point_picked)
        if hasattr(window, "_close_hooks"):
            window._close_hooks.append(self.close)
        self._on_replaced(self.document.project)

    # ---- state ---------------------------------------------------------------------------------
    def _on_replaced(self, project) -> None:
        self.update_enabled()

    def _on_changed(self, project, what) -> None:
        self.update_enabled()

    def update_enabled(self) -> None:
        p = self.document.project
        has_rec = p is not None and p.reconstruction is not None
        has_cam = p is not None and p.calibration is not None
        self.actions["ply"].setEnabled(has_rec)
        self.actions["obj"].setEnabled(has_rec)
        self.actions["colmap"].setEnabled(has_rec and has_cam)
        self.actions["calibration"].setEnabled(has_cam)
        self.actions["opencv"].setEnabled(has_cam)
        self.actions["screenshot"].setEnabled(self.window.scene_view is not None)

    def _on_point_picked(self, track_id: int) -> None:
        project = self.document.project
        n = 0
        if project is not None:
            n = int((project.points.track_column == int(track_id)).sum())
        self.window.statusBar().showMessage(f"3D point of track {track_id} ({n} observations)",
                                            STATUS_MS)

    def close(self) -> None:
        self.document.project_replaced.disconnect(self._on_replaced)
        self.document.project_changed.disconnect(self._on_changed)

    # ---- exporting -----------------------------------------------------------------------------
    def _default_path(self, key: str) -> str:
        """The last export's folder (else the project's parent folder) and a file name after the project."""
        project = self.document.project
        name = self.ITEMS[key][2]
        if project is not None:
            name = f"{project.name}_{name}"
        last = self.window.settings.value(LAST_FOLDER_KEY, "", type=str) if hasattr(self.window, "settings") else ""
        if last and Path(last).is_dir():
            return str(Path(last) / name)
        if project is not None and project.folder is not None:
            return str(Path(project.folder).parent / name)
        return name

    def export_dialog(self, key: str) -> bool:
        """Ask for the output (a file, or a folder for COLMAP), then :meth:`export_to`."""
        text, file_filter, _ = self.ITEMS[key]
        caption = "Export " + text.replace("&", "").rstrip(".")
        if file_filter is None:
            target = QFileDialog.getExistingDirectory(self.window, caption, self._default_path(key))
        else:
            target, _ = QFileDialog.getSaveFileName(self.window, caption, self._default_path(key),
                                                    file_filter)
        if not target:
            return False
        return self.export_to(key, target)

    def export_to(self, key: str, target) -> bool:
        """Export ``key`` (one of :attr:`ITEMS`) to ``target``; errors go to a message box."""
        target = Path(target)
        project = self.document.project
        try:
            if key == "screenshot":
                if self.window.scene_view is None:
                    raise InputError("there is no 3D pane to take a screenshot of")
                check_not_input(target, project_files(project) if project is not None else [])
                written = self.window.scene_view.save_screenshot(target)
                message = f"Saved the 3D view to {written}"
            else:
                if project is None:
                    raise InputError("there is no project to export")
                own = project_files(project)
                targets = ([target / n for n in export.COLMAP_FILES] if key == "colmap"
                           else [target])
                for t in targets:
                    check_not_input(t, own)
                summary = self._write(key, project, target, self.point_filter())
                counts = ", ".join(f"{n} {what}" for n, what in (
                    (summary.points, "points"), (summary.cameras, "cameras"),
                    (summary.lines, "line segments")) if n)
                message = f"Exported {target}" + (f" ({counts})" if counts else "")
                failure = calibration_failure(project)
                if failure is not None:       # the files look like a result: say they are of no calibration
                    message += f"; not a calibration (the walkthrough's {failure})"
        except (InputError, OSError, ValueError) as exc:
            self.window.show_error("Export failed", str(exc))
            return False
        if hasattr(self.window, "settings"):
            self.window.settings.setValue(LAST_FOLDER_KEY, str(target.parent))
        self.window.statusBar().showMessage(message, STATUS_MS)
        return True

    def point_filter(self) -> export.PointFilter | None:
        """The 3D view's filters when the export is asked to follow them, else None (every point)."""
        scene = self.window.scene_view
        if not self.filtered_action.isChecked() or scene is None:
            return None
        return scene.point_filter

    def _write(self, key: str, project: Project, target: Path,
               point_filter: export.PointFilter | None) -> export.ExportSummary:
        if key == "ply":
            return export.write_ply(project, target, point_filter=point_filter)
        if key == "obj":
            return export.write_obj(project, target, cameras=self.obj_cameras_action.isChecked(),
                                    point_filter=point_filter)
        writers = {"colmap": export.write_colmap, "calibration": export.write_calibration_json,
                   "opencv": export.write_opencv_fisheye_json}
        return writers[key](project, target)


def install_export_actions(window) -> ExportActions:
    window.export_actions = ExportActions(window)
    return window.export_actions
