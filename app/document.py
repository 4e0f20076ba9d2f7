"""The document model: the open project with change notifications, and no Qt.

Widgets take the document, ``connect`` to its events and ``disconnect`` on close (Glue's Qt-free
``Application``, napari's layer events). Edits replace the immutable :class:`Project` through
:meth:`Document.set_project`, so an undo command only keeps the old and new projects.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from core.scene.project import Project

from core.io.project import load_project, save_project


class Event:
    """A list of callbacks; ``emit(*args)`` calls each in connection order."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._callbacks: list[Callable] = []

    def connect(self, callback: Callable) -> Callable:
        if callback not in self._callbacks:
            self._callbacks.append(callback)
        return callback

    def disconnect(self, callback: Callable) -> None:
        """Remove a callback (no error if it is not connected)."""
        if callback in self._callbacks:
            self._callbacks.remove(callback)

    def emit(self, *args) -> None:
        for callback in list(self._callbacks):
            callback(*args)

    def __len__(self) -> int:
        return len(self._callbacks)


class Document:
    """Holds the current :class:`Project` (or None before one is opened).

    Events: ``project_replaced(project)`` when another project is opened or closed (views rebuild),
    ``project_changed(project, what)`` after an edit (``what`` names the changed part, e.g.
    "points", "reconstruction"), ``saved(project)`` after a save.
    """

    def __init__(self, project: Project | None = None) -> None:
        self.project = project
        self.project_replaced = Event("project_replaced")
        self.project_changed = Event("project_changed")
        self.saved = Event("saved")

    @property
    def events(self) -> tuple[Event, ...]:
        return (self.project_replaced, self.project_changed, self.saved)

    @property
    def title(self) -> str:
        return "" if self.project is None else self.project.name

    def open(self, folder: str | Path, allow_missing_images: bool = False) -> Project:
        """Load a project folder (raises ProjectError; the current project stays on error).

        ``allow_missing_images``: open it even if image files are gone (see ``missing_images``)."""
        project = load_project(folder, allow_missing_images=allow_missing_images)
        self.replace(project)
        return project

    def replace(self, project: Project | None) -> None:
        self.project = project
        self.project_replaced.emit(project)

    def set_project(self, project: Project, what: str) -> None:
        """Apply an edit: the new immutable project replaces the old one."""
        self.project = project
        self.project_changed.emit(project, what)

    def save(self, folder: str | Path | None = None) -> Project:
        """Save into ``folder`` (default: the project's own folder); returns the saved project.

        Images whose files are missing (opened so) stay recorded and missing: saving loses nothing.
        On error (ProjectError naming the folder) the document is unchanged and ``saved`` not emitted."""
        if self.project is None:
            raise ValueError("there is no project to save")
        self.project = save_project(self.project, folder, allow_missing_images=True)
        self.saved.emit(self.project)
        return self.project
