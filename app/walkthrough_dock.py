"""The walkthrough dock of the main window and the epipolar curves of the pair view.

The steps are the rows of the core's table (:mod:`app.walkthrough`); every step's result is applied to the document
(its step results are saved with the project, so a reopened project shows them).

``install_walkthrough(window)`` docks a :class:`WalkthroughPanel` on the right and adds a
"Calibration" menu. The steps run in the window's JobRunner (one step per job; "Run all" and a
run of a later step chain the jobs), so the GUI thread only applies results: each estimation step's
result goes into the document as one undoable command (:func:`app.walkthrough.apply_outcome`), the
epipolar curves and the curved line correspondences of the pair view follow the latest estimate (or the
project's calibration). Steps that do not apply (the noncentral refinement of a fish-eye, the multi-view
step of a pair) are disabled with the reason as their tooltip and skipped by Run all. Editing the pair's matches or view
fields marks the affected steps stale.
"""

from __future__ import annotations

import html
import time
from dataclasses import replace

import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QAction
from PySide6.QtWidgets import QDockWidget, QFrame, QMenu, QScrollArea

from app import edits
from app.commands_undo import push_edit
from app.family_default import FAMILY_JOB
from app.walkthrough import (CAMERAS, Walkthrough, WalkthroughError, apply_outcome, images_failure_reason,
                             in_app_words, pair_input, starting_pair)
from core.cameras.base import Camera
from core.errors import InputError
from core.geometry.essential import essential_from_pose
from core.geometry.transforms import relative_pose
from widgets.epipolar_overlay import EpipolarController
from widgets.walkthrough_panel import WalkthroughPanel


#: the verdict's mark and colour in the details text (the step list's badges: widgets/walkthrough_panel.py)
VERDICT_MARKS = {"good": ("✔", "#1e8232"), "doubtful": ("?", "#b46e00"), "failed": ("✖", "#c8281e")}


#: the share of a run's time a step takes, relative to one two-view step (a few seconds): the many-view steps
#: per image of the project. Measured on the 15 fisheye2 images (the app's Run all, session 13): the multi-view
#: step took about 600 of 740 s, the twelve two-view steps about 5 s each; the lines about 1 s per image.
STEP_COST_PER_IMAGE = {"multi_view": 8.0, "lines": 1.0}


#: the residual histogram's title of the steps whose residuals are not the matches' (the panel's default)
RESIDUALS_TITLES = {"lines": "Line residuals (RMS per 3D line)"}


def _plain(text: str) -> str:
    """``text`` shown as plain text inside the rich-text details: "<", ">" and "&" escaped (a "<" in a warning
    is otherwise taken as markup and swallows the text up to the next ">")."""
    return html.escape(str(text), quote=False)


def _fmt(v: float) -> str:
    return f"{v:.6g}"


