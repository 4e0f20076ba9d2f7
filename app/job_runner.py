"""One job runner for long work off the GUI thread (Orange's ConcurrentMixin, superqt thread_worker).

A job is a plain core function called as ``fn(*args, reporter=reporter, **kwargs)`` on a
QThreadPool thread; the reporter is a :class:`core.jobs.FlagReporter` whose progress is forwarded
as the ``progress`` signal. Results, errors and cancellation arrive as signals on the GUI thread,
where ``on_result`` applies the result. Starting a new job supersedes every older job still winding down
(the running one is cancelled and announced once by ``superseded``): their late result, failure and
cancellation are all dropped, so ``cancelled`` is only ever about a job that ``cancel()`` stopped and no
newer job replaced. Workers never touch widgets, VTK or the document.
"""

from __future__ import annotations

import itertools
import logging
from concurrent.futures import BrokenExecutor
import os
import traceback
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal, Slot

from core.errors import OmniSfmError
from core.jobs import Cancelled, FlagReporter
from core.parallel import default_executor

log = logging.getLogger(__name__)


class _Relay(QObject):
    """Lives in the GUI thread; signals emitted from the worker are queued to it."""

    progress = Signal(int, float, str)
    done = Signal(int, object)
    failed = Signal(int, str)
    cancelled = Signal(int)


@dataclass
class Job:
    """A started job: its id, name and reporter (``cancel()`` sets the flag); ``superseded`` once a newer
    job started before this one ended, ``finished`` once its worker reported back."""

    id: int
    name: str
    reporter: FlagReporter
    on_result: Callable | None = None
    finished: bool = field(default=False)
    superseded: bool = field(default=False)

    def cancel(self) -> None:
        self.reporter.cancel()


def worker_lost_message(name: str, exc: BaseException) -> str:
    """What the user reads when a worker process of job ``name`` ended abruptly (``exc``, a BrokenExecutor such as
    concurrent.futures' BrokenProcessPool): what failed, the likely cause and what to do."""
    return (f"{name} stopped: one of its worker processes ended abruptly ({type(exc).__name__}), most likely killed "
            f"by the system for lack of memory or by another program; nothing of this run was kept. Close other "
            f"programs or use fewer or smaller images, and run it again")


class _Task(QRunnable):
    def __init__(self, job: Job, relay: _Relay, fn: Callable, args, kwargs, core: set[int] | None = None) -> None:
        super().__init__()
        self.job, self.relay, self.fn, self.args, self.kwargs = job, relay, fn, args, kwargs
        self.core = core
        self.setAutoDelete(True)

    def run(self) -> None:
        job, relay = self.job, self.relay
        _pin(self.core)  # on the GUI's core (:func:`_gui_core`)
        try:
            job.reporter.check_cancelled()
            result = self.fn(*self.args, reporter=job.reporter, **self.kwargs)
        except Cancelled:
            relay.cancelled.emit(job.id)
        except (OmniSfmError, ValueError) as exc:
            relay.failed.emit(job.id, str(exc) or type(exc).__name__)
        except BrokenExecutor as exc:   # a worker process died under the job: no bug of the job's own
            log.error("job %r lost a worker process:\n%s", job.name, traceback.format_exc())
            relay.failed.emit(job.id, worker_lost_message(job.name, exc))
        except Exception as exc:  # a bug: log the traceback, tell the user in one line
            log.error("job %r crashed:\n%s", job.name, traceback.format_exc())
            relay.failed.emit(job.id, f"{type(exc).__name__}: {exc}")
        else:
            if job.reporter.cancelled:
                relay.cancelled.emit(job.id)
            else:
                relay.done.emit(job.id, result)


def _gui_core() -> set[int] | None:
    """One processor for the GUI thread and the job threads (Linux), or None where affinity cannot be set.

    A job's Python work and the GUI thread share the GIL, and on two cores they hand it over badly: the GUI
    thread, woken on its own core, keeps losing the GIL to the job, which takes it straight back after each
    numpy call. Measured on Run all of the room sample (the walkthrough's responsiveness test), the largest
    heartbeat gap was 60-160 ms; with the GUI and job threads sharing one core while jobs run it is
    24-26 ms, and the run takes 1.13 s instead of 1.3-1.9 s. The scheduler alternates them on that core; the
    BLAS and OpenCV threads and the display server keep the others. Processes pick cores by pid (parallel
    test workers, several windows)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except OSError:
        return None
    return {allowed[os.getpid() % len(allowed)]} if len(allowed) > 1 else None  # processes spread over cores


def _warm_opencv_threads() -> None:
    """Start OpenCV's worker threads now, from the unpinned GUI thread: made later from a pinned job thread,
    they would inherit its single core and OpenCV's parallel loops (feature detection) would lose theirs."""
    try:
        import cv2
        cv2.GaussianBlur(np.zeros((256, 256), np.float32), (0, 0), 2.0)
    except Exception:  # OpenCV is an optimisation here, never a reason to fail
        pass


def _pin(core: set[int] | None) -> None:
    """Bind the calling thread (Linux: affinity is per thread) to ``core``; nothing where that fails."""
    if core is None:
        return
    try:
        os.sched_setaffinity(0, core)
    except OSError:
        pass


#: the GUI thread's own affinity while the jobs of any runner run, and how many runners have jobs running
_GUI_PINNING: dict = {"affinity": None, "runners": 0}


