"""Undo commands: every user edit is one QUndoCommand that calls :meth:`Document.set_project`.

The command keeps the project before and after the edit (both immutable). The folder is taken
from the document when the command runs, so an undo after "Save as" stays in the new folder.
"""

from __future__ import annotations

from dataclasses import replace

from PySide6.QtGui import QUndoCommand, QUndoStack

from app.document import Document
from core.scene.project import Project


class EditProjectCommand(QUndoCommand):
    """Replace the document's project by ``new`` (redo) or the project before the edit (undo)."""

    def __init__(self, document: Document, new: Project, what: str, text: str) -> None:
        super().__init__(text)
        if document.project is None:
            raise ValueError("there is no project to edit")
        self.document = document
        self.old = document.project
        self.new = new
        self.what = what

    def _apply(self, project: Project) -> None:
        folder = self.document.project.folder if self.document.project is not None else project.folder
        if project.folder != folder:
            project = replace(project, folder=folder)
        self.document.set_project(project, self.what)

    def redo(self) -> None:
        self._apply(self.new)

    def undo(self) -> None:
        self._apply(self.old)


def push_edit(stack: QUndoStack, document: Document, new: Project, what: str, text: str) -> EditProjectCommand:
    """Push (and so apply) one edit."""
    command = EditProjectCommand(document, new, what, text)
    stack.push(command)
    return command
