"""The main window's "View" tab: the current image through the project's calibration, in a virtual camera.

``install_view_tab(window)`` adds a :class:`widgets.virtual_view.VirtualViewTab` to the window's tabs and
drives it: each view it asks for is rendered by ``core.remap`` (``app/commands/undistort.py``'s
:func:`undistort_image`, tables kept in a :class:`core.remap.TablesCache`) on a :class:`JobRunner` of its own, so
that looking around never cancels the window's jobs (a calibration step, an export). One render runs at a time:
requests made meanwhile are merged into the latest, rendered when it ends. The exports (:mod:`app.view_export`)
run on the window's runner, with its progress bar and Cancel; their errors go to a message box.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtWidgets import QFileDialog

from app.commands.undistort import undistort_image
from app.job_runner import JobRunner
from app.image_names import image_name
from app.walkthrough import calibration_failure
from app.view_export import check_images_folder, check_view_target, export_images, export_maps, export_view
from core.errors import InputError
from core.io.images import read_image
from core.remap import TablesCache
from widgets.virtual_view import VirtualViewTab

STATUS_MS = 8000
#: memory of the tab's tables cache (a 2048 x 1024 panorama's tables take 27 MB)
CACHE_BYTES = 256 * 1024 * 1024
NO_CALIBRATION = ("<p><b>This project has no calibration yet.</b></p><p>Calibrate the camera first: run the "
                  "steps of the Calibration walkthrough (its <i>Run all</i> button), or <tt>omnisfm reconstruct "
                  "PROJECT_DIR</tt> on the command line and open the project again.</p><p>Then this tab shows "
                  "the images through the calibration as a perspective view, a panorama or a cube map.</p>")
NO_PROJECT = "<p>Open a project to look through its calibration.</p>"
NO_IMAGES = "<p>The project has no images to view.</p>"


def render_view(camera, view, path, interpolation, decoded, reporter=None):
    """The view (H_out, W_out, 3) uint8 BGR of the image ``path`` and its mask (H_out, W_out) bool; ``decoded``
    is (path, pixels) of the image decoded before, or None. Returns (view, image, mask, (path, pixels))."""
    pixels = decoded[1] if decoded is not None and decoded[0] == path else read_image(path)
    out, tables = undistort_image(path, camera, view, interpolation=interpolation, cache=VIEW_TABLES,
                                  image=pixels)
    return view, out, tables.mask, (path, pixels)


#: the tables of the views the tab shows
VIEW_TABLES = TablesCache(CACHE_BYTES)


class ViewTabFeatures:
    """Connects the View tab of ``window`` (a :class:`app.main_window.MainWindow`) to its document."""

    def __init__(self, window) -> None:
        self.window = window
        self.document = window.document
        self.tab = VirtualViewTab()
        tabs = window.editing.tabs
        tabs.addTab(self.tab, "View")
        tabs.setTabToolTip(tabs.indexOf(self.tab), "The image through the calibration: a perspective view to look "
                                                   "around in, a panorama or a cube map, and their export")
        self.renders = JobRunner(self.tab)
        self._decoded = None
        self._pending: bool | None = None      # a request that came while a render ran (its preview flag)
        self._camera = None
        self.rendered_view = None               # the view of the image shown last
        self.tab.view_requested.connect(self.request)
        self.tab.export_requested.connect(self.export_dialog)
        self.tab.calibrate_requested.connect(self.show_walkthrough)
        self.renders.failed.connect(self._on_render_failed)
        self.renders.idle.connect(self._render_pending)
        tabs.currentChanged.connect(lambda _i: self.request(False))
        window.thumbnails.currentRowChanged.connect(lambda _row: self.request(False))
        self.document.project_replaced.connect(self._on_replaced)
        self.document.project_changed.connect(self._on_changed)
        window._close_hooks.append(self.close)
        self._on_replaced(self.document.project)

    # ---- state ---------------------------------------------------------------------------------------
    def _on_replaced(self, project) -> None:
        self._decoded = None
        self._update_page()

    def _on_changed(self, project, what) -> None:
        if project.calibration is not self._camera or what in ("images", "all"):
            self._update_page()

    def _update_page(self) -> None:
        p = self.document.project
        self._camera = None if p is None else p.calibration
        if p is None:
            self.tab.set_calibrated(False, NO_PROJECT)
        elif p.calibration is None:
            self.tab.set_calibrated(False, NO_CALIBRATION)
        elif not p.images:
            self.tab.set_calibrated(False, NO_IMAGES)
        else:
            self.tab.set_calibrated(True, "")
            self.request(False)
        self.tab.calibrate_button.setVisible(p is not None and p.calibration is None
                                             and getattr(self.window, "walkthrough", None) is not None)

    def current_image(self) -> int | None:
        p = self.document.project
        if p is None or not p.images:
            return None
        row = self.window.thumbnails.currentRow()
        return row if 0 <= row < len(p.images) else 0

    def show_walkthrough(self) -> None:
        walkthrough = getattr(self.window, "walkthrough", None)
        if walkthrough is not None:
            walkthrough.dock.show()
            walkthrough.dock.raise_()

    # ---- rendering -----------------------------------------------------------------------------------
    def request(self, preview: bool = False) -> None:
        """Render the tab's view of the current image (``preview``: at the preview size), when the tab shows."""
        p = self.document.project
        if p is None or p.calibration is None or self.current_image() is None \
                or self.window.editing.tabs.currentWidget() is not self.tab:
            return
        if self.renders.busy:
            self._pending = preview if self._pending is None else (self._pending and preview)
            return
        try:
            view = self.tab.view(preview)
        except InputError as exc:
            self.tab.show_status(str(exc))
            return
        i = self.current_image()
        path = p.image_path(i)
        name = image_name(p, i)
        self.tab.show_status(f"rendering the {'preview' if preview else 'view'} of {name}...")
        self.renders.start(render_view, p.calibration, view, path, self.tab.interpolation, self._decoded,
                           name="View tab", on_result=lambda result: self._on_rendered(result, preview, name))

    @property
    def settled(self) -> bool:
        """No render runs and none waits: the shown view is the last one asked for."""
        return not self.renders.busy and self._pending is None

    def _render_pending(self) -> None:
        if self._pending is not None:
            preview, self._pending = self._pending, None
            self.request(preview)

    def _on_rendered(self, result, preview: bool, name: str) -> None:
        view, out, mask, self._decoded = result
        self.rendered_view = view
        W, H = view.output_size
        angles = f"yaw {view.yaw_deg:.1f}°, pitch {view.pitch_deg:.1f}°, roll {view.roll_deg:.1f}°"
        if view.kind == "perspective":
            angles = f"field of view {view.fov_deg:.1f}°, " + angles
        seen = mask.sum() / (6 * view.face_size ** 2) if view.kind == "cubemap" else mask.mean()   # cross: 6 faces
        text = (f"{name}: {view.kind} {W} × {H}{' (preview)' if preview else ''}, {angles}; "
                f"{100.0 * seen:.0f} % of the view seen by the camera"
                + (" (the rest is chequered)" if not mask.all() else ""))
        failure = calibration_failure(self.document.project)
        if failure is not None:          # the view looks like a result: say it is through no calibration
            text = (f"Not a calibration (the walkthrough's {failure}): this view shows the last row's model "
                    f"anyway. " + text)
        self.tab.show_rendered(out, mask, text)

    def _on_render_failed(self, message: str) -> None:
        self.tab.canvas.set_image(None)
        self.tab.show_status(f"Cannot show the view: {message}")

    # ---- exports -------------------------------------------------------------------------------------
    def _start_export(self, fn, *args, name: str, done: str, **kwargs) -> bool:
        jobs = self.window.jobs
        if jobs.busy:
            self.window.show_error("Export", f"{jobs.current.name} is running: wait for it or cancel it first")
            return False
        jobs.start(fn, *args, name=name,
                   on_result=lambda result: self.window.statusBar().showMessage(done, STATUS_MS), **kwargs)
        return True

    def export_dialog(self, what: str) -> bool:
        """Ask for the file or folder of export ``what`` ("view", "images", "maps"), then :meth:`export_to`."""
        p = self.document.project
        if p is None or p.calibration is None or self.current_image() is None:
            return False
        view = self.tab.view(False)
        start = str(Path(p.folder).parent if p.folder is not None else Path.home())
        stem = Path(p.images[self.current_image()].path).stem
        if what == "images":
            target = QFileDialog.getExistingDirectory(self.window, "Export the views of all images into", start)
        elif what == "maps":
            target, _ = QFileDialog.getSaveFileName(self.window, "Export the remap tables",
                                                    str(Path(start) / f"{view.kind}_maps.npz"), "NumPy maps (*.npz)")
        else:
            target, _ = QFileDialog.getSaveFileName(self.window, "Export this view",
                                                    str(Path(start) / f"{stem}_{view.kind}.png"),
                                                    "Images (*.png *.jpg)")
        return self.export_to(what, target) if target else False

    def export_to(self, what: str, target) -> bool:
        """Start export ``what`` into ``target`` (a file, or a folder for "images") on the window's runner; a
        refused target goes to a message box."""
        p = self.document.project
        if p is None or p.calibration is None or self.current_image() is None:
            return False
        target = Path(target)
        view, camera, i = self.tab.view(False), p.calibration, self.current_image()
        try:
            if what == "images":
                names = check_images_folder(p, target, view)
                images = [p.image_path(k) for k in range(len(p.images))]
                n = sum(len(files) for files in names)
                return self._start_export(export_images, camera, view, images, names, target,
                                          tuple(p.images[0].size), self.tab.interpolation,
                                          name=f"Export {len(images)} {view.kind} views",
                                          done=f"Exported {n} files into {target}")
            check_view_target(p, target, maps=what == "maps")
            if what == "maps":
                return self._start_export(export_maps, camera, view, tuple(p.images[i].size), target,
                                          name="Export the remap tables", done=f"Exported the maps {target}",
                                          cache=VIEW_TABLES)
            return self._start_export(export_view, camera, view, p.image_path(i), target, self.tab.interpolation,
                                      name=f"Export the {view.kind} view", done=f"Exported {target}",
                                      cache=VIEW_TABLES)
        except InputError as exc:
            self.window.show_error("Export failed", str(exc))
            return False

    def close(self) -> None:
        self.renders.shutdown()
        self.document.project_replaced.disconnect(self._on_replaced)
        self.document.project_changed.disconnect(self._on_changed)


def install_view_tab(window) -> ViewTabFeatures:
    window.view_tab = ViewTabFeatures(window)
    return window.view_tab