class JobRunner(QObject):
    """Runs one job at a time off the GUI thread.

    Signals (GUI thread): ``started(name)``, ``progress(fraction, message)``, ``finished(result)``
    (after ``on_result`` ran), ``failed(message)``, ``cancelled(name)`` (a job stopped by ``cancel()``, when
    its worker has ended), ``superseded(job)`` (the running :class:`Job` that ``start`` cancelled, emitted
    before the new job starts), ``idle()`` when no job runs.
    """

    started = Signal(str)
    superseded = Signal(object)
    progress = Signal(float, str)
    finished = Signal(object)
    failed = Signal(str)
    cancelled = Signal(str)
    idle = Signal()

    def __init__(self, parent: QObject | None = None, pool: QThreadPool | None = None) -> None:
        super().__init__(parent)
        self._core = _gui_core()
        self._pinning = False  # whether this runner's jobs hold the GUI thread on their core
        if self._core is not None:
            _warm_opencv_threads()
        # the jobs' parallel tasks (feature detection, pair matching: core.parallel) run on worker processes of
        # every core, recorded here on the GUI thread before a job thread is pinned to one; their progress
        # ("pairs matched: 12 done, 93 left") arrives as the job's progress messages
        default_executor()
        self._pool = pool or QThreadPool(self)
        if pool is None:
            self._pool.setMaxThreadCount(2)  # the current job plus a cancelled one winding down
        self._relay = _Relay()
        self._relay.progress.connect(self._on_progress)
        self._relay.done.connect(self._on_done)
        self._relay.failed.connect(self._on_failed)
        self._relay.cancelled.connect(self._on_cancelled)
        self._ids = itertools.count(1)
        self._current: Job | None = None
        self._jobs: dict[int, Job] = {}

    @property
    def current(self) -> Job | None:
        return self._current

    @property
    def busy(self) -> bool:
        return self._current is not None

    def start(self, fn: Callable, *args, name: str = "", on_result: Callable | None = None,
              **kwargs) -> Job:
        """Cancel the running job (if any) and start ``fn(*args, reporter=..., **kwargs)``; every older job
        still winding down is superseded (nothing more is heard of it)."""
        running = self._current
        self._cancel_current()
        for old in self._jobs.values():
            old.superseded = True
        if running is not None:
            self.superseded.emit(running)
        job_id = next(self._ids)
        reporter = FlagReporter(on_progress=lambda f, m: self._relay.progress.emit(job_id, f, m))
        job = Job(job_id, name or getattr(fn, "__name__", "job"), reporter, on_result)
        self._current = job
        self._jobs[job_id] = job
        self.started.emit(job.name)
        self._share_core()
        self._pool.start(_Task(job, self._relay, fn, args, kwargs, self._core))
        return job

    def _share_core(self) -> None:
        """While jobs run, the GUI thread shares their core (:func:`_gui_core`); with several runners (the main
        one and the View tab's previews) the GUI thread's own affinity is saved by the first and given back by
        the last (:data:`_GUI_PINNING`)."""
        if self._core is not None and not self._pinning:
            if not _GUI_PINNING["runners"]:
                try:
                    _GUI_PINNING["affinity"] = os.sched_getaffinity(0)
                except OSError:
                    return
                _pin(self._core)
            _GUI_PINNING["runners"] += 1
            self._pinning = True

    def _release_core(self) -> None:
        if self._pinning:
            self._pinning = False
            _GUI_PINNING["runners"] -= 1
            if not _GUI_PINNING["runners"]:
                _pin(_GUI_PINNING["affinity"])
                _GUI_PINNING["affinity"] = None

    def cancel(self) -> None:
        """Ask the running job to stop; its result (if it still comes) is dropped."""
        if self._cancel_current():
            self.idle.emit()

    def _cancel_current(self) -> bool:
        if self._current is None:
            return False
        self._current.cancel()
        self._current = None
        return True

    def wait(self, msecs: int = -1) -> bool:
        """Block until every worker has ended (use on close, after ``cancel``)."""
        return self._pool.waitForDone(msecs)

    def shutdown(self, msecs: int = 5000) -> bool:
        self.cancel()
        return self.wait(msecs)

    # ---- GUI-thread slots --------------------------------------------------------------------
    def _is_current(self, job_id: int) -> bool:
        return self._current is not None and self._current.id == job_id

    def _end(self, job_id: int) -> Job | None:
        job = self._jobs.pop(job_id, None)
        if job is not None:
            job.finished = True
        if not self._jobs:
            self._release_core()
        if self._is_current(job_id):
            self._current = None
            self.idle.emit()
            return job
        return None

    @Slot(int, float, str)
    def _on_progress(self, job_id: int, fraction: float, message: str) -> None:
        if self._is_current(job_id):
            self.progress.emit(fraction, message)

    @Slot(int, object)
    def _on_done(self, job_id: int, result) -> None:
        job = self._jobs.get(job_id)
        current = self._is_current(job_id)
        self._end(job_id)
        if job is None or not current:
            self._report_cancelled(job)  # a cancelled or superseded job: its result must not be applied
            return
        if job.on_result is not None:
            try:
                job.on_result(result)
            except (OmniSfmError, ValueError) as exc:
                self.failed.emit(str(exc))
                return
        self.finished.emit(result)

    @Slot(int, str)
    def _on_failed(self, job_id: int, message: str) -> None:
        job = self._jobs.get(job_id)
        if self._end(job_id) is not None:
            self.failed.emit(message)
        else:
            self._report_cancelled(job)

    @Slot(int)
    def _on_cancelled(self, job_id: int) -> None:
        job = self._jobs.get(job_id)
        self._end(job_id)
        if job is not None and not job.superseded:
            self.cancelled.emit(job.name)

    def _report_cancelled(self, job: Job | None) -> None:
        """``cancelled`` once for a job that ``cancel()`` stopped, however its worker ended; never for a
        superseded one."""
        if job is not None and job.reporter.cancelled and not job.superseded:
            self.cancelled.emit(job.name)
