"""The editing features of the main window: the view-field editor, the pair view, the
correspondence table, their menus and shortcuts.

``install_editing(window)`` puts the window's image view into a tab widget beside the "View field"
and "Pair" tabs, docks the correspondence table, and turns every edit the widgets ask for into one
undoable :class:`EditProjectCommand` (see :mod:`app.edits`). Detection and automatic matching run
through the window's JobRunner; their results are applied on the GUI thread as one command.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import QRect, Qt
from PySide6.QtGui import QAction, QColor, QKeySequence, QPen
from PySide6.QtWidgets import QDockWidget, QMenu, QStyledItemDelegate, QTabWidget

from app import edits
from app.commands_undo import push_edit
from app.image_names import image_name, pair_name
from core.errors import InputError
from core.scene.rig import SHARED_FILE_LAYOUTS
from widgets.correspondence_table import CorrespondenceTable
from widgets.pair_view import PairView
from widgets.viewfield_editor import ViewFieldEditor, outer_replaced



#: the lens envelopes kept (each is two float32 images of the lens's size)
LENS_ENVELOPES_KEPT = 4


def shown_fov(project) -> float | None:
    """The field of view the View field tab shows (deg): the project's nominal one, else its calibration's
    (None: unknown)."""
    if project.fov_deg is not None or project.calibration is None:
        return project.fov_deg
    try:
        fov = float(project.calibration.fov_deg())
    except (ValueError, ArithmeticError):
        return None
    return fov if math.isfinite(fov) else None

#: the frame of the thumbnails of the two images the pair view shows, and the item data role that marks them
PAIR_FRAME_COLOR = QColor(255, 170, 0)
PAIR_ROLE = Qt.ItemDataRole.UserRole + 1


class PairFrameDelegate(QStyledItemDelegate):
    """Draws the thumbnails as usual and a frame around the pictures of the pair view's two images (items whose
    PAIR_ROLE data is "i" or "j"), with that side in its corner."""

    def paint(self, painter, option, index) -> None:
        super().paint(painter, option, index)
        side = index.data(PAIR_ROLE)
        if side not in ("i", "j"):
            return
        painter.save()
        pen = QPen(PAIR_FRAME_COLOR, 3)
        painter.setPen(pen)
        painter.setBrush(Qt.BrushStyle.NoBrush)
        r = option.rect                            # around the picture, above its name
        rect = QRect(r.left() + 2, r.top() + 1, r.width() - 4, min(option.decorationSize.height() + 1, r.height() - 4))
        painter.drawRoundedRect(rect, 4, 4)
        painter.setBrush(PAIR_FRAME_COLOR)
        corner = QRect(rect.left(), rect.top(), 16, 16)
        painter.drawRect(corner)
        painter.setPen(QColor(0, 0, 0))
        painter.drawText(corner, int(Qt.AlignmentFlag.AlignCenter), side)
        painter.restore()


class EditingFeatures:
    """Owns the editing widgets of one main window and connects them to its document."""

    def __init__(self, window) -> None:
        self.window = window
        self.document = window.document
        splitter = window.project_page
        index = splitter.indexOf(window.image_view)
        self.tabs = QTabWidget()
        self.tabs.setObjectName("main_tabs")
        splitter.replaceWidget(index, self.tabs)
        self.tabs.addTab(window.image_view, "Image")
        self.viewfield_editor = ViewFieldEditor()
        self.tabs.addTab(self.viewfield_editor, "View field")
        self.pair_view = PairView()
        self.tabs.addTab(self.pair_view, "Pair")
        self.table = CorrespondenceTable()
        self.table_dock = QDockWidget("Correspondences", window)
        self.table_dock.setObjectName("correspondences_dock")
        self.table_dock.setWidget(self.table)
        window.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, self.table_dock)
        self.pair_view.link_table(self.table)

        vfe = self.viewfield_editor
        vfe.view_field_edited.connect(self.set_view_field)
        vfe.sensor_view_field_edited.connect(self.set_sensor_view_field)
        vfe.fov_edited.connect(self.set_fov)
        vfe.detect_requested.connect(self.detect_view_field)
        vfe.envelope_requested.connect(self.show_lens_envelope)
        vfe.joint_for_lens_requested.connect(self.use_joint_for_lens)
        #: the lens envelopes computed (edits.LensEnvelope), per lens key (:meth:`_lens_key`), newest last
        self._lens_envelopes: dict[tuple, edits.LensEnvelope] = {}
        self._envelope_job, self._envelope_key = None, None
        window.jobs.superseded.connect(lambda job: job is self._envelope_job and self._envelope_ended("superseded "
                                                                                                    "by another job"))
        window.jobs.cancelled.connect(lambda name: self._envelope_job is not None and self._envelope_ended("cancelled"))
        window.jobs.failed.connect(lambda message: self._envelope_job is not None and self._envelope_ended(message))
        pv = self.pair_view
        pv.pair_changed.connect(lambda i, j: (self.refresh_pair(), self._update_guided(), self._mark_pair(i, j)))
        pv.add_track_requested.connect(self.add_track)
        pv.extend_requested.connect(self.extend_track)
        pv.point_move_requested.connect(self.move_point)
        pv.line_add_requested.connect(self.add_line)
        pv.line_move_requested.connect(self.move_line)
        pv.delete_requested.connect(self.delete_tracks)
        pv.automatch_requested.connect(self.automatch)
        pv.automatch_lines_requested.connect(self.automatch_lines)
        pv.guided_requested.connect(self.guided_match)
        window.thumbnails.currentRowChanged.connect(self._show_viewfield_image)
        if window.scene_view is not None:  # a point picked in 3D: its observations, table row
            window.scene_view.point_picked.connect(self.show_track)
            window.scene_view.line_picked.connect(self.show_line_track)
        self.document.project_replaced.connect(self._on_replaced)
        self.document.project_changed.connect(self._on_changed)
        window._close_hooks.append(self.close)
        self._build_menus()
        self._on_replaced(self.document.project)

    # ---- menus -----------------------------------------------------------------------------------
    def _action(self, menu, text: str, slot, shortcut=None, tip: str = "") -> QAction:
        action = QAction(text, self.window)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        action.setToolTip(tip or text)
        action.setStatusTip(tip or text)
        action.triggered.connect(slot)
        menu.addAction(action)
        return action

    def _build_menus(self) -> None:
        w = self.window
        w.undo_action.setShortcuts([QKeySequence("Ctrl+Z")])
        w.redo_action.setShortcuts([QKeySequence("Ctrl+Shift+Z"), QKeySequence("Ctrl+Y")])
        w.undo_action.setToolTip("Undo the last edit (Ctrl+Z)")
        w.redo_action.setToolTip("Redo the undone edit (Ctrl+Shift+Z)")
        menu = w.edit_menu
        menu.addSeparator()
        self.delete_action = self._action(menu, "&Delete selected", self.delete_selected,
                                          QKeySequence(Qt.Key.Key_Delete),
                                          "Delete the selected point and line tracks (Del)")
        menu.addSeparator()
        for mode in ("select", "points", "lines"):
            menu.addAction(self.pair_view.mode_actions[mode])
        menu.addAction(self.pair_view.automatch_action)
        menu.addAction(self.pair_view.automatch_lines_action)
        menu.addAction(self.pair_view.guided_action)
        menu.addSeparator()
        menu.addAction(self.viewfield_editor.detect_action)
        menu.addAction(self.viewfield_editor.collect_action)
        view = w.menuBar().insertMenu(w.menuBar().actions()[-1], QMenu("&View", w)).menu()
        self.zoom_in_action = self._action(view, "Zoom &in", lambda: self._zoom("zoom_in"),
                                           QKeySequence.StandardKey.ZoomIn, "Zoom in (Ctrl++, or the wheel)")
        self.zoom_out_action = self._action(view, "Zoom &out", lambda: self._zoom("zoom_out"),
                                            QKeySequence.StandardKey.ZoomOut, "Zoom out (Ctrl+-, or the wheel)")
        self.fit_action = self._action(view, "&Fit", lambda: self._zoom("fit"), "Ctrl+0",
                                       "Show the whole image (Ctrl+0, or double-click)")
        self.one_to_one_action = self._action(view, "&1:1", lambda: self._zoom("zoom_1to1"), "Ctrl+1",
                                              "One image pixel per screen pixel (Ctrl+1)")
        view.addSeparator()
        for k, name in enumerate(("Image", "View field", "Pair")):
            self._action(view, f"Show {name.lower()}", lambda checked=False, k=k: self.tabs.setCurrentIndex(k),
                         f"Alt+{k + 1}", f"Show the {name.lower()} tab (Alt+{k + 1})")
        view.addAction(self.table_dock.toggleViewAction())
        self.view_menu = view

    def current_views(self) -> list:
        """The image views that zoom actions act on: the focused one, else those of the tab."""
        page = self.tabs.currentWidget()
        if page is self.pair_view:
            focused = [v for v in self.pair_view.views if v.hasFocus() or v.viewport().hasFocus()]
            return focused or list(self.pair_view.views)
        if page is self.viewfield_editor:
            return [self.viewfield_editor.view]
        return [self.window.image_view]

    def _zoom(self, how: str) -> None:
        for view in self.current_views():
            getattr(view, how)()

    # ---- document -> widgets --------------------------------------------------------------------
    @property
    def project(self):
        return self.document.project

    def _paths_and_names(self):
        p = self.project
        if p is None or p.folder is None:
            return [], []
        return [p.image_path(i) for i in range(len(p.images))], [im.path.split("/")[-1] for im in p.images]

    def _on_replaced(self, project) -> None:
        paths, names = self._paths_and_names()
        self.pair_view.set_images(paths, names)
        self.refresh_pair()
        if self.pair_view.pair is not None:          # (the new thumbnails framed for the pair kept or (0, 1))
            self._mark_pair(*self.pair_view.pair)
        self._show_viewfield_image(self.window.thumbnails.currentRow())
        # editing needs a project (and its images): the modes and the boundary fitting too
        has_images = project is not None and project.folder is not None
        for act in (self.delete_action, self.pair_view.automatch_action, self.pair_view.automatch_lines_action,
                    self.viewfield_editor.detect_action,
                    self.viewfield_editor.collect_action, *self.pair_view.mode_actions.values()):
            act.setEnabled(has_images)
        self._update_guided()

    def _update_guided(self) -> None:
        """Guided matching needs a calibration and a pair of two different images on show."""
        project, pair = self.project, self.pair_view.pair
        if project is None or project.folder is None:
            reason = "open a project first"
        elif project.calibration is None:
            reason = "the project has no calibration yet (calibrate it in the walkthrough first)"
        elif pair is None or pair[0] == pair[1]:
            reason = "show two different images in the pair view"
        else:
            reason = ""
        self.pair_view.set_guided_available(not reason, reason)

    def _on_changed(self, project, what: str) -> None:
        if what in ("points", "lines", "all", "reconstruction"):
            self.refresh_pair()
        self._update_guided()
        if what in ("view_field", "fov", "all", "points", "reconstruction"):   # the calibration's fov follows too
            self._show_viewfield(self.window.thumbnails.currentRow())

    def _mark_pair(self, i: int, j: int) -> None:
        """The thumbnails follow the pair shown: image i the current one (the Image and View field tabs show it),
        both of the pair's images framed (:class:`PairFrameDelegate`)."""
        thumbs = self.window.thumbnails
        if not (0 <= i < thumbs.count() and 0 <= j < thumbs.count()):
            return
        if not isinstance(thumbs.itemDelegate(), PairFrameDelegate):
            thumbs.setItemDelegate(PairFrameDelegate(thumbs))
        for k in range(thumbs.count()):
            thumbs.item(k).setData(PAIR_ROLE, "i" if k == i else "j" if k == j else None)
        if thumbs.currentRow() not in (i, j):
            thumbs.setCurrentRow(i)
        thumbs.scrollToItem(thumbs.item(j))
        thumbs.scrollToItem(thumbs.item(i))

    def refresh_pair(self) -> None:
        project, pair = self.project, self.pair_view.pair
        if project is None or pair is None:
            self.pair_view.set_rows(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), None, np.zeros(0))
            self.pair_view.set_lines(np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, 4)))
            return
        rows = edits.pair_rows(project, *pair)
        self.table.set_residual_source(rows.residual_header, rows.residual_source)
        self.pair_view.set_rows(rows.ids, rows.xy_i, rows.xy_j, rows.inlier, rows.residual)
        self.pair_view.set_lines(*edits.pair_lines(project, *pair))

    def _show_viewfield_image(self, row: int) -> None:
        project = self.project
        if project is None or project.folder is None or not 0 <= row < len(project.images):
            self.viewfield_editor.view.clear()
            self.viewfield_editor.set_view_field(None)
            return
        self.viewfield_editor.set_image(project.image_path(row))
        self._show_viewfield(row)

    def _show_viewfield(self, row: int) -> None:
        """The image's view field, or for a rig sharing one frame file its lenses' (the lens chooser)."""
        project = self.project
        if project is not None and 0 <= row < len(project.images):
            rig = project.rig if project.rig is not None and project.rig.layout in SHARED_FILE_LAYOUTS else None
            self.viewfield_editor.set_rig(rig)
            lens = edits.lens_of_image(project, row)          # one file per lens: that lens's view field
            self.viewfield_editor.set_lens_view_fields(
                [project.images[k].view_field for k in edits.images_of_lens(project, row)] if lens is None else ())
            if rig is None:
                self.viewfield_editor.set_view_field(project.images[row].view_field if lens is None
                                                     else project.rig.sensors[lens].view_field)
            self.viewfield_editor.set_fov(shown_fov(project))

    def _show_pair_seeing(self, tracks, tid: int, kind: str) -> tuple[int, int] | None:
        """Switch the pair view to two images that observe track ``tid`` of ``tracks`` (the project's point or line
        tracks; :func:`_pair_showing`) and return the pair; None (a status message naming the ``kind``) when the
        project has no images or the track no observation."""
        project = self.project
        if tracks is None or project.folder is None:
            return None
        seen = np.unique(tracks.image_column[tracks.track_column == tid]).tolist()
        if not seen:
            self.window.statusBar().showMessage(f"{kind} {tid} has no image observations", 5000)
            return None
        pair = _pair_showing(self.pair_view.pair or (0, min(1, len(project.images) - 1)), seen,
                             len(project.images))
        if pair != self.pair_view.pair:
            self.pair_view.set_pair(*pair)
        return pair

    def show_track(self, track_id: int) -> bool:
        """Show point track ``track_id`` (e.g. picked in the 3D pane): switch the pair view to two
        images that observe it (keeping the current pair, or its side that sees it, when possible),
        select it there and in the correspondence table, and bring both into view. False if the
        track has no observation in the project."""
        project, tid = self.project, int(track_id)
        pair = self._show_pair_seeing(project.points if project is not None else None, tid, "Track")
        if pair is None:
            return False
        if tid not in set(self.pair_view.filtered_rows()[0].tolist()):  # hidden by the inlier/outlier filter
            self.pair_view.set_filter("all")
        self.pair_view.set_selection({tid})
        self.tabs.setCurrentWidget(self.pair_view)
        self.table_dock.show()
        ids, xy_i, xy_j, _, _ = self.pair_view.filtered_rows()
        hit = np.flatnonzero(ids == tid)
        for view, xy in zip(self.pair_view.views, (xy_i, xy_j)):
            if len(hit) and np.all(np.isfinite(xy[hit[0]])):
                view.ensureVisible(float(xy[hit[0], 0]) - 20, float(xy[hit[0], 1]) - 20, 40, 40)
        return True

    def show_line_track(self, track_id: int) -> bool:
        """Show line track ``track_id`` (e.g. its segment picked in the 3D pane): the pair view on two images that
        observe it (as :meth:`show_track`), the line selected there and both of its segments brought into view.
        False if the track has no observation in the project."""
        project, tid = self.project, int(track_id)
        pair = self._show_pair_seeing(project.lines if project is not None else None, tid, "Line track")
        if pair is None:
            return False
        self.pair_view.set_selection(set(), {tid})
        self.tabs.setCurrentWidget(self.pair_view)
        ids, seg_i, seg_j = edits.pair_lines(project, *pair)
        hit = np.flatnonzero(ids == tid)
        for view, seg in zip(self.pair_view.views, (seg_i, seg_j)):
            if len(hit) and np.all(np.isfinite(seg[hit[0]])):
                x0, y0, x1, y1 = seg[hit[0]]
                view.ensureVisible(min(x0, x1) - 20, min(y0, y1) - 20, abs(x1 - x0) + 40, abs(y1 - y0) + 40)
        self.window.statusBar().showMessage(f"Line track {tid} selected in {pair_name(project, *pair)}", 5000)
        return True

    # ---- edits (each one undoable command) ---------------------------------------------------------
    def _push(self, new, what: str, text: str) -> None:
        push_edit(self.window.undo_stack, self.document, new, what, text)

    def _guard(self, fn, *args) -> bool:
        """Run an edit; a refused edit (InputError) is a status-bar message, nothing changes."""
        if self.project is None:
            return False
        try:
            fn(*args)
        except InputError as exc:
            self.window.statusBar().showMessage(f"Not done: {exc}", 8000)
            return False
        return True

    def set_view_field(self, vf) -> None:
        row = self.window.thumbnails.currentRow()
        lens = edits.lens_of_image(self.project, row) if self.project is not None else None
        if lens is not None:                                 # one file per lens: the edit is that lens's
            self.set_sensor_view_field(lens, vf)
            return
        self._guard(lambda: self._push(edits.with_view_field(self.project, row, vf), "view_field",
                                       f"Change the view field of {image_name(self.project, row)}"))

    def set_sensor_view_field(self, sensor: int, vf) -> None:
        name = self.project.rig.sensors[sensor].name if self.project is not None and self.project.rig else sensor
        self._guard(lambda: self._push(edits.with_sensor_view_field(self.project, sensor, vf), "view_field",
                                       f"Change the view field of lens {name}"))

    def set_fov(self, fov: float) -> None:
        if self.project is not None and self.project.fov_deg == fov:
            return
        self._guard(lambda: self._push(edits.with_fov(self.project, fov), "fov",
                                       f"Set the field of view to {fov:g}°"))

    def add_track(self, observations: dict) -> None:
        def do():
            new, tid = edits.add_point_track(self.project, observations)
            self._push(new, "points", f"Add point track {tid}")
            self.pair_view.set_selection({tid})
        self._guard(do)

    def extend_track(self, tid: int, image: int, x: float, y: float) -> None:
        self._guard(lambda: self._push(edits.add_point_observation(self.project, tid, image, (x, y)),
                                       "points", f"Extend point track {tid} to {image_name(self.project, image)}"))

    def move_point(self, tid: int, image: int, x: float, y: float) -> None:
        self._guard(lambda: self._push(edits.move_point(self.project, tid, image, (x, y)), "points",
                                       f"Move point {tid} in {image_name(self.project, image)}"))

    def add_line(self, segments: dict) -> None:
        def do():
            new, tid = edits.add_line_track(self.project, segments)
            self._push(new, "lines", f"Add line track {tid}")
        self._guard(do)

    def move_line(self, tid: int, image: int, segment) -> None:
        self._guard(lambda: self._push(edits.move_line(self.project, tid, image, segment), "lines",
                                       f"Move line {tid} in {image_name(self.project, image)}"))

    def delete_tracks(self, point_ids, line_ids) -> None:
        def do():
            new = self.project
            if len(point_ids):
                new = edits.delete_point_tracks(new, point_ids)
            if len(line_ids):
                new = edits.delete_line_tracks(new, line_ids)
            n = len(point_ids) + len(line_ids)
            self._push(new, "all" if len(point_ids) and len(line_ids) else ("points" if len(point_ids) else "lines"),
                       f"Delete {n} track{'s' if n != 1 else ''}")
        self._guard(do)

    def delete_selected(self) -> None:
        if not self.pair_view.delete_selected():
            self.window.statusBar().showMessage("Nothing selected to delete", 3000)

    # ---- jobs ---------------------------------------------------------------------------------------
    def _matchable(self, i: int, j: int):
        """The project when images i and j can be matched (a project with its images, two different ones; else a
        status message and None)."""
        project = self.project
        if project is None or project.folder is None:
            return None
        if i == j:
            self.window.statusBar().showMessage("Choose two different images to match", 5000)
            return None
        return project

    def automatch(self, i: int, j: int) -> None:
        project = self._matchable(i, j)
        if project is None:
            return

        def apply(found):
            new, what, detected, n = self.project, "points", [], 0
            for k, vf in zip((i, j), found.detected):   # the fields the matches were found inside: shown and kept
                if vf is not None and new.images[k].view_field is None:
                    new, what = edits.with_view_field(new, k, vf), "all"
                    detected.append(k)
            fields = " and ".join(image_name(new, k) for k in detected)
            message = "Auto-match found no matches"
            if len(found.xy):
                new, ids = edits.add_matches(new, i, j, found.xy)
                n = len(ids)
                message = f"Added {n} automatic matches"
            if detected:
                message += f", inside the view field detected for {fields} (View field tab)"
            if new is not self.project:
                self._push(new, what, f"Auto-match {n} points between {pair_name(self.project, i, j)}"
                           + (f", with the view field of {fields}" if detected else ""))
            self.window.statusBar().showMessage(message, 8000)
            if self.pair_view.pair == (i, j):
                self.pair_view.show_result(message)

        self.window.jobs.start(edits.automatch, project.image_path(i), project.image_path(j),
                               project.images[i].view_field, project.images[j].view_field,
                               detect_missing=project.rig is None, name="Auto-match", on_result=apply)

    def automatch_lines(self, i: int, j: int) -> None:
        """Auto-match the lines of images i, j (:func:`app.edits.automatch_lines`) as a job: with the project's
        calibration and the poses of its reconstruction when it holds both images, else guided by the pair's point
        matches; the new line tracks become one undoable edit."""
        project = self._matchable(i, j)
        if project is None:
            return
        rows = edits.pair_rows(project, i, j)
        both = np.all(np.isfinite(rows.xy_i), axis=1) & np.all(np.isfinite(rows.xy_j), axis=1)
        points = np.hstack([rows.xy_i[both], rows.xy_j[both]])
        poses = edits.pair_poses(project, i, j) if project.calibration is not None else None

        def apply(found):
            new, ids = edits.add_line_matches(self.project, i, j, found.segments_i, found.segments_j)
            skipped = len(found) - len(ids)
            how = ("along the epipolar geometry of the calibration" if found.method == "posed"
                   else "guided by the point matches")
            note = f" ({skipped} already there)" if skipped else ""
            if len(ids):
                self._push(new, "lines", f"Auto-match {len(ids)} lines between {pair_name(self.project, i, j)}")
                message = f"Added {len(ids)} automatic line matches{note}, {how}"
            else:
                message = f"Auto-match lines found no new line matches{note}, {how}"
            message += "".join(f"; {w}" for w in found.warnings)   # a damaged cache entry, detected again
            self.window.statusBar().showMessage(message, 8000)
            if self.pair_view.pair == (i, j):
                self.pair_view.show_result(message)

        self.window.jobs.start(edits.automatch_lines, project.image_path(i), project.image_path(j),
                               project.images[i].view_field, project.images[j].view_field, points,
                               project.calibration if poses is not None else None, poses,
                               cache_folder=project.folder, name="Auto-match lines", on_result=apply)

    def guided_match(self, i: int, j: int) -> None:
        """Guided matching of images i, j through the project's calibration (:func:`app.edits.guided_match`)
        as a job, along the epipolar curves of the reconstruction's poses when it holds both images; the new
        matches (not those already in the pair) become one undoable edit."""
        project = self.project
        if project is None or project.folder is None or project.calibration is None or i == j:
            self._update_guided()
            return

        def apply(matches):
            # guided matches lie on the epipolar curves of the calibration: inliers; the others keep their flags
            new, ids = edits.add_matches(self.project, i, j, matches, duplicate_px=edits.GUIDED_DUPLICATE_PX,
                                         inlier=True)
            skipped = len(matches) - len(ids)
            note = f" ({skipped} already there)" if skipped else ""
            if len(ids) == 0:
                message = f"Guided matching found no new matches{note}"
            else:
                self._push(new, "points", f"Guided matching: {len(ids)} points between {pair_name(self.project, i, j)}")
                message = f"Guided matching added {len(ids)} matches{note} (inliers of the calibration)"
            self.window.statusBar().showMessage(message, 8000)
            if self.pair_view.pair == (i, j):  # stays beside the pair until it changes
                self.pair_view.show_result(message)

        self.window.jobs.start(edits.guided_match, project.image_path(i), project.image_path(j),
                               project.calibration, project.images[i].view_field, project.images[j].view_field,
                               pose=edits.reconstruction_pose(project, i, j), name="Guided matching",
                               on_result=apply)

    def detect_view_field(self) -> None:
        project, row = self.project, self.window.thumbnails.currentRow()
        if project is None or project.folder is None or not 0 <= row < len(project.images):
            return

        def apply(result):
            if self.project is None or row >= len(self.project.images):
                return
            lens = edits.lens_of_image(self.project, row)
            new = (edits.with_view_field(self.project, row, result.view_field) if lens is None else
                   edits.with_sensor_view_field(self.project, lens, result.view_field))
            self._push(new, "view_field", f"Detect the view field of {image_name(self.project, row)}")
            self.viewfield_editor.message.setText(
                f"Detected ({result.method}); confidence {result.confidence:.2f}, "
                f"RMS {result.rms_px:.2f} px")

        if project.rig is not None and project.rig.layout in SHARED_FILE_LAYOUTS:
            self._detect_rig_view_fields(row)
            return
        lens_images = edits.images_of_lens(project, row)
        if len(lens_images) >= 2:
            self._detect_lens_view_field(lens_images)
            return
        self.window.jobs.start(edits.detect_in_file, project.image_path(row), name="Detect view field",
                               on_result=apply)

    def _detect_lens_view_field(self, images: list[int]) -> None:
        """Detect automatically over the images of one lens (the joint detection of ``omnisfm reconstruct``): the
        view field of every one of them, one undoable edit."""
        project = self.project
        names = [project.images[k].path for k in images]
        key = self._lens_key(images)
        numbers = f"{image_name(project, images[0])} to {image_name(project, images[-1])}" \
            if images == list(range(images[0], images[-1] + 1)) else ", ".join(image_name(project, k) for k in images)

        def apply(found):
            lens, view_fields = found
            if self.project is None or any(k >= len(self.project.images) for k in images):
                return
            self._push(edits.with_lens_view_fields(self.project, images, view_fields), "view_field",
                       f"Detect the view field of the lens over {numbers}")
            joint = lens.joint
            if joint is not None:
                self._remember_envelope(key, edits.LensEnvelope(joint.envelope, joint.edge_frequency, joint))
                if self.viewfield_editor.underlay != "image":      # the envelope on show: the new joint ellipse
                    self.show_lens_envelope()
            words = [f"Detected over the {len(images)} images {numbers} of this lens and set for all of them "
                     f"(Edit > Undo restores the earlier fields): {lens.message}"]
            if joint is not None:
                words.append(f"joint confidence {joint.confidence:.2f}, RMS {joint.detection.rms_px:.2f} px")
                words += list(joint.warnings)
            if view_fields[0].inner is not None:
                words.append("with the inner boundary of a mirror found over the images")
            self.viewfield_editor.message.setText("; ".join(words))

        self.window.jobs.start(edits.detect_lens_in_files, [project.image_path(k) for k in images], names,
                               cache_folder=project.folder, name="Detect view field", on_result=apply)

    # ---- the lens's images together ------------------------------------------------------------------
    def _lens_key(self, images: list[int]) -> tuple:
        """What the envelope of a lens depends on: its image files (path, size, modification time)."""
        key = []
        for k in images:
            path = self.project.image_path(k)
            try:
                st = path.stat()
                key.append((str(path), st.st_size, st.st_mtime_ns))
            except OSError:
                key.append((str(path), None, None))
        return tuple(key)

    def _remember_envelope(self, key: tuple, found) -> None:
        self._lens_envelopes.pop(key, None)
        self._lens_envelopes[key] = found
        while len(self._lens_envelopes) > LENS_ENVELOPES_KEPT:
            self._lens_envelopes.pop(next(iter(self._lens_envelopes)))

    def _hand_envelope(self, row: int, found) -> None:
        """Give the editor the lens envelope ``found`` (edits.LensEnvelope) for image ``row``."""
        joint = found.joint
        self.viewfield_editor.set_lens_envelope(
            found.envelope, found.edge_frequency, None if joint is None else joint.view_field,
            () if joint is None else joint.per_image, self.project.images[row].path, found.message)

    def show_lens_envelope(self) -> None:
        """The envelope and joint ellipse of the lens of the image shown: from the cache, else computed as a job
        (:func:`app.edits.lens_envelope_in_files`)."""
        project, row = self.project, self.window.thumbnails.currentRow()
        editor = self.viewfield_editor
        if project is None or project.folder is None or not 0 <= row < len(project.images):
            editor.lens_envelope_failed("open a project and choose an image first")
            return
        if project.rig is not None and project.rig.layout in SHARED_FILE_LAYOUTS:
            editor.lens_envelope_failed("a rig frame holds several lenses; choose a rig of one file per lens")
            return
        images = edits.images_of_lens(project, row)
        key = self._lens_key(images)
        if key in self._lens_envelopes:
            self._hand_envelope(row, self._lens_envelopes[key])
            return

        if self._envelope_job is not None and self._envelope_key == key and self.window.jobs.current is self._envelope_job:
            return                                   # the same lens's envelope is on its way

        def apply(found):
            self._envelope_job = None
            self._remember_envelope(key, found)
            now = self.window.thumbnails.currentRow()
            if self.project is not None and 0 <= now < len(self.project.images) and \
                    self._lens_key(edits.images_of_lens(self.project, now)) == key:
                self._hand_envelope(now, found)

        self._envelope_job, self._envelope_key = None, key     # replaced by this one, not ended
        self._envelope_job = self.window.jobs.start(
            edits.lens_envelope_in_files, [project.image_path(k) for k in images],
            [project.images[k].path for k in images], cache_folder=project.folder, name="Envelope of the lens",
            on_result=apply)

    def _envelope_ended(self, reason: str) -> None:
        self._envelope_job = None
        self.viewfield_editor.lens_envelope_failed(reason)

    def use_joint_for_lens(self, joint) -> None:
        """The joint ellipse as the view field of every image of the lens shown (each one's inner ellipse kept
        where it fits): one undoable edit."""
        project, row = self.project, self.window.thumbnails.currentRow()
        if project is None or not 0 <= row < len(project.images):
            return
        images = edits.images_of_lens(project, row)
        fields = [outer_replaced(project.images[k].view_field, joint) for k in images]
        self._guard(lambda: self._push(edits.with_lens_view_fields(project, images, fields), "view_field",
                                       f"Use the joint view field of the lens for its {len(images)} images"))
        self.viewfield_editor.message.setText(f"The {len(images)} images of this lens now have the joint view field "
                                              f"(Edit > Undo restores their own)")

    def _detect_rig_view_fields(self, row: int) -> None:
        """Detect automatically on a rig's frame file: every lens's view field in its region, one undoable edit."""
        def apply(found):
            if self.project is None or self.project.rig is None or found.rig is None:
                return
            self._push(edits.with_detected_rig_view_fields(self.project, found.rig), "view_field",
                       f"Detect the view fields of the rig's lenses on {image_name(self.project, row)}")
            self.viewfield_editor.message.setText(found.message)

        self.window.jobs.start(edits.detect_rig_in_file, self.project.image_path(row), self.project.rig.layout,
                               name="Detect view field", on_result=apply)

    def close(self) -> None:
        self.document.project_replaced.disconnect(self._on_replaced)
        self.document.project_changed.disconnect(self._on_changed)


def _pair_showing(current: tuple[int, int], seen: list[int], n_images: int) -> tuple[int, int]:
    """The pair (i, j) to show a track observed in the images ``seen`` (sorted): ``current`` if
    it sees the track in both images, else keep the side of ``current`` that sees it and fill the
    other side with the first other observing image (any other image if it is seen only once)."""
    i, j = current
    if i in seen and j in seen and i != j:
        return i, j
    if j in seen and i not in seen:
        others = [k for k in seen if k != j] or [k for k in range(n_images) if k != j][:1] or [j]
        return others[0], j
    left = i if i in seen else seen[0]
    others = [k for k in seen if k != left] or ([j] if j != left else
                                                 [k for k in range(n_images) if k != left][:1] or [left])
    return left, others[0]


def install_editing(window) -> EditingFeatures:
    """Add the editing features to a MainWindow; returns them (also as ``window.editing``)."""
    window.editing = EditingFeatures(window)
    return window.editing
