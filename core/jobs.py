"""The progress/cancel protocol shared by every long-running core function.

A core function that may take long takes a ``reporter`` and calls
``reporter.update(fraction, message)`` now and then and ``reporter.check_cancelled()`` at safe
points; the latter raises :class:`Cancelled`. The app's job runner passes a reporter bound to a
worker thread; scripts and tests pass :data:`NULL_REPORTER` or a :class:`RecordingReporter`.
(COLMAP's ``IsStopped``, Orange's ``TaskState``.)
"""

from __future__ import annotations

import threading
from typing import Protocol


class Cancelled(Exception):
    """Raised by ``check_cancelled`` when the user asked to stop."""


class Reporter(Protocol):
    def update(self, fraction: float, message: str = "") -> None: ...
    def check_cancelled(self) -> None: ...


class NullReporter:
    """Reports nothing, never cancels."""

    def update(self, fraction: float, message: str = "") -> None:
        pass

    def check_cancelled(self) -> None:
        pass


NULL_REPORTER = NullReporter()


class FlagReporter:
    """A reporter with a thread-safe cancel flag and an optional progress callback."""

    def __init__(self, on_progress=None) -> None:
        self._cancel = threading.Event()
        self._on_progress = on_progress
        self.last: tuple[float, str] = (0.0, "")

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def update(self, fraction: float, message: str = "") -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        self.last = (fraction, message)
        if self._on_progress is not None:
            self._on_progress(fraction, message)

    def check_cancelled(self) -> None:
        if self._cancel.is_set():
            raise Cancelled("cancelled by the user")


class RecordingReporter(FlagReporter):
    """Keeps every update (for tests)."""

    def __init__(self, cancel_after: int | None = None) -> None:
        super().__init__()
        self.updates: list[tuple[float, str]] = []
        self._cancel_after = cancel_after

    def update(self, fraction: float, message: str = "") -> None:
        super().update(fraction, message)
        self.updates.append(self.last)
        if self._cancel_after is not None and len(self.updates) >= self._cancel_after:
            self.cancel()


class SubReporter:
    """Maps progress of a sub-task into [start, stop] of a parent reporter."""

    def __init__(self, parent: Reporter, start: float, stop: float) -> None:
        self.parent, self.start, self.stop = parent, start, stop

    def update(self, fraction: float, message: str = "") -> None:
        self.parent.update(self.start + (self.stop - self.start) * fraction, message)

    def check_cancelled(self) -> None:
        self.parent.check_cancelled()