class WalkthroughDock:
    """Owns the panel, the Qt-free :class:`Walkthrough` and the epipolar controller of one window."""

    def __init__(self, window) -> None:
        self.window = window
        self.document = window.document
        self.walk = Walkthrough(self._family_of(self.document.project))
        if self.document.project is not None:
            self.walk.restore(self.document.project)
        self.panel = WalkthroughPanel()
        self.dock = QDockWidget("Calibration walkthrough", window)
        self.dock.setObjectName("walkthrough_dock")
        scroll = QScrollArea()                  # small screens: the panel scrolls, the window keeps its size
        scroll.setWidget(self.panel)
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QFrame.Shape.NoFrame)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.dock.setWidget(scroll)
        window.addDockWidget(Qt.DockWidgetArea.RightDockWidgetArea, self.dock)
        self.plan: list[int] = []
        self.running: int | None = None
        self._waiting = None       # a run asked for while the camera family's job ran (:meth:`_after_family`)
        self.run_size = 0          # the number of steps of the current (or last) run, the steps of it that ended
        self.run_ended: list[int] = []
        self._run_snapshot: tuple = (None, None, [])   # what the run started from (Walkthrough.run_snapshot)
        self._run_costs: dict[int, float] = {}   # each planned step's expected cost (_step_cost)
        self._run_started = 0.0
        self._job = None
        self.failed: dict[int, str] = {}
        self._applying = False
        self.start_pair, self.start_reason = (0, 1), ""     # the pair the project opened on, and why (starting_pair)
        editing = getattr(window, "editing", None)
        self.pair_view = getattr(editing, "pair_view", None)
        self.epipolar = EpipolarController(self.pair_view.views) if self.pair_view is not None else None

        p = self.panel
        p.set_families(CAMERAS, self.walk.family)
        p.run_requested.connect(self.run_to)
        p.run_all_requested.connect(self.run_all)
        p.cancel_requested.connect(self.cancel)
        p.family_changed.connect(self.set_family)
        p.settings_changed.connect(self._on_settings)
        p.current_changed.connect(lambda k: self._show(k))
        jobs = window.jobs
        jobs.progress.connect(self._on_progress)
        jobs.cancelled.connect(self._on_cancelled)
        jobs.superseded.connect(self._on_superseded)
        jobs.failed.connect(self._on_failed)
        self.document.project_replaced.connect(self._on_replaced)
        self.document.project_changed.connect(self._on_changed)
        if self.pair_view is not None:
            self.pair_view.pair_changed.connect(self._on_pair)
            self.pair_view.selection_changed.connect(self._on_selection)
        window._close_hooks.append(self.close)
        self._build_menu()
        self._on_replaced(self.document.project)

    # ---- menu ------------------------------------------------------------------------------------
    def _build_menu(self) -> None:
        w = self.window
        bar = w.menuBar()
        menu = QMenu("&Calibration", w)
        bar.insertMenu(bar.actions()[-1], menu)  # before Help
        self.menu = menu
        toggle = self.dock.toggleViewAction()
        toggle.setText("&Walkthrough panel")
        menu.addAction(toggle)
        self.run_all_action = QAction("Run &all steps", w)
        self.run_all_action.setToolTip("Run every walkthrough step that is not done yet")
        self.run_all_action.triggered.connect(self.run_all)
        menu.addAction(self.run_all_action)
        self.epipolar_action = QAction("Show &epipolar curves", w)
        self.epipolar_action.setCheckable(True)
        self.epipolar_action.setChecked(True)
        self.epipolar_action.setToolTip("In the pair view: hover a point to see its epipolar curve in the other "
                                        "image; the curves of the selected matches are drawn too")
        self.epipolar_action.setEnabled(self.epipolar is not None)
        if self.epipolar is not None:
            self.epipolar_action.toggled.connect(self.epipolar.set_enabled)
        menu.addAction(self.epipolar_action)

    # ---- document -> walkthrough --------------------------------------------------------------------
    @staticmethod
    def _family_of(project) -> str:
        """The camera of the walkthrough saved with the project, else the project's camera type, else fisheye."""
        if project is None:
            return "fisheye"
        if project.walkthrough_camera in CAMERAS:
            return project.walkthrough_camera
        return project.camera_type if project.camera_type in CAMERAS[:-1] else "fisheye"

    def pair(self) -> tuple[int, int]:
        if self.pair_view is not None and self.pair_view.pair is not None and \
                self.pair_view.pair[0] != self.pair_view.pair[1]:
            return tuple(self.pair_view.pair)
        return (0, 1)

    def _read_input(self) -> None:
        project = self.document.project
        try:
            inp = pair_input(project, *self.pair())
        except WalkthroughError:
            self.walk.input = None
            return
        self.walk.set_input(inp)

    def _on_replaced(self, project) -> None:
        self._drop_waiting()
        if self.window.jobs.busy and self.running is not None:
            self.cancel()
        self.walk = Walkthrough(self._family_of(project))
        if project is not None:
            self.walk.restore(project)
        self.failed.clear()
        self.panel.set_families(CAMERAS, self.walk.family)
        self.start_pair, self.start_reason = starting_pair(project)
        if self.pair_view is not None and project is not None and self.pair_view.pair != self.start_pair \
                and max(self.start_pair) < len(project.images):
            self.pair_view.set_pair(*self.start_pair)        # (its pair_changed reads the pair's input)
        runnable = self.walk.runnable()
        saved = [k for k in runnable if self.walk.outcomes[k] is not None]
        # the bar says how much of the walkthrough the project holds (not 0 % on a project whose steps all ran)
        self.panel.set_progress(len(saved) / max(len(runnable), 1),
                                f"{len(saved)} of {len(runnable)} steps' results saved with the project"
                                if saved else "No step has run on this project yet")
        self._read_input()
        self._geometry_from_project()
        self.refresh()

    def _on_changed(self, project, what: str) -> None:
        if self._applying:
            return
        undone = self.walk.follow_results(project)
        if undone:
            titles = [self.walk.specs[k].title for k in undone]
            runnable = self.walk.runnable()
            held = sum(self.walk.outcomes[k] is not None for k in runnable) / max(len(runnable), 1)
            self.panel.set_progress(held, f"Undone: {titles[0]}" if len(titles) == 1 else
                                    f"Undone: {len(titles)} steps, {titles[0]} to {titles[-1]}")
        self._read_input()
        self.refresh()
        self._update_geometry()

    def _on_pair(self, i: int, j: int) -> None:
        self._read_input()
        self.refresh()
        self._update_geometry()

    # ---- panel -> walkthrough ---------------------------------------------------------------------
    def set_family(self, family: str) -> None:
        if family == self.walk.family:
            return
        self.walk.set_family(family)
        self.failed.clear()
        self.refresh()

    def _on_settings(self, k: int, values: dict) -> None:
        if not 0 <= k < len(self.walk):
            return
        try:
            self.walk.set_option_values(k, values)
        except InputError as exc:
            self.window.statusBar().showMessage(f"Not done: {exc}", 8000)
        self.refresh()

    def _after_family(self, request) -> bool:
        """While the job reading the images for the camera family (:data:`app.family_default.FAMILY_JOB`, started
        by a new or reopened project) runs, keep ``request`` for when it has ended and its family is set, instead
        of cancelling it (a step started at once would have run on the default family). True if kept."""
        job = self.window.jobs.current
        if job is None or job.name != FAMILY_JOB:
            return False
        if self._waiting is None:
            self.window.jobs.idle.connect(self._family_ended)
        self._waiting = request
        self.panel.set_progress(0.0, "Waiting for the camera family from the images (a few seconds), then the run "
                                     "starts")
        return True

    def _family_ended(self) -> None:
        request = self._waiting
        self._drop_waiting()
        QTimer.singleShot(0, request)      # after the job's result set the family (the runner's idle comes first)

    def _drop_waiting(self) -> None:
        """Forget the run kept by :meth:`_after_family` (another project opened, the window closed)."""
        if self._waiting is not None:
            self.window.jobs.idle.disconnect(self._family_ended)
            self._waiting = None

    def run_to(self, k: int) -> None:
        """Run step k, after the earlier steps that are not done (or stale)."""
        if not 0 <= k < len(self.walk):
            return
        key = self.walk.specs[k].key
        if self._after_family(lambda: self._run_key(key)):
            return
        reason = self.walk.unavailable(k)
        if reason is not None:
            self.window.statusBar().showMessage(reason, 8000)
            return
        self._start(self.walk.plan_to(k))

    def _run_key(self, key: str) -> None:
        """:meth:`run_to` the step ``key`` of the walkthrough's (perhaps new) family; said so when it has none."""
        try:
            k = self.walk.index(key)
        except WalkthroughError:
            self.panel.set_progress(0.0, f"Not run: the camera is now {self.walk.family}, whose walkthrough has "
                                         f"no such step; choose one and press Run step")
            return
        self.run_to(k)

    def run_all(self) -> None:
        """Run every runnable step from the first that is not done to the last (steps that do not apply
        to this camera or project are skipped)."""
        if self._after_family(self.run_all):
            return
        self._read_input()
        first = self.walk.first_needed()
        if first >= len(self.walk):
            first = 0  # everything is done: run the whole walkthrough again
        self._start([k for k in self.walk.runnable() if k >= first])

    def cancel(self) -> None:
        self.plan = []
        if self.running is not None:
            self.window.jobs.cancel()
            self.running = None
            self._keep_after_stop()
            self.panel.set_busy(False)
            self.panel.set_progress(0.0, f"Cancelled after {len(self.run_ended)} of {self.run_size} steps; the "
                                         f"earlier results are kept")
            self.refresh()

    # ---- jobs ---------------------------------------------------------------------------------------
    def _start(self, plan: list[int]) -> None:
        self._read_input()
        self.plan = plan
        self.run_size, self.run_ended, self._run_started = len(plan), [], time.perf_counter()
        self._run_snapshot = self.walk.run_snapshot()
        self._run_costs = {k: self._step_cost(k) for k in plan}
        self._next()

    def _step_cost(self, k: int) -> float:
        """Step k's expected share of a run (:data:`STEP_COST_PER_IMAGE`; 1 for a two-view step)."""
        project = self.document.project
        per_image = STEP_COST_PER_IMAGE.get(self.walk.specs[k].key)
        return 1.0 if per_image is None else per_image * max(len(project.images) if project else 2, 2)

    def _run_fraction(self, step_fraction: float) -> float:
        """The fraction (0..1) of the run done when its current step is at ``step_fraction``: the steps ended
        and the current one, each weighted by its expected cost (:meth:`_step_cost`), so that the bar neither
        falls back to 0 % at each step nor reads 86 % when the long many-view step begins."""
        costs = self._run_costs
        total = sum(costs.values())
        if total <= 0:
            return 0.0
        done = sum(costs.get(k, 1.0) for k in self.run_ended)
        current = costs.get(self.running, 1.0) if self.running is not None else 0.0
        return min((done + current * min(max(step_fraction, 0.0), 1.0)) / total, 1.0)

    def _end_run(self) -> None:
        """The run's last step ended with a result: the bar full and the text naming what ran (not the last
        progress message of the last step)."""
        titles = [self.walk.specs[k].title for k in self.run_ended]
        what = titles[0] if len(titles) == 1 else f"{len(titles)} steps, {titles[0]} to {titles[-1]}"
        self.panel.set_progress(1.0, f"Done: {what}, in {time.perf_counter() - self._run_started:.1f} s")

    def _next(self) -> None:
        if not self.plan:
            self.running = None
            self.panel.set_busy(False)
            self.refresh()
            return
        k = self.plan.pop(0)
        try:
            fn = self.walk.job(k)
        except InputError as exc:
            self.plan = []
            self.running = None
            self.failed[k] = str(exc)
            self.panel.progress_label.setText(f"Not run: {self.walk.specs[k].title}: {exc}")
            self.panel.set_busy(False)
            self.refresh()
            return
        self.running = k
        self.failed.pop(k, None)
        self.panel.set_busy(True)
        self.panel.set_run_step(len(self.run_ended) + 1, self.run_size)
        self.panel.set_progress(self._run_fraction(0.0), f"{self.walk.specs[k].title}: started")
        walk = self.walk
        self.refresh()  # all GUI work before the worker starts: it then competes only with the event loop
        self._job = None  # (a job of ours that this start supersedes is not "another job")
        self._job = self.window.jobs.start(fn, name=walk.specs[k].title,
                                           on_result=lambda out, k=k, w=walk: self._done(w, k, out))

    def _done(self, walk: Walkthrough, k: int, outcome) -> None:
        if walk is not self.walk:
            return
        self.running = None
        self.run_ended.append(k)
        if outcome.new_matches:
            outcome = self._add_matches(outcome)
        self.walk.accept(k, outcome)
        self._apply(outcome)
        self._update_geometry()
        self.panel.step_list.setCurrentRow(k)
        if outcome.project is not None and hasattr(self.window, "show_3d_pane"):
            self.window.show_3d_pane()          # the multi-view result is the poses and points in 3D
        if outcome.result.verdict == "failed":  # Run all stops at a failed step, its reason in the panel
            self.plan = []
            self.panel.set_progress(self._run_fraction(0.0), f"Stopped at {outcome.title}: "
                                    f"{outcome.result.verdict_reasons[0]}" if outcome.result.verdict_reasons
                                    else f"Stopped at {outcome.title}")
        elif not self.plan:
            self._end_run()
        self._next()

    def _add_matches(self, outcome):
        """The matches a step found become tracks of the pair (in the context's order); after the calibration on
        the guided matches, those replace the automatic matches the walkthrough added before."""
        i, j = self.walk.input.pair
        ctx = outcome.context
        project = self.document.project
        matches = ctx.matches if outcome.key == "matching" else ctx.result.matches
        for key in ("matching", "second"):   # the matches it added before go (a rerun, or replaced by guided ones)
            earlier = self.walk.outcomes[self.walk.index(key)] if key in [s.key for s in self.walk.specs] else None
            if earlier is not None and earlier.new_matches and earlier.track_ids is not None:
                keep = np.isin(earlier.track_ids, project.points.track_column)
                project = edits.delete_point_tracks(project, earlier.track_ids[keep])
        new, ids = edits.add_matches(project, i, j, matches)
        self._push(new, "points", f"Walkthrough: add {len(ids)} {'guided' if outcome.key == 'second' else 'automatic'}"
                                  f" matches")
        self.walk.input = pair_input(self.document.project, i, j)
        return replace(outcome, result=replace(outcome.result, track_ids=np.asarray(ids, np.int64)))

    def _apply(self, outcome) -> None:
        project = self.document.project
        if project is None or self.walk.input is None:
            return
        new, what = apply_outcome(project, self.walk.input, outcome, self.walk.results(), self.walk.family)
        self._push(new, what, f"Walkthrough: {outcome.title}")
        self.walk.input = pair_input(self.document.project, *self.walk.input.pair)

    def _keep_after_stop(self) -> None:
        """A run stopped early: the results it did not reach keep their state (:meth:`Walkthrough.keep_after_stop`),
        in the panel and in the project's saved step results (one undoable step when they differ)."""
        self.walk.keep_after_stop(self._run_snapshot, self.run_ended)
        project = self.document.project
        if project is None or project.walkthrough_camera != self.walk.family:
            return
        results = self.walk.results()
        if [(r.key, r.stale) for r in results] != [(r.key, r.stale) for r in project.walkthrough]:
            self._push(replace(project, walkthrough=results), "log", "Walkthrough: stopped, the later results kept")

    def _push(self, new, what: str, text: str) -> None:
        self._applying = True
        try:
            push_edit(self.window.undo_stack, self.document, new, what, text)
        finally:
            self._applying = False

    def _on_progress(self, fraction: float, message: str) -> None:
        if self.running is not None:
            self.panel.set_progress(self._run_fraction(fraction), message)

    def _on_cancelled(self, name: str) -> None:
        # the runner reports only a job that cancel() stopped and no newer job replaced: while a step
        # runs, that is our step (cancelled from outside the panel)
        if self.running is not None:
            self.cancel()

    def _on_superseded(self, job) -> None:
        """Another job replaced our running step: stop the plan (the other job keeps running)."""
        if self.running is not None and job is self._job:
            self.plan = []
            self.running = None
            self._keep_after_stop()
            self.panel.set_busy(False)
            self.panel.progress_label.setText("Stopped: another job started; the earlier results are kept")
            self.refresh()

    def _on_failed(self, message: str) -> None:
        if self.running is not None:
            self.failed[self.running] = message
            self.panel.progress_label.setText(f"Failed at {self.walk.specs[self.running].title}: {message}")
            self.plan = []
            self.running = None
            self.panel.set_busy(False)
            self.refresh()

    # ---- walkthrough -> panel -------------------------------------------------------------------------
    def statuses(self) -> list[str]:
        out = []
        for k in range(len(self.walk)):
            if self.walk.unavailable(k) is not None:
                out.append("unavailable")
            elif k == self.running:
                out.append("running")
            elif k in self.failed:
                out.append("failed")
            elif self.walk.status(k) == "done" and self.walk.verdict(k) in ("doubtful", "failed"):
                out.append(self.walk.verdict(k))     # no tick on a doubtful or failed result
            elif self.walk.status(k) == "done" and self.walk.images_failure_before(k) is not None:
                out.append("after failure")          # its own check passed on images an earlier row failed
            else:
                out.append(self.walk.status(k))
        return out

    def refresh(self) -> None:
        inp = self.walk.input
        hint = ""
        # why this pair, until a step runs on it (a project of two images has one pair)
        if inp is not None and inp.n_images > 2 and all(o is None for o in self.walk.outcomes):
            hint = (f"Why this pair: {self.start_reason}. " if inp.pair == self.start_pair and self.start_reason
                    else "The pair chosen in the Pair tab. ") + ("Choose another in the Pair tab (i:, j:): two images "
                                                                 "that see much of the same scene.")
        self.panel.set_pair_text("no image pair" if inp is None else
                                 f"{inp.names[0]} – {inp.names[1]}: {len(inp.matches)} matches", hint)
        self.panel.pair_label.setToolTip("" if inp is None else
                                         f"The point tracks seen in both {inp.names[0]} and {inp.names[1]} (the "
                                         f"pair view lists also the tracks seen in one of them)")
        self.panel.set_steps([s.title for s in self.walk.specs], self.statuses(),
                             [self.walk.unavailable(k) for k in range(len(self.walk))])
        self.run_all_action.setEnabled(inp is not None)
        self._show(self.panel.step_list.currentRow())

    def _show(self, k: int) -> None:
        if not 0 <= k < len(self.walk):
            return
        spec = self.walk.specs[k]
        values = self.walk.option_values(k)
        self.panel.set_settings(tuple(values), values)
        out = self.walk.outcomes[k]
        reason = self.walk.unavailable(k)
        if reason is not None:
            self.panel.show_details(f"<b>{_plain(spec.title)}</b>: not available<br>{_plain(reason)}")
            return
        if k in self.failed:
            self.panel.show_details(f"<b>{_plain(spec.title)}</b>: failed<br>{_plain(self.failed[k])}")
            return
        if out is None and self.walk.was_undone(k):
            self.panel.show_details(f"<b>{_plain(spec.title)}</b>: undone. Its result is no longer in the project "
                                    f"(Edit ▸ Redo brings it back); press Run step to run it again.")
            return
        if out is None:
            text = f"<b>{spec.title}</b>: not run yet. Press Run step."
            inp = self.walk.input
            if spec.key == "view_field" and inp is not None and all(v is not None for v in inp.view_fields):
                # (detected or edited in the View field tab: the step takes them, it does not detect them again)
                text += (f"<br>The project holds the view fields of {inp.names[0]} and {inp.names[1]} (the "
                         f"View field tab's): this step takes them as they are.")
            saved = self.document.project.calibration if self.document.project is not None else None
            if saved is not None and all(o is None for o in self.walk.outcomes):
                # a project calibrated before (the command line, an earlier session): its lens, until a step runs
                params = ", ".join(f"{n} = {_fmt(v)}" for n, v in zip(saved.model.param_names, saved.params))
                text += (f"<br>The project already holds a calibration: {saved.model.name} ({params}), field of "
                         f"view {saved.fov_deg():.1f}°; its θ(r) is plotted. Running the steps estimates it anew.")
                self.panel.show_details(text, None, None, saved.theta_of_r_table(64), None, "project calibration")
                return
            self.panel.show_details(text)
            return
        r = out.result
        note = ""
        if self.walk.stale[k]:
            note = " <span style='color:#999'>[stale: rerun it]</span>"
        elif out.context is None:
            note = " <span style='color:#999'>[saved with the project]</span>"
        lines = [f"<b>{_plain(spec.title)}</b>{note}"]

        def shown(text: str) -> str:       # the core's advice to run a command named as the walkthrough's step
            return _plain(in_app_words(text, self.walk.specs))

        failed_row = self.walk.images_failure_before(k) if self.walk.status(k) == "done" else None
        if failed_row is not None and r.verdict != "failed":
            first = images_failure_reason(self.walk.outcomes[failed_row].result)
            lines.append(f"<span style='color:{VERDICT_MARKS['failed'][1]}'><b>✖ row {failed_row + 1} "
                         f"({_plain(self.walk.specs[failed_row].title)}) failed on these images</b>: {shown(first)}. "
                         f"This row's result below is about its own check only: it is not a calibration.</span>")
        if r.verdict:      # the verdict first: its mark, colour and reasons (each in its own check's colour)
            mark, colour = VERDICT_MARKS[r.verdict]
            levels = r.verdict_levels or (r.verdict,) * len(r.verdict_reasons)
            lines.append(f"<span style='color:{colour}'><b>{mark} {r.verdict}</b></span>" + "".join(
                f"<br><span style='color:{VERDICT_MARKS[lv][1]}'>{shown(w)}</span>"
                for w, lv in zip(r.verdict_reasons, levels)))
        lines += [shown(m) for m in r.message.split("\n")] if r.status != "failed" else []
        if r.params:
            lines.append("parameters: " + ", ".join(
                f"{name} = {_fmt(v)}" + (f" ± {r.std[name]:.2g}" if name in r.std else "")
                for name, v in r.params.items()))
        if r.inlier_mask is not None:
            lines.append(f"inliers: {int(r.inlier_mask.sum())} of {len(r.inlier_mask)}; time {r.seconds:.2f} s")
        else:
            lines.append(f"time {r.seconds:.2f} s")
        lines += [f"warning: {shown(w)}" for w in r.warnings]
        reference = None
        for m in range(k - 1, -1, -1):
            prev = self.walk.outcomes[m]
            if prev is not None and prev.result.theta_of_r is not None and prev.result.model != r.model:
                reference = prev.result.theta_of_r
                break
        self.panel.show_details("<br>".join(lines), r.residuals_px, r.threshold_px, r.theta_of_r, reference,
                                inlier_mask=r.inlier_mask, residuals_title=RESIDUALS_TITLES.get(r.key))

    # ---- epipolar curves ---------------------------------------------------------------------------------
    def _geometry_from_project(self) -> None:
        """Epipolar geometry of the pair from the project's calibration and reconstruction, if any."""
        if self.epipolar is None:
            return
        project = self.document.project
        i, j = self.pair()
        calibrated = project is not None and project.calibration is not None and max(i, j) < len(project.images) \
            and all(project.images[k].view_field is not None for k in (i, j))
        self.pair_view.set_cameras(*((Camera(project.calibration.model, project.calibration.params,
                                             project.images[k].view_field) for k in (i, j)) if calibrated
                                     else (None, None)))
        rec = None if project is None else project.reconstruction
        if project is None or project.calibration is None or rec is None or max(i, j) >= len(rec.pose_valid) \
                or not (rec.pose_valid[i] and rec.pose_valid[j]) or any(
                    project.images[k].view_field is None for k in (i, j)):
            self.epipolar.set_geometry(None, None, None)
            return
        cam_j_from_cam_i = relative_pose(rec.cams_from_world[i], rec.cams_from_world[j])
        cam = project.calibration
        cams = [Camera(cam.model, cam.params, project.images[k].view_field) for k in (i, j)]
        self.epipolar.set_geometry(cams[0], cams[1], essential_from_pose(cam_j_from_cam_i.R, cam_j_from_cam_i.t))

    def _update_geometry(self) -> None:
        if self.epipolar is None:
            return
        out = self.walk.latest()
        if out is None or self.walk.input is None or self.walk.input.pair != self.pair():
            self._geometry_from_project()
            return
        ctx = out.context
        est = ctx.result if ctx.result is not None else ctx.estimate if ctx.estimate is not None else ctx.state
        cam = est.camera
        cams = (Camera(cam.model, cam.params, ctx.view_field1), Camera(cam.model, cam.params, ctx.view_field2))
        self.epipolar.set_geometry(cams[0], cams[1], essential_from_pose(est.R, est.t))
        self.pair_view.set_cameras(*cams)
        self._on_selection(self.pair_view.selected_points)

    def _on_selection(self, ids) -> None:
        if self.epipolar is None or self.document.project is None:
            return
        rows = edits.pair_rows(self.document.project, *self.pair())
        keep = np.isin(rows.ids, np.asarray(sorted(ids), np.int64))
        self.epipolar.set_matches(rows.xy_i[keep], rows.xy_j[keep])

    def close(self) -> None:
        self._drop_waiting()
        self.document.project_replaced.disconnect(self._on_replaced)
        self.document.project_changed.disconnect(self._on_changed)


def install_walkthrough(window) -> WalkthroughDock:
    """Add the walkthrough dock and the epipolar curves to a MainWindow (also as ``window.walkthrough``)."""
    window.walkthrough = WalkthroughDock(window)
    return window.walkthrough
